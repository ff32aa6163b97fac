"""The sweep on two processes on localhost (jax.distributed, gloo CPU collectives).

Runs ``experiments.multihost_demo``'s tiny PPO sweep: each process trains
half of the batch on its own CPU device and process 0 gathers the halves
(``multihost_utils.process_allgather``) and writes the results folder.
"""

import json

import pytest

from experiments import multihost_demo
from experiments.sweep import read_csv

pytestmark = pytest.mark.slow


def test_two_processes_write_one_results_folder(tmp_path):
    out = tmp_path / "mh"
    results = multihost_demo.run_two_processes(multihost_demo.TINY, str(out), timeout=300)
    for i, (code, text) in enumerate(results):
        assert code == 0, f"process {i}:\n{text}"
    log0, log1 = results[0][1], results[1][1]
    assert "process 0 of 2: 1 local device(s) each" in log0
    assert "process 1: done" in log1 and "[sweep] ppo_mdp2_c1-1" not in log1  # only process 0 logs and writes
    done = json.loads((out / "groups" / "ppo_mdp2_c1-1" / "done.json").read_text())
    assert done["processes"] == 2 and done["devices_per_process"] == 1 and done["checkpoint"] is None
    (row,) = json.loads((out / "summary.json").read_text())
    assert row["seeds"] == 2 and row["steps"] >= 1200
    for seed in (0, 1):  # each process's half came back
        series = read_csv(str(out / "groups" / "ppo_mdp2_c1-1" / "runs" / f"gamma0.7_seed{seed}.csv"))
        assert len(series["x_T"]) == 2
    report = (out / "report.md").read_text()
    assert "no checkpoint" in report and (out / "figures" / "curves_mdp2_c1-1_gamma0.7.png").exists()
