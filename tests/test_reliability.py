"""Bad input to the command lines and folders, as a hostile user gives it (issue 28, items 6-15).

Each test drives the command line's own entry point (or the function it
calls first) in this process, with values and files built by hand: the
outcome is an error naming the option or file (exit 2), a warning with the
supported range, or the right result; nothing trains here (the sweep's
signals and full disk are in test_sweep.py).
"""

import errno
import json
import logging
import os

import pytest

from experiments.engine import folder, sweep
from experiments.engine.folder import FolderLock
from experiments.studies import baselines as EB
from experiments.studies import drift, robust
from experiments.tools import bench
from temporl_jax import cli


def _fake_policy(path):
    """A folder that looks like a checkpoint (a step folder) but holds no orbax step."""
    (path / "ckpt" / "3").mkdir(parents=True)
    return str(path / "ckpt")


def _exit(fn, argv, capsys):
    """(exit status, stderr) of a command-line entry point, SystemExit or return alike."""
    try:
        code = fn(argv)
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


# --------------------------------------------------------------------------- pulse and optimum (6)


def test_pulse_refuses_lasers_the_model_cannot_hold_and_warns_where_the_window_caps_the_pulse(capsys):
    code, err = _exit(cli.main, ["pulse", "--b-integral", "1e6"], capsys)  # it printed FWHM 2541.6 ps, exit 0
    assert code == 2 and "--b-integral" in err and "rad" in err and err.count("\n") == 1, err
    # within the env's compressor range the pulse can still fill the time window: computed, with the range
    code, err = _exit(cli.main, ["pulse", "--json", "--compressor", "1000", "0", "0"], capsys)
    assert code == 0 and "FWHM 2569.9 ps" in err and "capped by the window" in err and "up to FWHM 642 ps" in err
    code, err = _exit(cli.main, ["pulse", "--knobs", "1e38", "0", "0"], capsys)  # NaN printed as a result
    assert code == 2 and "knobs 1e+38 0 0" in err and "not finite" in err, err
    code, err = _exit(cli.main, ["pulse", "--b-integral", "-1"], capsys)  # command-line errors: exit 2, as argparse
    assert code == 2 and err.startswith("error: --b-integral must be a finite number >= 0 (rad)"), err


def test_optimum_refuses_bad_lasers_and_xi_files_with_exit_2_before_computing(tmp_path, capsys, monkeypatch):
    from temporl_jax.physics import optimum

    monkeypatch.setattr(optimum, "find_optimum", lambda *a, **k: pytest.fail("computed before checking"))
    code, err = _exit(cli.main, ["optimum", "--compressor", "1e30", "0", "0"], capsys)
    assert code == 2 and "compressor_gdd_ps2" in err and "ps^2" in err and "1e+30" in err, err
    cases = {"[{\"b_integral\": 1e6}]": ("item 0", "b_integral", "rad"),
             "[{\"b_integral\": 1.5": ("cannot read a JSON list",),  # truncated: it exited 1
             "{\"b_integral\": 2}": ("expected a non-empty JSON list",),
             "[{\"b_integral\": \"2\"}]": ("item 0: b_integral must be a finite number",)}
    for i, (text, words) in enumerate(cases.items()):
        xi = tmp_path / f"xi{i}.json"
        xi.write_text(text)
        code, err = _exit(cli.main, ["optimum", "--xi", str(xi)], capsys)
        assert code == 2 and str(xi) in err and all(w in err for w in words), (text, err)


def test_optimum_warns_where_the_window_caps_the_optimum_pulse(capsys, monkeypatch):
    import functools

    from temporl_jax.physics import optimum

    monkeypatch.setattr(optimum, "find_optimum", functools.partial(optimum.find_optimum, grid=2, starts=1, steps=1))
    code, err = _exit(cli.main, ["optimum", "--json", "--compressor", "1000", "0", "0"], capsys)
    assert code == 0 and "compressor 1000 ps^2 0 ps^3 0 ps^4 (x*)" in err and "capped by the window" in err, err


# --------------------------------------------------------------------------- baselines (7, 9, 14)


