"""Invariants of the pulse physics over the whole control cube (no golden data)."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax.physics import constants as K
from temporl_jax.physics import pulse as P
from temporl_jax.physics.spectra import default_spectrum


@pytest.fixture(scope="module")
def model():
    return P.build_pulse_model(default_spectrum())


def _grid_states(n=5):
    g = np.linspace(0, 1, n)
    return np.array(list(itertools.product(g, g, g)), np.float32)


def _metrics(model, states, laser=P.LaserParams()):
    ctrl = jax.vmap(lambda s: P.denormalise(s, K.BOUNDS_LOW_PS, K.BOUNDS_HIGH_PS))(jnp.asarray(states))
    return jax.jit(jax.vmap(lambda c: P.pulse_metrics(model, laser, c)))(ctrl)


def test_metrics_finite_over_cube_and_ood_corners(model):
    # the whole cube on a 5^3 grid, plus states far outside it (OOD draws clip
    # to the cube, but the physics itself must stay finite beyond it)
    states = np.concatenate([_grid_states(5), np.array([[-1, -1, -1], [2, 2, 2], [2, -1, 0.5]], np.float32)])
    met = _metrics(model, states)
    for name in ("fwhm_ps", "x", "l1", "peak_intensity"):
        v = np.asarray(getattr(met, name))
        assert np.all(np.isfinite(v)), name
    assert np.all(np.asarray(met.x) > 0) and np.all(np.asarray(met.x) <= 1 + 1e-5)
    assert np.all(np.asarray(met.fwhm_ps) > 0)


def test_b0_bounds_and_exact_cancellation_at_centre(model):
    laser = P.LaserParams(b_integral=0.0)
    met = _metrics(model, _grid_states(4), laser)
    # without SPM no phase can beat the transform limit
    assert np.all(np.asarray(met.x) <= 1 + 1e-5)
    assert np.all(np.asarray(met.fwhm_ps) >= float(model.tl_fwhm_ps) - 1e-4)
    # at the cube centre the stretcher cancels the compressor exactly
    centre = _metrics(model, np.array([[0.5, 0.5, 0.5]], np.float32), laser)
    assert float(centre.x[0]) == pytest.approx(1.0, abs=1e-5)
    assert float(centre.l1[0]) == pytest.approx(0.0, abs=5e-3)
    assert float(centre.fwhm_ps[0]) == pytest.approx(float(model.tl_fwhm_ps), rel=1e-5)


def test_b0_centre_cancellation_x64():
    with jax.enable_x64(True):
        model = P.build_pulse_model(default_spectrum())
        met = _metrics(model, np.array([[0.5, 0.5, 0.5]], np.float32), P.LaserParams(b_integral=0.0))
        assert float(met.x[0]) == pytest.approx(1.0, abs=1e-9)
        assert float(met.l1[0]) == pytest.approx(0.0, abs=1e-6)


def test_l1_of_tl_to_itself_is_zero(model):
    assert float(P.l1_loss(model, model.target)) == 0.0
    met = P.profile_metrics(model, model.target)
    assert float(met.l1) == 0.0 and float(met.x) == pytest.approx(1.0, rel=1e-6)
    # and any shift of the target is undone by the peak-on-peak roll
    assert float(P.l1_loss(model, jnp.roll(model.target, 1234))) == pytest.approx(0.0, abs=1e-6)


def test_l1_is_symmetric_peak_aligned_distance(model):
    prof = P.temporal_profile(model, P.LaserParams(), jnp.asarray([250.0, 20.0, 0.1]))
    l1 = float(P.l1_loss(model, prof))
    ref = np.sum(np.abs(np.roll(np.asarray(prof), int(np.argmax(model.target)) - int(np.argmax(prof))) - np.asarray(model.target)))
    assert l1 == pytest.approx(ref, rel=1e-5)


def test_fwhm_of_a_gaussian(model):
    t = np.asarray(model.time_ps)
    for width in (1.5, 7.3, 40.0):
        sigma = width / (2 * np.sqrt(2 * np.log(2)))
        prof = jnp.asarray(np.exp(-0.5 * ((t - 3.1) / sigma) ** 2), jnp.float32)
        # both crossings are on the positive side for a narrow pulse at +3.1 ps:
        # parity uses |t1| + |t2|, so compare with the correct definition
        correct = P.build_pulse_model(default_spectrum(), parity=False)
        tc = np.asarray(correct.time_ps)
        prof_c = jnp.asarray(np.exp(-0.5 * ((tc - 3.1) / sigma) ** 2), jnp.float32)
        # local cubic on 73 fs samples: 2.4e-4 at 1.5 ps (20 samples per FWHM)
        assert float(P.fwhm_ps(correct, prof_c)) == pytest.approx(width, rel=4e-4)
        if width > 6.2:  # crossings straddle 0: both definitions agree
            assert float(P.fwhm_ps(model, prof)) == pytest.approx(width, rel=2e-4)


def test_parity_fwhm_quirk_when_both_crossings_on_one_side():
    spec = default_spectrum()
    par, cor = P.build_pulse_model(spec), P.build_pulse_model(spec, parity=False)
    t = np.asarray(par.time_ps)
    prof = jnp.asarray(np.exp(-0.5 * ((t - 10.0) / 1.0) ** 2), jnp.float32)
    fw_par, fw_cor = float(P.fwhm_ps(par, prof)), float(P.fwhm_ps(cor, prof))
    assert fw_cor == pytest.approx(2.3548, rel=1e-3)
    assert fw_par == pytest.approx(20.0, rel=1e-3)  # |t1| + |t2| = 2 * 10 ps


def test_vmap_equals_loop_and_jit_equals_eager(model):
    states = _grid_states(2)
    ctrl = jax.vmap(lambda s: P.denormalise(s, K.BOUNDS_LOW_PS, K.BOUNDS_HIGH_PS))(jnp.asarray(states))
    f = lambda c: P.pulse_metrics(model, P.LaserParams(), c)
    batched = jax.jit(jax.vmap(f))(ctrl)
    for i in range(len(states)):
        eager = f(ctrl[i])
        jitted = jax.jit(f)(ctrl[i])
        for name in ("fwhm_ps", "x", "l1"):
            a = float(getattr(eager, name))
            b = float(getattr(jitted, name))
            c = float(getattr(batched, name)[i])
            assert b == pytest.approx(a, rel=1e-5, abs=1e-5), name
            assert c == pytest.approx(a, rel=1e-5, abs=1e-5), name


def test_laser_params_batch_without_recompiling(model):
    ctrl = jnp.asarray([267.422, -2.384, 0.0954893])
    f = jax.jit(jax.vmap(lambda b: P.pulse_metrics(model, P.LaserParams(b_integral=b), ctrl).x))
    xs = np.asarray(f(jnp.asarray([0.0, 1.0, 2.0, 4.0])))
    assert xs[0] == pytest.approx(1.0, abs=1e-5)
    assert np.all(np.diff(xs) < 0)  # more SPM, a worse pulse at the pure-compressor setting


def test_gradients_finite(model):
    def x_of(state):
        return P.pulse_metrics(model, P.LaserParams(), P.denormalise(state, K.BOUNDS_LOW_PS, K.BOUNDS_HIGH_PS)).x

    for s in ([0.5, 0.5, 0.5], [0.2, 0.7, 0.9]):
        g = jax.grad(x_of)(jnp.asarray(s))
        assert np.all(np.isfinite(np.asarray(g))) and np.any(np.asarray(g) != 0)
    # FWHM is differentiable through the sub-sample crossing interpolation
    gf = jax.grad(lambda s: P.pulse_metrics(model, P.LaserParams(), P.denormalise(s, K.BOUNDS_LOW_PS, K.BOUNDS_HIGH_PS)).fwhm_ps)(jnp.asarray([0.3, 0.5, 0.5]))
    assert np.all(np.isfinite(np.asarray(gf)))
    # finite-difference check of dx/dGDD
    s = jnp.asarray([0.45, 0.5, 0.5])
    h = 1e-3
    fd = (x_of(s.at[0].add(h)) - x_of(s.at[0].add(-h))) / (2 * h)
    assert float(jax.grad(x_of)(s)[0]) == pytest.approx(float(fd), rel=2e-2, abs=1e-3)


def test_normalisation_round_trip():
    s = jnp.asarray([0.1, 0.5, 0.9])
    c = P.denormalise(s, K.BOUNDS_LOW_PS, K.BOUNDS_HIGH_PS)
    np.testing.assert_allclose(np.asarray(P.normalise(c, K.BOUNDS_LOW_PS, K.BOUNDS_HIGH_PS)), np.asarray(s), atol=1e-6)
    centre = P.denormalise(jnp.full(3, 0.5), K.BOUNDS_LOW_PS, K.BOUNDS_HIGH_PS)
    np.testing.assert_allclose(np.asarray(centre), -np.asarray(K.COMPRESSOR_PS), rtol=1e-5)  # float32 cancellation in TOD


def test_dispersion_round_trip_float32():
    psi = jnp.asarray([[267.4, -2.4, 0.095], [235.2, 95.6, 0.048]])
    d = jax.vmap(lambda p: P.to_dispersion(p, 290.8476772))(psi)
    back = jax.vmap(lambda x: P.from_dispersion(x, 290.8476772))(d)
    np.testing.assert_allclose(np.asarray(back), np.asarray(psi), rtol=1e-4, atol=1e-5)


def test_zero_padded_fallback_matches_twiddle_path():
    """M not a multiple of N takes the plain padded-FFT path: same physics."""
    spec = default_spectrum()
    a = P.build_pulse_model(spec)
    b = P.build_pulse_model(spec, m=K.M_TIME + 2)  # 35002: not a multiple of 5000
    assert a.r == 7 and b.r == 1
    ctrl = jnp.asarray([260.0, 10.0, 0.1])
    ma, mb = P.pulse_metrics(a, P.LaserParams(), ctrl), P.pulse_metrics(b, P.LaserParams(), ctrl)
    assert float(ma.x) == pytest.approx(float(mb.x), rel=2e-3)
    assert float(ma.fwhm_ps) == pytest.approx(float(mb.fwhm_ps), rel=2e-3)


def test_padded_layout_matches_twiddle_layout():
    spec = default_spectrum()
    a, b = P.build_pulse_model(spec), P.build_pulse_model(spec, layout="padded")
    assert a.r == 7 and b.r == 1
    ctrl = jnp.asarray([255.0, -30.0, 0.12])
    pa, pb = P.temporal_profile(a, P.LaserParams(), ctrl), P.temporal_profile(b, P.LaserParams(), ctrl)
    np.testing.assert_allclose(np.asarray(pa), np.asarray(pb), atol=2e-5)
    ma, mb = P.pulse_metrics(a, P.LaserParams(), ctrl), P.pulse_metrics(b, P.LaserParams(), ctrl)
    for name in ("fwhm_ps", "x", "l1"):
        assert float(getattr(ma, name)) == pytest.approx(float(getattr(mb, name)), rel=1e-4), name
    with pytest.raises(ValueError, match="layout must be"):
        P.build_pulse_model(spec, layout="fancy")
