"""Gradient ascent: finite differences (what hardware allows) and exact (an upper bound).

Both take Adam steps (optax) on x in normalised units, projected back into the
cube, with the step size cosine-decayed over the budget from ``lr`` to
``lr / 100``: Adam's per-coordinate normalisation makes the step size
independent of the gradient's scale, which spans orders of magnitude between
the flat region past 20 ps and the narrow GDD ridge at the optimum.

- ``fd_gradient``: central differences, 2 x 3 = 6 shots per gradient (the
  probes x +- h e_i, h = 1% of the range, clipped into the cube with the
  quotient over the distance actually probed); the iterate itself is never
  shot, so best-so-far counts the probes.
- ``gradient``: value and exact gradient through the differentiable model
  at every shot (no real laser offers the gradient); one shot per step.

Safe variants clip each Adam step to the safe limit (less the probe offset
for FD, so that a probe is never more than 0.1 from the previous one).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from temporl_jax.baselines.core import SAFE_LIMIT, Method, tree_select


def _optimizer(lr: float, n_updates: int):
    return optax.adam(optax.cosine_decay_schedule(lr, max(int(n_updates), 1), alpha=0.01))


class ExactState(NamedTuple):
    x: jax.Array  # the next point to shoot
    opt: optax.OptState


def make_exact(budget: int, safe: bool, *, lr: float = 0.05) -> Method:
    opt = _optimizer(lr, budget)

    def step(x, grad, opt_state):
        upd, opt_state = opt.update(-grad, opt_state, x)
        if safe:
            upd = jnp.clip(upd, -SAFE_LIMIT, SAFE_LIMIT)
        return jnp.clip(x + upd, 0.0, 1.0).astype(x.dtype), opt_state

    def init(key, x0, v0, g0):
        return ExactState(*step(x0, g0, opt.init(x0)))

    def ask(state, prev, key):
        return state.x

    def tell(state, point, value, grad, arrived):
        return tree_select(arrived, ExactState(*step(point, grad, state.opt)), state)

    return Method("gradient", init, ask, tell, needs_grad=True)


class FDState(NamedTuple):
    x: jax.Array  # the iterate (never shot itself)
    j: jax.Array  # index of the probe being shot: +e0, -e0, +e1, -e1, +e2, -e2
    fv: jax.Array  # (6,) probe values
    opt: optax.OptState


def make_fd(budget: int, safe: bool, *, lr: float = 0.05, h: float = 0.01) -> Method:
    opt = _optimizer(lr, budget // 6)
    limit = SAFE_LIMIT - h  # from the last probe (x - h e2) to the next (x' + h e0): |step| + h per knob

    def probe(x, j):
        i, sign = j // 2, 1.0 - 2.0 * (j % 2)
        return x.at[i].set(jnp.clip(x[i] + sign * h, 0.0, 1.0))

    def init(key, x0, v0, g0):
        return FDState(x0, jnp.zeros((), jnp.int32), jnp.zeros((6,), x0.dtype), opt.init(x0))

    def ask(state, prev, key):
        return probe(state.x, state.j)

    def tell(state, point, value, grad, arrived):
        fv = state.fv.at[state.j].set(value)
        plus = jnp.clip(state.x + h, 0.0, 1.0)
        minus = jnp.clip(state.x - h, 0.0, 1.0)
        g = (fv[0::2] - fv[1::2]) / (plus - minus)
        upd, opt_state = opt.update(-g, state.opt, state.x)
        if safe:
            upd = jnp.clip(upd, -limit, limit)
        x_new = jnp.clip(state.x + upd, 0.0, 1.0).astype(state.x.dtype)
        done = state.j == 5
        new = FDState(jnp.where(done, x_new, state.x), jnp.where(done, 0, state.j + 1).astype(jnp.int32), fv,
                      tree_select(done, opt_state, state.opt))
        return tree_select(arrived, new, state)

    return Method("fd_gradient", init, ask, tell)
