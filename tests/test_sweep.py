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


# --------------------------------------------------------------------------
# Errors and resolution (no training)
# --------------------------------------------------------------------------


def _cli_error(capsys, argv):
    with pytest.raises(SystemExit) as e:
        sweep.main(argv)
    assert e.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--preset", "nope"], "argument --preset: invalid choice: 'nope' (choose from 'quick', 'paper-mdp2'"),
        (["--preset", "quick", "--algos", "dqn"], "argument --algos: invalid choice: 'dqn' (choose from 'ppo'"),
        (["--preset", "quick", "--mdp", "3"], "argument --mdp: invalid choice: 3 (choose from 1, 2)"),
        (["--preset", "quick", "--gammas", "1.5"], "gamma must be in (0, 1], got 1.5 (--gammas)"),
        (["--preset", "quick", "--gammas", "high"], "argument --gammas: invalid float value: 'high'"),
        (["--preset", "quick", "--coefs", "1"], "--coefs: expected pairs C1,C2 like 1,1 or 0,1; got '1'"),
        (["--preset", "quick", "--seeds", "two"], "--seeds: expected a count (e.g. 5) or a comma list"),
        (["--preset", "quick", "--seeds", "1,1"], "seeds has duplicates: [1, 1]"),
        (["--preset", "quick", "--only", "nope"], "--only: ['nope'] not a group of this grid; its groups are"),
        (["--preset", "quick", "--steps", "0"], "sac: total_timesteps must be finite and > 0, got 0 (--steps)"),
        (["--preset", "quick", "--steps", "1e5"], "argument --steps: invalid int value: '1e5'"),
        # --steps below eval_every now lowers it (tests/test_sweep_cli.py); below one iteration it cannot
        (["--preset", "quick", "--steps", "5"], "sac: 5 steps are fewer than one training iteration of 6 env steps"),
        (["--preset", "quick", "--set", "sac.nope=1"], "sac Config has no field 'nope'; its fields are:"),
        (["--preset", "quick", "--set", "sac.hidden=wide"], "sac.hidden expects integers like 64,64, got 'wide'"),
        (["--preset", "quick", "--set", "sac.gamma=0.5"], "sac.gamma is swept: use --gammas"),
        (["--preset", "quick", "--set", "hidden=8"], "--set expects ALGO.FIELD=VALUE"),
        (["--preset", "quick", "--set", "all.nope=3"], "no algorithm in ['sac', 'ppo'] has a field 'nope'"),
        (["--preset", "quick", "--set", "ppo.batch_size=7"], "ppo: batch_size=7 must divide the rollout size"),
        (["--preset", "quick", "--set", "sac.learning_rate=-1"], "sac: learning_rate must be finite and > 0, got -1.0"),
        (["--preset", "quick", "--env", "c1=2"], "set reward coefficients with --coefs"),
        (["--preset", "quick", "--env", "b_integral=-1"], "b_integral must be >= 0 (radians), got -1"),
        (["--preset", "quick", "--env", "nope=1"], "unknown environment parameter 'nope'; expected one of:"),
        (["--preset", "quick", "--env", "parity=maybe"], "env.parity must be true or false, got 'maybe'"),
        (["--preset", "quick", "--devices", "0"], "argument --devices: expected a positive integer, got '0'"),
    ],
)
def test_bad_presets_and_overrides_are_named(capsys, argv, expected):
    err = _cli_error(capsys, argv + ["--dry-run"])
    assert expected in err, err


def test_bad_values_are_refused_before_the_folder_is_written(capsys, tmp_path):
    """A corrected command must not find a config.json of the bad one."""
    out = tmp_path / "out"
    for bad in (["--env", "b_integral=-1"], ["--env", "nope=1"], ["--set", "sac.tau=2"],
                # finite in float64, beyond the model: NaN physics were trained, then the corrected command refused
                ["--env", "b_integral=1e39"], ["--env", "max_steps_in_episode=3000000000"],
                ["--env", "b_integral_range=0,1e39"]):
        err = _cli_error(capsys, ["--preset", "quick", "--out", str(out), "--no-progress", *bad])
        assert "error:" in err
        assert not out.exists(), bad


