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

A crash can leave at most one torn line (a write cut short): ``read`` drops
it and says so; because intents are fsynced before firing, a torn intent
was never fired and a torn result is recovered from the device like a
missing one (``loop``).
"""

from __future__ import annotations

import json
import os
import time

__all__ = ["ShotLog", "LogError", "read_log"]


class LogError(ValueError):
    """A log that is not one of ours, or that belongs to another run."""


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
            records.append(json.loads(line))
        except json.JSONDecodeError as e:
            raise LogError(f"{path}: line {i + 1} is not JSON ({e}); this is no shot log or it was edited") from None
    if records and records[0].get("type") != "header":
        raise LogError(f"{path}: the first record is not a header: {records[0]!r:.120}")
    return records, bool(tail)


class ShotLog:
    """Append records to ``path``, each durable (flush + fsync) before ``append`` returns."""

    def __init__(self, path: str):
        self.path = path
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise FileNotFoundError(f"log {path}: folder {folder} does not exist")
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
        self._f = open(path, "ab")
        if not existed:
            self._fsync_folder(folder)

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
        self._f.write(line.encode())
        self._f.flush()
        os.fsync(self._f.fileno())
        self.records.append(record)
        return record

    def close(self):
        if not self._f.closed:
            self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
