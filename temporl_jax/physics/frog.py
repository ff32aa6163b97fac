"""SHG-FROG traces of the complex temporal field (issue 13.2b), pure JAX.

A second-harmonic frequency-resolved optical gating (SHG-FROG) device
measures, for each delay tau between two copies of the pulse, the spectrum of
their sum-frequency product:

    I(w, tau) = | int E(t) E(t - tau) exp(-i w t) dt |^2

from the complex field E(t) (amplitude and phase). The trace determines the
pulse up to the SHG ambiguities (time reversal E(t) -> E*(-t), a constant
phase, a time shift), which is what makes it the laser diagnostic of the
paper's Figure 3. (An "FROG" built from the intensity |E(t)|^2 instead
discards the phase: every chirp would look like its transform limit.)

On a uniform grid, with samples E_j (zero outside 0 <= j < n), delays
d_k = (k - n_delay // 2) * delay_step samples (k = 0 .. n_delay - 1) and the
frequency bins q_p = p - n_freq // 2 (p = 0 .. n_freq - 1) of an n_fft-point
DFT, :func:`shg_frog_trace` returns

    I[p, k] = | sum_j E_j E_{j - d_k} exp(-2 pi i q_p j / n_fft) |^2

(rows: frequency, columns: delay), normalised to max 1 unless asked not to.
Exact discrete properties (tested): I[p, k] = I[p, k'] where d_k' = -d_k;
the reversed conjugate field conj(E_{n-1-j}) gives the same trace; and with
n_freq = n_fft >= n, summing over all frequencies gives n_fft times the
intensity autocorrelation, sum_j |E_j|^2 |E_{j - d_k}|^2 (Parseval).

:func:`pulse_frog_trace` is the environment's measurement: the field after
the compressor, sampled every ``stride`` native time samples (4 x 73.4 fs =
0.294 ps by default) on ``n_time`` = 128 samples (37.6 ps) centred on the
intensity peak, 64 delays of 0.294 ps (+-9.4 ps) and the central 64 of 128
frequency bins (26.6 GHz apart, +-0.85 THz around twice the carrier: the
model's SHG spectrum falls below 1e-2 of its peak within +-0.6 THz).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from temporl_jax.physics import pulse as P

__all__ = ["shg_frog_trace", "pulse_frog_trace", "frog_axes", "FROG_DEFAULTS"]

# The environment's FROG grid (see the module docstring).
FROG_DEFAULTS = dict(n_time=128, stride=4, n_delay=64, delay_step=1, n_freq=64)


def _check_grid(n, n_delay, delay_step, n_freq, n_fft):
    for name, v in (("n_delay", n_delay), ("delay_step", delay_step), ("n_freq", n_freq), ("n_fft", n_fft)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            raise ValueError(f"shg_frog_trace: {name} must be a positive integer, got {v!r}")
    if n_fft < n:
        raise ValueError(f"shg_frog_trace: n_fft={n_fft} must be >= the number of field samples n={n}")
    if n_freq > n_fft:
        raise ValueError(f"shg_frog_trace: n_freq={n_freq} must be <= n_fft={n_fft}")


def shg_frog_trace(field, *, n_delay: int = 64, delay_step: int = 1, n_freq: int | None = None,
                   n_fft: int | None = None, normalise: bool = True):
    """SHG-FROG trace (n_freq, n_delay) of complex field samples ``field`` (..., n).

    Defaults: n_fft = n (no zero padding), n_freq = n_fft. Batch axes in
    front are allowed. ``normalise``: divide by the trace's maximum (a zero
    field gives a zero trace). Real dtype of the field's precision.
    """
    field = jnp.asarray(field)
    if not jnp.issubdtype(field.dtype, jnp.complexfloating):
        field = field.astype(jnp.result_type(field.dtype, jnp.complex64))
    n = field.shape[-1]
    n_fft = n if n_fft is None else n_fft
    n_freq = n_fft if n_freq is None else n_freq
    _check_grid(n, n_delay, delay_step, n_freq, n_fft)
    delays = (np.arange(n_delay) - n_delay // 2) * delay_step  # (n_delay,) in samples
    # I(w, -tau) = I(w, tau) exactly on the grid (module docstring): evaluate
    # the delays >= 0 only, and read each delay's column at |delay| (half the FFTs)
    shifts = np.arange(int(np.max(np.abs(delays))) // delay_step + 1) * delay_step  # 0, D, 2D, ...
    pad = int(shifts[-1])
    padded = jnp.pad(field, [(0, 0)] * (field.ndim - 1) + [(pad, 0)])
    # gate[k, j] = E_{j - d_k}, zero before the field's first sample (static slices)
    gate = jnp.stack([padded[..., pad - int(d): pad - int(d) + n] for d in shifts], axis=-2)
    signal = field[..., None, :] * gate  # (..., n_shifts, n)
    spec = jnp.fft.fft(signal, n=n_fft, axis=-1)  # (..., n_shifts, n_fft)
    # the centred frequency bins q = -n_freq/2 .. n_freq/2 - 1 (static slices)
    lo, hi = n_freq // 2, n_freq - n_freq // 2
    spec = jnp.concatenate([spec[..., n_fft - lo:], spec[..., :hi]], axis=-1) if lo else spec[..., :hi]
    half = jnp.swapaxes(jnp.real(spec) ** 2 + jnp.imag(spec) ** 2, -1, -2)  # (..., n_freq, n_shifts)
    trace = half[..., np.abs(delays) // delay_step]  # (..., n_freq, n_delay)
    if normalise:
        peak = jnp.max(trace, axis=(-2, -1), keepdims=True)
        trace = jnp.where(peak > 0, trace / jnp.where(peak > 0, peak, 1), 0)
    return trace


def window_offsets(n_time: int, stride: int) -> np.ndarray:
    """Native-sample offsets of the FROG time window around the peak."""
    return (np.arange(n_time) - n_time // 2) * stride


def frog_from_window(window, *, n_time, stride, n_delay, delay_step, n_freq):
    """The normalised trace of a field window (see :func:`pulse_frog_trace`)."""
    del stride
    # the trace does not depend on the field's scale: rescale first, so that
    # |E|^4 stays far from float32's smallest numbers
    scale = jnp.max(jnp.abs(window))
    window = window / jnp.where(scale > 0, scale, 1)
    return shg_frog_trace(window, n_delay=n_delay, delay_step=delay_step, n_freq=n_freq, n_fft=n_time)


def pulse_frog_trace(model: P.PulseModel, laser: P.LaserParams, control_ps, *, with_l1=True, with_fwhm=True,
                     **grid):
    """(pulse metrics, normalised SHG-FROG trace (n_freq, n_delay)) of one shot,
    from one evaluation of the physics. ``grid`` overrides ``FROG_DEFAULTS``."""
    g = {**FROG_DEFAULTS, **grid}
    offsets = window_offsets(g["n_time"], g["stride"])
    met, window = P.pulse_metrics_and_field(model, laser, control_ps, offsets, with_l1=with_l1,
                                            with_fwhm=with_fwhm)
    return met, frog_from_window(window * _demodulation(model, offsets), **g)


def _demodulation(model: P.PulseModel, offsets):
    """exp(i w_0 (t - t_peak)) at the window's samples: the model's time field
    is the envelope about the grid's first frequency (its inverse FFT puts
    spectrum sample j at j df); this factor refers it to the carrier f0 (the
    zero of ``omega_ps``), so the trace is centred on twice f0. The phase at
    the peak is left out: a constant phase does not change the trace."""
    w = model.omega_ps
    dw = (w[-1] - w[0]) / (w.shape[-1] - 1)  # rad/ps, the uniform grid's step
    dt = 2 * np.pi / (model.m * dw)  # ps, the FFT's exact time step 1 / (M df)
    phase = w[0] * dt * jnp.asarray(offsets, w.dtype)
    return jax.lax.complex(jnp.cos(phase), jnp.sin(phase))


def frog_axes(model: P.PulseModel, **grid):
    """(frequency offsets from twice the carrier, THz (n_freq,); delays, ps
    (n_delay,)) of :func:`pulse_frog_trace`'s rows and columns, on the FFT's
    exact time step 1 / (M df)."""
    g = {**FROG_DEFAULTS, **grid}
    df_thz = float(model.omega_ps[1] - model.omega_ps[0]) / (2 * np.pi)
    dt_ps = 1.0 / (model.m * df_thz) * g["stride"]
    freq = (np.arange(g["n_freq"]) - g["n_freq"] // 2) / (g["n_time"] * dt_ps)
    delay = (np.arange(g["n_delay"]) - g["n_delay"] // 2) * g["delay_step"] * dt_ps
    return freq, delay