def test_baselines_refuse_a_negative_seed_index_and_two_folders_of_one_label(tmp_path, capsys):
    a = _fake_policy(tmp_path / "a" / "sweep" / "groups" / "g")
    b = _fake_policy(tmp_path / "b" / "sweep" / "groups" / "g")  # same last names: one label, one unit file
    with pytest.raises(SystemExit, match=r"must be an integer >= 0, got -1 \(DIR:0 is the first seed\)"):
        EB.choose_policies([f"{a}:-1"])  # it was recorded as seed -1
    with pytest.raises(SystemExit, match="would share the unit name 'rl_sweep_g'"):
        EB.choose_policies([a, b])
    code, err = _exit(EB.main, ["--policies", a, b, "--out", str(tmp_path / "out"), "--no-progress"], capsys)
    assert code == 2 and "would share the unit name" in err and not (tmp_path / "out").exists()


def test_baselines_name_a_folder_without_a_readable_step_before_running_anything(tmp_path, capsys):
    fake = _fake_policy(tmp_path / "p")
    out = tmp_path / "out"
    code, err = _exit(EB.main, ["--policies", fake, "--out", str(out), "--no-progress"], capsys)
    assert code == 2 and fake in err and "no readable checkpoint" in err, err
    assert not out.exists()  # refused before x* or any unit ran
    code, err = _exit(EB.main, ["--policies", str(tmp_path / "nothing"), "--out", str(out)], capsys)
    assert code == 2 and "no checkpoint" in err


def test_baselines_and_drift_refuse_what_would_not_fit_in_memory(capsys):
    for argv in (["--budgets", "1000000000"], ["--starts", "1000000000"]):  # tens of GB were allocated
        code, err = _exit(EB.parse_args, argv, capsys)
        assert code == 2 and "GB" in err and "half of this machine's memory" in err, (argv, err)
    assert EB.parse_args(["--budgets", "1000"]).budgets == [1000]
    for argv, words in ((["--seeds", "1000000000"], "--seeds must be in [1, 10,000]"),
                        (["--starts", "100000", "--shots", "1000"], "GB"),
                        (["--seed", "9223372036854775808"], "--seed must be in")):
        code, err = _exit(drift.parse_args, argv, capsys)
        assert code == 2 and words in err, (argv, err)


def test_a_truncated_baselines_summary_is_named(tmp_path, capsys):
    (tmp_path / "summary.json").write_text('{"rows": [')
    code, err = _exit(EB.main, ["--report-only", "--out", str(tmp_path)], capsys)
    assert code == 2 and str(tmp_path / "summary.json") in err and "not a readable summary" in err, err


# --------------------------------------------------------------------------- robust (8, 10, 13)


@pytest.mark.parametrize("argv, words", [
    (["--b", "2", "2"], "--b lists 2 more than once"),
    (["--b", "nan"], "argument --b: nan rad is outside what the study supports, [0, 7] rad"),
    (["--b", "-1"], "-1 rad is outside"),
    (["--gdd", "1e30"], "argument --gdd: 1e30 ps^2 is outside what the study supports, [-300, -235] ps^2"),
    (["--episodes", "0"], "--episodes must be in [1, 100,000]"),
    (["--episodes", "100000", "--b", "1", "2", "3"], "GB"),
])
def test_robust_grids_are_bounded_and_refuse_repeats(tmp_path, capsys, argv, words):
    policy = _fake_policy(tmp_path / "p")  # past discover: the old code then died in the checkpoint loader
    code, err = _exit(robust.main, ["--policies", policy, "--out", str(tmp_path / "out"), "--no-progress", *argv],
                      capsys)
    assert code == 2 and words in err, err


