"""Random search: uniform over the cube, or (safe) near the incumbent.

Unconstrained, every shot is a uniform draw in [0, 1]^3, the simplest global
baseline. The safe variant is a local random search: each shot is a uniform
draw in the box of half-width ``radius`` = 0.049 around the best point seen so
far, so that two successive shots are never more than 0.098 apart per knob
(both lie within ``radius`` of the incumbent, or one of them is it).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from temporl_jax.baselines.core import Method


class State(NamedTuple):
    best_x: jax.Array
    best_v: jax.Array


def make(budget: int, safe: bool, *, radius: float = 0.049) -> Method:
    del budget  # anytime: no schedule

    def init(key, x0, v0, g0):
        return State(x0, v0)

    def ask(state, prev, key):
        if safe:
            u = jax.random.uniform(key, (3,), prev.dtype, -radius, radius)
            return jnp.clip(state.best_x + u, 0.0, 1.0)
        return jax.random.uniform(key, (3,), prev.dtype)

    def tell(state, point, value, grad, arrived):
        better = value > state.best_v  # every shot is an observation, ramp or not
        return State(jnp.where(better, point, state.best_x), jnp.where(better, value, state.best_v))

    return Method("random", init, ask, tell)
