"""measure_at_reset without a second pulse per step (issue 27 B): the new
episode's first measurement is taken only in the rows whose episode ended
(envs.rows.cond_rows), and equals a fresh reset's."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import temporl_jax
from temporl_jax.envs.rows import cond_rows, row_tiers


def _toy(x, p):
    return {"a": jnp.sin(x * p["s"]) + p["t"], "b": jnp.sum(x) * 2.0}


def _where(pred, value):
    return jax.tree.map(lambda v: np.where(np.asarray(pred).reshape(pred.shape + (1,) * (v.ndim - pred.ndim)),
                                           np.asarray(v), 0), value)


def _assert_tree_equal(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_row_tiers():
    assert row_tiers(64) == (4, 16, 64) and row_tiers(1) == (1,) and row_tiers(6) == (1, 2, 6)


# 0 rows, and the edges of each tier of 64 rows (4, 16, 64)
@pytest.mark.parametrize("count", [0, 1, 4, 5, 16, 17, 63, 64])
def test_cond_rows_under_vmap_is_fn_where_pred(count):
    n = 64
    x = jax.random.normal(jax.random.key(0), (n, 3))
    p = {"s": jnp.float32(1.5), "t": jnp.arange(3.0)}
    pred = jnp.zeros(n, bool).at[jax.random.permutation(jax.random.key(count), n)[:count]].set(True)
    got = jax.jit(jax.vmap(lambda q, xx: cond_rows(q, _toy, xx, p)))(pred, x)
    _assert_tree_equal(got, _where(pred, jax.vmap(_toy, in_axes=(0, None))(x, p)))


def test_cond_rows_nested_vmap_and_unbatched():
    n = 16
    x = jax.random.normal(jax.random.key(1), (n, 3))
    t = jnp.arange(3.0)
    scales = jnp.array([1.0, 2.0, 3.0])  # batched on the outer axis only
    pred = jax.random.bernoulli(jax.random.key(2), 0.2, (3, n))
    inner = lambda q, s: jax.vmap(lambda qq, xx: cond_rows(qq, _toy, xx, {"s": s, "t": t}))(q, x)
    got = jax.jit(jax.vmap(inner))(pred, scales)
    want = jax.vmap(lambda s: jax.vmap(_toy, in_axes=(0, None))(x, {"s": s, "t": t}))(scales)
    _assert_tree_equal(got, _where(pred, want))
    p = {"s": jnp.float32(1.5), "t": t}
    _assert_tree_equal(cond_rows(jnp.bool_(True), _toy, x[0], p), _toy(x[0], p))
    _assert_tree_equal(cond_rows(jnp.bool_(False), _toy, x[0], p), _where(jnp.bool_(False), _toy(x[0], p)))


def _sub_jaxprs(params):
    for v in params.values():
        for item in v if isinstance(v, (tuple, list)) else (v,):
            if hasattr(item, "eqns"):
                yield item
            elif hasattr(getattr(item, "jaxpr", None), "eqns"):  # a closed jaxpr
                yield item.jaxpr


def _ffts(jaxpr, top_only):
    """FFTs in a jaxpr; ``top_only``: not counting those inside conditionals."""
    n = 0
    for eqn in jaxpr.eqns:
        n += eqn.primitive.name == "fft"
        if not (top_only and eqn.primitive.name == "cond"):
            n += sum(_ffts(sub, top_only) for sub in _sub_jaxprs(eqn.params))
    return n


@pytest.mark.parametrize("obs", ["measured", "frog"])
def test_the_reset_pulse_runs_only_inside_a_conditional(obs):
    # today's gymnax select evaluated the reset's pulse on every row: twice the
    # step's FFTs outside any conditional
    plain, p = temporl_jax.make("TempoRL-MDP2", observation=obs)
    measuring, _ = temporl_jax.make("TempoRL-MDP2", observation=obs, measure_at_reset=True)
    keys = jax.random.split(jax.random.key(0), 8)
    counts = []
    for env in (plain, measuring):
        _, s = jax.vmap(env.reset, in_axes=(0, None))(keys, p)
        jaxpr = jax.make_jaxpr(jax.vmap(env.step, in_axes=(0, 0, 0, None)))(keys, s, jnp.zeros((8, 3)), p).jaxpr
        counts.append((_ffts(jaxpr, top_only=True), _ffts(jaxpr, top_only=False)))
    (plain_top, plain_all), (top, every) = counts
    assert plain_top == plain_all > 0  # the step's own pulse
    assert top == plain_top and every > top  # the reset's pulse only in the conditional's branches


def _reset_keys(keys):
    return jax.vmap(lambda k: jax.random.split(k)[1])(keys)


@pytest.mark.parametrize("obs, atol", [("measured", 1e-5), pytest.param("frog", 1e-5, marks=pytest.mark.slow)])  # frog: ~1 min; its reset path is the same cond_rows
def test_step_readings_equal_fresh_resets_for_every_count(obs, atol):
    # Each row's first observation is that of reset_env on the row's reset
    # key, up to float32 rounding (the reading is compiled in another program:
    # a few ulp; seen <= 4.2e-7 here), and the rows that go on are untouched.
    env, p = temporl_jax.make("TempoRL-MDP2", observation=obs, measure_at_reset=True, full_info=False)
    n = 64
    keys = jax.random.split(jax.random.key(5), n)
    _, s = jax.vmap(env.reset, in_axes=(0, None))(keys, p)
    skeys = jax.random.split(jax.random.key(6), n)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    fresh_obs, fresh = jax.jit(jax.vmap(env.reset_env, in_axes=(0, None)))(_reset_keys(skeys), p)
    s = s.replace(state=jnp.full((n, 3), 0.5, jnp.float32))  # near the optimum: a zero action ends nothing
    for count in (0, 3, 10, 40, 64):  # rows at the time limit: every branch of cond_rows (0, 4, 16, 64 rows)
        done = np.arange(n) < count
        s_t = s.replace(time=jnp.where(done, p.max_steps_in_episode - 1, 0).astype(jnp.int32))
        obs_t, s_next, _, term, trunc, info = step(skeys, s_t, jnp.zeros((n, 3)), p)
        assert np.array_equal(np.asarray(term | trunc), done)
        np.testing.assert_allclose(np.asarray(obs_t)[done], np.asarray(fresh_obs)[done], rtol=0, atol=atol)
        np.testing.assert_array_equal(np.asarray(obs_t)[~done], np.asarray(info["final_observation"])[~done])
        # s0 itself, from the same key in another program: within an ulp (XLA may fuse mean + std * z)
        np.testing.assert_allclose(np.asarray(s_next.state)[done], np.asarray(fresh.state)[done], rtol=0, atol=6e-8)


@pytest.mark.slow  # an eager pulse step, ~1-2 min; every reset count is checked in the fast tier above
def test_scanned_episodes_reset_to_their_fresh_reading_jit_equals_eager():
    env, p = temporl_jax.make("TempoRL-MDP2-Measured", measure_at_reset=True, full_info=False,
                              b_integral_range=(1.0, 3.5))
    n, steps = 8, 60  # every row truncates at step 50, some terminate before
    keys = jax.random.split(jax.random.key(9), n)
    _, s = jax.vmap(env.reset, in_axes=(0, None))(keys, p)

    def body(state, k):
        ka, ks = jax.random.split(k)
        a = jax.random.uniform(ka, (n, 3), minval=-1, maxval=1)
        skeys = jax.random.split(ks, n)
        obs, state, r, term, trunc, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(skeys, state, a, p)
        return state, (obs, term | trunc, skeys)

    _, (obs, ended, skeys) = jax.jit(lambda st: jax.lax.scan(body, st, jax.random.split(jax.random.key(1), steps)))(s)
    ended = np.asarray(ended)
    assert ended.sum() >= n
    t, i = np.nonzero(ended)
    fresh_obs, _ = jax.vmap(env.reset_env, in_axes=(0, None))(_reset_keys(skeys[t, i]), p)
    # float32 rounding of a pulse compiled in another program: <= 3.4e-6 relative seen in log(FWHM / FWHM_TL)
    np.testing.assert_allclose(np.asarray(obs)[t, i], np.asarray(fresh_obs), rtol=2e-5, atol=1e-6)
    # one env, eager against jitted, at a step that ends the episode
    s1 = jax.tree.map(lambda v: v[0], s).replace(time=jnp.int32(p.max_steps_in_episode - 1))
    args = (jax.random.key(3), s1, jnp.array([0.3, -0.2, 0.9]), p)
    jitted = env.step(*args)
    with jax.disable_jit():
        eager = env.step(*args)
    for a, b in zip(jax.tree.leaves(jitted), jax.tree.leaves(eager), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-5, atol=1e-6)  # FWHM 11.4 ps: 1.7e-6 rel. seen
    assert bool(jitted[4]) and float(jnp.max(jitted[0][3:])) > 0  # truncated, and the new history holds a reading
