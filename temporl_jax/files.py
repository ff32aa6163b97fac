"""Result files: atomic writes, JSON and CSV, run file names, number formatting.

Every file a study writes goes through ``write_atomic`` (a temporary file in
the same folder, fsync, ``os.replace``), so a reader, or a rerun after a
kill, sees either the old file or the new one, never half of one. The sweep,
its report, the benchmarks and the agents' runner all use this module.
``FolderLock`` keeps a second sweep out of a results folder in use.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import tempfile
import time

import numpy as np

__all__ = [
    "fmt_number",
    "write_atomic",
    "write_json",
    "read_json",
    "json_default",
    "run_csv_name",
    "plain_name",
    "inside",
    "metrics_csv",
    "diverged_at",
    "read_csv",
    "remove_temporaries",
    "FolderLock",
    "FolderLocked",
]


def fmt_number(x) -> str:
    """Shortest readable form of a number in names and tables (0.7, 1, 1e-03)."""
    return f"{x:g}" if isinstance(x, float) else str(x)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: str, data: str | bytes):
    """Write ``data`` to ``path`` via a temporary file and ``os.replace``.

    The file gets the permissions of any file the user creates (0666 less
    the umask), not mkstemp's private 0600."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, "wb" if isinstance(data, bytes) else "w") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_png(path: str, fig, *, dpi: int = 100, tight: bool = True):
    """A matplotlib figure as a PNG at ``path``, written atomically."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight" if tight else None)
    write_atomic(path, buf.getvalue())


def remove_temporaries(folder: str) -> list:
    """Remove the temporary files of ``write_atomic`` calls that a kill
    (SIGKILL: no clean-up possible) interrupted, anywhere below ``folder``;
    only for a folder no other process is writing (the sweep holds its
    lock). Returns their paths."""
    gone = []
    for root, _, names in os.walk(folder):
        for name in names:
            if name.startswith(".tmp-"):
                path = os.path.join(root, name)
                os.remove(path)
                gone.append(path)
    return gone


def json_default(x):
    """JSON for numpy scalars and arrays and tuples (as lists)."""
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, tuple):
        return list(x)
    raise TypeError(f"cannot store {type(x).__name__} in JSON")


def write_json(path: str, data, *, sort_keys: bool = False):
    write_atomic(path, json.dumps(data, indent=1, default=json_default, allow_nan=True,
                                  sort_keys=sort_keys) + "\n")


def read_json(path: str):
    with open(path) as f:
        return json.load(f)


def plain_name(name, what: str = "name") -> str:
    """``name`` (read from a file: a group, run or policy name) if it is one
    plain path component; else a ValueError naming it. Separators, ``.``,
    ``..``, NUL, leading dots or blanks and names over 200 bytes are refused,
    so such a name can never reach a path outside its folder."""
    ok = (isinstance(name, str) and name and len(name.encode("utf-8", "replace")) <= 200
          and not any(c in name for c in "/\\\0") and not name.startswith((".", " ")) and name == name.strip()
          and all(c.isprintable() for c in name))
    if not ok:
        raise ValueError(f"{what} {name!r} is not a plain name (one path component: no separators, no leading "
                         "dot or blank, no control characters, at most 200 bytes)")
    return name


def inside(folder: str, *names: str, what: str = "name") -> str:
    """``os.path.join(folder, *names)`` after checking each name with
    ``plain_name`` and that the path, links resolved, stays below ``folder``
    (a link planted in the folder cannot lead a write or delete elsewhere)."""
    path = os.path.join(folder, *(plain_name(n, what) for n in names))
    root = os.path.realpath(folder)
    real = os.path.realpath(path)
    if os.path.commonpath([root, real]) != root or real == root:
        raise ValueError(f"{what} {'/'.join(names)!r} leads outside {folder} (to {real})")
    return path


def run_csv_name(gamma: float, seed: int) -> str:
    return f"gamma{fmt_number(float(gamma))}_seed{int(seed)}.csv"


def diverged_at(metrics: dict) -> list:
    """Per run (row of the (runs, chunks) arrays): the 1-based chunk at which
    a metric first became NaN or infinite, or None where all stayed finite."""
    bad = None
    for v in metrics.values():
        v = np.asarray(v)
        if v.dtype.kind == "f":
            bad = ~np.isfinite(v) if bad is None else bad | ~np.isfinite(v)
    if bad is None:
        return [None] * len(np.asarray(next(iter(metrics.values()))))
    return [int(np.argmax(r)) + 1 if r.any() else None for r in bad]


def metrics_csv(metrics: dict, row: int) -> str:
    """One run's time series: a row per evaluation, ``chunk`` and
    ``env_steps`` first, then every metric in alphabetical order; a run
    that diverged (``diverged_at``) has a last column ``diverged``, 0 before
    that chunk and 1 from it on. ``metrics`` maps names to arrays shaped
    (runs, chunks)."""
    names = ["env_steps"] + sorted(k for k in metrics if k != "env_steps")
    n = metrics["env_steps"].shape[1]
    at = diverged_at({k: np.asarray(v)[row: row + 1] for k, v in metrics.items()})[0]
    lines = [",".join(["chunk"] + names + (["diverged"] if at else []))]
    for t in range(n):
        vals = [str(t + 1)]
        for k in names:
            v = np.asarray(metrics[k][row, t])
            vals.append(str(int(v)) if v.dtype.kind in "iub" else repr(float(v)))
        lines.append(",".join(vals + ([str(int(t + 1 >= at))] if at else [])))
    return "\n".join(lines) + "\n"


def read_csv(path: str) -> dict:
    """A run CSV as {column: float64 array}."""
    with open(path) as f:
        header = f.readline().strip().split(",")
        data = [[float(x) for x in line.strip().split(",")] for line in f if line.strip()]
    arr = np.asarray(data, dtype=np.float64).reshape(-1, len(header))
    return {h: arr[:, i] for i, h in enumerate(header)}


# --------------------------------------------------------------------------
# An exclusive lock on a results folder
# --------------------------------------------------------------------------


class FolderLocked(ValueError):
    """The folder is in use by another process (it is named, with its pid and host)."""


def _process_start(pid: int):
    """Start time of a process in clock ticks since boot (Linux), else None:
    tells a live lock holder from a new process that reuses its pid."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


