"""The facility's incumbent: the L1 pump laser's LabVIEW Nelder-Mead peak optimiser, as a baseline.

What ``../shared/data/L1PumpData/configs.json`` ("facility_optimiser") says the facility runs: Nelder-Mead
over the stretcher's D2 and D3 (GDD and TOD; FOD held where it is), reflection 0.75, expansion 1.5,
contraction 0.5, the start simplex (0, 0), (5, 0), (0, 5) in the device's setpoint units around where the
stretcher is, and each evaluation the average of 50 peak readings (after a 5 s stabilisation delay: time,
not shots, so not modelled). Here each reading is one shot: an evaluation costs ``readings`` shots at one
setting, their values averaged before the simplex is told (``nelder_mead`` with those coefficients and
axes; shrink 0.5, its restart when the simplex has collapsed, as there).

Units: the TPSR's setpoints D2..D5 run over -100 .. 100 (configs.json), so one setpoint unit is taken as
1/200 of each knob's range in the normalised cube (``unit`` = 0.005): the start simplex is the start plus
0.025 of the range along GDD and along TOD. (A fit of beta2, beta3 to the four configurations' setpoints
gives about 0.25 ps^2 per D2 unit and 0.5 ps^3 per D3 unit, 0.4 % and 0.25 % of our ranges: smaller, and
coupled; the span-to-span map needs no calibration and keeps the simplex above the 2 % reading noise.)

On a laser and in the safe studies its moves pass the same safe step as every baseline's
(``core.safe_step``): a vertex farther than 10 % of a range is ramped to, and the ramp shots do not count
as readings of the evaluation.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from temporl_jax.baselines import nelder_mead
from temporl_jax.baselines.core import Method, tree_select

COEFFICIENTS = (0.75, 1.5, 0.5, 0.5)  # reflection, expansion, contraction (configs.json); shrink (standard)
AXES = (0, 1)  # GDD, TOD: D2, D3
READINGS = 50  # readings averaged per evaluation
UNIT = 1.0 / 200.0  # one setpoint unit in the normalised cube (module docstring)
SIMPLEX_UNITS = 5.0  # the start simplex: (0, 0), (5, 0), (0, 5) setpoint units


class State(NamedTuple):
    inner: Any  # the Nelder-Mead state (told only complete evaluations)
    x0: Any  # (3,) the start
    key: Any  # the inner method's init key (it is initialised again once the start's mean is known)
    started: Any  # bool: the start's evaluation is complete
    n: Any  # int32: readings of the current evaluation so far
    total: Any  # their sum


def make(budget: int, safe: bool, *, readings: int = READINGS, unit: float = UNIT,
         simplex_units: float = SIMPLEX_UNITS, coefficients: tuple = COEFFICIENTS) -> Method:
    if isinstance(readings, bool) or not isinstance(readings, int) or readings < 1:
        raise ValueError(f"readings must be an integer >= 1 per evaluation, got {readings!r}")
    inner = nelder_mead.make(budget, safe, size=unit * simplex_units, axes=AXES, coefficients=coefficients)

    def init(key, x0, v0, g0):
        done = readings == 1  # the first shot is the start's first reading
        zero = jnp.zeros_like(v0)
        return State(inner.init(key, x0, v0, g0), x0, key, jnp.asarray(done), jnp.int32(0 if done else 1),
                     zero if done else v0)

    def ask(state, prev, key):
        return jnp.where(state.started, inner.ask(state.inner, prev, key), state.x0)

    def tell(state, point, value, grad, arrived):
        n = state.n + arrived.astype(jnp.int32)  # a ramp shot is not a reading of the evaluation
        total = state.total + jnp.where(arrived, value, 0.0)
        full = arrived & (n >= readings)
        mean = total / jnp.maximum(n, 1).astype(total.dtype)
        fresh = inner.init(state.key, state.x0, mean, grad)
        told = tree_select(state.started, inner.tell(state.inner, point, mean, grad, jnp.asarray(True)), fresh)
        return State(tree_select(full, told, state.inner), state.x0, state.key, state.started | full,
                     jnp.where(full, 0, n), jnp.where(full, 0.0, total).astype(total.dtype))

    return Method("facility_nm", init, ask, tell)
