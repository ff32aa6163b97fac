"""The L1 pump semi-physical model as pure JAX functions (PHYSICS.md 3-6).

One laser shot: stretcher phase (the control) -> gain narrowing -> DIRA
self-phase modulation (B-integral) -> compressor phase -> temporal profile on
M = 35000 samples. Everything here is jittable, vmappable and differentiable;
the spectrum-derived constants live in a ``PulseModel`` pytree built once on
the host, and the laser parameters xi = (B, compressor) are a ``LaserParams``
pytree, so both can be batched or randomised without recompiling.

Units: the traced code works in ps, ps^2, ps^3, ps^4 and rad/ps (in SI the
w^4 term, ~1e51, overflows float32). float32 by default, float64 with x64.

Speed (the hot path of every environment step). The reference zero-pads the
5000-point spectrum to 35000 points and inverse-FFTs it, then ``ifftshift``s.
Here instead:
- ifftshift in time is a (-1)^j sign flip in frequency (P/2 is even), folded
  into a precomputed twiddle table;
- because M = 7 N, the zero-padded M-point inverse FFT is 7 interleaved
  N-point inverse FFTs of twiddled copies of the spectrum:
  e[7m + r] = (N/M) ifft_N(X * exp(2 pi i j r / M))[m]. No padded array is
  ever materialised, and the profile stays in this (7, N) "layout";
- metrics read the layout with order-independent reductions (max, sum,
  first/last half-maximum index) and gather the few samples they need in
  natural order; only L1 needs the whole profile in natural order.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from temporl_jax.physics import constants as K
from temporl_jax.physics.spectra import Spectrum

__all__ = [
    "LaserParams",
    "PulseModel",
    "PulseMetrics",
    "build_pulse_model",
    "spectral_phase",
    "fifth_order_phase",
    "compressed_spectrum",
    "temporal_profile",
    "pulse_metrics",
    "pulse_metrics_and_field",
    "fwhm_ps",
    "l1_loss",
    "denormalise",
    "normalise",
    "dispersion_matrix",
    "to_dispersion",
    "from_dispersion",
    "parity_time_axis_ps",
    "exact_time_axis_ps",
]


def _float():
    return jnp.zeros(()).dtype  # float32, or float64 when x64 is on


def _complex():
    return jnp.result_type(_float(), jnp.complex64)


@struct.dataclass
class LaserParams:
    """xi = (B, compressor GDD, TOD, FOD): data, so it can be batched."""

    b_integral: jnp.ndarray = K.B_INTEGRAL
    compressor_gdd_ps2: jnp.ndarray = K.COMPRESSOR_PS[0]
    compressor_tod_ps3: jnp.ndarray = K.COMPRESSOR_PS[1]
    compressor_fod_ps4: jnp.ndarray = K.COMPRESSOR_PS[2]

    @property
    def compressor_ps(self):
        return jnp.stack([self.compressor_gdd_ps2, self.compressor_tod_ps3, self.compressor_fod_ps4], -1)


@struct.dataclass
class PulseModel:
    """Spectrum-derived constants of the pulse physics (built on the host)."""

    omega_ps: jnp.ndarray  # (N,) rad/ps around f0
    amplitude: jnp.ndarray  # (N,) field * g^50
    twiddle: jnp.ndarray  # (R, N) complex: (-1)^j exp(2 pi i j r / M) (N/M)
    time_ps: jnp.ndarray  # (M,) time axis
    target: jnp.ndarray  # (M,) target profile tau* (default: TL), max 1
    target_twice: jnp.ndarray  # (R, 2L) target repeated twice, in (R, L) layout, for the roll
    target_argmax: jnp.ndarray  # () int
    tl_trapz: jnp.ndarray  # () integral of the normalised TL profile, per dt
    tl_fwhm_ps: jnp.ndarray  # ()
    f0_thz: jnp.ndarray  # ()
    parity: bool = struct.field(pytree_node=False, default=True)
    m: int = struct.field(pytree_node=False, default=K.M_TIME)
    fast_trig: bool = struct.field(pytree_node=False, default=False)  # phases by _sincos_poly (float32 only)

    @property
    def n(self) -> int:
        return int(self.omega_ps.shape[-1])

    @property
    def r(self) -> int:
        return int(self.twiddle.shape[0])

    @property
    def tl_peak_intensity(self):
        return _peak_intensity_from_trapz(self.tl_trapz)


# ------------------------------------------------------------------ time axes


def parity_time_axis_ps(df_hz: float, m: int = K.M_TIME) -> np.ndarray:
    """The reference's float32 ``linspace(-T/2, T/2, M)``, T = 1/df, rebuilt
    bit for bit (torch's float32 linspace: two halves, one rounding each)."""
    T = 1.0 / df_hz
    start, end = np.float32(-T / 2), np.float32(T / 2)
    step = np.float32((np.float64(end) - np.float64(start)) / (m - 1))
    i = np.arange(m, dtype=np.float64)
    lo = np.float64(start) + np.float64(step) * i
    hi = np.float64(end) - np.float64(step) * (m - 1 - i)
    t = np.where(i < m // 2, lo, hi).astype(np.float32).astype(np.float64)
    return t * 1e12


def exact_time_axis_ps(df_hz: float, m: int = K.M_TIME) -> np.ndarray:
    """The FFT's own axis: spacing T/M, t = 0 at sample M/2 (after the shift)."""
    return (np.arange(m) - m // 2) * (1.0 / df_hz / m) * 1e12


# ---------------------------------------------------------------- the physics


def spectral_phase(omega_ps, gdd_ps2, tod_ps3, fod_ps4):
    """phi(w) = GDD w^2/2 + TOD w^3/6 + FOD w^4/24 (Horner form)."""
    return omega_ps**2 * (gdd_ps2 / 2 + omega_ps * (tod_ps3 / 6 + omega_ps * fod_ps4 / 24))


def fifth_order_phase(omega_ps, beta5_ps5):
    """beta5 w^5 / 120: the fifth order of a stretcher's phase (ps^5)."""
    return beta5_ps5 * omega_ps**5 / 120


def _fit_sincos():
    """Coefficients of sin r = r + r^3 (a0 + a1 z + a2 z^2) and cos r = 1 -
    z/2 + z^2 (b0 + b1 z + b2 z^2), z = r^2, on |r| <= pi/4: least squares on
    Chebyshev nodes in float64 (relative for sin), rounded to float32."""
    r = np.cos(np.pi * (np.arange(512) + 0.5) / 512) * np.pi / 4
    z = r * r
    a = np.linalg.lstsq(np.stack([z, z**2, z**3], 1), (np.sin(r) - r) / r, rcond=None)[0]
    b = np.linalg.lstsq(np.stack([z**2, z**3, z**4], 1), np.cos(r) - 1 + z / 2, rcond=None)[0]
    return tuple(np.float32(c) for c in a), tuple(np.float32(c) for c in b)


_SIN_POLY, _COS_POLY = _fit_sincos()


def _split_half_pi():
    """pi/2 as c1 + c2 + c3 (float32): c1 and c2 carry 11 significant bits, so
    q c1 and q c2 are exact for |q| < 2^13 (|x| < 12867 rad)."""
    def head(v):
        e = np.floor(np.log2(abs(v)))
        return np.float32(np.round(v / 2 ** (e - 10)) * 2 ** (e - 10))
    c1 = head(np.pi / 2)
    c2 = head(np.pi / 2 - float(c1))
    return c1, c2, np.float32(np.pi / 2 - float(c1) - float(c2))


_HALF_PI = _split_half_pi()


def _sincos_poly(x):
    """(sin x, cos x) in float32 from XLA's vectorised arithmetic alone
    (``PulseModel.fast_trig``): XLA's CPU sin and cos are one libm call per
    element. Within 1.5e-7 of the exact values for |x| <= 12867 (tested), not
    bit for bit XLA's; for the phases here, already within +-pi or in [0, B]."""
    x = jnp.asarray(x, jnp.float32)
    q = jnp.round(x * np.float32(2 / np.pi))
    r = x - q * _HALF_PI[0]
    r = r - q * _HALF_PI[1]
    r = r - q * _HALF_PI[2]
    z = r * r
    a0, a1, a2 = _SIN_POLY
    b0, b1, b2 = _COS_POLY
    sin = r + r * z * (a0 + z * (a1 + z * a2))
    cos = 1 - 0.5 * z + z * z * (b0 + z * (b1 + z * b2))
    k = q.astype(jnp.int32) & 3  # quadrant
    s = jnp.where(k == 0, sin, jnp.where(k == 1, cos, jnp.where(k == 2, -sin, -cos)))
    c = jnp.where(k == 0, cos, jnp.where(k == 1, -sin, jnp.where(k == 2, -cos, sin)))
    return s, c


def _cis_small(x, fast=False):
    """exp(i x) for phases already small (|x| of order pi to 100)."""
    if fast and x.dtype == jnp.float32:
        s, c = _sincos_poly(x)
        return jax.lax.complex(c, s)
    return jax.lax.complex(jnp.cos(x), jnp.sin(x))


def _cis(phi, fast=False):
    """exp(i phi) for the large polynomial phases (hundreds of radians at the
    band edges): reduce to [-pi, pi] first, then cos and sin. XLA's CPU sin/cos
    are ~25% cheaper on reduced arguments, and in float32 the reduction's error
    (~|phi| ulp) is that of phi itself; the gradient is unchanged (round is
    piecewise constant)."""
    two_pi = jnp.asarray(2 * np.pi, phi.dtype)
    r = phi - two_pi * jnp.round(phi / two_pi)
    return _cis_small(r, fast)


def compressed_spectrum(model: PulseModel, laser: LaserParams, control_ps):
    """Spectrum after stretcher (control), gain, SPM and compressor: E3 (N,).

    ``control_ps`` = (GDD ps^2, TOD ps^3, FOD ps^4) of the stretcher, or
    (GDD, TOD, FOD, beta5 ps^5) with the stretcher's fifth order (a TPSR
    applies it; the paper's model has none). The fifth order is a static
    choice by the length of ``control_ps``: three terms compute exactly what
    they always did.
    """
    control_ps = jnp.asarray(control_ps, _float())
    w = model.omega_ps
    phi_s = spectral_phase(w, control_ps[0], control_ps[1], control_ps[2])
    if control_ps.shape[-1] == 4:
        phi_s = phi_s + fifth_order_phase(w, control_ps[3])
    elif control_ps.shape[-1] != 3:
        raise ValueError(f"control_ps must hold 3 (GDD, TOD, FOD) or 4 (..., beta5) terms, got {control_ps.shape}")
    e1 = jnp.fft.ifft(model.amplitude * _cis(phi_s, model.fast_trig))  # to time, no shift
    i1 = _abs2(e1)
    # DIRA self-phase modulation: B radians at the peak of the stretched pulse.
    # cos + i sin of the real phase, bit for bit exp(i phase): XLA's complex
    # exp also evaluates exp(0) twice and selects for overflow on every sample.
    spm = (laser.b_integral / jnp.max(i1)) * i1
    e2 = e1 * _cis_small(spm, model.fast_trig)
    phi_c = spectral_phase(w, laser.compressor_gdd_ps2, laser.compressor_tod_ps3, laser.compressor_fod_ps4)
    return jnp.fft.fft(e2) * _cis(phi_c, model.fast_trig)


def _abs2(z):
    # |z|^2 from real and imaginary parts: XLA's CPU backend vectorises real
    # arithmetic far better than complex products.
    return jnp.real(z) ** 2 + jnp.imag(z) ** 2


def _field_layout(model: PulseModel, spectrum_e3):
    """The complex temporal field e(t) in (R, L) layout: natural index n = R * l + r."""
    # Materialise E3 first: otherwise XLA fuses its last step (the compressor
    # phase, a complex exp) into the R-fold twiddle broadcast and evaluates the
    # exp R times per sample (measured: ~5 ms per batch of 64).
    spectrum_e3 = jax.lax.optimization_barrier(spectrum_e3)
    if model.r > 1:
        return jnp.fft.ifft(spectrum_e3[..., None, :] * model.twiddle, axis=-1)
    # zero-padded M-point FFT (the sign flip is the ifftshift)
    return jnp.fft.ifft(spectrum_e3 * model.twiddle[0], n=model.m)[..., None, :]


def _raw_layout(model: PulseModel, spectrum_e3, materialise: bool = True):
    """Unnormalised |e(t)|^2 in (R, L) layout: natural index n = R * l + r."""
    e = _field_layout(model, spectrum_e3)
    if not materialise:
        # Without L1 only two passes read the whole profile (column max and
        # sum): fused into them, |e|^2 costs less than its own write and read.
        return _abs2(e)
    # Materialise |e|^2 once: left free, XLA fuses the |.|^2 into every
    # consumer (max, sum, L1, ...), each then re-reading the complex field
    # (twice the bytes) and redoing the arithmetic (measured: +7 ms per batch
    # of 64 over the parts timed separately).
    return jax.lax.optimization_barrier(_abs2(e))


def _layout_to_natural(layout):
    return jnp.swapaxes(layout, -1, -2).reshape(layout.shape[:-2] + (-1,))


def _gather(layout, idx):
    r = layout.shape[-2]
    return layout[idx % r, idx // r]


def temporal_profile(model: PulseModel, laser: LaserParams, control_ps):
    """Normalised temporal intensity (max 1) on ``model.time_ps``, (M,)."""
    lay = _raw_layout(model, compressed_spectrum(model, laser, control_ps))
    return _layout_to_natural(lay / jnp.max(lay))


def transform_limited_profile(model_or_amplitude, model: PulseModel | None = None):
    """TL pulse: zero phase on field * g^50 (no stretcher, SPM, compressor)."""
    if model is None:
        model = model_or_amplitude
        amp = model.amplitude
    else:
        amp = model_or_amplitude
    lay = _raw_layout(model, amp.astype(_complex()))
    return _layout_to_natural(lay / jnp.max(lay))


def _peak_intensity_from_trapz(trapz_per_dt):
    # PI = 2E / (pi w0^2 integral(I dt)), with the reference's fixed dt.
    return 2 * K.PULSE_ENERGY_J / (np.pi * K.BEAM_WAIST_M**2 * (trapz_per_dt * K.PI_DT_S))


def _cubic_crossing(y, h):
    """Root in [0, 1] of the cubic through (-1, 0, 1, 2) -> y (4,), minus h.

    A local 4-point Lagrange cubic reproduces the reference's global
    interpolating spline to ~1e-5 relative FWHM (linear only to ~1e-3).
    """
    ym, y0, y1, y2 = y[0] - h, y[1] - h, y[2] - h, y[3] - h
    b = -ym / 3 - y0 / 2 + y1 - y2 / 6
    c = ym / 2 - y0 + y1 / 2
    d = -ym / 6 + y0 / 2 - y1 / 2 + y2 / 6
    denom = y1 - y0
    u = jnp.clip(jnp.where(denom != 0, -y0 / jnp.where(denom != 0, denom, 1), 0.5), 0.0, 1.0)
    for _ in range(3):  # Newton from the linear estimate
        p = y0 + u * (b + u * (c + u * d))
        dp = b + u * (2 * c + 3 * u * d)
        u = jnp.clip(u - p / jnp.where(dp != 0, dp, 1), 0.0, 1.0)
    return u


def _first_last_index(lay, colmax, pred):
    """First and last natural index n = R l + r whose sample satisfies a
    predicate, read in two steps: the columns (fixed l, all R rows) through
    their maxima, then the R samples of the first / last qualifying column.

    Natural order is (l, r) lexicographic, so this is exact, and it replaces
    three masked reductions over the whole (R, L) profile by reductions over
    L column maxima (the column max is one vectorised pass over the profile;
    masked index reductions over 35000 samples cost ~1 ms each per batch of
    64 on CPU). Returns (first, last) as int32: L * R and -1 when none.
    ``pred`` (elementwise) must hold for some sample of a column exactly when
    it holds for the column's maximum: true of ``>= h`` and of ``== peak``."""
    r, l = lay.shape[-2], lay.shape[-1]
    # float indices: XLA's CPU backend vectorises float min/max reductions but
    # lowers masked integer ones to slow reduce-windows (exact below 2^24).
    l_idx = jnp.arange(l, dtype=colmax.dtype)
    r_idx = jnp.arange(r, dtype=colmax.dtype)
    mask_col = pred(colmax)
    l_first = jnp.min(jnp.where(mask_col, l_idx, l)).astype(jnp.int32)
    l_last = jnp.max(jnp.where(mask_col, l_idx, -1)).astype(jnp.int32)
    col_first = pred(lay[:, jnp.clip(l_first, 0, l - 1)])
    col_last = pred(lay[:, jnp.clip(l_last, 0, l - 1)])
    r_first = jnp.min(jnp.where(col_first, r_idx, r)).astype(jnp.int32)
    r_last = jnp.max(jnp.where(col_last, r_idx, -1)).astype(jnp.int32)
    first = jnp.where(l_first < l, r * l_first + r_first, r * l)
    last = jnp.where(l_last >= 0, r * l_last + r_last, -1)
    return first, last


def _fwhm_from_layout(model: PulseModel, lay, peak, colmax=None):
    m = model.m
    h = peak / 2
    if colmax is None:
        colmax = jnp.max(lay, axis=-2)
    first, last = _first_last_index(lay, colmax, lambda v: v >= h)
    offs = jnp.arange(-1, 3)

    def crossing(i0):
        idx = jnp.clip(i0 + offs, 0, m - 1)
        u = _cubic_crossing(_gather(lay, idx), h)
        t0 = model.time_ps[jnp.clip(i0, 0, m - 1)]
        t1 = model.time_ps[jnp.clip(i0 + 1, 0, m - 1)]
        return t0 + u * (t1 - t0)

    t_first, t_last = crossing(first - 1), crossing(last)
    if model.parity:  # the reference's |t1| + |t2| (wrong when both lie on one side of 0)
        return jnp.abs(t_first) + jnp.abs(t_last), (t_first, t_last)
    return t_last - t_first, (t_first, t_last)


def _l1_from_layout(model: PulseModel, lay_norm, argmax_natural):
    # Peak-on-peak: roll the profile so that its argmax lands on the target's,
    # sum |rolled - target|. Rolling the target the other way is equivalent and
    # keeps the controlled profile in its FFT layout: a shift d = R q + p of
    # natural indices moves slot (r, l) to slot ((r + p) mod R, l + q + carry),
    # i.e. R contiguous row slices of the doubled target (also in layout).
    r = model.r
    d = jnp.mod(model.target_argmax - argmax_natural, model.m)
    q, p = d // r, d % r
    rows = jnp.arange(r)
    src_row = (rows + p) % r
    start = q + (rows + p >= r)
    tgt = jax.vmap(lambda row, st: jax.lax.dynamic_slice_in_dim(model.target_twice[row], st, lay_norm.shape[-1]))(
        src_row, start
    )
    return jnp.sum(jnp.abs(lay_norm - tgt))


@struct.dataclass
class PulseMetrics:
    fwhm_ps: jnp.ndarray
    x: jnp.ndarray  # peak-intensity ratio PI / PI_TL
    peak_intensity: jnp.ndarray  # W/m^2
    l1: jnp.ndarray  # peak-on-peak L1 to the target (nan when not requested)


def _metrics_from_layout(model, lay, with_l1=True, with_fwhm=True):
    flat = lay.reshape(-1)
    colmax = jnp.max(lay, axis=-2)  # (L,): one vectorised pass over the profile
    peak = jnp.max(colmax)
    # argmax as max + first index equal to it (XLA's variadic argmax reduce is
    # ~50x slower than a max on CPU). Ties resolve to the first sample in
    # natural order, like numpy's argmax.
    argmax_natural, _ = _first_last_index(lay, colmax, lambda v: v == peak)
    # Trapezoid of the normalised profile (per dt): sum minus half the ends.
    ends = _gather(lay, jnp.array([0, model.m - 1]))
    trapz = (jnp.sum(flat) - 0.5 * (ends[0] + ends[1])) / peak
    x = model.tl_trapz / trapz
    nan = jnp.full((), jnp.nan, lay.dtype)
    fw = _fwhm_from_layout(model, lay, peak, colmax)[0] if with_fwhm else nan
    l1 = _l1_from_layout(model, lay / peak, argmax_natural) if with_l1 else nan
    return PulseMetrics(fwhm_ps=fw, x=x, peak_intensity=_peak_intensity_from_trapz(trapz), l1=l1)


def pulse_metrics(model: PulseModel, laser: LaserParams, control_ps, *, with_l1=True, with_fwhm=True):
    """FWHM (ps), x = PI/PI_TL, PI (W/m^2) and L1 to the target for a control.

    ``with_l1`` / ``with_fwhm`` (static) skip what a caller does not need:
    L1 is the only metric that must see the profile in natural order.
    """
    lay = _raw_layout(model, compressed_spectrum(model, laser, control_ps), materialise=with_l1)
    return _metrics_from_layout(model, lay, with_l1, with_fwhm)


def pulse_metrics_and_field(model: PulseModel, laser: LaserParams, control_ps, offsets, *, with_l1=True,
                            with_fwhm=True):
    """``pulse_metrics`` and the complex temporal field e(t) (natural order,
    on ``model.time_ps``'s samples) at the indices argmax(|e|^2) + ``offsets``
    (zero where that leaves the window), from one evaluation of the physics.
    ``offsets``: a static integer array (e.g. a strided window for a FROG
    trace, ``frog.pulse_frog_trace``). Same normalisation as ``e`` of
    PHYSICS.md 5 (unnormalised); the argmax is the first sample at the peak."""
    e = _field_layout(model, compressed_spectrum(model, laser, control_ps))
    lay = jax.lax.optimization_barrier(_abs2(e))
    met = _metrics_from_layout(model, lay, with_l1, with_fwhm)
    colmax = jnp.max(lay, axis=-2)
    peak = jnp.max(colmax)
    centre, _ = _first_last_index(lay, colmax, lambda v: v == peak)
    idx = centre + jnp.asarray(offsets, jnp.int32)
    inside = (idx >= 0) & (idx < model.m)
    window = jnp.where(inside, _gather(e, jnp.clip(idx, 0, model.m - 1)), 0)
    return met, window


def profile_metrics(model: PulseModel, profile, *, with_l1=True):
    """The same metrics for any profile given in natural order on ``time_ps``."""
    lay = profile.reshape(-1, model.r).T
    return _metrics_from_layout(model, lay, with_l1, True)


def fwhm_ps(model: PulseModel, profile):
    """FWHM (ps) of a natural-order profile (parity or correct definition)."""
    lay = profile.reshape(-1, model.r).T
    return _fwhm_from_layout(model, lay, jnp.max(lay))[0]


def l1_loss(model: PulseModel, profile):
    """Peak-on-peak L1 of a normalised natural-order profile to the target."""
    lay = profile.reshape(-1, model.r).T
    return _l1_from_layout(model, lay / jnp.max(lay), jnp.argmax(profile))


def build_pulse_model(
    spectrum: Spectrum, *, parity: bool | None = None, target=None, m: int = K.M_TIME, layout: str = "twiddle",
    fast_trig: bool = False,
) -> PulseModel:
    """Precompute everything spectrum-dependent (host side, once).

    ``layout``: "twiddle" (default) computes the zero-padded M-point inverse
    FFT as R = M / N interleaved N-point FFTs; "padded" pads and runs one
    M-point FFT (also the fallback when M is not a multiple of N). Both give
    the same physics; which is faster depends on the machine's FFT library.
    ``parity`` (default: the spectrum's own flag) selects the reference's
    float32 linspace time axis and its |t1|+|t2| FWHM; otherwise the exact FFT
    axis and t_last - t_first. ``target``: a natural-order profile (M,) for
    the L1 loss; default the transform-limited pulse. ``fast_trig``: the
    phases' sin and cos by a float32 polynomial (``_sincos_poly``) instead of
    XLA's per-element libm calls: the step 15-20 % faster on CPU, metrics
    within float32 rounding of the default (not bit for bit).
    """
    parity = spectrum.parity if parity is None else bool(parity)
    n = spectrum.n
    if m < n:
        raise ValueError(f"time samples m={m} must be >= spectrum samples n={n}")
    if (m - n) % 2:
        raise ValueError(f"padding m - n = {m - n} must be even (P/2 zeros on each side)")
    if layout not in ("padded", "twiddle"):
        raise ValueError(f"layout must be 'padded' or 'twiddle', got {layout!r}")
    r = m // n if (m % n == 0 and layout == "twiddle") else 1
    j = np.arange(n)
    sign = np.where(j % 2 == 0, 1.0, -1.0) * (1 if ((m - n) // 2) % 2 == 0 else -1)
    if r > 1:
        tw = sign[None, :] * np.exp(2j * np.pi * np.outer(np.arange(r), j) / m) * (n / m)
    else:
        tw = sign[None, :].astype(np.complex128)
    time = parity_time_axis_ps(spectrum.df_hz, m) if parity else exact_time_axis_ps(spectrum.df_hz, m)
    fdt, cdt = _float(), _complex()
    partial = PulseModel(
        omega_ps=jnp.asarray(spectrum.omega_ps, fdt),
        amplitude=jnp.asarray(spectrum.amplitude, fdt),
        twiddle=jnp.asarray(tw, cdt),
        time_ps=jnp.asarray(time, fdt),
        target=jnp.zeros((m,), fdt),
        target_twice=jnp.zeros((r, 2 * m // r), fdt),
        target_argmax=jnp.zeros((), jnp.int32),
        tl_trapz=jnp.ones((), fdt),
        tl_fwhm_ps=jnp.ones((), fdt),
        f0_thz=jnp.asarray(spectrum.f0_thz, fdt),
        parity=parity,
        m=m,
        fast_trig=bool(fast_trig),
    )
    tl = transform_limited_profile(partial)
    tl_lay = tl.reshape(-1, r).T
    tl_trapz = jnp.sum(tl) - 0.5 * (tl[0] + tl[-1])
    tl_fwhm = _fwhm_from_layout(partial, tl_lay, jnp.max(tl))[0]
    if target is None:
        target = tl
    else:
        target = jnp.asarray(target, fdt)
        if target.shape != (m,) or not bool(jnp.all(jnp.isfinite(target))):
            raise ValueError(f"target profile must be a finite array of shape ({m},), got {target.shape}")
        target = target / jnp.max(target)
    return partial.replace(
        target=target,
        target_twice=jnp.concatenate([target, target]).reshape(-1, r).T,
        target_argmax=jnp.argmax(target).astype(jnp.int32),
        tl_trapz=tl_trapz,
        tl_fwhm_ps=tl_fwhm,
    )


# ------------------------------------------------------- controls and knobs


def denormalise(state01, low_ps, high_ps):
    """[0, 1]^3 -> (GDD ps^2, TOD ps^3, FOD ps^4) by min-max scaling."""
    low_ps, high_ps = jnp.asarray(low_ps, _float()), jnp.asarray(high_ps, _float())
    return low_ps + jnp.asarray(state01, _float()) * (high_ps - low_ps)


def normalise(control_ps, low_ps, high_ps):
    low_ps, high_ps = jnp.asarray(low_ps, _float()), jnp.asarray(high_ps, _float())
    return (jnp.asarray(control_ps, _float()) - low_ps) / (high_ps - low_ps)


_C_NM_PER_PS = K.C * 1e9 / 1e12


def dispersion_matrix(f0_thz):
    """Lower-triangular A with d = A @ psi at lambda0 = c / f0.

    psi = (GDD ps^2, TOD ps^3, FOD ps^4) -> d = (d2 ps/nm, d3 ps/nm^2,
    d4 ps/nm^3); computing in nm and ps keeps every entry float32-friendly
    (in SI a33 is ~1e63).
    """
    lam = _C_NM_PER_PS / jnp.asarray(f0_thz, _float())  # nm
    c = _C_NM_PER_PS
    pc = jnp.pi * c
    w = 2 * pc / lam**2
    z = jnp.zeros_like(lam)
    return jnp.stack(
        [
            jnp.stack([-w, z, z]),
            jnp.stack([4 * pc / lam**3, w**2, z]),
            jnp.stack([-12 * pc / lam**4, -24 * pc**2 / lam**5, -(w**3)]),
        ]
    )


def to_dispersion(control_ps, f0_thz):
    """(GDD, TOD, FOD) in ps^n -> stretcher coefficients (d2, d3, d4) in ps/nm^k."""
    return dispersion_matrix(f0_thz) @ jnp.asarray(control_ps, _float())


def from_dispersion(disp, f0_thz):
    """Inverse of ``to_dispersion`` by a triangular solve (the reference's
    inverse raises IndexError and divides by the wrong entry)."""
    return jax.scipy.linalg.solve_triangular(dispersion_matrix(f0_thz), jnp.asarray(disp, _float()), lower=True)
