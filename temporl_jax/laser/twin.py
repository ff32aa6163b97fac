"""The digital twin of a measured laser: the paper's physics plus what a real laser adds.

Every addition is off by default (``TwinParams()`` with ``fifth_order=False``
is the paper's laser, bit for bit: tested):

- the stretcher's fifth order beta5 (a TeraXion TPSR applies it);
- the device's beta, as the twin applies it: ``beta_eff_k = ref_k +
  scale_k (beta_k - ref_k)`` with ``ref`` the nominal stretcher (minus the
  paper's compressor), so a calibration error of the device (or a sign
  convention: scale -1) is a number to fit; and a shift of the frequency the
  device expands its phase about (``stretcher_shift_thz``);
- a fifth-order residual of the fixed optics after the amplifier
  (``compressor_ps5``);
- the amplified spectrum's shape: the model's ``field * g^50`` times
  ``exp(sum_k a_k h_k(f))``, ``h_k`` smooth bumps (Gaussians ``SHAPE_SIGMA_THZ``
  wide on ``SHAPE_CENTRES_THZ``): a few fitted numbers, no measured array.

The time-direction ambiguity of SHG-FROG (a pulse and its time-reversed
conjugate give the same trace) and the comparison metrics of a measured and a
modelled profile live in :mod:`temporl_jax.laser.frog_compare`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from temporl_jax.physics import constants as K
from temporl_jax.physics import pulse as P

__all__ = ["TwinParams", "SHAPE_CENTRES_THZ", "SHAPE_SIGMA_THZ", "REF_STRETCHER_PS", "twin_model",
           "twin_amplitude", "effective_stretcher", "twin_spectrum", "twin_profile", "twin_output_spectrum",
           "twin_metrics", "tl_profile_of", "safe_jit", "blur", "measured_profile", "frog_spectrum"]

# Spectral shape bumps: centres offset from f0 (THz), one width (THz).
SHAPE_CENTRES_THZ = tuple(float(v) for v in np.linspace(-0.45, 0.45, 7))
SHAPE_SIGMA_THZ = 0.075
# The device's beta is applied about the nominal stretcher (the compressor's opposite), beta5 about 0.
REF_STRETCHER_PS = (-K.COMPRESSOR_PS[0], -K.COMPRESSOR_PS[1], -K.COMPRESSOR_PS[2], 0.0)


def _f(v):
    return jnp.asarray(v, jnp.zeros(()).dtype)


@struct.dataclass
class TwinParams:
    """A laser's unknowns: the paper's xi and the twin's additions (zero: none)."""

    b_integral: jnp.ndarray = K.B_INTEGRAL
    compressor_gdd_ps2: jnp.ndarray = K.COMPRESSOR_PS[0]
    compressor_tod_ps3: jnp.ndarray = K.COMPRESSOR_PS[1]
    compressor_fod_ps4: jnp.ndarray = K.COMPRESSOR_PS[2]
    compressor_ps5: jnp.ndarray = 0.0
    stretcher_scale: jnp.ndarray = (1.0, 1.0, 1.0, 1.0)  # per order 2..5
    stretcher_shift_thz: jnp.ndarray = 0.0
    shape: jnp.ndarray = (0.0,) * len(SHAPE_CENTRES_THZ)  # log-amplitude bump weights
    # the FROG's own response: its retrieved intensity is the pulse's, blurred by
    # a Gaussian this wide (rms, ps); used only where the twin is compared with
    # a measurement (``measured_profile``), never in the laser's own pulse
    frog_blur_ps: jnp.ndarray = 0.0
    fifth_order: bool = struct.field(pytree_node=False, default=False)  # apply beta5 at all

    @property
    def laser(self) -> P.LaserParams:
        # as given (not cast): the paper's Python-float defaults round as physics' own do
        return P.LaserParams(b_integral=self.b_integral, compressor_gdd_ps2=self.compressor_gdd_ps2,
                             compressor_tod_ps3=self.compressor_tod_ps3, compressor_fod_ps4=self.compressor_fod_ps4)


def safe_jit(fun, **kw):
    """jax.jit with XLA's CPU FFTs kept off the shared intra-op pool (as
    ``optimum`` does): programs with several independent FFTs (a vmap over
    configurations, a scan of them) otherwise can hang at 0 % CPU on jaxlib
    0.11 (seen here: a Metropolis run stuck after 5 CPU-minutes)."""
    options = {"xla_cpu_multi_thread_eigen": False} if jax.default_backend() == "cpu" else None
    return jax.jit(fun, compiler_options=options, **kw)


def twin_model(spectrum, *, m: int = K.M_TIME, parity: bool = False) -> P.PulseModel:
    """The pulse model the twin runs on (correct conventions by default:
    the FWHM t_last - t_first and the exact time axis, as measured)."""
    return P.build_pulse_model(spectrum, parity=parity, m=m)


def _shape_basis(model: P.PulseModel):
    f = model.omega_ps / (2 * np.pi)
    c = jnp.asarray(SHAPE_CENTRES_THZ, f.dtype)
    return jnp.exp(-0.5 * ((f[None, :] - c[:, None]) / SHAPE_SIGMA_THZ) ** 2)  # (K, N)


def twin_amplitude(model: P.PulseModel, twin: TwinParams):
    """The amplified spectrum's field: the model's, times the fitted shape."""
    shape = _f(twin.shape)
    return model.amplitude * jnp.exp(shape @ _shape_basis(model))


