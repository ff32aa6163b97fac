"""temporl_jax.laser.sensors: the readings' noise and the FROG camera's faults (each off by default)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax.laser import sensors as S

TRACE = jnp.asarray(np.linspace(0.0, 1.0, 64, dtype=np.float32).reshape(8, 8))


def _draws(camera, n=4000, trace=TRACE):
    keys = jax.random.split(jax.random.key(0), n)
    return np.asarray(jax.vmap(lambda k: S.camera_reading(k, trace, camera))(keys), np.float64)


def test_a_camera_without_faults_reads_as_frog_noise_bit_for_bit():
    key = jax.random.key(3)
    np.testing.assert_array_equal(S.camera_reading(key, TRACE), S.frog_noise(key, TRACE))
    cam = S.Camera(peak_counts=500.0, background_counts=3.0)
    np.testing.assert_array_equal(S.camera_reading(key, TRACE, cam), S.frog_noise(key, TRACE, 500.0, 3.0))


def test_counting_noise_has_the_variance_the_twin_assumes_and_scalar_noise_its_relative_std():
    r = _draws(S.Camera(peak_counts=400.0, background_counts=10.0))
    var = np.asarray(S.frog_variance(TRACE, 400.0, 10.0))
    np.testing.assert_allclose(r.mean(0), TRACE, atol=5 * np.sqrt(var.max() / r.shape[0]))
    np.testing.assert_allclose(r.var(0), var, rtol=0.12)  # 4000 draws: the sample variance's spread is ~2 %
    keys = jax.random.split(jax.random.key(1), 20000)
    y = np.asarray(jax.vmap(lambda k: S.scalar_noise(k, jnp.asarray([2.0, 0.5]), 0.03))(keys))
    np.testing.assert_allclose(y.std(0) / np.array([2.0, 0.5]), 0.03, rtol=0.03)
    np.testing.assert_allclose(y.mean(0), [2.0, 0.5], rtol=2e-3)


def test_saturation_clips_at_the_full_well_and_biases_the_bright_pixels_low():
    cam = S.Camera(peak_counts=1000.0, background_counts=10.0, full_well=600.0)
    r = _draws(cam)
    assert r.max() <= (600.0 - 10.0) / 1000.0 + 1e-6 and r.min() >= -10.0 / 1000.0 - 1e-6
    bright = np.asarray(TRACE) > 0.7
    assert np.all(r.mean(0)[bright] < np.asarray(TRACE)[bright] - 0.05)  # the crest reads flat-topped
    dim = np.asarray(TRACE) < 0.4
    np.testing.assert_allclose(r.mean(0)[dim], np.asarray(TRACE)[dim], atol=0.01)


def test_quantisation_puts_every_reading_on_the_converters_levels():
    cam = S.Camera(peak_counts=1000.0, background_counts=10.0, full_well=1200.0, bits=6)
    counts = _draws(cam, n=50) * 1000.0 + 10.0
    levels = counts / (1200.0 / 63)
    np.testing.assert_allclose(levels, np.round(levels), atol=1e-3)
    assert len(np.unique(np.round(levels))) <= 64
    with pytest.raises(ValueError, match="a 6-bit camera needs a finite full_well"):
        S.camera_reading(jax.random.key(0), TRACE, S.Camera(bits=6))
    with pytest.raises(ValueError, match="camera bits must be an integer in 0..32"):
        S.camera_reading(jax.random.key(0), TRACE, S.Camera(full_well=1e5, bits=40))


def test_calibration_errors_scale_and_shift_the_mean_reading():
    r = _draws(S.Camera(peak_counts=2000.0, gain_error=0.1, background_error=20.0), n=2000)
    np.testing.assert_allclose(r.mean(0), 1.1 * np.asarray(TRACE) - 20.0 / 2000.0, atol=3e-3)
    with pytest.raises(ValueError, match="gain_error must be a number > -1"):
        S.camera_reading(jax.random.key(0), TRACE, S.Camera(gain_error=-1.0))
    assert math.isinf(S.Camera().full_well) and S.Camera().bits == 0  # faults off by default