def test_help_lists_presets_and_overrides(capsys):
    with pytest.raises(SystemExit) as e:
        sweep.main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for word in ("quick", "paper-mdp2", "paper-mdp1", "--algos", "--gammas", "--seeds", "--steps", "--set", "--out",
                 "runs/quick"):
        assert word in text, word


def test_presets_resolve_to_the_paper_grid():
    spec = presets.resolve("paper-mdp2")
    groups = sweep.make_groups(spec)
    assert [g.name for g in groups] == ["ppo_mdp2_c1-1", "trpo_mdp2_c1-1", "sac_mdp2_c1-1"]
    assert all(len(g.rows) == 15 and g.config.total_timesteps == 700_000 for g in groups)
    assert {g.config.eval_episodes for g in groups} == {25}
    mdp1 = sweep.make_groups(presets.resolve("paper-mdp1"))
    assert {(g.c1, g.c2) for g in mdp1[:3]} == {(1.0, 1.0)}  # what the published runs used
    assert [g.config for g in mdp1[:3]] == [g.config for g in groups]  # the same agents as paper-mdp2
    written = mdp1[3:]  # and the coefficients as the paper writes them
    assert [(g.algo, g.c1, g.c2, g.rows[0][0]) for g in written] == [("sac", 0.1, 1.0, 0.7), ("sac", 0.0, 1.0, 0.7)]
    quick = presets.resolve("quick", algos=("sac",), seeds=3, gammas=(0.7, 0.9))
    (g,) = sweep.make_groups(quick)
    assert g.rows == [(0.7, 0), (0.7, 1), (0.7, 2), (0.9, 0), (0.9, 1), (0.9, 2)]
    from temporl_jax.agents.hparams import batch_hparams

    hp = batch_hparams(g.config, {"gamma": [r[0] for r in g.rows]})  # the sweep's batch (train_group)
    np.testing.assert_allclose(hp["gamma"], [0.7, 0.7, 0.7, 0.9, 0.9, 0.9], rtol=1e-6)
    assert hp["learning_rate"].shape == (6,)
    assert presets.default_out("quick") == "runs/quick" and presets.default_out("paper-mdp2") == "results/paper-mdp2"


def test_eval_every_is_honoured_for_every_algorithm():
    (sac, ppo) = sweep.make_groups(presets.resolve("quick", eval_every=600))
    assert sac.config.eval_every == 600 and sac.config.steps_per_chunk == 600 and not sac.notes
    assert ppo.config.eval_every == 600
    (sac, _) = sweep.make_groups(presets.resolve("quick", eval_every=1000))  # SAC: whole vector steps of 6
    assert sac.config.eval_every == 996 and sac.notes == ["eval_every 1000 -> 996 (a multiple of num_envs * "
                                                          "train_freq = 6)"]


def test_set_values_are_read_as_the_field_type():
    args = sweep.build_parser().parse_args(
        ["--preset", "quick", "--set", "sac.hidden=32", "--set", "sac.learning_rate=1", "--set",
         "sac.target_entropy=-2", "--set", "ppo.normalize_obs=true", "--set", "ppo.n_steps=1e2"])
    agent = sweep.overrides_from_args(args)["agent"]
    assert agent["sac"] == {"hidden": (32,), "learning_rate": 1.0, "target_entropy": -2.0}
    assert agent["ppo"] == {"normalize_obs": True, "n_steps": 100}
    assert isinstance(agent["sac"]["learning_rate"], float)


def test_another_sweep_in_the_same_folder_is_refused(tmp_path):
    a = presets.resolve("quick")
    sweep._check_or_write_config(a, sweep.make_groups(a), str(tmp_path), True)
    sweep._check_or_write_config(a, sweep.make_groups(a), str(tmp_path), True)  # same sweep: fine
    b = presets.resolve("quick", gammas=(0.9,))
    with pytest.raises(ValueError, match=r"holds a different sweep .*differing in \['gammas'\]"):
        sweep._check_or_write_config(b, sweep.make_groups(b), str(tmp_path), True)


