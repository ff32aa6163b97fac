"""What the command lines accept: the lasers of the studies' grids, and how
much a sweep or a study may ask to compute side by side.

Lasers: ``B_RANGE_RAD`` x ``COMPRESSOR_GDD_RANGE_PS2``, from the one table of
the lasers supported (``temporl_jax.physics.ranges``: why these, and the narrower
ranges of schedules, training and x* tables); ``robust --gdd 1e30`` ran, on
pulses capped by the window, before they were checked.

Memory: a sweep group steps its runs' environments side by side, and the
studies evaluate their episodes, starts or laser paths so (``vmap``), each
row carrying one pulse evaluation, 0.56 MB of XLA
temporaries per row (the MDP-2 step compiled for 100 and 750 rows:
``memory_analysis().temp_size_in_bytes`` / rows), plus its trace of shots.
``check_memory`` refuses, with the figure, what needs more than half of
this machine's memory (``memory_limit``; ``baselines --starts 1000000000``
tried to allocate tens of GB). Counts the programs keep in int32 (env and
agent step counters, seeds) are at most ``INT32_MAX``.
"""

from __future__ import annotations

import argparse

from temporl_jax.physics.ranges import B_RANGE_RAD, COMPRESSOR_GDD_RANGE_PS2

__all__ = ["INT32_MAX", "B_RANGE_RAD", "COMPRESSOR_GDD_RANGE_PS2", "memory_limit", "grid_value", "bounded_int",
           "checked", "memory_needed", "check_memory"]

INT32_MAX = 2**31 - 1
PULSE_ROW_BYTES = 0.56e6  # XLA temporaries of one row's pulse evaluation (measured, see above)
SHOT_BYTES = 40  # one recorded shot of a trace: x, the 3 knobs, the method's own buffer row (float32)


def memory_limit() -> float:
    """Half of this machine's physical memory in bytes (8 GB where it cannot be read)."""
    import os

    try:
        return 0.5 * os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 8e9


def grid_value(unit: str, low: float, high: float):
    """An argparse type: a number in [low, high] (in ``unit``), else an error naming it and the range."""
    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number ({unit}), got {text!r}") from None
        if not low <= v <= high:  # NaN too
            raise argparse.ArgumentTypeError(f"{text} {unit} is outside what the study supports, "
                                             f"[{low:g}, {high:g}] {unit}")
        return v
    return parse


def bounded_int(low: int, high: int, what: str = "a count"):
    """An argparse type: an integer in [low, high], else an error naming the range."""
    def parse(text):
        t = text.strip()
        if not (t.isdigit() or (t.startswith("-") and t[1:].isdigit())):
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}")
        v = int(t)
        if not low <= v <= high:
            raise argparse.ArgumentTypeError(f"{what} must be in [{low}, {high:,}], got {v:,}")
        return v
    return parse


def checked(parse, ok, expected: str):
    """An argparse type: ``parse(text)`` where ``ok`` holds of it, else the error "expected ``expected``, got
    the text"."""
    def check(text):
        v = parse(text)
        if not ok(v):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text}")
        return v
    return check


def memory_needed(rows: int, shots: int = 0) -> float:
    """Bytes of ``rows`` side-by-side pulse evaluations, each with a trace of ``shots``."""
    return float(rows) * (PULSE_ROW_BYTES + SHOT_BYTES * float(shots))


def check_memory(what: str, rows: int, shots: int = 0):
    """ValueError with the figure where ``memory_needed(rows, shots)`` exceeds ``memory_limit()``."""
    need, limit = memory_needed(rows, shots), memory_limit()
    if need > limit:
        raise ValueError(f"{what}: {rows:,} pulses evaluated side by side" + (f", {shots:,} shots each" if shots else "")
                         + f", need about {need / 1e9:,.1f} GB ({PULSE_ROW_BYTES / 1e6:.2f} MB a pulse"
                         + (f" + {SHOT_BYTES} B a recorded shot" if shots else "")
                         + f"), more than half of this machine's memory ({limit / 1e9:,.1f} GB): ask for fewer")
