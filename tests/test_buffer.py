"""Ring-buffer replay: placement, wrap-around, uniform sampling, vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax.agents import buffer as replay


def _example():
    z3 = jnp.zeros((3,), jnp.float32)
    z = jnp.zeros((), jnp.float32)
    return replay.Transition(obs=z3, action=z3, reward=z, next_obs=z3, terminated=z)


def _batch(values):
    """Transitions whose every field encodes the row value v (obs = v, ...)."""
    v = jnp.asarray(values, jnp.float32)
    col = lambda s: jnp.stack([v * s] * 3, axis=-1)
    return replay.Transition(obs=col(1.0), action=col(-1.0), reward=v, next_obs=col(2.0), terminated=v % 2)


def test_init_shapes():
    buf = replay.init(7, _example())
    assert buf.capacity == 7
    assert buf.data.obs.shape == (7, 3) and buf.data.reward.shape == (7,)
    assert buf.data.obs.dtype == jnp.float32
    assert int(buf.ptr) == 0 and int(buf.size) == 0


def test_add_batch_wraps_and_overwrites_oldest():
    buf = replay.init(5, _example())
    buf = replay.add_batch(buf, _batch([1, 2, 3]))
    assert int(buf.ptr) == 3 and int(buf.size) == 3
    np.testing.assert_array_equal(buf.data.reward, [1, 2, 3, 0, 0])
    buf = replay.add_batch(buf, _batch([4, 5, 6]))
    # rows 3, 4 then wrap to row 0 (the oldest transition, 1, is gone)
    assert int(buf.ptr) == 1 and int(buf.size) == 5
    np.testing.assert_array_equal(buf.data.reward, [6, 2, 3, 4, 5])
    np.testing.assert_array_equal(buf.data.obs[:, 0], [6, 2, 3, 4, 5])
    np.testing.assert_array_equal(buf.data.next_obs[:, 2], [12, 4, 6, 8, 10])
    np.testing.assert_array_equal(buf.data.terminated, [0, 0, 1, 0, 1])


def test_sample_only_filled_rows_and_uniform():
    buf = replay.init(100, _example())
    buf = replay.add_batch(buf, _batch([10, 20, 30, 40]))
    s = jax.jit(replay.sample, static_argnums=2)(buf, jax.random.key(0), 4000)
    vals, counts = np.unique(np.asarray(s.reward), return_counts=True)
    np.testing.assert_array_equal(vals, [10, 20, 30, 40])
    assert counts.min() > 850  # ~1000 each
    # fields stay aligned row by row
    np.testing.assert_array_equal(s.obs[:, 0], s.reward)
    np.testing.assert_array_equal(s.next_obs[:, 1], 2 * s.reward)


def test_jit_vmap_over_seeds_in_scan():
    """Per-seed buffers under vmap, filled inside lax.scan as the agents do."""
    buf = replay.init(8, _example())
    bufs = jax.tree.map(lambda x: jnp.stack([x, x]), buf)

    def fill(b, offset):
        def body(b, t):
            return replay.add_batch(b, _batch(offset + 3.0 * t + jnp.arange(3.0))), None

        b, _ = jax.lax.scan(body, b, jnp.arange(4.0))
        return b

    out = jax.jit(jax.vmap(fill))(bufs, jnp.array([0.0, 100.0]))
    np.testing.assert_array_equal(out.size, [8, 8])
    np.testing.assert_array_equal(out.ptr, [4, 4])  # 12 rows written into 8
    # rows 0..3 hold transitions 8..11, rows 4..7 transitions 4..7
    np.testing.assert_array_equal(out.data.reward[0], [8, 9, 10, 11, 4, 5, 6, 7])
    np.testing.assert_array_equal(out.data.reward[1], 100 + np.array([8, 9, 10, 11, 4, 5, 6, 7]))
    s = jax.vmap(replay.sample, in_axes=(0, 0, None))(out, jax.random.split(jax.random.key(1), 2), 64)
    assert s.obs.shape == (2, 64, 3)
    assert np.all(np.asarray(s.reward[1]) >= 100)


def test_invalid_arguments():
    with pytest.raises(ValueError, match="capacity"):
        replay.init(0, _example())
    with pytest.raises(ValueError, match="capacity"):
        replay.init(2.5, _example())
    with pytest.raises(ValueError, match="does not fit"):
        replay.add_batch(replay.init(2, _example()), _batch([1, 2, 3]))
