"""The shot log: append-only JSON lines, each flushed and fsynced before the next step.

Records (``type``):

- ``header``: the run's identity (controller spec, seed, shots, laser, guard
  settings); a resume must present the same one;
- ``intent``: written and fsynced *before* the laser is touched: shot number,
  whether the controller was asked (``ask``: its index) or the shot holds a
  pending setting, what it asked, the stretcher's readback, the guard's
  decision (``set``, ``bounded``, ``clamped``), the device's shot counter
  before firing and the controller's state digest;
- ``result``: after the shot: its status (``guard.STATUSES``), whether the
  device fired (true, false, or null: unknown), the reading, whether it was
  told to the controller, and the digest after;
- ``event``: start, resume, recovered, stop (with a reason), done.

One process writes a log at a time: ``ShotLog`` holds ``<log>.lock``
(``files.FolderLock``: pid, host, start time and command, created whole by
a hard link) from before it reads the log until it is closed; a second run
on the same log is refused naming the holder, and a lock left by a killed
run (its pid gone, or reused by another process) is taken over with a note.

A crash can leave at most one torn line (a write cut short): ``read`` drops
it and says so; because intents are fsynced before firing, a torn intent
was never fired and a torn result is recovered from the device like a
missing one (``loop``).
"""

from __future__ import annotations

import json
import os
import time

from temporl_jax.runtime.files import FolderLock, FolderLocked

__all__ = ["ShotLog", "LogError", "LogLocked", "read_log", "TYPES"]

TYPES = ("header", "intent", "result", "event")


class LogError(ValueError):
    """A log that is not one of ours, or that belongs to another run."""


class LogLocked(LogError, FolderLocked):
    """The log is being written by another run (named: pid, host, since, command)."""


def lock_of(path: str) -> FolderLock:
    """The lock of the shot log ``path``: ``<path>.lock`` beside it."""
    full = os.path.abspath(path)
    return FolderLock(os.path.dirname(full), os.path.basename(full) + ".lock", subject=f"log {path}",
                      what="control run", option="--log")


def read_log(path: str) -> tuple[list[dict], bool]:
    """(records, torn): every complete line of ``path``; ``torn`` when a last,
    incomplete line was dropped. A bad line before the last one is an error."""
    with open(path, "rb") as f:
        data = f.read()
    lines = data.split(b"\n")
    tail = lines.pop()  # b"" when the file ends with a newline
    records = []
    for i, line in enumerate(lines):
        try:
            rec = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise LogError(f"{path}: line {i + 1} is not JSON ({e}); this is no shot log or it was edited") from None
        if not isinstance(rec, dict) or rec.get("type") not in TYPES:
            raise LogError(f"{path}: line {i + 1} is not a shot log record (a JSON object whose type is one of "
                           f"{', '.join(TYPES)}): {line[:80].decode('utf-8', 'replace')!r}")
        records.append(rec)
    if records and records[0].get("type") != "header":
        raise LogError(f"{path}: the first record is not a header: {records[0]!r:.120}")
    return records, bool(tail)


class ShotLog:
    """Append records to ``path``, each durable (flush + fsync) before ``append`` returns."""

    def __init__(self, path: str):
        self.path = path
        if not isinstance(path, str) or not path.strip() or path.endswith(("/", os.sep)):
            raise FileNotFoundError(f"log {path!r}: give a file name")
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise FileNotFoundError(f"log {path}: folder {folder} does not exist")
        if os.path.isdir(path):
            raise IsADirectoryError(f"log {path} is a folder; give a file name")
        self._lock = lock_of(path)
        try:
            self.note = self._lock.acquire()  # a takeover of a killed run's lock says so
        except FolderLocked as e:
            raise LogLocked(str(e)) from None
        try:
            self._open(path, folder)
        except BaseException:
            self._lock.release()
            raise

    def _open(self, path, folder):
        existed = os.path.exists(path)
        self.records, torn = read_log(path) if existed else ([], False)
        if torn:  # cut the torn tail so that the next record starts on its own line
            with open(path, "rb+") as f:
                data = f.read()
                keep = data[: data.rfind(b"\n") + 1]  # rfind -1 (no newline at all): nothing kept
                f.seek(0)
                f.truncate()
                f.write(keep)
                f.flush()
                os.fsync(f.fileno())
        self.torn = torn
        self._folder = folder
        self._created = not existed
        # a new log is created by its first record: a run refused before it leaves no file
        self._f = open(path, "ab") if existed else None

    @staticmethod
    def _fsync_folder(folder):
        try:
            fd = os.open(folder, os.O_RDONLY)
        except OSError:
            return
        try:
            os.fsync(fd)
        except OSError:
            pass
        finally:
            os.close(fd)

    def append(self, record: dict) -> dict:
        record = {**record, "t": time.time()} if "t" not in record else record
        line = json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n"
        first = self._f is None
        try:
            if first:
                self._f = open(self.path, "xb")
            self._f.write(line.encode())
            self._f.flush()
            os.fsync(self._f.fileno())
        except OSError:
            if self._created and not self.records:  # the header itself failed: no half log left
                self.close()
                try:
                    os.remove(self.path)
                except OSError:
                    pass
            raise
        if first:
            self._fsync_folder(self._folder)
        self.records.append(record)
        return record

    def close(self):
        if self._f is not None and not self._f.closed:
            self._f.close()
        self._lock.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