def test_robust_names_a_policy_without_an_intact_step_and_broken_files(tmp_path, capsys):
    policy = _fake_policy(tmp_path / "p")
    out = tmp_path / "out"
    base = ["--policies", policy, "--out", str(out), "--no-progress", "--b", "2", "--gdd", "-267.422"]
    code, err = _exit(robust.main, base, capsys)
    assert code == 2 and f"policy p ({policy})" in err and "no intact checkpoint" in err, err
    for text, words in (('{"rows": [{"b_integral": 1', "not a readable x* table"),  # truncated
                        ('[1, 2]', "an x* table is a JSON object with a list of 'rows'"),
                        ('{"rows": [{"b_integral": 2, "compressor_gdd_ps2": -267.422}]}', "row 0 is not an x* row")):
        table = tmp_path / "optimum.json"
        table.write_text(text)
        code, err = _exit(robust.main, base + ["--optimum", str(table)], capsys)
        assert code == 2 and f"{table}: {words}" in err, (text, err)
    kept = out / "policies" / "old.json"  # an earlier evaluation, cut short
    kept.parent.mkdir(parents=True)
    kept.write_text('{"policy": "old", "format_ver')
    code, err = _exit(robust.main, base, capsys)
    assert code == 2 and str(kept) in err and "not a readable robust evaluation" in err, err


# --------------------------------------------------------------------------- the folder lock, a full disk (12)


