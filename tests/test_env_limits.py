"""Values finite in float64 that the float32 model cannot take (issue 28
items 3, 4): refused with the unit and the bound, and every accepted value
gives finite physics."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import temporl_jax
from temporl_jax.physics import constants as K
from temporl_jax.envs import make_params

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@pytest.mark.parametrize("env_id, kw, msg", [
    ("TempoRL-MDP2", {"b_integral": 1e39}, r"b_integral must be in \[0, 100\] rad"),
    ("TempoRL-MDP2", {"b_integral_range": (0, 1e39)}, r"b_integral_range: b_integral must be in \[0, 100\] rad"),
    ("TempoRL-MDP2", {"compressor_gdd_range_ps2": (-3e38, 3e38)},
     r"compressor_gdd_range_ps2: compressor_gdd_ps2 must be in \[-1319, 1319\] ps\^2"),
    ("TempoRL-MDP1", {"reward_coefficients": (1e39, 1)}, r"reward_coefficients must be two numbers in \[-1e\+06, 1e\+06\]"),
    ("TempoRL-MDP2", {"max_steps_in_episode": 2**31}, r"max_steps_in_episode must be a positive integer <= 2147483647"),
    ("TempoRL-MDP1", {"l1_max": 1e-40}, r"l1_max must be in \[0.001, "),
    ("TempoRL-MDP2", {"termination_penalty": 1e39}, r"termination_penalty must be in \[-1e\+06, 1e\+06\]"),
    ("TempoRL-MDP2", {"compressor_fod_ps4": -200.0}, r"compressor_fod_ps4 must be in \[-104.3, 104.3\] ps\^4"),
    ("TempoRL-MDP2", {"init_variance": 1e39}, r"init_variance must be <= 3.403e\+38"),
])
def test_values_the_float32_model_cannot_take_are_refused(env_id, kw, msg):
    # all of these were accepted and gave NaN physics, an infinite reward or
    # (2**31 steps) an OverflowError at the first step
    with pytest.raises(ValueError, match=msg):
        temporl_jax.check_make_args(env_id, **kw)


def test_ood_params_refuses_a_variance_over_float32():
    from temporl_jax.envs import LaserEnvParams, ood_params

    with pytest.raises(ValueError, match="over float32's largest number"):
        ood_params(LaserEnvParams(), 1e40)  # 0.1 x 1e40: inf in float32


@pytest.fixture(scope="module")
def envs():
    env2, p = temporl_jax.make("TempoRL-MDP2")
    env1, _ = temporl_jax.make("TempoRL-MDP1")
    return {1: env1, 2: env2}, p


def _physics(env):
    """Reset and one step from each of three actions, batched: every array out."""
    def run(params):
        keys = jax.random.split(jax.random.key(0), 3)
        obs0, s = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
        a = jnp.array([[-1.0, -1.0, -1.0], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
        obs, _, r, _, _, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, s, a, params)
        return obs0, obs, r, {k: v for k, v in info.items() if k in ("fwhm_ps", "x", "l1", "peak_intensity")}
    return jax.jit(run)


def _assert_finite(outs, what):
    for leaf in jax.tree.leaves(outs):
        assert np.all(np.isfinite(np.asarray(leaf))), f"non-finite physics for {what}: {leaf}"


EDGES = {
    "b_integral": [0.0, K.B_INTEGRAL_MAX_RAD],
    "compressor_gdd_ps2": [-K.COMPRESSOR_MAX_PS[0], K.COMPRESSOR_MAX_PS[0]],
    "compressor_tod_ps3": [-K.COMPRESSOR_MAX_PS[1], K.COMPRESSOR_MAX_PS[1]],
    "compressor_fod_ps4": [-K.COMPRESSOR_MAX_PS[2], K.COMPRESSOR_MAX_PS[2]],
    "reward_coefficients": [(K.REWARD_SCALE_MAX, K.REWARD_SCALE_MAX), (-K.REWARD_SCALE_MAX, -K.REWARD_SCALE_MAX)],
    "l1_max": [K.L1_MAX_MIN],
    "termination_penalty": [K.REWARD_SCALE_MAX, -K.REWARD_SCALE_MAX],
    "init_variance": [K.FLOAT32_MAX, 1e-300],
    "fwhm_max_ps": [K.FLOAT32_MAX, 1e-300],
    "action_fraction": [1.0, 1e-300],
}


def test_values_at_the_bounds_give_finite_physics(envs):
    env, p = envs
    runs = {mdp: _physics(e) for mdp, e in env.items()}
    for name, values in EDGES.items():
        for v in values:
            params = make_params(p, **{name: v})
            for mdp, run in runs.items():
                _assert_finite(run(params), f"MDP-{mdp} {name}={v!r}")


def test_the_longest_episode_steps():
    env, p = temporl_jax.make("TempoRL-MDP2", max_steps_in_episode=2**31 - 1)
    _, s = env.reset(jax.random.key(0), p)
    s = s.replace(time=jnp.int32(2**31 - 2))
    *_, truncated, _ = env.step(jax.random.key(1), s, jnp.zeros(3), p)
    assert bool(truncated)


# every kind of number: ordinary, huge, tiny, negative, non-finite
numbers = st.one_of(
    st.floats(-1e3, 1e3),
    st.floats(1e6, 1e308).flatmap(lambda x: st.sampled_from([x, -x])),
    st.floats(1e-300, 1e-6).flatmap(lambda x: st.sampled_from([x, -x])),
    st.sampled_from([0.0, -0.0, math.nan, math.inf, -math.inf, 3e38, 3.5e38, 1e39]),
)
FIELDS = ["b_integral", "compressor_gdd_ps2", "compressor_tod_ps3", "compressor_fod_ps4", "c1", "c2", "l1_max",
          "fwhm_max_ps", "termination_penalty", "init_variance", "action_fraction"]
RANGES = ["b_integral_range", "compressor_gdd_range_ps2", "compressor_tod_range_ps3", "compressor_fod_range_ps4"]


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_every_value_is_a_clear_error_or_finite_physics(envs, data):
    env, p = envs
    kind = data.draw(st.sampled_from(["field", "range", "coefficients"]))
    if kind == "field":
        name = data.draw(st.sampled_from(FIELDS))
        kw = {name: data.draw(numbers)}
    elif kind == "range":
        name = data.draw(st.sampled_from(RANGES))
        kw = {name: tuple(sorted([data.draw(numbers), data.draw(numbers)], key=lambda v: (math.isnan(v), v)))}
    else:
        name = "reward_coefficients"
        kw = {name: (data.draw(numbers), data.draw(numbers))}
    try:
        temporl_jax.check_make_args("TempoRL-MDP2", **kw)
    except ValueError as e:
        assert name in str(e), str(e)  # a clear error names what was given
        return
    params = make_params(p, **kw)  # what make() builds its params with
    runs = _runs(env)
    for mdp, run in runs.items():
        _assert_finite(run(params), f"MDP-{mdp} {kw}")


_RUNS = {}


def _runs(env):
    if not _RUNS:
        _RUNS.update({mdp: _physics(e) for mdp, e in env.items()})
    return _RUNS
