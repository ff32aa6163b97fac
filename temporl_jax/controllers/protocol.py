"""What a controller and a laser say to each other: knobs in ps^n, readings, shot ids.

The stretcher's knobs are (GDD ps^2, TOD ps^3, FOD ps^4), float64 numpy
arrays (3,) at this boundary; a controller's own units (the normalised cube,
an RL observation) stay inside its adapter. A ``Reading`` is one shot of the
diagnostics: what they give of FWHM (ps), x = PI / PI_TL, the peak intensity
(W/m^2) and the SHG-FROG trace, each None where the laser has no such
diagnostic, with the device's shot counter, the knobs the shot was fired at
(the readback) and two timestamps (the device's and the client's).

A ``Laser`` is anything with ``knobs()``, ``set_knobs(ps)``, ``shot_count()``,
``fire(timeout_s)``, ``wait_shot(timeout_s)``, ``latest()`` and ``close()``;
it raises ``DeviceError`` when the device cannot be reached, ``LateReading``
when a shot's reading is not there by the deadline. A ``Controller`` is
``ask(current_ps) -> wanted_ps``, ``tell(reading)`` and ``digest()``. Neither
sees the other: only ``control.loop`` holds the laser, through the guard.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import math
from typing import Protocol, runtime_checkable

import numpy as np

from temporl_jax.physics import constants as K

__all__ = ["KNOBS", "UNITS", "LOW_PS", "HIGH_PS", "RANGE_PS", "Reading", "Laser", "Controller", "DeviceError",
           "LateReading", "as_knobs", "to_unit", "from_unit", "tree_digest", "encode_array", "decode_array"]

KNOBS = ("gdd", "tod", "fod")
UNITS = ("ps^2", "ps^3", "ps^4")
LOW_PS = np.asarray(K.BOUNDS_LOW_PS, np.float64)
HIGH_PS = np.asarray(K.BOUNDS_HIGH_PS, np.float64)
RANGE_PS = HIGH_PS - LOW_PS


class DeviceError(RuntimeError):
    """The laser did not answer (disconnected, refused a write, timed out connecting)."""


class LateReading(TimeoutError):
    """A shot's reading was not there by the deadline (it may still come: re-read, never re-fire)."""


def as_knobs(value, what: str = "knobs") -> np.ndarray:
    """``value`` as a float64 (3,) array of GDD ps^2, TOD ps^3, FOD ps^4 (NaN allowed: the guard decides)."""
    try:
        v = np.asarray(value, np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be 3 numbers (GDD ps^2, TOD ps^3, FOD ps^4), got {value!r}") from None
    if v.shape != (3,):
        raise ValueError(f"{what} must be 3 numbers (GDD ps^2, TOD ps^3, FOD ps^4), got shape {v.shape}")
    return v


def to_unit(knobs_ps, low=LOW_PS, high=HIGH_PS) -> np.ndarray:
    """ps^n -> the normalised cube [0, 1]^3 (0 = lower bound), float64."""
    return (as_knobs(knobs_ps) - low) / (high - low)


def from_unit(state, low=LOW_PS, high=HIGH_PS) -> np.ndarray:
    """The normalised cube -> ps^n, float64 (the same affine map as ``physics.denormalise``)."""
    return low + np.asarray(state, np.float64) * (high - low)


@dataclasses.dataclass(frozen=True)
class Reading:
    """One shot of the diagnostics (module docstring)."""

    shot: int  # the device's shot counter after this shot (1 = its first)
    knobs_ps: tuple  # (GDD, TOD, FOD) the shot was fired at
    fwhm_ps: float | None = None
    x: float | None = None  # PI / PI_TL
    peak_intensity: float | None = None  # W/m^2
    frog: np.ndarray | None = dataclasses.field(default=None, compare=False)  # (n_freq, n_delay) float32
    t_device: float | None = None  # unix seconds: when the device measured it
    t_read: float | None = None  # unix seconds: when the client had it

    def valid(self, needs_frog: bool = False) -> bool:
        """x (or, missing x, nothing to steer by) and every scalar given are finite; a FROG trace if needed."""
        scalars = [v for v in (self.fwhm_ps, self.x, self.peak_intensity) if v is not None]
        if self.x is None or not all(math.isfinite(v) for v in scalars):
            return False
        if not all(math.isfinite(v) for v in self.knobs_ps):
            return False
        if needs_frog:
            return self.frog is not None and bool(np.all(np.isfinite(self.frog)))
        return True

    def to_json(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "frog"}
        d["knobs_ps"] = [float(v) for v in self.knobs_ps]
        d["frog"] = None if self.frog is None else encode_array(self.frog)
        return {k: _json_number(v) for k, v in d.items()}

    @classmethod
    def from_json(cls, d: dict) -> "Reading":
        d = dict(d)
        d["frog"] = None if d.get("frog") is None else decode_array(d["frog"])
        d["knobs_ps"] = tuple(float("nan") if v is None else float(v) for v in d["knobs_ps"])
        for k in ("fwhm_ps", "x", "peak_intensity"):
            if isinstance(d.get(k), str):  # "nan" / "inf": strict JSON has no such numbers
                d[k] = float(d[k])
        return cls(**d)


def _json_number(v):
    """Non-finite floats as strings ("nan", "inf"): the log stays strict JSON."""
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    return v


def encode_array(a) -> dict:
    """A float32 array as JSON: shape and base64 of its little-endian bytes (exact, 4/3 of the bytes)."""
    a = np.ascontiguousarray(np.asarray(a, "<f4"))
    return {"shape": list(a.shape), "f4": base64.b64encode(a.tobytes()).decode("ascii")}


def decode_array(d: dict) -> np.ndarray:
    return np.frombuffer(base64.b64decode(d["f4"]), "<f4").reshape(d["shape"]).copy()


def tree_digest(tree) -> str:
    """SHA-256 (first 16 hex digits) of every leaf's dtype, shape and bytes: equal iff the state is bit for bit."""
    import jax

    h = hashlib.sha256()
    for leaf in jax.tree.leaves(tree):
        if isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jax.random.key_data(leaf)
        a = np.asarray(leaf)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


@runtime_checkable
class Laser(Protocol):
    """A stretcher and its diagnostics (module docstring). ``fire`` triggers one
    shot and returns its reading; ``wait_shot`` waits for the next shot of a
    free-running laser without triggering; ``latest`` is the newest reading the
    device holds (None: it has fired none), read without firing."""

    needs_trigger: bool

    def knobs(self) -> np.ndarray: ...

    def set_knobs(self, knobs_ps) -> None: ...

    def shot_count(self) -> int: ...

    def fire(self, timeout_s: float) -> Reading: ...

    def wait_shot(self, after: int, timeout_s: float) -> Reading: ...

    def latest(self) -> Reading | None: ...

    def close(self) -> None: ...


@runtime_checkable
class Controller(Protocol):
    """Decides the next setting from the readings it was told (module docstring).
    ``ask(current_ps)``: the knobs it wants for the next shot given where the
    stretcher is; ``tell(reading)``: a valid reading of the shot fired at
    ``reading.knobs_ps`` (one tell per ask, in order); ``digest()``: a hash of
    its whole state, so that a replay from the log can be checked."""

    name: str
    needs_frog: bool

    def ask(self, current_ps) -> np.ndarray: ...

    def tell(self, reading: Reading) -> None: ...

    def digest(self) -> str: ...
