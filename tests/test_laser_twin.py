"""The twin's default-off physics (issue 36.2): beta5, the spectrum's shape, SHG-FROG's time direction."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax.physics import frog

from temporl_jax.laser import frog_compare as FC

from temporl_jax.physics import pulse as P

from temporl_jax.laser import twin as T
from temporl_jax.physics.spectra import default_spectrum


@pytest.fixture(scope="module")
def small():
    spec = default_spectrum(n=1000)
    return P.build_pulse_model(spec, m=7000)


CONTROL = jnp.asarray([267.9, -2.1, 0.11], jnp.float32)


def test_beta5_zero_is_bit_identical_and_nonzero_changes_the_pulse(small):
    laser = P.LaserParams()
    old = P.temporal_profile(small, laser, CONTROL)
    five = P.temporal_profile(small, laser, jnp.concatenate([CONTROL, jnp.zeros(1)]))
    assert np.array_equal(np.asarray(old), np.asarray(five))
    m_old = P.pulse_metrics(small, laser, CONTROL)
    m_five = P.pulse_metrics(small, laser, jnp.concatenate([CONTROL, jnp.zeros(1)]))
    assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(jax.tree.leaves(m_old),
                                                                          jax.tree.leaves(m_five)))
    changed = P.temporal_profile(small, laser, jnp.concatenate([CONTROL, jnp.ones(1) * 2.0]))
    assert float(jnp.max(jnp.abs(changed - old))) > 1e-3
    with pytest.raises(ValueError, match="3 .* or 4"):
        P.compressed_spectrum(small, laser, jnp.zeros(5))


def test_default_twin_is_the_paper_laser_bit_for_bit(small):
    twin = T.TwinParams()
    a = T.twin_profile(small, twin, CONTROL)
    b = P.temporal_profile(small, P.LaserParams(), CONTROL)
    assert np.array_equal(np.asarray(a), np.asarray(b))
    # beta5 in the device's setting is ignored unless fifth_order is on
    c = T.twin_profile(small, twin, jnp.concatenate([CONTROL, jnp.ones(1)]))
    assert np.array_equal(np.asarray(a), np.asarray(c))
    d = T.twin_profile(small, twin.replace(fifth_order=True), jnp.concatenate([CONTROL, jnp.ones(1)]))
    assert not np.array_equal(np.asarray(a), np.asarray(d))


def test_stretcher_shift_is_the_phase_expanded_about_another_centre():
    beta = jnp.asarray([270.0, -3.0, 2.0, -0.5], jnp.float64 if jax.config.x64_enabled else jnp.float32)
    twin = T.TwinParams(stretcher_shift_thz=0.05, fifth_order=True)
    eff = T.effective_stretcher(beta, twin)
    w = np.linspace(-3, 3, 7)
    ws = 2 * np.pi * 0.05
    b = np.asarray(beta, np.float64)
    want = sum(b[k] * (w - ws) ** (k + 2) / np.prod(range(1, k + 3)) for k in range(4))
    got = sum(float(eff[k]) * w ** (k + 2) / np.prod(range(1, k + 3)) for k in range(4))
    # equal up to the constant and linear terms (invisible): compare second differences
    np.testing.assert_allclose(np.diff(got, 2), np.diff(want, 2), rtol=1e-4)


def test_time_reversed_conjugate_gives_the_same_frog_trace():
    rng = np.random.default_rng(0)
    t = np.arange(64) - 31.5
    e = np.exp(-(t / 9) ** 2 + 1j * (0.02 * t**2 + 0.002 * t**3)) * (1 + 0.1 * rng.normal(size=64))
    a = frog.shg_frog_trace(jnp.asarray(e, jnp.complex64))
    b = frog.shg_frog_trace(jnp.asarray(FC.time_reversed_field(e), jnp.complex64))
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=2e-6)


def test_comparison_is_invariant_under_time_reversal_and_names_the_branch(small):
    t = np.asarray(small.time_ps, np.float64)
    prof = np.asarray(P.temporal_profile(small, P.LaserParams(), CONTROL), np.float64)  # asymmetric (TOD)
    tm = (np.arange(128) - 64) * 0.273
    meas = np.interp(tm + t[np.argmax(prof)] + 0.3, t, prof)
    direct = FC.compare_profiles(tm, meas, t, prof)
    rev = FC.compare_profiles(tm, meas, -t[::-1], prof[::-1])  # the model time-reversed
    assert direct["branch"] == "direct" and rev["branch"] == "reversed"
    assert direct["l1"] == pytest.approx(rev["l1"], abs=1e-9) and direct["l1"] < 0.02
    assert direct["l1_reversed"] > 5 * direct["l1"]
    assert rev["fwhm_ps"] == pytest.approx(direct["fwhm_ps"], rel=1e-9)
    # and the measurement reversed instead
    mrev = FC.compare_profiles(-tm[::-1], meas[::-1], t, prof)
    assert mrev["branch"] == "reversed" and mrev["l1"] < 0.02


def test_metrics_on_known_profiles():
    t = np.linspace(-10, 10, 2001)
    g = np.exp(-4 * np.log(2) * (t / 2.0) ** 2)
    assert FC.fwhm_linear(t, g) == pytest.approx(2.0, rel=1e-4)
    wide = np.exp(-4 * np.log(2) * (t / 4.0) ** 2)
    assert FC.x_ratio(wide, g) == pytest.approx(0.5, rel=1e-6)
    l1, shift = FC.aligned_l1(t, g, t + 1.0, g)
    assert l1 < 1e-6 and shift == pytest.approx(1.0, abs=0.011)
    assert FC.aligned_l1(t, g, t, wide)[0] > 0.3
