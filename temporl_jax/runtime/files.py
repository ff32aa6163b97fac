"""Result files: atomic writes, JSON, names read from files, number formatting.

Every file a study writes goes through ``write_atomic`` (a temporary file in
the same folder, fsync, ``os.replace``), so a reader, or a rerun after a
kill, sees either the old file or the new one, never half of one. The sweep,
its report, the benchmarks and the agents' runner all use this module. The
sweep folder's own formats (run CSVs) are experiments.engine.folder's; the
exclusive lock a sweep takes on its folder and a control run on its shot log
(``FolderLock``) is here.
"""

from __future__ import annotations

import errno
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
    "plain_name",
    "inside",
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


# --------------------------------------------------------------------------
# An exclusive lock on a folder (a sweep's) or a file (a control run's shot log)
# --------------------------------------------------------------------------


class FolderLocked(ValueError):
    """The folder is in use by another process (it is named, with its pid and host)."""


# link() errors of file systems without hard links (the lock then falls back to an exclusive create)
_NO_LINKS = {errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK, errno.ENOSYS}


def _process_start(pid: int):
    """Start time of a process in clock ticks since boot (Linux), else None:
    tells a live lock holder from a new process that reuses its pid."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


LOCK = "sweep.lock"


class FolderLock:
    """``<folder>/<name>``, created exclusively, holding the owner's pid, host,
    start time and command. ``acquire`` raises FolderLocked while another
    live process holds it; a lock left by a process of this host that no
    longer runs is stale and taken over (``acquire`` returns a note saying
    so). A lock from another host cannot be checked from here: it holds
    until deleted. ``subject``, ``what`` and ``option`` word the refusal:
    what is in use (default: the folder), by what kind of run, and the
    option that picks another one."""

    def __init__(self, folder: str, name: str = LOCK, *, subject: str | None = None, what: str = "sweep",
                 option: str = "--out"):
        self.path = os.path.join(os.path.abspath(folder), name)
        self.subject, self.what, self.option = subject or os.path.dirname(self.path), what, option
        self.held = False

    def _holder(self):
        try:
            return read_json(self.path)
        except (OSError, ValueError):
            return None

    def _stale(self, holder) -> bool:
        if holder is None:  # garbage (or, without hard links, being written): stale once it is old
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

    def _create(self, me: dict) -> bool:
        """Create the lock holding ``me``, whole or not at all (False: a lock
        exists). The holder is written to a temporary file beside it and
        hard-linked to the lock's name, which fails where a lock exists: no
        other process ever reads a lock half written, and a full disk raises
        OSError leaving no file (an empty lock used to refuse every rerun for
        60 s)."""
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(self.path), prefix=".tmp-",
                                   suffix="-" + os.path.basename(self.path))
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
                f.flush()
                os.fsync(f.fileno())
            os.chmod(tmp, 0o666 & ~_umask())
            try:
                os.link(tmp, self.path)
            except FileExistsError:
                return False
            except OSError as e:
                if e.errno not in _NO_LINKS:
                    raise
                return self._create_exclusive(me)  # a file system without hard links
            return True
        finally:
            try:
                os.remove(tmp)
            except FileNotFoundError:
                pass

    def _create_exclusive(self, me: dict) -> bool:
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
        except FileExistsError:
            return False
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
                f.flush()
                os.fsync(f.fileno())
        except BaseException:
            os.remove(self.path)
            raise
        return True

    def acquire(self) -> str | None:
        me = {"pid": os.getpid(), "host": socket.gethostname(), "pid_start": _process_start(os.getpid()),
              "since": time.strftime("%Y-%m-%dT%H:%M:%S"), "command": " ".join(sys.argv)}
        note = None
        for _ in range(5):
            if self._create(me):
                self.held = True
                return note
            holder = self._holder()
            if not self._stale(holder):
                h = holder or {}
                raise FolderLocked(
                    f"{self.subject} is in use by another {self.what} (pid {h.get('pid', '?')} on "
                    f"{h.get('host', '?')} since {h.get('since', '?')}: {h.get('command', '?')!r}); wait for "
                    f"it or use another {self.option}. If that process is gone, delete {self.path}") from None
            aside = f"{self.path}.stale-{os.getpid()}"
            try:  # one taker wins the rename; the others find the new lock
                os.rename(self.path, aside)
                os.remove(aside)
            except FileNotFoundError:
                continue
            h = holder or {}
            note = (f"took over {self.path}, left by pid {h.get('pid', '?')} on {h.get('host', '?')} "
                    f"(since {h.get('since', '?')}), which no longer runs")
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
