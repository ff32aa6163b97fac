"""The sweep end to end: files, figures, resume after a kill, sharding, errors.

The tiny sweep (PPO and SAC, two seeds, 1200 steps, tiny nets) runs four
ways at once: uninterrupted in this process (the reference, with its
report); on the command line in a subprocess that is SIGKILLed as soon as
its first checkpoint exists, then resumed in this process (which has the
compiled programs by then) and compared bit for bit with the reference;
PPO alone on two forced CPU devices in another subprocess, compared with the
reference to float32 rounding; and PPO alone, three chunks, in a subprocess
sent SIGTERM at its first checkpoint (it must stop cleanly: exit 143, the
lock released, no abort from orbax's threads). Ctrl-C, a full disk and a
fallen-back resume then run in this process on the warm programs.
"""

import json
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from experiments.engine import folder, presets, sweep
from experiments.engine.folder import read_csv

ROOT = pathlib.Path(__file__).resolve().parents[1]

# Two algorithms, two seeds, 1200 steps in two evaluation chunks, tiny nets.
TINY = [
    "--preset", "quick", "--algos", "ppo", "sac", "--seeds", "2", "--steps", "1200",
    "--eval-every", "600", "--eval-episodes", "2",
    "--set", "all.hidden=16,16",
    "--set", "ppo.n_steps=50", "--set", "ppo.batch_size=100", "--set", "ppo.n_epochs=2",
    "--set", "sac.batch_size=32", "--set", "sac.gradient_steps=1",
    "--no-progress",
]
GROUPS = ("ppo_mdp2_c1-1", "sac_mdp2_c1-1")
RUNS = ("gamma0.7_seed0.csv", "gamma0.7_seed1.csv")
EVAL = ("return", "x_T", "fwhm_T", "l1_T", "length")


def _tiny_spec():
    args = sweep.build_parser().parse_args(TINY)
    return sweep.resolve(args.preset, **sweep.overrides_from_args(args))