def _full_disk(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_full_disk_leaves_no_lock_and_the_rerun_takes_the_folder_at_once(tmp_path, monkeypatch):
    monkeypatch.setattr(os, "fsync", _full_disk)
    with pytest.raises(OSError, match="No space left on device"):
        FolderLock(str(tmp_path)).acquire()
    assert os.listdir(tmp_path) == []  # no 0-byte sweep.lock (it refused every rerun for 60 s), no temporary file
    monkeypatch.undo()
    lock = FolderLock(str(tmp_path))
    assert lock.acquire() is None  # taken at once, no stale lock to take over
    assert json.loads((tmp_path / "sweep.lock").read_text())["pid"] == os.getpid()
    lock.release()


def test_a_sweep_on_a_full_disk_says_so_in_one_line(tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    monkeypatch.setattr(os, "fsync", _full_disk)
    code, err = _exit(sweep.main, ["--preset", "quick", "--out", str(out), "--no-progress"], capsys)
    assert code == 2 and err.count("\n") == 1 and "No space left on device" in err, err
    assert "free space" in err and not (out / "sweep.lock").exists()


def test_storage_errors_are_recognised_and_orbaxs_records_of_them_kept_off_the_terminal(caplog):
    from experiments.engine import interrupt

    tensorstore = ValueError('RESOURCE_EXHAUSTED: Error writing local file "/r/groups/g/ckpt/1/_sharding": Failed '
                             "to write 8267 bytes to file 11: No space left on device [os_error_code='28']")
    assert interrupt.storage_problem(tensorstore) == "No space left on device writing /r/groups/g/ckpt/1/_sharding"
    oserror = OSError(errno.EROFS, "Read-only file system", "/r/summary.json")
    assert interrupt.storage_problem(oserror) == "Read-only file system writing /r/summary.json"
    try:
        try:
            raise oserror
        except OSError as e:
            raise ValueError("cannot write the results folder") from e
    except ValueError as e:
        assert interrupt.storage_problem(e) == "Read-only file system writing /r/summary.json"
    assert interrupt.storage_problem(ValueError("b_integral must be in [0, 100] rad")) is None
    quiet = interrupt.QuietStorageErrors.install()
    absl = logging.getLogger("absl")
    with caplog.at_level(logging.ERROR):
        try:
            raise tensorstore
        except ValueError:
            absl.error("Save Finalize thread (save_finalize) failed.", exc_info=True)
        absl.error("something else went wrong")
    assert [r.getMessage() for r in caplog.records] == ["something else went wrong"]
    assert any(isinstance(f, interrupt.QuietStorageErrors) for f in absl.filters) and quiet.dropped >= 1
    # then TensorStore's callbacks find orbax's event loop closed: an unraisable error each, dropped
    from types import SimpleNamespace

    passed = []
    hook = interrupt._quiet_closed_loop(passed.append)
    hook(SimpleNamespace(exc_value=RuntimeError("Event loop is closed")))
    other = SimpleNamespace(exc_value=RuntimeError("Event loop is running"))
    hook(other)
    assert passed == [other]


# --------------------------------------------------------------------------- bench --json (15)


def test_bench_json_an_empty_file_is_no_entries_and_garbage_is_refused_before_benchmarking(tmp_path, capsys):
    empty = tmp_path / "empty.json"
    empty.write_text("")  # what mktemp makes: it raised JSONDecodeError after the whole benchmark
    assert bench.merge_json(empty, {"a": 1}) == {"a": 1}
    (tmp_path / "old.json").write_text('{"b": 2}')
    assert bench.merge_json(tmp_path / "old.json", {"a": 1}) == {"b": 2, "a": 1}
    garbage = tmp_path / "garbage.json"
    garbage.write_text("[1, 2")
    code, err = _exit(bench.main, ["--json", str(garbage), "--no-env"], capsys)
    assert code == 2 and f"--json {garbage}: not a readable JSON file" in err, err
    garbage.write_text("[1, 2]")
    code, err = _exit(bench.main, ["--json", str(garbage), "--no-env"], capsys)
    assert code == 2 and "holds a JSON list" in err, err


# --------------------------------------------------------------------------- resume from a fallen-back step (15)


def test_the_resume_step_is_the_newest_intact_one(tmp_path):
    from temporl_jax.agents import checkpoint as ck

    ckpt = tmp_path / "ckpt"
    for step in (1, 2):
        (ckpt / str(step)).mkdir(parents=True)
        (ckpt / str(step) / "data").write_text(f"step {step}")
        ck.record_checksums(str(ckpt), step)
    assert folder.resume_step(str(ckpt)) == 2
    (ckpt / "2" / "data").write_text("flipped")  # the runner falls back to step 1
    assert folder.latest_checkpoint(str(ckpt)) == 2 and folder.resume_step(str(ckpt)) == 1
    (ckpt / "3").mkdir()  # killed before its checksums were recorded: restored unverified, as the runner does
    assert folder.resume_step(str(ckpt)) == 3
    assert folder.resume_step(str(tmp_path / "none")) == 0


# --------------------------------------------------------------------------- the stop request (11)


def test_the_first_signal_asks_to_stop_the_second_stops_at_once_later_ones_are_ignored():
    import signal
    import time

    from experiments.engine import interrupt

    def wait_for_the_handler():  # Python runs a signal's handler in the main thread, between bytecodes
        for _ in range(200):
            time.sleep(0.001)

    stop, logged = interrupt.StopRequest(), []
    before = signal.getsignal(signal.SIGTERM)
    assert stop.install(log=logged.append)
    try:
        stop.check()  # nothing asked yet
        os.kill(os.getpid(), signal.SIGTERM)
        wait_for_the_handler()
        assert "SIGTERM: stopping after the current chunk and its checkpoint" in logged[-1]
        with pytest.raises(interrupt.Stopped) as e:
            stop.check()  # the sweep's safe point: after a chunk's checkpoint
        assert e.value.exit_status == 143 and isinstance(e.value, KeyboardInterrupt)
        os.kill(os.getpid(), signal.SIGINT)  # while it cleans up (orbax's writers, the lock): ignored
        wait_for_the_handler()
        assert "already stopping" in logged[-1]
        stop.install(log=logged.append)  # a fresh sweep: two signals before a safe point
        os.kill(os.getpid(), signal.SIGINT)
        wait_for_the_handler()
        with pytest.raises(interrupt.Stopped) as e:
            os.kill(os.getpid(), signal.SIGINT)
            wait_for_the_handler()
        assert e.value.exit_status == 130 and "SIGINT again: stopping now" in logged[-1]
        os.kill(os.getpid(), signal.SIGTERM)
        wait_for_the_handler()
        assert "already stopping" in logged[-1] and stop.received == 3
    finally:
        stop.uninstall()
    assert signal.getsignal(signal.SIGTERM) is before


def test_drift_names_a_truncated_x_star_cache(tmp_path, capsys):
    (tmp_path / "x_star_cache.json").write_text('[{"laser": [2.0, ')
    code, err = _exit(drift.main, ["--out", str(tmp_path), "--controllers", "baseline:nelder_mead", "--no-progress"],
                      capsys)
    assert code == 2 and str(tmp_path / "x_star_cache.json") in err and "Traceback" not in err, err