class FolderLock:
    """``<folder>/<name>``, created exclusively, holding the owner's pid, host,
    start time and command. ``acquire`` raises FolderLocked while another
    live process holds it; a lock left by a process of this host that no
    longer runs is stale and taken over (``acquire`` returns a note saying
    so). A lock from another host cannot be checked from here: it holds
    until deleted."""

    def __init__(self, folder: str, name: str = "sweep.lock"):
        self.path = os.path.join(os.path.abspath(folder), name)
        self.held = False

    def _holder(self):
        try:
            return read_json(self.path)
        except (OSError, ValueError):
            return None

    def _stale(self, holder) -> bool:
        if holder is None:  # being written, or garbage: stale once it is old
            try:
                return time.time() - os.path.getmtime(self.path) > 60
            except OSError:
                return True
        if holder.get("host") != socket.gethostname():
            return False
        pid = holder.get("pid")
        if not isinstance(pid, int) or pid <= 0:  # (kill(0) and kill(-1) would signal groups)
            return True
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        except (PermissionError, OverflowError):  # alive, another user's
            return False
        start = _process_start(pid)
        return holder.get("pid_start") is not None and start is not None and start != holder["pid_start"]

    def acquire(self) -> str | None:
        me = {"pid": os.getpid(), "host": socket.gethostname(), "pid_start": _process_start(os.getpid()),
              "since": time.strftime("%Y-%m-%dT%H:%M:%S"), "command": " ".join(sys.argv)}
        note = None
        for _ in range(5):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
            except FileExistsError:
                holder = self._holder()
                if not self._stale(holder):
                    h = holder or {}
                    raise FolderLocked(
                        f"{os.path.dirname(self.path)} is in use by another sweep (pid {h.get('pid', '?')} on "
                        f"{h.get('host', '?')} since {h.get('since', '?')}: {h.get('command', '?')!r}); wait for "
                        f"it or use another --out. If that process is gone, delete {self.path}") from None
                aside = f"{self.path}.stale-{os.getpid()}"
                try:  # one taker wins the rename; the others find the new lock
                    os.rename(self.path, aside)
                    os.remove(aside)
                except FileNotFoundError:
                    continue
                h = holder or {}
                note = (f"took over {self.path}, left by pid {h.get('pid', '?')} on {h.get('host', '?')} "
                        f"(since {h.get('since', '?')}), which no longer runs")
                continue
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
                f.flush()
                os.fsync(f.fileno())
            self.held = True
            return note
        raise FolderLocked(f"could not take {self.path}: other processes keep taking it")

    def release(self):
        """Remove the lock if it is still this process's."""
        if self.held and (self._holder() or {}).get("pid") == os.getpid():
            os.remove(self.path)
        self.held = False

    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        self.release()
