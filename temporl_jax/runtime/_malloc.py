"""glibc allocator tuning for XLA's CPU backend (applied by ``temporl_jax.configure_cpu()``).

Why: every jitted call allocates its temporaries afresh. With glibc's defaults
a buffer above the (dynamic, at most 32 MiB) mmap threshold is mmapped and
unmapped on every call, and freed memory at the top of the heap is trimmed
back to the OS, so each environment step pays for ~9k page faults (batch 64;
140k at batch 1024) that zero-fill the same memory again. Measured on the
project's 2-core CPU: MDP-2 float32 steps/s 2264 -> 3299 at batch 64 and
2001 -> 3094 at batch 1024, page faults per step 8751 -> 0.

What: serve every allocation from one heap (no per-call mmap, one arena so
XLA's worker threads reuse the same free lists) and keep up to 1 GiB of freed
memory instead of returning it. The price is a process that holds on to its
peak memory. Opt out with ``TEMPORL_MALLOC_TUNING=0`` in the environment
(before calling configure_cpu); it is a no-op outside glibc Linux.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

# mallopt parameter numbers from <malloc.h>
_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_MAX = -4
_M_ARENA_MAX = -8

SETTINGS = {
    "M_MMAP_MAX": (_M_MMAP_MAX, 0),
    "M_ARENA_MAX": (_M_ARENA_MAX, 1),
    "M_TRIM_THRESHOLD": (_M_TRIM_THRESHOLD, 1 << 30),
    "M_TOP_PAD": (_M_TOP_PAD, 64 << 20),
}

applied: dict[str, int] = {}


def tune_malloc() -> dict[str, int]:
    """Apply the settings once; returns what was applied ({} when skipped)."""
    if applied or os.environ.get("TEMPORL_MALLOC_TUNING", "1") == "0" or not sys.platform.startswith("linux"):
        return applied
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl or another libc: nothing to tune
        return applied
    for name, (param, value) in SETTINGS.items():
        if mallopt(param, value) == 1:
            applied[name] = value
    return applied
