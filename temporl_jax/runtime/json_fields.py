"""The checks every versioned JSON document of the project applies to its fields (the laser file, the plant
file): a finite number in a range, a list of n of them, an object with known keys, a file name that stays inside
the document's folder. Each failure is one line naming the file and the field, raised as the document's own
error class, so its reader says what it could not use and why."""

from __future__ import annotations

import math
import os


class FieldChecker:
    """Field checks raising ``error`` (a ValueError subclass) as ``"<path>: <key>: <what>"``; ``folder_what``
    names the folder a relative file name must stay in (``"the plant file's folder"``)."""

    def __init__(self, error: type, folder_what: str):
        self.error, self.folder_what = error, folder_what

    def err(self, path, key, msg):
        return self.error(f"{path}: {key}: {msg}")

    def num(self, path, key, v, lo=-math.inf, hi=math.inf) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.err(path, key, f"expected a finite number, got {v!r}")
        if not lo <= v <= hi:
            raise self.err(path, key, f"expected a value in [{lo:g}, {hi:g}], got {v!r}")
        return float(v)

    def nums(self, path, key, v, n, lo=-math.inf, hi=math.inf) -> list:
        if not isinstance(v, list) or len(v) != n:
            raise self.err(path, key, f"expected a list of {n} numbers, got {v!r}")
        return [self.num(path, f"{key}[{i}]", x, lo, hi) for i, x in enumerate(v)]

    def obj(self, path, key, v, allowed) -> dict:
        if not isinstance(v, dict):
            raise self.err(path, key, f"expected an object, got {v!r}")
        unknown = sorted(set(v) - set(allowed))
        if unknown:
            raise self.err(path, key, f"unknown keys {unknown}; expected some of {list(allowed)}")
        return v

    def relative_name(self, path, key, name) -> str:
        """``name`` as written, refused unless it is a relative path with no ``..``, ``.`` or empty part."""
        parts = name.replace("\\", "/").split("/") if isinstance(name, str) else []
        if not parts or os.path.isabs(name) or any(p in ("", ".", "..") for p in parts):
            raise self.err(path, key, f"expected a relative file name inside {self.folder_what}, got {name!r}")
        return name

    def read_json(self, path, what: str):
        """The JSON document at ``path`` (``what`` names it: "the plant file"), or one line saying why not."""
        import json

        try:
            with open(path, encoding="utf-8") as fh:
                return json.load(fh)
        except OSError as e:
            raise self.error(f"{path}: cannot read {what} ({e.strerror})") from None
        except json.JSONDecodeError as e:
            raise self.error(f"{path}:{e.lineno}: column {e.colno}: not valid JSON ({e.msg})") from None
        except UnicodeDecodeError as e:
            raise self.error(f"{path}: not valid JSON (not UTF-8 text: {e.reason} at byte {e.start})") from None
