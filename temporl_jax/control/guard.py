"""The safety guard: the one path from a controller's wish to the stretcher.

Whatever a controller asks, ``Guard.propose`` turns it into what may be set:

1. a non-finite wish (NaN, inf) is no wish: the knobs hold (``invalid_ask``);
2. each knob is clipped into the feasible region [``low_ps``, ``high_ps``]
   (``bounded``);
3. each knob moves at most ``step_fraction`` (10 %) of its range from where
   the stretcher *is* (its readback, read just before; not where the
   controller believes it is), clamped to exactly that (``clamped``).

The loop writes nothing else to the laser, and the controller never holds
the laser. Readings are judged by ``Guard.judge``: "ok", "late" (it came
after the deadline, on a re-read; used only with ``accept_late``), "nan"
(a non-finite or missing value), "missing" (none came, re-reads included),
"stale" (a reading of another setting than the one set).
An invalid shot is not told to the controller: the next shot holds the same
setting until a valid reading comes. ``Guard.observe`` keeps the stop rule:
``max_invalid`` invalid shots in a row, or the intensity collapsing, x below
``collapse_fraction`` of the best x of the run for ``collapse_shots`` valid
shots in a row; a stop leaves the knobs where they are (no last move).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

from temporl_jax.controllers.protocol import HIGH_PS, LOW_PS, Reading, as_knobs

__all__ = ["GuardSettings", "Decision", "Guard", "STATUSES", "USABLE"]

STATUSES = ("ok", "late", "nan", "missing", "stale", "device_error", "not_fired", "unknown")
USABLE = ("ok", "late")  # statuses whose reading may be told to the controller


@dataclasses.dataclass(frozen=True)
class GuardSettings:
    step_fraction: float = 0.1  # of each knob's range per shot (the machine-safety limit)
    low_ps: tuple = tuple(float(v) for v in LOW_PS)
    high_ps: tuple = tuple(float(v) for v in HIGH_PS)
    timeout_s: float = 5.0  # a shot's reading is late after this
    retries: int = 2  # re-reads of a late or non-finite reading (never a second shot)
    retry_wait_s: float = 0.2
    accept_late: bool = True  # a reading that came on a re-read is used
    max_invalid: int = 3  # invalid shots in a row before the run stops
    collapse_fraction: float = 0.5  # x below this fraction of the run's best x ...
    collapse_shots: int = 5  # ... for this many valid shots in a row stops the run (0: never)
    dry_run: bool = False  # log what would be set; write nothing to the laser

    def __post_init__(self):
        for name in ("step_fraction", "collapse_fraction"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v <= 1):
                raise ValueError(f"{name} must be a number in (0, 1], got {v!r}")
        for name in ("timeout_s", "retry_wait_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number of seconds >= 0, got {v!r}")
        for name in ("retries", "max_invalid", "collapse_shots"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (1 if name == "max_invalid" else 0):
                raise ValueError(f"{name} must be an integer >= {1 if name == 'max_invalid' else 0}, got {v!r}")
        low, high = np.asarray(self.low_ps, float), np.asarray(self.high_ps, float)
        if low.shape != (3,) or high.shape != (3,) or not np.all(np.isfinite(low) & np.isfinite(high) & (low < high)):
            raise ValueError(f"knob bounds must be 3 finite pairs with low < high, got {self.low_ps} .. {self.high_ps}")

    @property
    def max_step_ps(self) -> np.ndarray:
        return self.step_fraction * (np.asarray(self.high_ps) - np.asarray(self.low_ps))

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


class Decision(NamedTuple):
    """What the guard lets through for one shot."""

    set_ps: np.ndarray  # (3,) what is written to the stretcher
    invalid_ask: bool  # the wish was not finite: the knobs hold
    bounded: tuple  # per knob: clipped into the feasible region
    clamped: tuple  # per knob: the step was cut to step_fraction of the range

    def to_json(self) -> dict:
        return {"set": [float(v) for v in self.set_ps], "invalid_ask": bool(self.invalid_ask),
                "bounded": [bool(b) for b in self.bounded], "clamped": [bool(c) for c in self.clamped]}


class Guard:
    """``propose`` (the knobs), ``judge`` (a reading), ``observe`` (the stop rule); module docstring."""

    def __init__(self, settings: GuardSettings = GuardSettings()):
        self.settings = settings
        self.best_x = -math.inf
        self.invalid_run = 0
        self.collapse_run = 0

    def propose(self, asked, current) -> Decision:
        s = self.settings
        asked, current = as_knobs(asked, "asked knobs"), as_knobs(current, "the stretcher's readback")
        if not np.all(np.isfinite(current)):
            raise ValueError(f"the stretcher's readback {current.tolist()} is not finite: no step can be bounded")
        low, high = np.asarray(s.low_ps), np.asarray(s.high_ps)
        if not np.all(np.isfinite(asked)):
            target = np.clip(current, low, high)
            return Decision(target, True, tuple(bool(b) for b in target != current), (False,) * 3)
        inside = np.clip(asked, low, high)
        step = inside - current
        limit = s.max_step_ps
        cut = np.clip(step, -limit, limit)
        target = np.clip(current + cut, low, high)
        # float64 rounding of current + cut may land a hair beyond the limit: pull it back
        over = np.abs(target - current) > limit
        target = np.where(over, current + np.sign(cut) * limit * (1 - 1e-12), target)
        return Decision(target, False, tuple(bool(b) for b in inside != asked), tuple(bool(c) for c in cut != step))

    def judge(self, reading: Reading | None, late: bool, set_ps=None, needs_frog: bool = False) -> str:
        if reading is None:
            return "missing"
        if set_ps is not None and not np.allclose(reading.knobs_ps, set_ps, rtol=1e-9, atol=1e-9):
            return "stale"
        if not reading.valid(needs_frog):
            return "nan"
        if late:
            return "late"
        return "ok"

    def usable(self, status: str) -> bool:
        return status == "ok" or (status == "late" and self.settings.accept_late)

    def observe(self, status: str, x: float | None, invalid_ask: bool = False) -> str | None:
        """Count one shot; the stop reason, or None to go on. A shot whose wish
        was not finite (``invalid_ask``: the knobs held) counts as invalid
        whatever its reading: a controller that only asks NaN is stopped."""
        s = self.settings
        if status == "not_fired":
            return None
        if not self.usable(status) or invalid_ask:
            self.invalid_run += 1
            self.collapse_run = 0
            if self.invalid_run >= s.max_invalid:
                last = "a wish that is not finite" if invalid_ask and self.usable(status) else status
                return f"{self.invalid_run} invalid shots in a row (last: {last})"
            return None
        self.invalid_run = 0
        if x > self.best_x:
            self.best_x = x
        low = x < s.collapse_fraction * self.best_x
        self.collapse_run = self.collapse_run + 1 if low else 0
        if s.collapse_shots and self.collapse_run >= s.collapse_shots:
            return (f"intensity collapsed: x < {s.collapse_fraction:g} x best ({self.best_x:.4g}) for "
                    f"{self.collapse_run} shots in a row (last x = {x:.4g})")
        return None

    def reset_stop_rule(self):
        """After a resume: the operator chose to go on; the counters start again (best x is kept)."""
        self.invalid_run = 0
        self.collapse_run = 0
