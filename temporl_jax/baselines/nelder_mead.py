"""Nelder-Mead as an ask/tell state machine, one shot per evaluation.

Written here rather than taken from a library: jaxopt and optimistix run
their own loop around the objective (several evaluations inside one solver
step, the shrink step vmapped), which hides the order of the shots that this
study counts and draws. Standard coefficients (reflection 1, expansion 2,
contraction 0.5, shrink 0.5; Nelder & Mead 1965 as in Lagarias et al. 1998),
points clipped into the cube. The initial simplex is the start plus ``size``
along each axis (minus where that leaves the cube); when the simplex has
collapsed (every vertex within ``restart_tol`` of the best) it restarts from
a fresh simplex of the initial size around the best vertex, so long budgets
keep searching instead of re-shooting one point.

The safe variant uses a smaller simplex (0.05 instead of 0.25); its
reflections and expansions that land farther than 0.1 away are ramped to by
the shot loop (``core``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from temporl_jax.baselines.core import Method, tree_select

FILL, REFLECT, EXPAND, CONTRACT_OUT, CONTRACT_IN = 0, 1, 2, 3, 4
ALPHA, GAMMA, RHO, SIGMA = 1.0, 2.0, 0.5, 0.5


class State(NamedTuple):
    simplex: jax.Array  # (n, 3) vertices (n = 4, or one more than the knobs searched)
    f: jax.Array  # (n,) their values of -x (minimised); inf where not yet shot
    phase: jax.Array  # int32: FILL (shooting vertex k), REFLECT, EXPAND, CONTRACT_OUT, CONTRACT_IN
    k: jax.Array  # int32: the vertex FILL shoots next
    xr: jax.Array  # (3,) the reflected point of this iteration
    fr: jax.Array  # its value
    cand: jax.Array  # (3,) the point to shoot next


def _initial_simplex(x, size, axes=None):
    """The start and one vertex ``size`` along each of ``axes`` (default: every knob), minus where plus leaves
    the cube; the other knobs stay at the start's."""
    step = jnp.where(x + size <= 1.0, size, -size)
    moves = jnp.diag(step) if axes is None else jnp.diag(step)[np.asarray(axes)]
    return jnp.concatenate([x[None], x[None] + moves])


def _sorted(simplex, f):
    order = jnp.argsort(f)
    return simplex[order], f[order]


def make(budget: int, safe: bool, *, size: float | None = None, restart_tol: float = 1e-3, axes=None,
         coefficients: tuple = (ALPHA, GAMMA, RHO, SIGMA)) -> Method:
    """``axes``: the knobs it searches (a tuple of indices; default all three), the others held at the
    start's; ``coefficients``: (reflection, expansion, contraction, shrink)."""
    del budget
    size = (0.05 if safe else 0.25) if size is None else size
    n = 4 if axes is None else len(axes) + 1  # vertices
    if axes is not None and (not axes or len(set(axes)) != len(axes) or not set(axes) <= {0, 1, 2}):
        raise ValueError(f"axes must be distinct knob indices from (0, 1, 2), got {axes!r}")
    alpha, gamma, rho, sigma = (float(c) for c in coefficients)

    def reflect_state(simplex, f):
        """Sorted simplex -> the REFLECT state (or a restart around the best)."""
        collapsed = jnp.max(jnp.abs(simplex - simplex[0])) < restart_tol
        c = jnp.mean(simplex[:-1], axis=0)
        xr = jnp.clip(c + alpha * (c - simplex[-1]), 0.0, 1.0)
        go = State(simplex, f, jnp.int32(REFLECT), jnp.int32(0), xr, jnp.inf * jnp.ones_like(f[0]), xr)
        fresh = _initial_simplex(simplex[0], size, axes)
        f_fresh = jnp.full_like(f, jnp.inf).at[0].set(f[0])
        restart = State(fresh, f_fresh, jnp.int32(FILL), jnp.int32(1), xr, jnp.inf * jnp.ones_like(f[0]), fresh[1])
        return tree_select(collapsed, restart, go)

    def replace_worst(state, x, fx):
        return reflect_state(*_sorted(state.simplex.at[-1].set(x), state.f.at[-1].set(fx)))

    def shrink(state):
        s = state.simplex
        new = s[0] + sigma * (s - s[0])
        f = jnp.full_like(state.f, jnp.inf).at[0].set(state.f[0])
        return state._replace(simplex=new, f=f, phase=jnp.int32(FILL), k=jnp.int32(1), cand=new[1])

    def on_fill(state, x, fx):
        simplex, f = state.simplex.at[state.k].set(x), state.f.at[state.k].set(fx)
        k = state.k + 1
        more = state._replace(simplex=simplex, f=f, k=k, cand=simplex[jnp.minimum(k, n - 1)])
        return tree_select(k > n - 1, reflect_state(*_sorted(simplex, f)), more)

    def on_reflect(state, x, fx):
        s, f = state.simplex, state.f
        c = jnp.mean(s[:-1], axis=0)
        base = state._replace(xr=x, fr=fx)
        expand = base._replace(phase=jnp.int32(EXPAND), cand=jnp.clip(c + gamma * (x - c), 0.0, 1.0))
        c_out = base._replace(phase=jnp.int32(CONTRACT_OUT), cand=jnp.clip(c + rho * (x - c), 0.0, 1.0))
        c_in = base._replace(phase=jnp.int32(CONTRACT_IN), cand=jnp.clip(c + rho * (s[-1] - c), 0.0, 1.0))
        accept = replace_worst(state, x, fx)
        out = tree_select(fx < f[-1], c_out, c_in)
        out = tree_select(fx < f[-2], accept, out)
        return tree_select(fx < f[0], expand, out)

    def on_expand(state, x, fx):
        better = fx < state.fr
        return replace_worst(state, jnp.where(better, x, state.xr), jnp.where(better, fx, state.fr))

    def on_contract_out(state, x, fx):
        return tree_select(fx <= state.fr, replace_worst(state, x, fx), shrink(state))

    def on_contract_in(state, x, fx):
        return tree_select(fx < state.f[-1], replace_worst(state, x, fx), shrink(state))

    def init(key, x0, v0, g0):
        simplex = _initial_simplex(x0, size, axes)
        f = jnp.full((n,), jnp.inf, v0.dtype).at[0].set(-v0)
        return State(simplex, f, jnp.int32(FILL), jnp.int32(1), x0, jnp.inf * jnp.ones_like(v0), simplex[1])

    def ask(state, prev, key):
        return state.cand

    def tell(state, point, value, grad, arrived):
        branches = [on_fill, on_reflect, on_expand, on_contract_out, on_contract_in]
        new = jax.lax.switch(state.phase, branches, state, point, -value)
        return tree_select(arrived, new, state)

    return Method("nelder_mead", init, ask, tell)
