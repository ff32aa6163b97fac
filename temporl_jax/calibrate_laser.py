"""Calibration by inference: the twin's unknowns fitted to measured FROG pulses.

The data: for each measured stretcher setting (the device's beta2..beta5),
the FROG's retrieved temporal intensity and spectral intensity. The model:
:mod:`temporl_jax.twin` (the paper's physics plus default-off additions).
The fit: every configuration jointly, through the differentiable model.

Likelihood. Per configuration, the area-normalised temporal profile (the
model's, resampled on the measured grid at the cross-correlation's best lag,
in the better of the two time directions: SHG-FROG cannot tell them apart,
and each retrieval picks one on its own) and the retrieved spectral
intensity (max 1; it carries B: self-phase modulation of a chirped pulse
reshapes it), each with Gaussian residuals of one scale per kind, estimated
from the fit (empirical Bayes). Prior: independent Gaussians on the scaled
parameters (``Param.scale`` wide, centred on the paper's laser), weak.

Which unknowns: a ``Variant`` names the free parameters; variants are
compared by leave-one-out prediction (``leave_one_out``), not training fit.
Multi-start L-BFGS (scipy) on the jitted loss and gradient: the loss has
several basins (the sign of the net TOD, the time direction). Posterior:
a Laplace approximation at the best fit (``laplace``), checked against a
random-walk Metropolis run on the same jitted log posterior (``metropolis``).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import twin as T
from .measured import MeasuredDataset

__all__ = ["Param", "PARAMS", "Variant", "VARIANTS", "CalibData", "prepare", "make_loss", "fit", "laplace",
           "metropolis", "leave_one_out", "theta_to_twin", "FitResult"]


class Param(NamedTuple):
    name: str
    base: float  # physical value at theta = 0 (the paper's laser)
    scale: float  # physical units per unit theta (and the prior's standard deviation)
    lo: float = -np.inf  # bounds on theta
    hi: float = np.inf


PARAMS = {p.name: p for p in (
    Param("b_integral", 2.0, 1.5, -2.0 / 1.5, 8.0),  # B >= 0
    Param("compressor_gdd_ps2", -267.422, 4.0),
    Param("compressor_tod_ps3", 2.384, 4.0),
    Param("compressor_fod_ps4", -0.0954893, 4.0),
    Param("compressor_ps5", 0.0, 4.0),
    Param("scale3", 1.0, 1.0), Param("scale4", 1.0, 1.0), Param("scale5", 1.0, 1.0),
    Param("stretcher_shift_thz", 0.0, 0.1),
    Param("frog_blur_ps", 0.0, 0.5, 0.0, 4.0),
    *[Param(f"shape{k}", 0.0, 1.0) for k in range(len(T.SHAPE_CENTRES_THZ))],
)}
XI = ("b_integral", "compressor_gdd_ps2", "compressor_tod_ps3", "compressor_fod_ps4")
SHAPE = tuple(f"shape{k}" for k in range(len(T.SHAPE_CENTRES_THZ)))


@dataclasses.dataclass(frozen=True)
class Variant:
    """A model of the laser: the free parameters and whether beta5 is applied."""

    name: str
    free: tuple
    fifth_order: bool = False
    fixed: tuple = ()  # (name, physical value) pairs held away from the base, e.g. a sign convention

    def describe(self) -> str:
        extra = [n for n in self.free if n not in XI]
        return (f"B + compressor GDD/TOD/FOD{' + ' + ', '.join(extra) if extra else ''}"
                f"{'; beta5 applied' if self.fifth_order else ''}"
                f"{'; ' + ', '.join(f'{k} = {v:g}' for k, v in self.fixed) if self.fixed else ''}")


SCALES = ("scale3", "scale4", "scale5")
VARIANTS = (
    Variant("paper", XI),
    Variant("beta5", XI, fifth_order=True),
    Variant("beta5+shape", XI + SHAPE, fifth_order=True),
    Variant("beta5+scales", XI + SCALES, fifth_order=True),
    Variant("beta5+shape+scales", XI + SHAPE + SCALES, fifth_order=True),
    Variant("beta5+shape+scales+blur", XI + SHAPE + SCALES + ("frog_blur_ps",), fifth_order=True),
)
EXTRA_VARIANTS = (  # candidates one can name (--variants), outside the default set
    Variant("beta5+shape+c5", XI + SHAPE + ("compressor_ps5",), fifth_order=True),
    Variant("beta5+shape+shift", XI + SHAPE + ("stretcher_shift_thz",), fifth_order=True),
    Variant("all", XI + SHAPE + SCALES + ("compressor_ps5", "stretcher_shift_thz", "frog_blur_ps"),
            fifth_order=True),
)


def theta_to_twin(theta, variant: Variant) -> T.TwinParams:
    """Scaled free parameters (traced) -> TwinParams."""
    val = {n: jnp.asarray(PARAMS[n].base) for n in PARAMS}
    val.update({k: jnp.asarray(v) for k, v in variant.fixed})
    for i, n in enumerate(variant.free):
        val[n] = PARAMS[n].base + PARAMS[n].scale * theta[i]
    return T.TwinParams(
        b_integral=val["b_integral"], compressor_gdd_ps2=val["compressor_gdd_ps2"],
        compressor_tod_ps3=val["compressor_tod_ps3"], compressor_fod_ps4=val["compressor_fod_ps4"],
        compressor_ps5=val["compressor_ps5"],
        stretcher_scale=jnp.stack([jnp.asarray(1.0), val["scale3"], val["scale4"], val["scale5"]]),
        stretcher_shift_thz=val["stretcher_shift_thz"], shape=jnp.stack([val[n] for n in SHAPE]),
        frog_blur_ps=val["frog_blur_ps"], fifth_order=variant.fifth_order)


class CalibData(NamedTuple):
    """The measurements as arrays (never saved): one row per configuration."""

    beta: jax.Array  # (C, 4) ps^k
    t_meas: jax.Array  # (C, L) ps
    i_meas: jax.Array  # (C, L) area-normalised (1/ps)
    f_meas: jax.Array  # (C, S) THz offsets from the model's f0
    s_meas: jax.Array  # (C, S) spectral intensity, max 1
    s_weight: jax.Array  # (C, S) 1 inside the model's frequency window, else 0


def prepare(ds: MeasuredDataset, model) -> CalibData:
    f0 = float(model.f0_thz)
    span = float(model.omega_ps[-1]) / (2 * np.pi), float(model.omega_ps[0]) / (2 * np.pi)
    rows = []
    for c in ds.configs:
        t = c.temporal.time_ps
        i = np.nan_to_num(c.temporal.intensity)
        i = i / (i.sum() * np.mean(np.diff(t)))
        f = c.spectral.frequency_thz - f0
        s = np.nan_to_num(c.spectral.intensity)
        w = ((f > span[1]) & (f < span[0])).astype(np.float64)
        rows.append((np.asarray(c.beta_ps), t, i, f, s, w))
    return CalibData(*[jnp.asarray(np.stack(col)) for col in zip(*rows)])


_LAGS = np.arange(-4.0, 4.0 + 1e-9, 0.05)  # ps, scanned about the peak-to-peak offset


def _interp_uniform(q, t0, dt, y):
    """Linear interpolation of samples y on the uniform grid t0 + k dt (zero outside)."""
    u = (q - t0) / dt
    k = jnp.floor(u)
    a = u - k
    k = k.astype(jnp.int32)
    n = y.shape[-1]
    inside = (k >= 0) & (k < n - 1)
    kc = jnp.clip(k, 0, n - 2)
    return jnp.where(inside, y[kc] * (1 - a) + y[kc + 1] * a, 0.0)


def _aligned(model, profile, t_meas, i_meas, sign):
    """The model's area-normalised profile at sign * t, aligned to the measurement
    by cross-correlation (the lag under stop_gradient), on the measured grid."""
    tm = model.time_ps
    prof = profile if sign > 0 else profile[::-1]
    start = tm[0] if sign > 0 else -tm[-1]
    dt_model = tm[1] - tm[0]
    t_peak = start + dt_model * jnp.argmax(prof)
    t0 = t_peak - t_meas[jnp.argmax(i_meas)]
    grid = t_meas[None, :] + (t0 + jnp.asarray(_LAGS, tm.dtype))[:, None]
    shifted = _interp_uniform(jax.lax.stop_gradient(grid), start, dt_model, jax.lax.stop_gradient(prof))
    best = jnp.argmax(shifted @ i_meas)
    q = jax.lax.stop_gradient(grid[best])
    y = _interp_uniform(q, start, dt_model, prof)
    dt = t_meas[1] - t_meas[0]
    return y / (jnp.sum(y) * dt)


def residuals(model, twin, data: CalibData, c, free=()):
    """(temporal residual of the better branch, its branch (0 direct, 1 reversed),
    spectral residual) of configuration row ``c`` (an int, or traced under vmap)."""
    row = jax.tree.map(lambda a: a[c], data)
    e3 = T.twin_spectrum(model, twin, row.beta)
    lay = T.P._raw_layout(model, e3)
    prof = T.P._layout_to_natural(lay / jnp.max(lay))
    if "frog_blur_ps" in free:
        prof = T.blur(model, prof, twin.frog_blur_ps)
    r = [_aligned(model, prof, row.t_meas, row.i_meas, s) - row.i_meas for s in (1, -1)]
    ss = jnp.stack([jnp.sum(v**2) for v in r])
    branch = jnp.argmin(ss)
    rt = jnp.where(branch == 0, r[0], r[1])
    spec = T.P._abs2(e3)
    spec = spec / jnp.max(spec)
    f_model = model.omega_ps / (2 * np.pi)
    rs = (jnp.interp(row.f_meas, f_model, spec, left=0.0, right=0.0) - row.s_meas) * row.s_weight
    return rt, branch, rs


def make_loss(model, data: CalibData, variant: Variant, rows, *, sigma_t: float, sigma_s: float,
              prior: bool = True):
    """Negative log posterior (up to a constant) of scaled theta over ``rows``
    (the configurations vectorised: one trace, whatever their number)."""
    rows = jnp.asarray([int(r) for r in rows], jnp.int32)

    def loss(theta):
        twin = theta_to_twin(theta, variant)
        rt, _, rs = jax.vmap(lambda c: residuals(model, twin, data, c, variant.free))(rows)
        total = 0.5 * jnp.sum(rt**2) / sigma_t**2 + 0.5 * jnp.sum(rs**2) / sigma_s**2
        if prior:
            total = total + 0.5 * jnp.sum(theta**2)
        return total

    return loss


class FitResult(NamedTuple):
    theta: np.ndarray
    loss: float
    starts: list  # (start theta, final loss) per start
    sigma_t: float
    sigma_s: float


def _starts(variant: Variant, n: int, key) -> np.ndarray:
    """Start points: the paper's laser, then random draws; GDD and TOD spread
    over the basins (net GDD of a few ps^2 either way, net TOD of either sign)."""
    rng = np.random.default_rng(key)
    d = len(variant.free)
    out = [np.zeros(d)]
    idx = {n_: i for i, n_ in enumerate(variant.free)}
    for _ in range(n - 1):
        th = rng.normal(0.0, 0.3, d)
        th[idx["compressor_gdd_ps2"]] = rng.uniform(-2.0, 0.25)  # -275 .. -266 ps^2
        th[idx["compressor_tod_ps3"]] = rng.uniform(-1.0, 2.0)
        th[idx["b_integral"]] = rng.uniform(-1.0, 1.5)
        out.append(th)
    return np.stack(out)


def _lbfgs(fun, x0, bounds, maxiter):
    from scipy.optimize import minimize

    def f(x):
        v, g = fun(jnp.asarray(x))
        return float(v), np.asarray(g, np.float64)

    r = minimize(f, x0, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": maxiter})
    return r.x, float(r.fun)


def fit(model, data: CalibData, variant: Variant, rows, *, starts: int = 8, maxiter: int = 200, seed: int = 0,
        sigma_t: float = 0.02, sigma_s: float = 0.05, refine_sigma: bool = True) -> FitResult:
    """Multi-start MAP fit over ``rows``; with ``refine_sigma`` the residual
    scales are re-estimated from the best fit and the fit repeated from it."""
    bounds = [(PARAMS[n].lo, PARAMS[n].hi) for n in variant.free]
    vg = jax.jit(jax.value_and_grad(make_loss(model, data, variant, rows, sigma_t=sigma_t, sigma_s=sigma_s)))
    tried = []
    for x0 in _starts(variant, starts, seed):
        x, v = _lbfgs(vg, x0, bounds, maxiter)
        tried.append((x, v))
    best = min(tried, key=lambda z: z[1])[0]
    if refine_sigma:
        sigma_t, sigma_s = residual_scales(model, data, variant, rows, best)
        vg = jax.jit(jax.value_and_grad(make_loss(model, data, variant, rows, sigma_t=sigma_t, sigma_s=sigma_s)))
        best, _ = _lbfgs(vg, best, bounds, maxiter)
    v = float(vg(jnp.asarray(best))[0])
    return FitResult(np.asarray(best), v, [(x.tolist(), float(f)) for x, f in tried], sigma_t, sigma_s)


def residual_scales(model, data, variant, rows, theta):
    """RMS temporal and spectral residuals at theta (the likelihood's scales)."""
    twin = theta_to_twin(jnp.asarray(theta), variant)
    rt, rs, ns = [], [], 0.0
    for c in rows:
        a, _, b = residuals(model, twin, data, c, variant.free)
        rt.append(np.asarray(a))
        rs.append(np.asarray(b))
        ns += float(jnp.sum(data.s_weight[c] * (data.s_meas[c] > 1e-3)))
    st = float(np.sqrt(np.mean(np.concatenate(rt) ** 2)))
    ss = float(np.sqrt(np.sum(np.concatenate(rs) ** 2) / max(ns, 1.0)))
    return max(st, 1e-4), max(ss, 1e-4)


def laplace(model, data, variant, rows, res: FitResult):
    """Gaussian posterior at the fit: (mean theta, covariance of theta)."""
    loss = make_loss(model, data, variant, rows, sigma_t=res.sigma_t, sigma_s=res.sigma_s)
    h = np.asarray(jax.jit(jax.hessian(loss))(jnp.asarray(res.theta)), np.float64)
    h = 0.5 * (h + h.T)
    w, v = np.linalg.eigh(h)
    w = np.maximum(w, 1e-6)  # a flat direction gets a wide (prior-sized at most) interval
    return res.theta, (v / w) @ v.T


def metropolis(model, data, variant, rows, res: FitResult, cov, *, steps: int = 2000, seed: int = 0,
               scale: float = 0.7):
    """Random-walk Metropolis on the same log posterior, proposals from the
    Laplace covariance (scaled by ``scale * 2.4 / sqrt(d)``), in one lax.scan.
    Returns (samples (steps, d), acceptance rate)."""
    loss = make_loss(model, data, variant, rows, sigma_t=res.sigma_t, sigma_s=res.sigma_s)
    lo = jnp.asarray([PARAMS[n].lo for n in variant.free])
    hi = jnp.asarray([PARAMS[n].hi for n in variant.free])
    d = len(variant.free)
    chol = jnp.asarray(np.linalg.cholesky(cov + 1e-12 * np.eye(d))) * (scale * 2.4 / np.sqrt(d))

    def logp(th):
        inside = jnp.all((th >= lo) & (th <= hi))
        return jnp.where(inside, -loss(th), -jnp.inf)

    def step(carry, key):
        th, lp = carry
        k1, k2 = jax.random.split(key)
        prop = th + chol @ jax.random.normal(k1, (d,), th.dtype)
        lp_new = logp(prop)
        accept = jnp.log(jax.random.uniform(k2, (), th.dtype)) < lp_new - lp
        th = jnp.where(accept, prop, th)
        lp = jnp.where(accept, lp_new, lp)
        return (th, lp), (th, accept)

    th0 = jnp.asarray(res.theta)
    keys = jax.random.split(jax.random.PRNGKey(seed), steps)
    _, (samples, acc) = jax.jit(lambda k: jax.lax.scan(step, (th0, logp(th0)), k))(keys)
    return np.asarray(samples), float(np.mean(acc))


def leave_one_out(model, data, variant, names, predict, **fit_kw):
    """Fit on every configuration but one, predict the one left out, every way
    round. ``predict(twin, row)`` -> dict of metrics. Returns a list of
    ``{"left_out": name, "theta": [...], **metrics}``."""
    out = []
    n = len(names)
    for k in range(n):
        rows = [r for r in range(n) if r != k]
        res = fit(model, data, variant, rows, **fit_kw)
        out.append({"left_out": names[k], "theta": res.theta.tolist(),
                    **predict(theta_to_twin(jnp.asarray(res.theta), variant), k)})
    return out


def synthetic_dataset(model, twin, betas, *, seed: int = 0, peak_counts: float = 1e3, background: float = 2e-3,
                      n_time: int = 128, dt_ps: float = 0.273):
    """A dataset made by the twin itself, as a FROG would export it: for each
    stretcher setting, the temporal intensity on an ``n_time`` x ``dt_ps``
    grid about the peak and the output spectrum on 128 wavelengths, each with
    counting noise (Poisson, ``peak_counts`` at the peak) and a background
    (Gaussian, ``background`` of the peak), clipped at 0 and renormalised;
    the time direction of every other configuration reversed (an SHG-FROG
    retrieval picks one at random). For tests of the calibration."""
    from .measured import FrogSpectral, FrogTemporal, MeasuredConfig, MeasuredDataset

    rng = np.random.default_rng(seed)
    t_model = np.asarray(model.time_ps, np.float64)
    f_model = np.asarray(model.omega_ps, np.float64) / (2 * np.pi) + float(model.f0_thz)
    lam = np.linspace(299792458.0 / (f_model[-1] * 1e3), 299792458.0 / (f_model[0] * 1e3), 128)[::-1]
    configs = []

    def noisy(y):
        y = rng.poisson(np.clip(y, 0, None) * peak_counts) / peak_counts + rng.normal(0, background, y.shape)
        y = np.clip(y, 0, None)
        return y / y.max()

    for k, beta in enumerate(betas):
        beta = tuple(float(b) for b in beta) + (0.0,) * (4 - len(beta))
        prof = np.asarray(T.twin_profile(model, twin, jnp.asarray(beta if twin.fifth_order else beta[:3])),
                          np.float64)
        if k % 2:
            t_src, prof = -t_model[::-1], prof[::-1]
        else:
            t_src = t_model
        tm = (np.arange(n_time) - n_time // 2) * dt_ps
        i = noisy(np.interp(tm + t_src[int(np.argmax(prof))] + rng.uniform(-1, 1), t_src, prof))
        spec = np.asarray(T.twin_output_spectrum(model, twin, jnp.asarray(beta if twin.fifth_order else beta[:3])))
        f = 299792458.0 / (lam * 1e-9) * 1e-12
        s = noisy(np.interp(f, f_model, spec, left=0.0, right=0.0))
        configs.append(MeasuredConfig(
            name=str(k + 1), beta_ps=beta,
            spectral=FrogSpectral(wavelength_nm=lam, intensity=s, phase_rad=np.full(lam.shape, np.nan)),
            temporal=FrogTemporal(time_fs=tm * 1e3, intensity=i, tl_intensity=None)))
    return MeasuredDataset(folder="synthetic", configs=tuple(configs), description="made by the twin")
