"""Result files: atomic writes, JSON, names read from files, number formatting.

Every file a study writes goes through ``write_atomic`` (a temporary file in
the same folder, fsync, ``os.replace``), so a reader, or a rerun after a
kill, sees either the old file or the new one, never half of one. The sweep,
its report, the benchmarks and the agents' runner all use this module. The
sweep folder's own formats (run CSVs, its lock) are experiments.engine.folder's.
"""

from __future__ import annotations

import json
import os
import tempfile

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
