"""fast_trig (issue 27 C): the phases' sin and cos from a float32 polynomial
instead of XLA's per-element libm calls; the physics within float32 rounding
of the default's."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import temporl_jax
from temporl_jax.physics import pulse as P


@pytest.mark.parametrize("lo, hi", [(-np.pi, np.pi), (0.0, 100.0), (-12867.0, 12867.0)])
def test_sincos_poly_is_within_1_5e_7_of_the_exact_values(lo, hi):
    x = np.linspace(lo, hi, 400_001).astype(np.float32)
    s, c = jax.jit(P._sincos_poly)(x)
    exact = x.astype(np.float64)
    assert np.max(np.abs(np.asarray(s, np.float64) - np.sin(exact))) < 1.5e-7
    assert np.max(np.abs(np.asarray(c, np.float64) - np.cos(exact))) < 1.5e-7


def test_fast_trig_physics_matches_the_default_and_calls_no_trig():
    _, p = temporl_jax.make("TempoRL-MDP2")
    fast_env, fp = temporl_jax.make("TempoRL-MDP2", fast_trig=True)
    assert fp.model.fast_trig and not p.model.fast_trig and fast_env.fast_trig
    s = jax.random.uniform(jax.random.key(0), (64, 3))
    lasers = P.LaserParams(b_integral=jnp.linspace(0.0, 3.5, 64), compressor_gdd_ps2=jnp.linspace(-287, -247, 64),
                           compressor_tod_ps3=jnp.full(64, 2.384), compressor_fod_ps4=jnp.full(64, -0.0954893))

    def metrics(params):
        return jax.jit(jax.vmap(lambda x, lp: P.pulse_metrics(params.model, lp, fast_env.control_ps(x, params))))(
            s, lasers)

    ref, fast = metrics(p), metrics(fp)
    for name in ("fwhm_ps", "x", "l1"):
        a, b = np.asarray(getattr(fast, name)), np.asarray(getattr(ref, name))
        np.testing.assert_allclose(a, b, rtol=2e-5, err_msg=name)  # float32 rounding: ~1e-6 relative seen
    jaxpr = str(jax.make_jaxpr(lambda x: P.pulse_metrics(fp.model, fp.laser, x))(jnp.zeros(3)))
    assert " cos" not in jaxpr and " sin" not in jaxpr


def test_fast_trig_is_a_checked_constructor_keyword():
    with pytest.raises(ValueError, match="fast_trig must be true or false"):
        temporl_jax.check_make_args("TempoRL-MDP1", fast_trig=1)
    temporl_jax.check_make_args("TempoRL-MDP1-Measured", fast_trig=True)
