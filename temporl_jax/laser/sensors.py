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

A real camera's faults, each off by default (``Camera``, ``camera_reading``; with every fault off the
reading is ``frog_noise``'s, bit for bit): saturation at ``full_well`` counts, quantisation by a
``bits``-bit converter over [0, full_well], and calibration errors: the counts per unit intensity
``gain_error`` (relative) off what the reading divides by, the subtracted background off by
``background_error`` counts, and the trace's axes: the camera's delay step ``delay_error`` and its
wavelength (frequency) step ``wavelength_error`` (relative) off what the retrieval assumes, its centre
wavelength off by ``wavelength_shift_px`` pixels: pixel (p, k) then holds the true trace at
(c + (p - c) (1 + wavelength_error) + wavelength_shift_px, c + (k - c) (1 + delay_error)), c the
centre bin (linear interpolation, zero outside the trace).

A scalar detector's nonlinearity (``detector_response``): a photodiode's x read as x / (1 + c x), a
saturating response for c > 0 (a reading of x = 1 under-reads by c / (1 + c)); c = 0 is linear.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy import ndimage

__all__ = ["FROG_PEAK_COUNTS", "FROG_BACKGROUND_COUNTS", "relative_errors", "scalar_noise", "frog_noise", "frog_variance",
           "Camera", "camera_reading", "detector_response", "camera_axes_error"]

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


class Camera(NamedTuple):
    """A FROG camera (module docstring); every fault off by default."""

    peak_counts: float = FROG_PEAK_COUNTS  # counts at the trace's maximum (what the reading divides by)
    background_counts: float = FROG_BACKGROUND_COUNTS
    full_well: float = math.inf  # counts at which a pixel saturates (inf: never)
    bits: int = 0  # converter bit depth over [0, full_well] (0: none; needs a finite full_well)
    gain_error: float = 0.0  # the true counts per unit intensity are peak_counts (1 + gain_error)
    background_error: float = 0.0  # counts: the subtracted background is background_counts + this
    delay_error: float = 0.0  # relative error of the delay step the retrieval assumes
    wavelength_error: float = 0.0  # relative error of the frequency (wavelength) step
    wavelength_shift_px: float = 0.0  # the centre wavelength's error, in pixels of the frequency axis


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and not math.isnan(v)


def _check_camera(camera: Camera):
    # a non-finite count, gain or background error gave NaN or zero readings under the camera's own name
    for name, ok, expected in (
            ("peak_counts", lambda v: math.isfinite(v) and v > 0, "a finite number > 0"),
            ("full_well", lambda v: v > 0, "a number > 0 (inf: never saturates)"),
            ("background_counts", lambda v: math.isfinite(v) and v >= 0, "a finite number >= 0")):
        v = getattr(camera, name)
        if not (_number(v) and ok(v)):
            raise ValueError(f"camera {name} must be {expected}, got {v!r}")
    bits = camera.bits
    if isinstance(bits, bool) or not isinstance(bits, int) or not 0 <= bits <= 32:
        raise ValueError(f"camera bits must be an integer in 0..32 (0: no quantisation), got {bits!r}")
    if bits and not math.isfinite(camera.full_well):
        raise ValueError(f"a {bits}-bit camera needs a finite full_well (the converter's range), got {camera.full_well}")
    if not (_number(camera.gain_error) and math.isfinite(camera.gain_error) and camera.gain_error > -1):
        raise ValueError(f"camera gain_error must be a number > -1 (finite), got {camera.gain_error!r}")
    if not (_number(camera.background_error) and math.isfinite(camera.background_error)):
        raise ValueError(f"camera background_error must be a finite number (counts), got {camera.background_error!r}")
    for name in ("delay_error", "wavelength_error"):  # a scale of -1 or below folds the axis onto its centre
        v = getattr(camera, name)
        if not (_number(v) and -0.5 <= v <= 0.5):
            raise ValueError(f"camera {name} must be a relative error in [-0.5, 0.5], got {v!r}")
    v = camera.wavelength_shift_px
    if not (_number(v) and math.isfinite(v) and abs(v) <= 32):
        raise ValueError(f"camera wavelength_shift_px must be a number of pixels in [-32, 32], got {v!r}")


def camera_axes_error(trace, delay_error: float = 0.0, wavelength_error: float = 0.0, shift_px: float = 0.0):
    """The trace (frequency rows, delay columns) as a camera whose axes are off reads it (module
    docstring): resampled by linear interpolation, zero outside the trace; unchanged with every error 0."""
    trace = jnp.asarray(trace)
    if not (delay_error or wavelength_error or shift_px):
        return trace
    n_f, n_d = trace.shape[-2:]
    p = n_f // 2 + (jnp.arange(n_f, dtype=trace.dtype) - n_f // 2) * (1 + wavelength_error) + shift_px
    k = n_d // 2 + (jnp.arange(n_d, dtype=trace.dtype) - n_d // 2) * (1 + delay_error)
    rows, cols = jnp.meshgrid(p, k, indexing="ij")
    flat = trace.reshape((-1, n_f, n_d))
    out = jax.vmap(lambda t: ndimage.map_coordinates(t, [rows, cols], order=1, mode="constant"))(flat)
    return out.reshape(trace.shape)


def detector_response(x, nonlinearity: float = 0.0):
    """A scalar detector's reading of ``x`` (module docstring): x / (1 + c x); ``x`` itself at c = 0."""
    if isinstance(nonlinearity, (int, float)) and not nonlinearity:
        return x
    return x / (1 + nonlinearity * x)


def camera_reading(key, trace, camera: Camera = Camera()):
    """A reading of the normalised FROG ``trace`` by ``camera`` (its settings static Python numbers): the
    trace on the camera's axes, the counts N (1 + gain_error) I + b with counting noise, clipped at the full well, quantised, the assumed
    background subtracted, / N. With every fault off: ``frog_noise(key, trace, N, b)`` exactly."""
    _check_camera(camera)
    trace = camera_axes_error(trace, camera.delay_error, camera.wavelength_error, camera.wavelength_shift_px)
    n, b = camera.peak_counts, camera.background_counts
    counts = (n * (1 + camera.gain_error) if camera.gain_error else n) * trace + b
    noisy = counts + jnp.sqrt(jnp.maximum(counts, 0.0)) * jax.random.normal(key, trace.shape, trace.dtype)
    if math.isfinite(camera.full_well):
        noisy = jnp.clip(noisy, 0.0, camera.full_well)  # a pixel holds no fewer than none, no more than its well
    if camera.bits:
        step = camera.full_well / (2**camera.bits - 1)
        noisy = jnp.round(noisy / step) * step
    return (noisy - (b + camera.background_error if camera.background_error else b)) / n