def test_a_config_field_added_since_the_study_started_at_its_default_resumes(tmp_path):
    spec = presets.resolve("quick")
    groups = sweep.make_groups(spec)
    sweep._check_or_write_config(spec, groups, str(tmp_path), True)
    path = tmp_path / "config.json"
    stored = json.loads(path.read_text())
    sac = stored["groups"][0]
    assert sac["name"] == "sac_mdp2_c1-1" and sac["config"]["eval_ood"] is False  # the default
    del sac["config"]["eval_ood"]  # as written before the field existed
    path.write_text(json.dumps(stored))
    sweep._check_or_write_config(spec, groups, str(tmp_path), True)  # the same sweep
    del sac["config"]["hidden"]  # (64, 64) in the preset, not the default (256, 256)
    path.write_text(json.dumps(stored))
    with pytest.raises(ValueError, match=r"differing in \['sac_mdp2_c1-1\.config\.hidden'\]"):
        sweep._check_or_write_config(spec, groups, str(tmp_path), True)


# --------------------------------------------------------------------------
# The results folder: a lock against a second sweep, one-line errors (#14)
# --------------------------------------------------------------------------


def test_a_second_sweep_on_the_same_out_is_refused(capsys, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    code = ("import sys, time; from experiments.engine.folder import FolderLock; FolderLock(sys.argv[1]).acquire(); "
            "print('locked', flush=True); time.sleep(120)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True,
                              cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        assert holder.stdout.readline().strip() == "locked"
        err = _cli_error(capsys, ["--preset", "quick", "--out", str(out), "--no-progress"])
        assert f"{out} is in use by another sweep (pid {holder.pid} on " in err, err
        assert "wait for it or use another --out" in err
        assert not (out / "config.json").exists()  # nothing trained, nothing written
    finally:
        holder.kill()
        holder.wait()


@pytest.mark.parametrize("case", ["a file", "below a file", "unwritable"])
def test_an_unusable_out_is_a_one_line_error(capsys, tmp_path, monkeypatch, case):
    """#14: a raw traceback before."""
    (tmp_path / "f").write_text("x")
    out = {"a file": tmp_path / "f", "below a file": tmp_path / "f" / "out", "unwritable": tmp_path / "ro"}[case]
    if case == "unwritable":  # (root writes anywhere: stand in for a read-only folder)
        def refuse(self):
            raise PermissionError(13, "Permission denied", self.path)
        monkeypatch.setattr(sweep.FolderLock, "acquire", refuse)
    err = _cli_error(capsys, ["--preset", "quick", "--out", str(out), "--no-progress"])
    expected = {"a file": f"--out {out} is not a folder",
                "below a file": f"cannot write the results folder --out {out}: Not a directory",
                "unwritable": f"cannot write the results folder --out {out}: Permission denied"}[case]
    assert f"error: {expected}" in err and "Traceback" not in err, err


class FakeProcesses:
    def __init__(self, index, zero_ok=True):
        self.index, self.count, self.zero_ok, self.sent = index, 2, zero_ok, []

    def broadcast(self, x):
        self.sent.append(int(x))
        return np.asarray(x) if self.index == 0 else np.asarray(int(self.zero_ok), np.int32)


def test_only_process_0_locks_and_every_process_learns_the_outcome(tmp_path):
    out = str(tmp_path / "out")
    p1 = FakeProcesses(1)
    assert sweep._take_folder(out, p1, print) is None and p1.sent == [1]
    assert not os.path.exists(out)  # process 1 touches nothing
    p0 = FakeProcesses(0)
    lock = sweep._take_folder(out, p0, print)
    assert p0.sent == [1] and os.path.exists(os.path.join(out, "sweep.lock"))
    again = FakeProcesses(0)
    with pytest.raises(sweep.FolderLocked, match="in use by another sweep"):
        sweep._take_folder(out, again, print)
    assert again.sent == [0]  # the others are told before process 0 raises
    with pytest.raises(ValueError, match="process 0 could not take the results folder"):
        sweep._take_folder(out, FakeProcesses(1, zero_ok=False), print)
    lock.release()