def _sweep_process(args, out, devices=1):
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if devices > 1:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    return subprocess.Popen([sys.executable, "-m", "experiments.sweep", *args, "--out", str(out), "--no-report"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _kill_at_first_checkpoint(proc, ckpt: pathlib.Path, found: dict, sig=signal.SIGKILL):
    """Send ``sig`` to ``proc`` once ``ckpt`` holds a finished step folder."""
    while proc.poll() is None:
        if ckpt.is_dir() and any(p.name.isdigit() for p in ckpt.iterdir()):
            proc.send_signal(sig)
            found["killed"] = True
            break
        time.sleep(0.02)
    found["log"] = proc.communicate()[0]


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    base = tmp_path_factory.mktemp("sweep")
    args = TINY[:4] + TINY[5:]  # --algos ppo (drop "sac")
    assert args[:6] == ["--preset", "quick", "--algos", "ppo", "--seeds", "2"]
    sharded = _sweep_process(args, base / "sharded", devices=2)
    killed = _sweep_process(TINY, base / "killed")
    kill = {"killed": False}
    watcher = threading.Thread(target=_kill_at_first_checkpoint,
                               args=(killed, base / "killed" / "groups" / GROUPS[0] / "ckpt", kill), daemon=True)
    watcher.start()
    three = ["--steps", "1800"] + [a for a in args if a not in ("--steps", "1200")]  # 3 chunks: stopped inside
    assert three.count("--steps") == 1
    terminated = _sweep_process(three, base / "terminated")
    term = {"killed": False}
    term_watcher = threading.Thread(target=_kill_at_first_checkpoint, daemon=True, args=(
        terminated, base / "terminated" / "groups" / GROUPS[0] / "ckpt", term, signal.SIGTERM))
    term_watcher.start()
    yield {"base": base, "sharded": sharded, "watcher": watcher, "kill": kill, "term": term,
           "term_watcher": term_watcher, "terminated": terminated}
    for p in (sharded, killed, terminated):
        if p.poll() is None:
            p.kill()
            p.communicate()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    # no longer after ``work``'s subprocesses: those run in the slow tier only
    out = tmp_path_factory.mktemp("sweep-main") / "main"
    log = []
    sweep.run_sweep(_tiny_spec(), str(out), progress=False, report_episodes=8, log=log.append)
    return out, "\n".join(log)


@pytest.fixture(scope="module")
def killed(work, reference):  # after the reference, which trains while the subprocess compiles
    work["watcher"].join(timeout=600)
    assert work["kill"]["killed"], "the sweep finished before its first checkpoint was seen:\n" + work["kill"]["log"]
    return work["base"] / "killed"


@pytest.fixture(scope="module")
def resumed(killed, reference):
    log = []
    sweep.run_sweep(_tiny_spec(), str(killed), progress=False, report=False, log=log.append)
    return killed, "\n".join(log)


@pytest.mark.slow  # three sweep subprocesses beside the in-process one (~4-8 min of the fast tier); in process: the Ctrl-C, full-disk and fallback-resume tests below
def test_a_killed_sweep_leaves_a_consistent_folder(killed):
    assert (killed / "config.json").exists()
    assert not (killed / "groups" / GROUPS[0] / "done.json").exists()
    assert folder.latest_checkpoint(str(killed / "groups" / GROUPS[0] / "ckpt")) >= 1
    # Every file is whole (the kill may leave the temporary file of an interrupted
    # write, e.g. of a run CSV, which are now written after every chunk: the
    # resume removes those).
    for p in killed.rglob("*.json"):
        if "ckpt" not in p.parts and not p.name.startswith(".tmp-"):
            json.loads(p.read_text())
    for p in killed.rglob("*.csv"):
        if not p.name.startswith(".tmp-"):
            assert read_csv(str(p))["chunk"].size >= 1


@pytest.mark.slow  # three sweep subprocesses beside the in-process one (~4-8 min of the fast tier); in process: the Ctrl-C, full-disk and fallback-resume tests below
def test_resume_after_a_kill_equals_an_uninterrupted_sweep(resumed, reference):
    out, log = resumed
    ref, _ = reference
    assert f"{GROUPS[0]}: resuming from chunk" in log and f"{GROUPS[1]}: training" in log, log
    assert "took over" in log and "sweep.lock" in log  # the killed sweep's lock: stale
    assert not list(out.rglob(".tmp-*")), "temporary files left behind"
    for g in GROUPS:
        assert (out / "groups" / g / "runs").exists()
        for run in RUNS:
            assert (out / "groups" / g / "runs" / run).read_text() == (ref / "groups" / g / "runs" / run).read_text()
        done, ref_done = (json.loads((d / "groups" / g / "done.json").read_text()) for d in (out, ref))
        assert done["final"] == ref_done["final"] and done["env_steps"] == ref_done["env_steps"]
    rows, ref_rows = (json.loads((d / "summary.json").read_text()) for d in (out, ref))
    strip = lambda r: {k: v for k, v in r.items() if k not in ("wall_s", "env_steps_per_s")}
    assert [strip(r) for r in rows] == [strip(r) for r in ref_rows]


@pytest.fixture(scope="module")
def terminated(work, reference):
    work["term_watcher"].join(timeout=600)
    assert work["term"]["killed"], "the sweep finished before its first checkpoint was seen:\n" + work["term"]["log"]
    return work["base"] / "terminated", work["terminated"].returncode, work["term"]["log"]


@pytest.mark.slow  # three sweep subprocesses beside the in-process one (~4-8 min of the fast tier); in process: the Ctrl-C, full-disk and fallback-resume tests below
def test_sigterm_stops_the_sweep_cleanly_after_the_chunk_and_its_checkpoint(terminated):
    """#28.11: SIGTERM had no handler (exit 143 from the signal, nothing saved); Ctrl-C at this point aborted in
    orbax's threads ("terminate called without an active exception", exit 134)."""
    out, code, log = terminated
    assert code == 143, log  # chosen by the sweep: it printed its message first
    assert "SIGTERM: stopping after the current chunk and its checkpoint" in log, log
    assert "stopped by SIGTERM; run the same command again" in log, log
    assert "Traceback" not in log and "terminate called" not in log, log
    assert not (out / "sweep.lock").exists()  # released
    ckpt = str(out / "groups" / GROUPS[0] / "ckpt")
    assert 1 <= folder.latest_checkpoint(ckpt) < 3 and not (out / "groups" / GROUPS[0] / "done.json").exists()
    assert folder.resume_step(ckpt) == folder.latest_checkpoint(ckpt)  # its newest checkpoint is whole


def _no_other_threads():
    return [t.name for t in threading.enumerate() if t is not threading.main_thread() and not t.daemon]


def _same_runs(out, ref, groups=GROUPS):
    for g in groups:
        for run in RUNS:
            assert (out / "groups" / g / "runs" / run).read_text() == (ref / "groups" / g / "runs" / run).read_text()


def test_ctrl_c_stops_after_the_chunk_releases_the_folder_and_the_rerun_finishes_it(reference, tmp_path, capsys):
    ref, _ = reference
    out = tmp_path / "out"
    ckpt = out / "groups" / GROUPS[0] / "ckpt"

    def ctrl_c_at_the_first_checkpoint():
        deadline = time.time() + 300
        while time.time() < deadline and not (ckpt.is_dir() and any(p.name.isdigit() for p in ckpt.iterdir())):
            time.sleep(0.01)
        os.kill(os.getpid(), signal.SIGINT)

    handler = signal.getsignal(signal.SIGINT)
    sender = threading.Thread(target=ctrl_c_at_the_first_checkpoint, daemon=True)
    sender.start()
    code = sweep.main(TINY + ["--out", str(out), "--no-report"])
    sender.join()
    err = capsys.readouterr().err
    assert code == 130 and "SIGINT: stopping after the current chunk" in err and "stopped by SIGINT" in err, err
    assert not (out / "sweep.lock").exists() and not (out / "groups" / GROUPS[1] / "done.json").exists()
    assert signal.getsignal(signal.SIGINT) is handler and _no_other_threads() == []  # orbax's writers are done
    log = []
    sweep.run_sweep(_tiny_spec(), str(out), progress=False, report=False, log=log.append)
    assert f"{GROUPS[0]}: resuming from chunk" in "\n".join(log)
    _same_runs(out, ref)  # bit for bit the uninterrupted sweep


def test_a_full_disk_during_training_is_one_line_and_frees_the_folder(reference, tmp_path, capsys, monkeypatch,
                                                                      caplog):
    """#28.12: orbax's writer threads logged a traceback each (~340 lines) before the sweep's message."""
    import logging

    from temporl_jax.agents import checkpoint as ck

    def full_disk(mngr, step, *args, **kwargs):  # as orbax fails on a full disk: each writer logs, then it raises
        e = ValueError(f'RESOURCE_EXHAUSTED: Error writing local file "{mngr.directory}/{step}.orbax-checkpoint-tmp/'
                       "_sharding\": Failed to write 8267 bytes to file 11: No space left on device "
                       "[os_error_code='28']")
        for thread in ("array_type_handler", "serialize_shardings", "save_finalize"):
            try:
                raise e
            except ValueError:
                logging.getLogger("absl").error(f"[thread={thread}] _SignalingThread.run() raised an exception",
                                                exc_info=True)
        raise e

    monkeypatch.setattr(ck, "save", full_disk)
    out = tmp_path / "out"
    code = sweep.main(TINY + ["--out", str(out), "--no-report"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert f"No space left on device writing {out / 'groups' / GROUPS[0] / 'ckpt'}" in err and "free space" in err
    assert not [r for r in caplog.records if "No space left" in r.getMessage()]
    assert not (out / "sweep.lock").exists()


def test_a_resume_names_the_chunk_it_restores_after_falling_back(reference, tmp_path):
    """#28.15: the message named the newest step folder, which the runner then set aside as broken."""
    import shutil

    from temporl_jax.agents.checkpoint import MANIFEST, CheckpointWarning

    ref, _ = reference
    out = tmp_path / "out"
    shutil.copytree(ref, out)
    group = out / "groups" / GROUPS[0]
    (group / "done.json").unlink()
    data = max((p for p in (group / "ckpt" / "2").rglob("*") if p.is_file() and p.name != MANIFEST),
               key=lambda p: p.stat().st_size)
    raw = bytearray(data.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    data.write_bytes(bytes(raw))
    log = []
    with pytest.warns(CheckpointWarning, match="instead of the newer, broken"):
        sweep.run_sweep(_tiny_spec(), str(out), progress=False, report=False, log=log.append)
    assert f"{GROUPS[0]}: resuming from chunk 1 (" in "\n".join(log), log
    _same_runs(out, ref, GROUPS[:1])  # chunk 2 trained again, bit for bit


def test_rerun_skips_finished_groups(reference):
    out, _ = reference
    files = [out / "summary.json"] + [p for g in GROUPS for p in [out / "groups" / g / "done.json",
                                                                   *(out / "groups" / g / "runs").iterdir()]]
    before = {p: p.stat().st_mtime_ns for p in files if p.name != "summary.json"}
    log = []
    sweep.run_sweep(_tiny_spec(), str(out), progress=False, report=False, log=log.append)
    for g in GROUPS:
        assert f"{g}: finished earlier, skipped" in "\n".join(log), log
    for path, mtime in before.items():  # nothing was redone
        assert path.stat().st_mtime_ns == mtime, path


def test_results_folder_has_every_file(reference):
    out, _ = reference
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["spec"]["algos"] == ["ppo", "sac"] and [g["name"] for g in cfg["groups"]] == list(GROUPS)
    for g in GROUPS:
        gdir = out / "groups" / g
        for f in ("group.json", "done.json", "ckpt/run.json"):
            assert (gdir / f).exists(), gdir / f
        machine = json.loads((gdir / "done.json").read_text())["machine"]  # where the group trained
        assert machine["backend"] == "cpu" and machine["cpu_count"] == os.cpu_count() and machine["local_devices"] >= 1
        for run in RUNS:
            series = read_csv(str(gdir / "runs" / run))
            np.testing.assert_array_equal(series["chunk"], [1, 2])
            assert series["env_steps"][-1] >= 1200 and all(k in series for k in EVAL)
    rows = json.loads((out / "summary.json").read_text())
    assert [(r["algo"], r["mdp"], r["gamma"], r["c1"], r["c2"]) for r in rows] == [
        ("ppo", 2, 0.7, 1.0, 1.0), ("sac", 2, 0.7, 1.0, 1.0)]
    required = ["algo", "mdp", "gamma", "c1", "c2", "seeds", "steps", "wall_s", "first_step_x_T_0856", "x_star",
                "x_star_source", "x_T_over_x_star_median", "x_T_over_x_star_iqr"] + [
        f"{m}_{s}" for m in ("fwhm_T", "x_T", "l1_T", "return") for s in ("median", "iqr")]
    table = json.loads((ROOT / "results" / "optimum" / "summary.json").read_text())
    nominal = next(t for t in table["rows"] if t["b_integral"] == 2.0 and t["compressor_gdd_ps2"] == -267.422)
    for r in rows:
        assert all(k in r for k in required), sorted(set(required) - set(r))
        assert r["machine"]["backend"] == "cpu"
        assert r["seeds"] == 2 and r["steps"] >= 1200 and r["wall_s"] > 0
        assert np.isfinite(r["x_T_median"]) and r["x_T_iqr"] >= 0
        # training steps the lean MDP-2 (no L1), evaluation the full env
        assert np.isfinite(r["l1_T_median"]) and np.isfinite(r["fwhm_T_median"])
        assert r["paper"]["x_T"]["median"] == pytest.approx(0.8559 if r["algo"] == "sac" else 0.5689)
        # x* of the nominal MDP-2 (embedded spectrum, B = 2): the committed table's cell, no search
        assert r["x_star"] == nominal["x_star"] and r["x_star_source"] == "results/optimum/summary.json"
        assert r["x_T_over_x_star_median"] == pytest.approx(r["x_T_median"] / r["x_star"])
    # the summary is the median over seeds of the final evaluation in the CSVs
    final = [read_csv(str(out / "groups" / GROUPS[1] / "runs" / run))["x_T"][-1] for run in RUNS]
    assert rows[1]["x_T_median"] == pytest.approx(float(np.median(final)), rel=1e-6)
    report = (out / "report.md").read_text()
    assert "MDP-2 (physics-informed)" in report and "0.8559" in report and "**" in report
    assert "| x_T / x* |" in report and f"x* = {nominal['x_star']:.4f} (results/optimum/summary.json)" in report
    for fig in ("curves_mdp2_c1-1_gamma0.7.png", "test_time_mdp2.png"):
        png = out / "figures" / fig
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000, fig
        assert f"figures/{fig}" in report
    # the paper's claims, the quasi-TL one from the test-time rollouts (kept in test_time.json)
    quasi = json.loads((out / "test_time.json").read_text())["2"]
    assert quasi["group"] == rows[0]["group"] or quasi["group"] == rows[1]["group"]
    assert {k: set(v) for k, v in quasi["steps_to_quasi_tl"].items()} == {
        s: {"median", "reached", "episodes"} for s in ("rho0", "ood")}
    assert quasi["steps_to_quasi_tl"]["rho0"]["episodes"] == 8  # report_episodes
    assert "## The paper's claims, checked" in report and f"best agent {quasi['group']} γ 0.7" in report
    assert not list(out.rglob(".tmp-*")), "temporary files left behind"
    # result files get the umask's mode like any other file (#14: the sweep wrote them 0600)
    mask = os.umask(0)
    os.umask(mask)
    written = [p for p in out.rglob("*") if p.is_file() and "ckpt" not in p.parts]
    assert len(written) > 8 and all(p.stat().st_mode & 0o777 == 0o666 & ~mask for p in written), \
        {str(p): oct(p.stat().st_mode & 0o777) for p in written}


def test_only_leaves_the_other_groups_and_merge_joins_folders(reference, tmp_path):
    """--only trains the named groups alone; experiments.merge brings finished
    groups of other folders into one (refusing other settings), and its
    summary is the one sweep's."""
    import shutil

    from experiments.engine import merge

    ref, _ = reference
    part = tmp_path / "part"
    shutil.copytree(ref, part)
    (part / "groups" / GROUPS[1] / "done.json").unlink()
    log = []
    rows = sweep.run_sweep(_tiny_spec(), str(part), progress=False, report=False, log=log.append, only=[GROUPS[0]])
    assert log == [f"[sweep] {GROUPS[0]}: finished earlier, skipped", f"[sweep] {GROUPS[1]}: not in --only, left for another run"]
    assert not (part / "groups" / GROUPS[1] / "done.json").exists() and {r["group"] for r in rows} == {GROUPS[0]}
    with pytest.raises(ValueError, match=r"--only: \['ppo'\] not a group of this grid; its groups are \['ppo_mdp2"):
        sweep.run_sweep(_tiny_spec(), str(part), progress=False, report=False, only=["ppo"])

    dest = tmp_path / "dest"
    dest.mkdir()
    shutil.copy(ref / "config.json", dest / "config.json")
    log = []
    merged = merge.merge([str(part), str(ref)], str(dest), log=log.append)
    assert f"[merge] {GROUPS[0]}: from {part}" in log and f"[merge] {GROUPS[0]}: finished in {dest} already, kept" in log
    assert f"[merge] {GROUPS[1]}: from {ref}" in log  # part has it unfinished: not taken from there
    assert merged == json.loads((ref / "summary.json").read_text())
    assert json.loads((dest / "summary.json").read_text()) == merged
    for g in GROUPS:
        assert (dest / "groups" / g / "done.json").read_bytes() == (ref / "groups" / g / "done.json").read_bytes()
        assert not (dest / "groups" / g / "ckpt").exists()  # checkpoints only with --with-checkpoints
        for run in RUNS:
            assert (dest / "groups" / g / "runs" / run).read_text() == (ref / "groups" / g / "runs" / run).read_text()
    assert not (dest / "sweep.lock").exists() and not list(dest.rglob("*.tmp-merge"))

    other = tmp_path / "other"
    shutil.copytree(part, other)
    cfg = json.loads((other / "config.json").read_text())
    cfg["groups"][0]["config"]["learning_rate"] = 1.0
    (other / "config.json").write_text(json.dumps(cfg))
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    shutil.copy(ref / "config.json", fresh / "config.json")
    with pytest.raises(ValueError, match=rf"group {GROUPS[0]} was trained with other settings .* \['config'\]"):
        merge.merge([str(other)], str(fresh))
    with pytest.raises(SystemExit):
        merge.main([str(tmp_path / "nowhere"), "--into", str(fresh)])


@pytest.mark.slow  # three sweep subprocesses beside the in-process one (~4-8 min of the fast tier); in process: the Ctrl-C, full-disk and fallback-resume tests below
def test_sharded_over_two_devices_equals_one_device(work, reference):
    """Same sweep on two forced CPU devices: the same numbers as the
    single-device run. Not bit for bit: XLA compiles a per-device batch of 1
    differently from a batch of 2 (fusion and reduction order), so values
    agree to float32 rounding (~1e-7 relative on the evaluation metrics after
    1200 steps)."""
    out, _ = reference
    log, _ = work["sharded"].communicate(timeout=600)
    assert work["sharded"].returncode == 0, log
    ref = work["base"] / "sharded"
    for g in GROUPS[:1]:
        done = json.loads((ref / "groups" / g / "done.json").read_text())
        assert done["devices_per_process"] == 2 and done["state_devices"] == 2, done
        assert json.loads((out / "groups" / g / "done.json").read_text())["state_devices"] == 1
        for run in RUNS:
            a = read_csv(str(out / "groups" / g / "runs" / run))
            b = read_csv(str(ref / "groups" / g / "runs" / run))
            assert sorted(a) == sorted(b)
            for k in a:
                tol = dict(rtol=1e-4, atol=1e-6) if k in EVAL else dict(rtol=1e-2, atol=1e-4)
                np.testing.assert_allclose(a[k], b[k], err_msg=f"{g} {run} {k}", **tol)