def effective_stretcher(beta_ps, twin: TwinParams):
    """The stretcher phase the twin applies for the device's (beta2..beta5):
    scaled about the nominal stretcher, re-expanded about f0 when the device
    expands about f0 + shift; (4,) or (3,) without the fifth order."""
    beta = jnp.asarray(beta_ps, jnp.zeros(()).dtype)
    if beta.shape[-1] == 3:
        beta = jnp.concatenate([beta, jnp.zeros(beta.shape[:-1] + (1,), beta.dtype)], -1)
    ref = jnp.asarray(REF_STRETCHER_PS, beta.dtype)
    b = beta + (_f(twin.stretcher_scale) - 1) * (beta - ref)  # exactly beta at scale 1
    d = -2 * np.pi * _f(twin.stretcher_shift_thz)  # phi(w - w_s) about w = 0: Taylor in -w_s
    b2 = b[..., 0] + d * b[..., 1] + d**2 / 2 * b[..., 2] + d**3 / 6 * b[..., 3]
    b3 = b[..., 1] + d * b[..., 2] + d**2 / 2 * b[..., 3]
    b4 = b[..., 2] + d * b[..., 3]
    out = jnp.stack([b2, b3, b4, b[..., 3]], -1)
    return out if twin.fifth_order else out[..., :3]


def twin_spectrum(model: P.PulseModel, twin: TwinParams, beta_ps):
    """E3 (N,) of the twin for the device's stretcher setting ``beta_ps``."""
    control = effective_stretcher(beta_ps, twin)
    m = model.replace(amplitude=twin_amplitude(model, twin).astype(model.amplitude.dtype))
    e3 = P.compressed_spectrum(m, twin.laser, control)
    return e3 * P._cis(P.fifth_order_phase(model.omega_ps, _f(twin.compressor_ps5)))


def twin_output_spectrum(model, twin, beta_ps):
    """|E3|^2 normalised to max 1 (the spectrum a FROG retrieves), (N,)."""
    s = P._abs2(twin_spectrum(model, twin, beta_ps))
    return s / jnp.max(s)


def twin_profile(model: P.PulseModel, twin: TwinParams, beta_ps):
    """Normalised temporal intensity (max 1) on ``model.time_ps``."""
    lay = P._raw_layout(model, twin_spectrum(model, twin, beta_ps))
    return P._layout_to_natural(lay / jnp.max(lay))


def blur(model: P.PulseModel, profile, sigma_ps):
    """A natural-order profile convolved with a unit-area Gaussian of rms
    ``sigma_ps`` (up to 2 ps; 0: unchanged up to rounding), same grid."""
    t = np.asarray(model.time_ps)  # concrete (the model is the host's), also under jit
    dt = float(t[1] - t[0])
    half = int(np.ceil(8.0 / dt))  # +-8 ps of taps, 4 sigma at the largest width
    k = jnp.arange(-half, half + 1) * dt
    s = jnp.maximum(jnp.asarray(sigma_ps, profile.dtype), 1e-3)
    w = jnp.exp(-0.5 * (k / s) ** 2)
    return jnp.convolve(profile, w / jnp.sum(w), mode="same")


def measured_profile(model: P.PulseModel, twin: TwinParams, beta_ps):
    """What the FROG would retrieve: the twin's profile through the FROG's
    response (``frog_blur_ps``), max 1."""
    p = blur(model, twin_profile(model, twin, beta_ps), twin.frog_blur_ps)
    return p / jnp.max(p)


def tl_profile_of(model: P.PulseModel, spectral_amplitude):
    """Transform-limited profile (max 1) of a real spectral field on the model grid."""
    lay = P._raw_layout(model, spectral_amplitude.astype(P._complex()))
    return P._layout_to_natural(lay / jnp.max(lay))


def twin_metrics(model: P.PulseModel, twin: TwinParams, beta_ps):
    """(x against the TL of the input spectrum (the project's x), x against the
    TL of the output spectrum (what a FROG's FTL profile gives), FWHM ps)."""
    e3 = twin_spectrum(model, twin, beta_ps)
    prof = P._layout_to_natural(P._raw_layout(model, e3))
    prof = prof / jnp.max(prof)
    tl_in = tl_profile_of(model, twin_amplitude(model, twin))
    tl_out = tl_profile_of(model, jnp.sqrt(P._abs2(e3)))
    x_in = jnp.sum(tl_in) / jnp.sum(prof)
    x_out = jnp.sum(tl_out) / jnp.sum(prof)
    return x_in, x_out, P.fwhm_ps(model, prof)


def frog_spectrum(spectral_exports, *, n: int = K.N_SPECTRUM, window_thz=K.SPECTRUM_WINDOW_THZ):
    """A ``Spectrum`` whose amplified field is the mean of FROG-retrieved
    spectral intensities (``measured.FrogSpectral``), on the model's usual
    5000-sample window: the twin's input spectrum taken from the laser's own
    output (self-phase modulation then acts on it once more, a small error
    at B of a few rad on a stretched pulse). No gain is applied (g = 1): the
    measured spectrum is already amplified. Built on the host, never saved."""
    from temporl_jax.physics.spectra import SpectrumError, _build, central_frequency

    lo, hi = float(window_thz[0]), float(window_thz[1])
    grid = np.linspace(lo, hi, n)
    acc = np.zeros(n)
    for s in spectral_exports:
        f = np.asarray(s.frequency_thz, np.float64)
        order = np.argsort(f)
        acc += np.interp(grid, f[order], np.clip(np.nan_to_num(s.intensity[order]), 0, None), left=0.0, right=0.0)
    if not np.any(acc > 0):
        raise SpectrumError("FROG spectra: no intensity inside the model's window "
                            f"{lo:.3f}-{hi:.3f} THz")
    field = np.sqrt(acc / acc.max())
    f0 = central_frequency(grid, field)
    return _build(grid, field, np.ones(n), f0, True, "frog")
