"""A laser that drifts: schedules of xi over shots, measurement noise, x*(xi_t).

xi = (B-integral rad, compressor GDD ps^2, TOD ps^3, FOD ps^4), the
``LaserParams`` fields, here also as a vector (..., 4) in that order
(``laser_vector`` / ``vector_laser``, ``temporl_jax.physics.xi``'s, named here too).

Schedules (``drift_schedule``) are pure functions of a key: the laser's xi at
every shot of one run, shot 0 = the starting laser, jittable and vmappable
over keys (one schedule per run):

- ``none``: xi stays put;
- ``random_walk``: xi_t = xi_0 + sum of t independent Gaussian steps, each
  component's step standard deviation ``scale`` per shot, kept inside
  [``low``, ``high``] (clipped after each step);
- ``ramp``: xi moves linearly from xi_0 to xi_0 + u * ``scale`` at the last
  shot, u uniform in [-1, 1] per component (``scale`` is the largest total
  change: e.g. 0.5 rad of B and 10 ps^2 of compressor GDD over 50 shots);
  ``linear_ramp`` gives a chosen change without a key.

Measurement noise (``scalar_noise``, ``frog_noise``, ``frog_variance``) is
``temporl_jax.laser.sensors``'s, named here too.

x*(xi_t) per shot: ``exact_x_star`` runs ``find_optimum`` on every xi of a
schedule (vmapped inside: ~1 s a setting on 2 CPU cores with the default
search); ``OptimumTable`` is the fast one, from ``find_optimum`` on a grid
of B at one compressor setting (``build_optimum_table``), read as:

- x*(xi) = linear interpolation in B. x* hardly depends on the compressor
  while the optimum lies inside the cube: the stretcher sits before the SPM
  and the compressor after it, but the SPM acts on a pulse stretched to
  ~100 ps, where time maps to frequency whatever the stretcher's exact
  GDD, so a compressor change is undone by the same change of the knobs
  (the 30-cell table: x* varies by < 5e-4 along the compressor GDD at each
  B, the optimal GDD knob by 0.62102 of its range for 40 ps^2 where exact
  compensation gives 0.62108);
- the optimal state = the interpolated state shifted by minus the compressor's
  change from the table's, in units of each knob's range, clipped into the
  cube (there the table's x* is an upper bound).

Its error against ``find_optimum`` is measured in tests/test_drift.py.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from temporl_jax.physics import constants as K
from temporl_jax.physics.optimum import find_optimum, x_star_lookup
from temporl_jax.physics.pulse import LaserParams, PulseModel
from temporl_jax.laser.sensors import frog_noise, frog_variance, scalar_noise
from temporl_jax.physics.ranges import DRIFT_XI_HIGH, DRIFT_XI_LOW
from temporl_jax.physics.xi import XI_NAMES, laser_vector, vector_laser

__all__ = ["Drift", "DRIFT_KINDS", "drift_schedule", "linear_ramp", "laser_vector", "vector_laser",
           "scalar_noise", "frog_noise", "frog_variance", "OptimumTable", "build_optimum_table",
           "table_x_star", "table_state", "exact_x_star", "XI_LOW", "XI_HIGH"]

DRIFT_KINDS = ("none", "random_walk", "ramp")
# Where a drifting xi is kept (temporl_jax.physics.ranges, the one table of the lasers supported)
XI_LOW, XI_HIGH = DRIFT_XI_LOW, DRIFT_XI_HIGH


def _float():
    return jnp.zeros(()).dtype


@struct.dataclass
class Drift:
    """How xi moves over the shots of a run (module docstring); ``scale``,
    ``low`` and ``high`` are (4,) in xi's units, per shot for a random walk,
    over the whole run for a ramp."""

    scale: jnp.ndarray = (0.0, 0.0, 0.0, 0.0)
    low: jnp.ndarray = XI_LOW
    high: jnp.ndarray = XI_HIGH
    kind: str = struct.field(pytree_node=False, default="none")


def _check_drift(drift: Drift, n_shots):
    if drift.kind not in DRIFT_KINDS:
        raise ValueError(f"drift kind must be one of {DRIFT_KINDS}, got {drift.kind!r}")
    if isinstance(n_shots, bool) or not isinstance(n_shots, (int, np.integer)) or n_shots < 1:
        raise ValueError(f"n_shots must be an integer >= 1, got {n_shots!r}")
    shape = jnp.asarray(drift.scale).shape  # (jnp: the scale may be traced)
    if shape != (4,):
        raise ValueError(f"drift scale must hold 4 numbers (B, GDD, TOD, FOD), got shape {shape}")


def linear_ramp(laser0: LaserParams, change, n_shots: int) -> LaserParams:
    """xi_0 + change * t / (n_shots - 1) at shots t = 0 .. n_shots - 1 (leaves (n_shots,));
    ``change``: (4,) total change of B, GDD, TOD, FOD."""
    frac = jnp.arange(n_shots, dtype=_float()) / max(n_shots - 1, 1)
    return vector_laser(laser_vector(laser0) + frac[:, None] * jnp.asarray(change, _float()))


def drift_schedule(key, drift: Drift, laser0: LaserParams, n_shots: int) -> LaserParams:
    """xi at each of ``n_shots`` shots (LaserParams with leaves (n_shots,)), shot 0 = ``laser0``
    (scalar leaves); a pure function of ``key`` (vmap it over keys for runs)."""
    _check_drift(drift, n_shots)
    xi0 = laser_vector(laser0)
    scale = jnp.asarray(drift.scale, _float())
    low, high = jnp.asarray(drift.low, _float()), jnp.asarray(drift.high, _float())
    if drift.kind == "none":
        return vector_laser(jnp.broadcast_to(xi0, (n_shots, 4)))
    if drift.kind == "ramp":
        u = jax.random.uniform(key, (4,), _float(), -1.0, 1.0)
        return vector_laser(jnp.clip(laser_vector(linear_ramp(laser0, u * scale, n_shots)), low, high))

    def step(xi, eps):
        xi = jnp.clip(xi + scale * eps, low, high)
        return xi, xi

    eps = jax.random.normal(key, (n_shots - 1, 4), _float())
    _, path = jax.lax.scan(step, xi0, eps)
    return vector_laser(jnp.concatenate([xi0[None], path]))


# ------------------------------------------------------------------ x*(xi_t)


class OptimumTable(NamedTuple):
    """x* and its state on a grid of B at one compressor (module docstring)."""

    b_grid: jax.Array  # (nB,) rad, increasing
    x_star: jax.Array  # (nB,)
    state: jax.Array  # (nB, 3) normalised knobs
    compressor_ps: jax.Array  # (3,) the compressor GDD ps^2, TOD ps^3, FOD ps^4 of the grid
    low_ps: jax.Array  # (3,) knob bounds
    high_ps: jax.Array  # (3,)


def build_optimum_table(model: PulseModel, b_grid, *, base: LaserParams | None = None, cache: str | None = None,
                        bounds_low_ps=K.BOUNDS_LOW_PS, bounds_high_ps=K.BOUNDS_HIGH_PS, search: dict | None = None,
                        table: dict | None = None, log=None) -> OptimumTable:
    """``find_optimum`` on every B of ``b_grid`` (compressor of ``base``, default
    nominal), through ``x_star_lookup`` (its committed x* ``table``, where it holds a B, and its ``cache``)."""
    b = np.asarray(b_grid, np.float64)
    if b.ndim != 1 or b.size < 2 or not np.all(np.diff(b) > 0):
        raise ValueError(f"b_grid must be an increasing 1-d grid of >= 2 B values, got {b_grid!r}")
    base = LaserParams() if base is None else base
    comp = [float(getattr(base, k)) for k in XI_NAMES[1:]]
    lasers = LaserParams(b_integral=b, compressor_gdd_ps2=np.full(b.shape, comp[0]),
                         compressor_tod_ps3=np.full(b.shape, comp[1]), compressor_fod_ps4=np.full(b.shape, comp[2]))
    got = x_star_lookup(model, lasers, cache=cache, bounds_low_ps=bounds_low_ps, bounds_high_ps=bounds_high_ps,
                        search=search, table=table, log=log)
    f = _float()
    return OptimumTable(jnp.asarray(b, f), jnp.asarray(got.x_star, f), jnp.asarray(got.state, f),
                        jnp.asarray(comp, f), jnp.asarray(bounds_low_ps, f), jnp.asarray(bounds_high_ps, f))


def _interp_b(table: OptimumTable, b):
    """Index and weight of linear interpolation in B (clamped to the grid's ends)."""
    g = table.b_grid
    i = jnp.clip(jnp.searchsorted(g, b, side="right") - 1, 0, g.shape[0] - 2)
    w = jnp.clip((b - g[i]) / (g[i + 1] - g[i]), 0.0, 1.0)
    return i, w


def table_x_star(table: OptimumTable, laser: LaserParams):
    """x*(xi) by linear interpolation in B (any leading axes of ``laser``)."""
    b = jnp.asarray(laser.b_integral, table.x_star.dtype)
    i, w = _interp_b(table, b)
    return (1 - w) * table.x_star[i] + w * table.x_star[i + 1]


def table_state(table: OptimumTable, laser: LaserParams):
    """The optimal normalised state (..., 3) for xi: interpolated in B, shifted
    by minus the compressor's change over the knobs' ranges, clipped into the cube."""
    b = jnp.asarray(laser.b_integral, table.state.dtype)
    i, w = _interp_b(table, b)
    s = (1 - w)[..., None] * table.state[i] + w[..., None] * table.state[i + 1]
    comp = laser_vector(laser)[..., 1:].astype(s.dtype)
    return jnp.clip(s - (comp - table.compressor_ps) / (table.high_ps - table.low_ps), 0.0, 1.0)


def exact_x_star(model: PulseModel, lasers: LaserParams, **search):
    """x* of every xi in ``lasers`` (any leading axes) by ``find_optimum`` (one
    vmapped search; ``search``: its keywords)."""
    return find_optimum(model, lasers, **search).x_star
