"""Every command line's bad input is one line and exit 2 (issue 34, item 4).

A table walks each entry point with bad files, folders and values, in
process, through ``exits.run_command`` (what ``python -m ...`` runs) and
asserts the exit status, one error line, no traceback and no file left
behind; the control run's storage errors and signals are checked on a real
(simulated) run: a full disk, Ctrl-C (130) and SIGTERM (143), each with a
``stop`` event in the log. ``python -m`` itself is run once per kind of
entry point (temporl_jax, experiments) to show it takes the same path.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys

import pytest
from hypothesis import given, settings, strategies as st

from temporl_jax.runtime import exits
from temporl_jax.control import cli as control_cli
from temporl_jax.control import sim as control_sim

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _files(folder):
    """Every file and folder below ``folder`` (an empty folder left behind counts)."""
    return sorted(os.path.relpath(os.path.join(r, n), folder) for r, dirs, names in os.walk(folder)
                  for n in dirs + names)


def _check(main, argv, words, capsys, folder, code=2):
    """``main`` through run_command: ``code``, ``words`` in its one error line, no traceback, no new file."""
    before = _files(folder)
    try:
        got = exits.run_command(main, argv)
    except SystemExit as e:  # argparse's errors pass through: the process exits with their status
        got = e.code
    out, err = capsys.readouterr()
    errors = err.splitlines()  # exactly one line on stderr: no usage lines before it (arguments.ArgumentParser)
    assert got == code and "Traceback" not in err and len(errors) == 1 and "error" in err, (got, err)
    assert words in errors[0], err
    assert _files(folder) == before
    return errors[0]


@pytest.fixture
def inputs(tmp_path):
    (tmp_path / "truncated.json").write_text('{"gdd_sp": "A"')
    (tmp_path / "numbers.json").write_text('{"gdd_sp": 5}')
    (tmp_path / "words.txt").write_text("not json\n")
    (tmp_path / "folder").mkdir()
    for name, text in (("answer.jsonl", "42\n"), ("list.jsonl", "[1,2,3]\n"), ("junk.jsonl", '{"a": 1}\n')):
        (tmp_path / name).write_text(text)
    return tmp_path


def _control(tmp, *extra, log=None):
    return ["--controller", "random", "--laser", "sim", "--shots", "3", "--log",
            str(tmp / "run.jsonl") if log is None else log, "--no-progress", *extra]


CONTROL = [  # (argv given the inputs folder, words of the error)
    (lambda t: _control(t, "--shots", "1000000000000"), "--shots must be an integer in [1, 2147483647]"),
    (lambda t: _control(t, "--shots", "-3"), "--shots must be an integer in [1, 2147483647], got -3"),
    (lambda t: _control(t, log=str(t / "missing" / "run.jsonl")), "does not exist"),
    (lambda t: _control(t, log=str(t / "folder")), "is a folder; give a file name"),
    (lambda t: _control(t, log=""), "--log : log '': give a file name"),
    (lambda t: _control(t, "--seed", str(2**64)), "--seed must be a 64-bit integer"),
    (lambda t: _control(t, "--sim-seed", str(-2**63 - 1)), "--sim-seed must be a 64-bit integer"),
    (lambda t: _control(t, "--optimum-table", str(t / "none.json")), "--optimum-table"),
    (lambda t: _control(t, "--optimum-table", str(t / "words.txt")), "not a readable JSON file"),
    (lambda t: _control(t, "--sim-noise", "inf"), "--sim-noise: noise_rel"),
    (lambda t: _control(t, "--sim-drift", "ramp", "--sim-drift-scale", "nan", "0", "0", "0"), "--sim-drift-scale"),
    (lambda t: _control(t, "--sim-drift", "sideways"), "--sim-drift: drift must be one of"),
    (lambda t: _control(t, "--pi-tl", "inf"), "--pi-tl (the transform-limited peak, W/m^2) must be a finite number"),
    (lambda t: _control(t, "--timeout", "nan"), "timeout_s must be a finite number of seconds"),
    (lambda t: ["--controller", "bo", "--laser", "epics:X:", "--pv-map", str(t / "truncated.json"), "--shots", "2",
                "--log", str(t / "run.jsonl")], "--pv-map"),
    (lambda t: ["--controller", "bo", "--laser", "epics:X:", "--pv-map", str(t / "numbers.json"), "--shots", "2",
                "--log", str(t / "run.jsonl")], "expected a JSON object of role: PV name strings"),
    (lambda t: ["--controller", "bo", "--laser", "epics:X:", "--pv-map", str(t / "missing.json"), "--shots", "2",
                "--log", str(t / "run.jsonl")], "No such file"),
    (lambda t: _control(t, log=str(t / "answer.jsonl")), "line 1 is not a shot log record"),
    (lambda t: _control(t, log=str(t / "list.jsonl")), "line 1 is not a shot log record"),
    (lambda t: _control(t, log=str(t / "junk.jsonl")), "line 1 is not a shot log record"),
    (lambda t: _control(t, "--controller", "policy:" + str(t / "folder")), "--controller policy:"),
    (lambda t: _control(t, "--controller", "rl:" + str(t / "folder") + ":-1"),
     "the seed index after ':' must be an integer >= 0, got -1"),
]


@pytest.mark.parametrize("case", range(len(CONTROL)))
def test_control_bad_input(case, inputs, capsys):
    argv, words = CONTROL[case]
    _check(control_cli.main, argv(inputs), words, capsys, inputs)


SIM = [(["--port", "80"], "--port must be a port in 1024..65535"), (["--port", "70000"], "--port must be"),
       (["--port", "6100", "--repeater-port", "6100"], "--repeater-port must differ"),
       (["--rate", "-5"], "--rate must be 0"), (["--b-integral", "-1"], "--b-integral: b_integral must be >= 0")]


@pytest.mark.parametrize("argv, words", SIM)
def test_sim_bad_input(argv, words, inputs, capsys):
    _check(control_sim.main, argv + ["--lifetime", "1"], words, capsys, inputs)


def _top(*argv):
    from temporl_jax.cli import main

    return main, list(argv)


def _experiment(module, *argv):
    import importlib

    return importlib.import_module(module).main, list(argv)


OTHERS = [  # (main and argv given the inputs folder, words)
    (lambda t: _top("pulse", "--spectrum", "/etc/passwd", "--gain", "/etc/passwd", "--state", "0.5", "0.5", "0.5"),
     "/etc/passwd:1: expected 2 columns"),
    (lambda t: _top("pulse", "--spectrum", str(t / "none.csv"), "--gain", str(t / "none.txt")), "none.csv"),
    (lambda t: _top("optimum", "--xi", str(t / "truncated.json")), "--xi"),
    (lambda t: _top("optimum", "--xi", str(t / "none.json")), "--xi"),
    (lambda t: _top("frobnicate"), "unknown command 'frobnicate'"),
    (lambda t: _experiment("experiments.studies.baselines", "--spectrum", "/etc/passwd", "--gain", "/etc/passwd",
                           "--out", str(t / "b"), "--no-progress"), "/etc/passwd:1: expected 2 columns"),
    (lambda t: _experiment("experiments.studies.robust", "--policies", str(t / "folder"), "--out", str(t / "r")),
     "error"),
    (lambda t: _experiment("experiments.studies.drift", "--b-grid", "nan", "--out", str(t / "d")), "--b-grid"),
    (lambda t: _experiment("experiments.reports.report", str(t / "folder")), "not a sweep folder"),
    (lambda t: _experiment("experiments.tools.bench", "--json", str(t / "words.txt")), "not a readable JSON file"),
    (lambda t: _experiment("experiments.engine.sweep", "--preset", "nope", "--out", str(t / "s")), "nope"),
    (lambda t: _experiment("experiments.engine.sweep", "--preset", "quick", "--steps", "1e30", "--out",
                           str(t / "s")), "--steps"),
]


@pytest.mark.parametrize("case", range(len(OTHERS)))
def test_every_other_command_line(case, inputs, capsys):
    (main, argv), words = OTHERS[case][0](inputs), OTHERS[case][1]
    _check(main, argv, words, capsys, inputs)


ARGPARSE = [  # argparse's own errors, one line each (arguments.ArgumentParser): (main and argv, words)
    (lambda t: _top("pulse", "--b-integral", "x"), "python -m temporl_jax pulse: error: argument --b-integral"),
    (lambda t: _top("optimum", "--nope"), "python -m temporl_jax optimum: error: unrecognized arguments: --nope"),
    (lambda t: _top("control", "--shots"), "python -m temporl_jax control: error: argument --shots"),
    (lambda t: _top("calibrate"), "python -m temporl_jax calibrate: error: the following arguments are required"),
    (lambda t: _top("predict", "--beta", "x"), "predict: error: argument --beta: expected a number, got 'x'"),
    (lambda t: (control_sim.main, ["--port", "x"]), "control.sim: error: argument --port: invalid int value: 'x'"),
    (lambda t: _experiment("experiments.studies.robust", "--nope"), "experiments.robust: error: unrecognized"),
    (lambda t: _experiment("experiments.studies.drift", "--shots", "x", "--out", str(t / "d")), "--shots"),
    (lambda t: _experiment("experiments.reports.report"), "experiments.report: error: the following arguments"),
    (lambda t: _experiment("experiments.engine.sweep", "--steps"), "experiments.sweep: error: argument --steps"),
    (lambda t: _experiment("experiments.tools.bench", "--nope"), "python -m experiments.bench: error: unrecognized"),
    (lambda t: _experiment("experiments.studies.baselines", "--spectrum", "a.csv", "--out", str(t / "b")),
     "experiments.baselines: error: give both --spectrum and --gain"),
    (lambda t: _experiment("experiments.engine.merge"), "experiments.merge: error: the following arguments"),
]


@pytest.mark.parametrize("case", range(len(ARGPARSE)))
def test_argparse_errors_are_one_line_without_the_usage(case, inputs, capsys):
    (main, argv), words = ARGPARSE[case][0](inputs), ARGPARSE[case][1]
    line = _check(main, argv, words, capsys, inputs)
    assert line.endswith("(see --help)") and "usage:" not in line, line


def test_the_commands_called_in_process_take_the_same_path(inputs, capsys):
    """``temporl_jax.cli.main`` itself (no run_command around it) turns a bad file into one line, exit 2."""
    from temporl_jax.cli import main

    before = _files(inputs)
    for argv, words in ((["pulse", "--spectrum", "/etc/passwd", "--gain", "/etc/passwd"], "/etc/passwd:1"),
                        (["optimum", "--xi", str(inputs / "truncated.json")], "--xi")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err and "Traceback" not in err, err
    assert _files(inputs) == before


@settings(max_examples=25, deadline=None)
@given(value=st.one_of(st.integers(min_value=2**31), st.integers(max_value=0),
                       st.sampled_from(["nan", "inf", "-inf", "1e400", "3.5", "x", ""])))
def test_control_shots_refused_by_range_whatever_the_value(value, tmp_path_factory):
    folder = tmp_path_factory.mktemp("shots")
    try:
        got = exits.run_command(control_cli.main, _control(folder, "--shots", str(value)))
    except SystemExit as e:  # not an integer: argparse's
        got = e.code
    assert got == 2 and _files(folder) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_a_log_in_a_read_only_folder(inputs, capsys):
    folder = inputs / "folder"
    folder.chmod(0o555)
    try:
        _check(control_cli.main, _control(inputs, log=str(folder / "run.jsonl")), "Permission denied", capsys, inputs)
    finally:
        folder.chmod(0o755)


def test_errors_are_described_by_the_thing_and_what_to_do():
    full = OSError(errno.ENOSPC, "No space left on device", "/data/run.jsonl")
    assert exits.describe(full) == "No space left on device: /data/run.jsonl; free space and run the same command again"
    assert exits.describe(FileNotFoundError(2, "No such file or directory", "a.json")) == \
        "No such file or directory: a.json"
    assert exits.describe(ValueError("first line\nsecond")) == "first line"
    assert exits.describe(MemoryError()).startswith("out of memory")

    def raises(e):
        def main(argv):
            raise e
        return main

    with pytest.raises(TypeError):  # a bug keeps its traceback
        exits.run_command(raises(TypeError("a bug")), [])
    assert exits.run_command(raises(KeyboardInterrupt()), []) == 130
    assert exits.run_command(raises(exits.Terminated()), []) == 143
    assert exits.run_command(lambda argv: {"figures": 1}, []) == 0


# ----------------------------------------------------------------------------- a real control run


@pytest.fixture(scope="module")
def physics():
    from temporl_jax.control.simlaser import SimPhysics

    return SimPhysics()


@pytest.fixture
def shared_physics(physics, monkeypatch):
    from temporl_jax.control import simlaser

    monkeypatch.setattr(simlaser, "SimPhysics", lambda: physics)


def _events(path):
    from temporl_jax.control import read_log

    return [r for r in read_log(path)[0] if r["type"] == "event"]


def test_a_full_disk_under_the_log_is_one_line_and_leaves_nothing(inputs, capsys, monkeypatch):
    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    _check(control_cli.main, _control(inputs), "No space left on device", capsys, inputs)
    assert not os.path.exists(inputs / "run.jsonl.lock")


def test_a_full_disk_mid_run_is_one_line_and_the_rerun_resumes(inputs, capsys, monkeypatch, shared_physics):
    from temporl_jax.control import shotlog

    real, calls = shotlog.ShotLog.append, []

    def append(self, record):
        calls.append(record["type"])
        if len(calls) == 4:  # the header, start and the first intent are written
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, record)

    monkeypatch.setattr(shotlog.ShotLog, "append", append)
    line = _check(control_cli.main, _control(inputs), "No space left on device", capsys, inputs / "folder")
    assert "free space (or make it writable) and run the same command again to resume" in line
    monkeypatch.setattr(shotlog.ShotLog, "append", real)
    assert exits.run_command(control_cli.main, _control(inputs)) == 0  # the open intent resolved from the device
    assert "3 of 3 shots fired" in capsys.readouterr().out


@pytest.mark.parametrize("how, code, reason", [("int", 130, "interrupted (SIGINT, Ctrl-C)"),
                                               ("term", 143, "terminated (SIGTERM)")])
def test_signals_stop_the_run_with_a_stop_event(how, code, reason, inputs, capsys, monkeypatch, shared_physics):
    from temporl_jax.control import loop

    real, seen = loop._read_shot, []

    def read_shot(*args):
        seen.append(1)
        if len(seen) == 2:
            if how == "int":
                raise KeyboardInterrupt
            os.kill(os.getpid(), signal.SIGTERM)  # the handler raises Terminated here
        return real(*args)

    monkeypatch.setattr(loop, "_read_shot", read_shot)
    log = str(inputs / "run.jsonl")
    assert exits.run_command(control_cli.main, _control(inputs)) == code
    err = capsys.readouterr().err
    assert f"stopped: {reason}" in err and "Traceback" not in err
    assert _events(log)[-1]["event"] == "stop" and _events(log)[-1]["reason"] == reason
    assert not os.path.exists(log + ".lock")
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


@pytest.mark.slow  # two interpreters importing JAX (~10 s)
def test_python_dash_m_takes_the_same_path(tmp_path):
    for argv, words in ((["temporl_jax", "control", "--controller", "bo", "--laser", "sim", "--shots", "1",
                          "--log", str(tmp_path / "no" / "x.jsonl")], "does not exist"),
                        (["experiments.baselines", "--spectrum", "/etc/passwd", "--gain", "/etc/passwd",
                          "--out", str(tmp_path / "b")], "/etc/passwd:1: expected 2 columns")):
        p = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, cwd=ROOT, timeout=300)
        assert p.returncode == 2 and words in p.stderr and "Traceback" not in p.stderr, p.stderr
        assert p.stderr.count("\n") == 1, p.stderr
