"""Result files: permissions, the run CSV format, divergence marks, the folder lock."""

import json
import os
import pathlib
import socket
import subprocess
import sys

import numpy as np
import pytest

from temporl_jax.runtime import files
from temporl_jax.runtime.files import write_atomic
from experiments.engine import folder
from experiments.engine.folder import FolderLock, FolderLocked, diverged_at, metrics_csv, read_csv

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077])
def test_result_files_get_the_umask_mode(tmp_path, mask):
    """#14: files used to be created 0600 (mkstemp's mode) whatever the umask."""
    old = os.umask(mask)
    try:
        write_atomic(str(tmp_path / "a.json"), "{}\n")
        write_atomic(str(tmp_path / "b.png"), b"\x89PNG")
    finally:
        os.umask(old)
    for name in ("a.json", "b.png"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~mask


def _metrics_from_csv(path):
    """A run CSV back as the (1, chunks) arrays the sweep wrote it from: ints
    for env_steps, float32 for the metrics."""
    series = read_csv(path)
    return {k: (v.astype(np.int32) if k == "env_steps" else v.astype(np.float32))[None]
            for k, v in series.items() if k != "chunk"}


@pytest.mark.parametrize("path", sorted((ROOT / "results").glob("paper-mdp2/groups/*/runs/gamma0.7_seed0.csv")))
def test_run_csv_format_is_unchanged_for_finite_runs(path):
    """The committed results' CSVs come out byte for byte as they are."""
    assert metrics_csv(_metrics_from_csv(path), 0) == path.read_text()


def test_a_diverged_run_is_marked_in_its_csv(tmp_path):
    m = {"env_steps": np.array([[10, 20, 30, 40], [10, 20, 30, 40]], np.int32),
         "x_T": np.array([[0.1, 0.2, 0.3, 0.4], [0.1, 0.2, np.nan, np.nan]], np.float32),
         "loss": np.array([[1.0, 1.0, 1.0, 1.0], [1.0, np.inf, 1.0, np.nan]], np.float32)}
    assert diverged_at(m) == [None, 2]
    finite, bad = metrics_csv(m, 0), metrics_csv(m, 1)
    assert finite.splitlines()[0] == "chunk,env_steps,loss,x_T"
    assert bad.splitlines()[0] == "chunk,env_steps,loss,x_T,diverged"
    assert [ln.rsplit(",", 1)[1] for ln in bad.splitlines()[1:]] == ["0", "1", "1", "1"]
    assert bad.splitlines()[2] == "2,20,inf,0.20000000298023224,1"
    p = tmp_path / "run.csv"
    p.write_text(bad)
    np.testing.assert_array_equal(read_csv(str(p))["diverged"], [0, 1, 1, 1])


# --------------------------------------------------------------------------
# The folder lock (#14.5)
# --------------------------------------------------------------------------


def test_lock_holds_pid_and_host_and_refuses_a_second_holder(tmp_path):
    lock = FolderLock(str(tmp_path))
    assert lock.acquire() is None
    data = json.loads((tmp_path / "sweep.lock").read_text())
    assert data["pid"] == os.getpid() and data["host"] == socket.gethostname() and data["command"]
    with pytest.raises(FolderLocked, match=rf"{tmp_path} is in use by another sweep \(pid {os.getpid()} on "
                                           rf"{socket.gethostname()} since .*\); wait for it or use another --out"):
        FolderLock(str(tmp_path)).acquire()
    lock.release()
    assert not (tmp_path / "sweep.lock").exists()
    with FolderLock(str(tmp_path)):  # free again
        assert (tmp_path / "sweep.lock").exists()


def test_lock_held_by_another_live_process(tmp_path):
    code = ("import sys, time; from experiments.engine.folder import FolderLock; FolderLock(sys.argv[1]).acquire(); "
            "print('locked', flush=True); time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "locked"
        with pytest.raises(FolderLocked, match=rf"pid {p.pid} on "):
            FolderLock(str(tmp_path)).acquire()
    finally:
        p.kill()
        p.wait()
    # now it is dead: its lock is stale and taken over, with a note
    note = FolderLock(str(tmp_path)).acquire()
    assert note and f"left by pid {p.pid}" in note and "no longer runs" in note


def test_stale_locks_are_detected(tmp_path):
    path = tmp_path / "sweep.lock"
    host = socket.gethostname()
    # pid reused by another process (this one): another start time
    path.write_text(json.dumps({"pid": os.getpid(), "host": host, "pid_start": -5, "since": "x", "command": "c"}))
    if folder._process_start(os.getpid()) is not None:
        assert "no longer runs" in FolderLock(str(tmp_path)).acquire()
        path.unlink()
    for junk in ({"pid": 0, "host": host}, {"pid": "12", "host": host}):
        path.write_text(json.dumps(junk))
        assert FolderLock(str(tmp_path)).acquire()
        path.unlink()
    # another host's lock cannot be checked from here: it holds
    path.write_text(json.dumps({"pid": 1, "host": host + "-elsewhere", "since": "x", "command": "c"}))
    with pytest.raises(FolderLocked, match=rf"on {host}-elsewhere .* If that process is gone, delete {path}"):
        FolderLock(str(tmp_path)).acquire()
    # a lock file being written (empty) is young: held; an old empty one is stale
    path.write_text("")
    with pytest.raises(FolderLocked):
        FolderLock(str(tmp_path)).acquire()
    os.utime(path, (0, 0))
    assert FolderLock(str(tmp_path)).acquire()


def test_release_leaves_another_processes_lock_alone(tmp_path):
    lock = FolderLock(str(tmp_path))
    lock.acquire()
    (tmp_path / "sweep.lock").write_text(json.dumps({"pid": 1, "host": "h"}))  # taken over meanwhile
    lock.release()
    assert (tmp_path / "sweep.lock").exists()


def test_remove_temporaries_of_interrupted_writes(tmp_path):
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "b" / ".tmp-x1run.csv").write_text("half")
    (tmp_path / ".tmp-y2summary.json").write_text("{")
    write_atomic(str(tmp_path / "a" / "keep.csv"), "chunk\n1\n")
    gone = files.remove_temporaries(str(tmp_path))
    assert sorted(os.path.basename(p) for p in gone) == [".tmp-x1run.csv", ".tmp-y2summary.json"]
    assert [p.name for p in tmp_path.rglob("*") if p.is_file()] == ["keep.csv"]
