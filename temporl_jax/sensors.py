"""The laser's sensors as the controllers see them: scalar readings and the FROG camera, one set of defaults.

- Scalar readings (a photodiode's x = PI / PI_TL, an autocorrelator's FWHM): shot-to-shot
  multiplicative Gaussian noise, y (1 + sigma eps), sigma 1-3 % on a real laser (``scalar_noise``).
- The FROG camera: it counts N I + b photo-electrons per pixel (N = ``peak_counts`` at the trace's
  maximum, b = ``background_counts``, the dark/stray level); the counts are Poisson, here in their Gaussian
  approximation (mean c, variance c, good for c >~ 10: a camera's readout is not exact integer counting
  either); the known mean background is subtracted and the result divided by N, so a reading has the
  noiseless trace's scale (max ~1) and variance (N I + b) / N^2 (``frog_noise``, ``frog_variance``).

Defaults (``FROG_PEAK_COUNTS``, ``FROG_BACKGROUND_COUNTS``) are the ones every study, the twin's
assumption and the simulated laser use. Pure functions of explicit keys.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["FROG_PEAK_COUNTS", "FROG_BACKGROUND_COUNTS", "relative_errors", "scalar_noise", "frog_noise", "frog_variance"]

FROG_PEAK_COUNTS = 1e4  # camera counts at the trace's maximum
FROG_BACKGROUND_COUNTS = 10.0  # dark / stray counts per pixel


def relative_errors(key, shape, rel_std, dtype=jnp.float32):
    """rel_std * eps, eps standard normal of ``shape``: a reading's relative error (y -> y (1 + e))."""
    return jnp.asarray(rel_std, dtype) * jax.random.normal(key, shape, dtype)


def scalar_noise(key, readings, rel_std):
    """Readings y (..., k) times (1 + rel_std * eps), eps standard normal, independent per reading."""
    readings = jnp.asarray(readings)
    return readings * (1 + relative_errors(key, readings.shape, rel_std, readings.dtype))


def frog_noise(key, trace, peak_counts=FROG_PEAK_COUNTS, background_counts=FROG_BACKGROUND_COUNTS):
    """A noisy reading of a normalised FROG trace (module docstring): counts N I + b with
    Gaussian-approximated Poisson noise, background subtracted, / N."""
    trace = jnp.asarray(trace)
    counts = peak_counts * trace + background_counts
    noisy = counts + jnp.sqrt(jnp.maximum(counts, 0.0)) * jax.random.normal(key, trace.shape, trace.dtype)
    return (noisy - background_counts) / peak_counts


def frog_variance(trace, peak_counts=FROG_PEAK_COUNTS, background_counts=FROG_BACKGROUND_COUNTS):
    """Per-pixel variance of ``frog_noise``'s reading of ``trace``."""
    return (peak_counts * jnp.maximum(jnp.asarray(trace), 0.0) + background_counts) / peak_counts**2
