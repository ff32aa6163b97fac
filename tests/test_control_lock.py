"""One shot log, one writer (issue 34, item 1): a second run on a log is
refused naming the holder, a killed run's lock is taken over, with two real
processes."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from temporl_jax.control.shotlog import LogLocked, ShotLog, lock_of

HOLD = ("import sys, time; from temporl_jax.control.shotlog import ShotLog; log = ShotLog(sys.argv[1]); "
        "log.append({'type': 'header', 'version': 1}); print('locked', flush=True); time.sleep(120)")


def _holder(path):
    p = subprocess.Popen([sys.executable, "-c", HOLD, path], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "locked"
    return p


def test_a_second_writer_is_refused_naming_the_holder_and_a_killed_ones_lock_is_taken_over(tmp_path):
    path = str(tmp_path / "shots.jsonl")
    p = _holder(path)
    try:
        with pytest.raises(LogLocked) as e:
            ShotLog(path)
        msg = str(e.value)
        assert f"log {path} is in use by another control run (pid {p.pid} on {socket.gethostname()} since " in msg
        assert f"'-c {path}'" in msg and "use another --log" in msg and f"delete {path}.lock" in msg
        assert json.loads(open(path).readline())["type"] == "header"  # the holder's log untouched
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    with ShotLog(path) as log:  # the dead holder's lock is stale: taken over, with a note
        assert f"left by pid {p.pid}" in log.note and "no longer runs" in log.note
        assert json.loads(open(path + ".lock").read())["pid"] == os.getpid()
        assert [r["type"] for r in log.records] == ["header"]
    assert not os.path.exists(path + ".lock")  # released on close


def test_a_refused_or_failed_open_leaves_no_file(tmp_path):
    path = str(tmp_path / "new.jsonl")
    lock = lock_of(path)
    lock.acquire()
    with pytest.raises(LogLocked):
        ShotLog(path)
    lock.release()
    (tmp_path / "other.jsonl").write_text("42\n")  # JSON, but no record
    with pytest.raises(ValueError, match="line 1 is not a shot log record"):
        ShotLog(str(tmp_path / "other.jsonl"))
    with ShotLog(path):  # opened but nothing written: no log is created
        pass
    assert sorted(os.listdir(tmp_path)) == ["other.jsonl"]


@pytest.mark.slow  # two control runs, each importing JAX and compiling the simulated laser (~20 s)
def test_two_control_runs_on_one_log(tmp_path):
    log = str(tmp_path / "run.jsonl")
    cmd = [sys.executable, "-m", "temporl_jax", "control", "--controller", "random", "--laser", "sim",
           "--shots", "100000", "--collapse-shots", "0", "--log", log, "--no-progress"]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and (not os.path.exists(log) or open(log).read().count("\n") < 5):
            time.sleep(0.2)
        second = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert second.returncode == 2, second.stderr
        assert f"in use by another control run (pid {first.pid} on " in second.stderr
        assert second.stderr.count("\n") == 1 and "Traceback" not in second.stderr
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    with ShotLog(log) as taken:  # the killed run's lock is stale: taken over, its shots all there
        assert f"left by pid {first.pid}" in taken.note
        shots = [r["shot"] for r in taken.records if r["type"] == "result"]
        assert shots == list(range(len(shots))) and len(shots) >= 2
