"""``cond_rows``: a per-env ``lax.cond`` that stays cheap under ``vmap``.

Under ``vmap`` a ``lax.cond`` whose predicate is batched becomes a select:
both branches run on every row. The laser envs need exactly that pattern on
every auto-resetting step with ``measure_at_reset``: the new episode's first
measurement (a pulse evaluation) is needed only in the rows whose episode
just ended, a few percent of them. ``cond_rows(pred, fn, *operands)`` is
``fn(*operands)`` where ``pred`` holds and zeros where not; batched (a
``custom_vmap`` rule), it gathers the rows where ``pred`` holds and runs
``fn`` on those alone, padded to the smallest of a few fixed sizes (R/16,
R/4, R of R rows) that holds them all, and scatters the results back. Every
row gets the value ``fn`` gives on it alone: nothing is approximated, only
fewer rows are computed. Nested ``vmap``s flatten into one set of rows.

Not differentiable (``custom_vmap`` has no reverse-mode rule); the envs'
steps are not differentiated.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

__all__ = ["cond_rows", "row_tiers"]


def row_tiers(n_rows: int) -> tuple[int, ...]:
    """The padded row counts ``fn`` may run on, smallest first: R/16, R/4
    and R, rounded up (compiled once each: more sizes, longer compiles)."""
    return tuple(sorted({max(1, math.ceil(n_rows / 16)), max(1, math.ceil(n_rows / 4)), n_rows}))


def _zeros(shapes):
    return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)


def cond_rows(pred, fn, *operands):
    """``fn(*operands)`` if ``pred`` else zeros of the same shapes (see the
    module docstring). ``pred``: a bool scalar per row; ``fn``: a pure
    function of the operands (pytrees)."""
    shapes = jax.eval_shape(fn, *operands)

    @custom_vmap
    def one(pred, *ops):
        return jax.lax.cond(pred, fn, lambda *_: _zeros(shapes), *ops)

    @one.def_vmap
    def one_batched(axis_size, in_batched, pred, *ops):
        if not in_batched[0]:
            pred = jnp.broadcast_to(pred, (axis_size,))
        out = _on_rows(fn, shapes, tuple(in_batched[1:]))(pred, *ops)
        return out, jax.tree.map(lambda _: True, shapes)

    return one(pred, *operands)


def _on_rows(fn, shapes, flags):
    """``rows(pred (R,), *ops)``: fn on the rows where pred holds, zeros
    elsewhere, (R, ...) each. ``flags`` (the ops' structure, bools): which
    leaves have the row axis in front; the others are shared by all rows."""
    axes = jax.tree.map(lambda f: 0 if f else None, flags)

    def run_on(ops, n):
        return jax.vmap(fn, in_axes=tuple(axes))(*ops) if n else None

    @custom_vmap
    def rows(pred, *ops):
        n = pred.shape[0]
        blank = jax.tree.map(lambda s: jnp.zeros((n,) + s.shape, s.dtype), shapes)

        def gathered(k):
            def branch(pred, *ops):
                if k == n:  # every row: no gather
                    full = run_on(ops, n)
                    return jax.tree.map(lambda v, z: jnp.where(pred.reshape((n,) + (1,) * (v.ndim - 1)), v, z),
                                        full, blank)
                idx = jnp.nonzero(pred, size=k, fill_value=n)[0]  # the rows that need fn; n pads
                safe = jnp.minimum(idx, n - 1)
                sub = jax.tree.map(lambda f, leaf: leaf[safe] if f else leaf, flags, ops)
                vals = run_on(sub, k)
                return jax.tree.map(lambda z, v: z.at[idx].set(v, mode="drop"), blank, vals)

            return branch

        tiers = row_tiers(n)
        count = jnp.sum(pred.astype(jnp.int32))
        # branch 0: no row needs fn; branch i: count <= tiers[i - 1]
        index = jnp.sum(count > jnp.asarray((0,) + tiers[:-1], jnp.int32))
        branches = [lambda pred, *ops: blank] + [gathered(k) for k in tiers]
        return jax.lax.switch(index, branches, pred, *ops)

    @rows.def_vmap
    def rows_batched(axis_size, in_batched, pred, *ops):
        # an outer vmap: (B, R) rows become B * R rows of one call
        n = pred.shape[-1]
        pred = jnp.broadcast_to(pred, (axis_size, n)).reshape(-1)

        def flatten(f, b, leaf):
            if not (f or b):
                return leaf
            if not b:
                leaf = jnp.broadcast_to(leaf, (axis_size,) + leaf.shape)
            elif not f:
                leaf = jnp.broadcast_to(leaf[:, None], (axis_size, n) + leaf.shape[1:])
            return leaf.reshape((-1,) + leaf.shape[2:])

        new_ops = jax.tree.map(flatten, flags, tuple(in_batched[1:]), ops)
        new_flags = jax.tree.map(lambda f, b: f or b, flags, tuple(in_batched[1:]))
        out = _on_rows(fn, shapes, new_flags)(pred, *new_ops)
        out = jax.tree.map(lambda v: v.reshape((axis_size, n) + v.shape[1:]), out)
        return out, jax.tree.map(lambda _: True, shapes)

    return rows
