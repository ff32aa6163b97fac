"""The sweep on two processes on localhost (jax.distributed, gloo CPU collectives).

Runs ``experiments.tools.multihost_demo``'s tiny PPO sweep twice at once: each
process trains half of the batch on its own CPU device, the two write one
checkpoint of the whole batch together, and process 0 gathers the halves
(``multihost_utils.process_allgather``) and writes the results folder. The
first run goes through; the second is SIGKILLed (both processes) as soon as
its first checkpoint exists, then started again with the same command, and
must finish with the same numbers as the first, bit for bit.
"""

import json
import os
import signal
import time

import pytest

from experiments.tools import multihost_demo
from experiments.engine.folder import read_csv

pytestmark = pytest.mark.slow

GROUP = "ppo_mdp2_c1-1"
RUNS = ("gamma0.7_seed0.csv", "gamma0.7_seed1.csv")


def _kill_all_at_first_step(procs, ckpt, timeout=300):
    """SIGKILL every process once ``ckpt`` holds a finished step folder;
    True if that happened while they were all still running."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and all(p.poll() is None for p in procs):
        if os.path.isdir(ckpt) and any(name.isdigit() for name in os.listdir(ckpt)):
            for p in procs:
                p.send_signal(signal.SIGKILL)
            return True
        time.sleep(0.02)
    return False


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("mh")
    full, killed = base / "full", base / "killed"
    # The reference (with its report) and the sweep to kill start together; the
    # kill comes early, and the resumed sweep then runs beside the reference.
    first = multihost_demo.start_two_processes(multihost_demo.TINY + ["--report-episodes", "4"], str(full))
    no_report = multihost_demo.TINY + ["--no-report"]
    to_kill = multihost_demo.start_two_processes(no_report, str(killed))
    was_killed = _kill_all_at_first_step(to_kill, str(killed / "groups" / GROUP / "ckpt"))
    killed_log = multihost_demo.wait_all(to_kill, timeout=60)[0][1]
    assert was_killed, "the sweep finished before its first checkpoint was seen:\n" + killed_log
    assert not (killed / "groups" / GROUP / "done.json").exists()
    resumed = multihost_demo.wait_all(multihost_demo.start_two_processes(no_report, str(killed)), timeout=300)
    results = multihost_demo.wait_all(first, timeout=300)
    for what, res in (("", results), ("resumed ", resumed)):
        for i, (code, text) in enumerate(res):
            assert code == 0, f"{what}process {i}:\n{text}"
    return {"full": full, "killed": killed, "logs": [t for _, t in results], "resumed_logs": [t for _, t in resumed]}


def test_two_processes_write_one_results_folder(runs):
    out = runs["full"]
    log0, log1 = runs["logs"]
    assert "process 0 of 2: 1 local device(s) each" in log0
    assert "process 1: done" in log1 and f"[sweep] {GROUP}" not in log1  # only process 0 logs and writes
    done = json.loads((out / "groups" / GROUP / "done.json").read_text())
    assert done["processes"] == 2 and done["devices_per_process"] == 1 and done["checkpoint"] == "ckpt"
    (row,) = json.loads((out / "summary.json").read_text())
    assert row["seeds"] == 2 and row["steps"] >= 1200
    for run in RUNS:  # each process's half came back
        assert len(read_csv(str(out / "groups" / GROUP / "runs" / run))["x_T"]) == 2
    # One checkpoint of the whole batch, readable by one process on its own
    # (process 0's report loaded the best agent from it).
    meta = json.loads((out / "groups" / GROUP / "ckpt" / "run.json").read_text())
    assert meta["processes"] == 2 and meta["num_seeds"] == 2 and meta["complete"] is True
    assert (out / "figures" / "curves_mdp2_c1-1_gamma0.7.png").exists()
    assert "no checkpoint" not in (out / "report.md").read_text()


def test_killed_two_process_sweep_resumes_to_the_same_numbers(runs):
    full, killed = runs["full"], runs["killed"]
    assert f"[sweep] {GROUP}: resuming from chunk 1" in runs["resumed_logs"][0]
    for run in RUNS:
        rel = os.path.join("groups", GROUP, "runs", run)
        assert (killed / rel).read_text() == (full / rel).read_text(), rel
    timing = ("wall_s", "env_steps_per_s")
    rows = [{k: v for k, v in r.items() if k not in timing}
            for r in json.loads((killed / "summary.json").read_text())]
    ref = [{k: v for k, v in r.items() if k not in timing} for r in json.loads((full / "summary.json").read_text())]
    assert rows == ref
