"""On-device uniform replay buffer: a ring buffer held as a pytree.

The whole buffer lives in the training state, so collection, insertion and
sampling all happen inside the jitted ``lax.scan`` with no host round trip.
Capacity is static (it fixes array shapes); the insertion pointer and the
fill level are traced scalars, so ``vmap`` over seeds gives each seed its own
buffer.

Sampling draws ``randint(0, size)`` indices with replacement, like SB3's
``ReplayBuffer.sample``: O(batch) per draw, unlike ``choice(replace=False,
p=mask)`` which is O(capacity).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct


class Transition(NamedTuple):
    """One environment transition as the critic target needs it.

    ``next_obs`` is the TRUE next observation: at an auto-reset it is
    ``info["final_observation"]``, not the reset observation the env returns,
    so the target can bootstrap through a time limit. ``terminated`` is the
    failure flag only (a truncation is not a terminal state).
    """

    obs: jax.Array  # (obs_dim,) float32
    action: jax.Array  # (act_dim,) float32
    reward: jax.Array  # () float32
    next_obs: jax.Array  # (obs_dim,) float32
    terminated: jax.Array  # () float32 (0.0 / 1.0, used as a mask)


@struct.dataclass
class ReplayBuffer:
    data: Transition  # every leaf has a leading (capacity,) axis
    ptr: jax.Array  # () int32: next row to write
    size: jax.Array  # () int32: rows filled so far, <= capacity

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]


def init(capacity: int, example_transition) -> ReplayBuffer:
    """An empty buffer of ``capacity`` rows shaped like ``example_transition``.

    ``example_transition`` is a single (unbatched) transition pytree; only its
    shapes and dtypes are used.
    """
    if not isinstance(capacity, int) or isinstance(capacity, bool) or capacity <= 0:
        raise ValueError(f"capacity must be a positive int, got {capacity!r}")
    data = jax.tree.map(
        lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype),
        example_transition,
    )
    zero = jnp.zeros((), jnp.int32)
    return ReplayBuffer(data=data, ptr=zero, size=zero)


def add_batch(buffer: ReplayBuffer, transitions) -> ReplayBuffer:
    """Insert a batch of ``n`` transitions (leading axis n, e.g. num_envs).

    Rows ``ptr, ptr+1, ..., ptr+n-1`` modulo capacity are overwritten (the
    oldest data goes first once full). ``n`` must not exceed capacity, or the
    batch would overwrite itself.
    """
    capacity = buffer.capacity
    n = jax.tree.leaves(transitions)[0].shape[0]
    if n > capacity:
        raise ValueError(f"batch of {n} transitions does not fit a buffer of capacity {capacity}")
    idx = (buffer.ptr + jnp.arange(n, dtype=jnp.int32)) % capacity
    # Indices are distinct and in bounds, which lets XLA scatter in place
    # inside the scan carry instead of copying the whole buffer.
    data = jax.tree.map(
        lambda d, x: d.at[idx].set(
            x.astype(d.dtype), unique_indices=True, indices_are_sorted=False, mode="promise_in_bounds"
        ),
        buffer.data,
        transitions,
    )
    return buffer.replace(
        data=data,
        ptr=(buffer.ptr + n) % capacity,
        size=jnp.minimum(buffer.size + n, capacity),
    )


def sample(buffer: ReplayBuffer, key, batch_size: int):
    """``batch_size`` transitions drawn uniformly with replacement from the
    filled rows. The buffer must hold at least one transition (the agents
    only sample after ``learning_starts``; an empty buffer returns row 0)."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: jnp.take(d, idx, axis=0, mode="clip"), buffer.data)
