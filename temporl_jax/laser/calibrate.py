"""Calibration by inference: the twin's unknowns fitted to measured FROG pulses.

The data: for each measured stretcher setting (the device's beta2..beta5),
the FROG's retrieved temporal intensity and spectral intensity. The model:
:mod:`temporl_jax.laser.twin` (the paper's physics plus default-off additions).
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

from temporl_jax.laser import twin as T
from temporl_jax.laser.measured import MeasuredDataset

__all__ = ["Param", "PARAMS", "Variant", "VARIANTS", "CalibData", "prepare", "make_loss", "fit", "laplace",
           "metropolis", "leave_one_out", "theta_to_twin", "FitResult", "DEVICE_WL_OFFSET", "DEVICE_WL_OFFSET_RED",
           "resolve_variant", "device_centre_shift_thz", "setpoint_dataset"]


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
    Param("scale2", 1.0, 1.0), Param("scale3", 1.0, 1.0), Param("scale4", 1.0, 1.0), Param("scale5", 1.0, 1.0),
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
    # "beta": the stretcher is the device's beta estimates; "setpoints": its setpoints D2..D4 instead
    # (``setpoint_dataset``), each order's gain a free scale (ps^k per setpoint unit)
    stretcher_input: str = "beta"

    def describe(self) -> str:
        extra = [n for n in self.free if n not in XI]
        if self.stretcher_input == "setpoints":
            return (f"B + compressor GDD/TOD/FOD{' + shape' if SHAPE[0] in self.free else ''}; the stretcher from the "
                    "device's setpoints D2-D4, one free gain per order (ps^k per unit) in place of its beta")
        fixed = [f"{k} = {v:.4g}" if not isinstance(v, str) else f"{k} from {v}" for k, v in self.fixed]
        return (f"B + compressor GDD/TOD/FOD{' + ' + ', '.join(extra) if extra else ''}"
                f"{'; beta5 applied' if self.fifth_order else ''}"
                f"{'; ' + ', '.join(fixed) if fixed else ''}")


# A fixed value read from the dataset (``resolve_variant``): the wavelength offset the device states
# (configs.json: readback, else setpoint, ``WL_offset`` nm), as the shift of the frequency it takes its
# beta about: its expansion centre that many nm to the blue of the spectrum's centre f0.
DEVICE_WL_OFFSET = "the device's WL_offset (configs.json, nm)"
DEVICE_WL_OFFSET_RED = "minus the device's WL_offset (configs.json, nm)"  # the other sign


def device_centre_shift_thz(ds: MeasuredDataset, f0_thz: float) -> float | None:
    """``c * WL_offset / lambda0^2`` (THz) for the dataset's one stated WL offset (None where no
    configuration states one); ValueError where the configurations state different ones (one shift
    serves every configuration)."""
    found = set()
    for c in ds.configs:
        meta = c.meta if isinstance(c.meta, dict) else {}
        for key in ("readback", "setpoints"):
            v = meta.get(key, {}).get("WL_offset") if isinstance(meta.get(key), dict) else None
            if isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v):
                found.add((c.name, float(v)))
                break
    if not found:
        return None
    offsets = {v for _, v in found}
    if len(offsets) > 1 or len(found) != len(ds.configs):
        raise ValueError(f"{ds.folder}: the configurations state WL offsets {sorted(found)}; the variants with "
                         "the device's WL offset take one offset, stated by every configuration")
    lam0_nm = 299792.458 / float(f0_thz)
    return 299792.458 * offsets.pop() / lam0_nm**2


def setpoint_dataset(ds: MeasuredDataset) -> MeasuredDataset:
    """The dataset with each configuration's stretcher taken from the device's setpoints D2-D4 (readback,
    else setpoint; configs.json) instead of its beta estimates: beta_k = ref_k + D_k (the nominal
    stretcher ``twin.REF_STRETCHER_PS`` plus the setpoint, beta5 0), so that a variant's per-order scale
    (``stretcher_scale``: ``ref + scale (beta - ref)``) is the gain of the device's setpoint in ps^k per
    unit, and a constant offset is the compressor's. ValueError naming the configuration without them."""
    import dataclasses as dc

    out = []
    for c in ds.configs:
        meta = c.meta if isinstance(c.meta, dict) else {}
        got = []
        for k in ("D2", "D3", "D4"):
            v = next((meta[key][k] for key in ("readback", "setpoints") if isinstance(meta.get(key), dict)
                      and isinstance(meta[key].get(k), (int, float)) and not isinstance(meta[key].get(k), bool)), None)
            if v is None or not np.isfinite(v):
                raise ValueError(f"{ds.folder}: configs.{c.name} states no setpoint {k} (readback or setpoints)")
            got.append(float(v))
        beta = tuple(float(r + d) for r, d in zip(T.REF_STRETCHER_PS[:3], got)) + (0.0,)
        out.append(dc.replace(c, beta_ps=beta))
    return dc.replace(ds, configs=tuple(out))


def resolve_variant(variant: "Variant", ds: MeasuredDataset, f0_thz: float) -> "Variant | None":
    """``variant`` with its dataset-read fixed values filled in (``DEVICE_WL_OFFSET``); None where the
    dataset states no such value (the variant does not apply to it)."""
    signs = {DEVICE_WL_OFFSET: 1.0, DEVICE_WL_OFFSET_RED: -1.0}
    if not any(isinstance(v, str) and v in signs for _, v in variant.fixed):
        return variant
    shift = device_centre_shift_thz(ds, f0_thz)
    if shift is None:
        return None
    return dataclasses.replace(variant, fixed=tuple((k, signs[v] * shift if isinstance(v, str) and v in signs else v)
                                                    for k, v in variant.fixed))


SCALES = ("scale2", "scale3", "scale4", "scale5")
VARIANTS = (
    Variant("paper", XI),
    Variant("beta5", XI, fifth_order=True),
    Variant("beta5+shape", XI + SHAPE, fifth_order=True),
    Variant("beta5+scales", XI + SCALES, fifth_order=True),
    Variant("beta5+shape+scales", XI + SHAPE + SCALES, fifth_order=True),
    Variant("beta5+shape+wl", XI + SHAPE, fifth_order=True, fixed=(("stretcher_shift_thz", DEVICE_WL_OFFSET),)),
)
EXTRA_VARIANTS = (  # candidates one can name (--variants), outside the default set
    Variant("beta5+shape+scales+blur", XI + SHAPE + SCALES + ("frog_blur_ps",), fifth_order=True),
    Variant("beta5+shape+c5", XI + SHAPE + ("compressor_ps5",), fifth_order=True),
    Variant("beta5+shape+shift", XI + SHAPE + ("stretcher_shift_thz",), fifth_order=True),
    Variant("beta5+shape+wl-red", XI + SHAPE, fifth_order=True,
            fixed=(("stretcher_shift_thz", DEVICE_WL_OFFSET_RED),)),
    Variant("setpoints", XI + SCALES[:3], stretcher_input="setpoints"),
    Variant("setpoints+shape", XI + SHAPE + SCALES[:3], stretcher_input="setpoints"),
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
        stretcher_scale=jnp.stack([val["scale2"], val["scale3"], val["scale4"], val["scale5"]]),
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
    d2_meas: jax.Array  # (C, S) second difference of the retrieved spectral phase (rad), 0 where unknown
    d2_weight: jax.Array  # (C, S) the spectral intensity where d2_meas is known (0: no phase term)


def _phase_curvature(phase, intensity, window):
    """Second differences of a retrieved spectral phase (insensitive to its
    constant and linear parts: a FROG cannot see them) and their weights."""
    d2 = np.zeros_like(phase)
    w = np.zeros_like(phase)
    d2[1:-1] = phase[2:] - 2 * phase[1:-1] + phase[:-2]
    ok = np.zeros(phase.shape, bool)
    ok[1:-1] = np.isfinite(d2[1:-1]) & (intensity[1:-1] > 0.01) & (window[2:] * window[:-2] > 0)
    w[ok] = intensity[ok]
    return np.where(ok, d2, 0.0), w


def prepare(ds: MeasuredDataset, model, *, phase: bool = True) -> CalibData:
    """The dataset as arrays on the model's frequencies; ``phase``: include the
    retrieved spectral phase's curvature in the likelihood."""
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
        d2, dw = _phase_curvature(np.asarray(c.spectral.phase_rad, np.float64), s, w)
        rows.append((np.asarray(c.beta_ps), t, i, f, s, w, d2, dw if phase else 0 * dw))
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
    # the output phase's curvature at the FROG's frequencies: E[k+1] E[k-1] E*[k]^2
    # cancels any constant and linear phase; the reversed branch sees -phi
    e = jnp.interp(row.f_meas, f_model, jnp.real(e3)) + 1j * jnp.interp(row.f_meas, f_model, jnp.imag(e3))
    z = jnp.pad(e[2:] * e[:-2] * jnp.conj(e[1:-1]) ** 2, (1, 1), constant_values=1.0)
    d2 = jnp.angle(jnp.where(row.d2_weight > 0, z, 1.0))
    sign = 1.0 - 2.0 * branch
    rp = (d2 - sign * row.d2_meas) * jnp.sqrt(row.d2_weight)
    return rt, branch, rs, rp


def _loss_fn(model, data: CalibData, variant: Variant):
    """loss(theta, weights (C,), sigma_t, sigma_s, sigma_p): the negative log posterior
    (up to a constant) with configuration c counted weights[c] times (0: left
    out). Every configuration is one row of a vmap: one trace whatever the
    rows, and the weights and scales are data, so one compilation serves every
    leave-one-out fold and both passes of ``fit``."""

    def loss(theta, weights, sigma_t, sigma_s, sigma_p):
        twin = theta_to_twin(theta, variant)
        rt, _, rs, rp = jax.vmap(lambda c: residuals(model, twin, data, c, variant.free))(
            jnp.arange(data.beta.shape[0]))
        per = (0.5 * jnp.sum(rt**2, -1) / sigma_t**2 + 0.5 * jnp.sum(rs**2, -1) / sigma_s**2
               + 0.5 * jnp.sum(rp**2, -1) / sigma_p**2)
        return jnp.sum(weights * per) + 0.5 * jnp.sum(theta**2)

    return loss


_COMPILED = {}


def _compiled(model, data, variant):
    """(value_and_grad, hessian, residuals of every row) jitted once per (model, data, variant)."""
    key = (id(model), id(data), variant)
    if key not in _COMPILED:
        loss = _loss_fn(model, data, variant)

        def all_residuals(theta):
            twin = theta_to_twin(theta, variant)
            return jax.vmap(lambda c: residuals(model, twin, data, c, variant.free))(jnp.arange(data.beta.shape[0]))

        _COMPILED.clear()  # one problem at a time: the compiled programs hold the model
        _COMPILED[key] = (model, data, T.safe_jit(jax.value_and_grad(loss)), T.safe_jit(jax.hessian(loss)),
                          T.safe_jit(all_residuals))
    return _COMPILED[key][2:]


def _weights(data, rows):
    w = np.zeros(data.beta.shape[0])
    w[[int(r) for r in rows]] = 1.0
    return jnp.asarray(w)


def make_loss(model, data: CalibData, variant: Variant, rows, *, sigma_t: float, sigma_s: float,
              sigma_p: float = 0.05):
    """Negative log posterior (up to a constant) of scaled theta over ``rows``."""
    loss = _loss_fn(model, data, variant)
    w = _weights(data, rows)
    return lambda theta: loss(theta, w, sigma_t, sigma_s, sigma_p)


class FitResult(NamedTuple):
    theta: np.ndarray
    loss: float
    starts: list  # (start theta, final loss) per start
    sigma_t: float
    sigma_s: float
    sigma_p: float  # of the spectral phase curvature (rad)


def _starts(variant: Variant, n: int, key) -> np.ndarray:
    """Start points: the paper's laser, then random draws; GDD and TOD spread
    over the basins (net GDD of a few ps^2 either way, net TOD of either sign),
    the device-beta scales of either sign (its sign conventions)."""
    rng = np.random.default_rng(key)
    d = len(variant.free)
    out = [np.zeros(d)]
    idx = {n_: i for i, n_ in enumerate(variant.free)}
    for _ in range(n - 1):
        th = rng.normal(0.0, 0.3, d)
        th[idx["compressor_gdd_ps2"]] = rng.uniform(-2.0, 0.25)  # -275 .. -266 ps^2
        th[idx["compressor_tod_ps3"]] = rng.uniform(-1.0, 2.0)
        th[idx["b_integral"]] = rng.uniform(-1.0, 1.5)
        for name in SCALES:  # either sign convention of the device's beta, |scale| 0.2 .. 1.2
            if name in idx:
                th[idx[name]] = rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 1.2) - 1.0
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
        sigma_t: float = 0.02, sigma_s: float = 0.05, sigma_p: float = 0.05, refine_sigma: bool = True) -> FitResult:
    """Multi-start MAP fit over ``rows``; with ``refine_sigma`` the residual
    scales are re-estimated from the best fit and the fit repeated from it."""
    bounds = [(PARAMS[n].lo, PARAMS[n].hi) for n in variant.free]
    vg_all, _, _ = _compiled(model, data, variant)
    w = _weights(data, rows)
    vg = lambda th: vg_all(th, w, sigma_t, sigma_s, sigma_p)  # noqa: E731
    tried = []
    for x0 in _starts(variant, starts, seed):
        x, v = _lbfgs(vg, x0, bounds, maxiter)
        tried.append((x, v))
    best = min(tried, key=lambda z: z[1])[0]
    if refine_sigma:
        sigma_t, sigma_s, sigma_p = residual_scales(model, data, variant, rows, best)
        best, _ = _lbfgs(lambda th: vg_all(th, w, sigma_t, sigma_s, sigma_p), best, bounds, maxiter)
    v = float(vg_all(jnp.asarray(best), w, sigma_t, sigma_s, sigma_p)[0])
    return FitResult(np.asarray(best), v, [(x.tolist(), float(f)) for x, f in tried], sigma_t, sigma_s, sigma_p)


def residual_scales(model, data, variant, rows, theta):
    """RMS temporal and spectral residuals at theta over ``rows`` (the likelihood's scales)."""
    _, _, res_all = _compiled(model, data, variant)
    rt, _, rs, rp = (np.asarray(v) for v in res_all(jnp.asarray(theta)))
    rows = [int(r) for r in rows]
    ns = float(np.sum(np.asarray(data.s_weight)[rows] * (np.asarray(data.s_meas)[rows] > 1e-3)))
    st = float(np.sqrt(np.mean(rt[rows] ** 2)))
    ss = float(np.sqrt(np.sum(rs[rows] ** 2) / max(ns, 1.0)))
    wp = float(np.sum(np.asarray(data.d2_weight)[rows]))
    sp = float(np.sqrt(np.sum(rp[rows] ** 2) / wp)) if wp > 0 else 1.0
    return max(st, 1e-4), max(ss, 1e-4), max(sp, 1e-4)


def branches(model, data, variant, theta):
    """The matched time direction of every configuration (0 direct, 1 reversed)."""
    return np.asarray(_compiled(model, data, variant)[2](jnp.asarray(theta))[1])


def laplace(model, data, variant, rows, res: FitResult):
    """Gaussian posterior at the fit: (mean theta, covariance of theta)."""
    _, hess, _ = _compiled(model, data, variant)
    h = np.asarray(hess(jnp.asarray(res.theta), _weights(data, rows), res.sigma_t, res.sigma_s, res.sigma_p),
                   np.float64)
    h = 0.5 * (h + h.T)
    w, v = np.linalg.eigh(h)
    # Curvature below the prior's own (1 per scaled unit: a fit stopped short
    # of the minimum, or the loss's kinks) is floored there: no interval wider
    # than the prior's.
    w = np.maximum(w, 1.0)
    return res.theta, (v / w) @ v.T


def metropolis(model, data, variant, rows, res: FitResult, cov, *, steps: int = 2000, seed: int = 0,
               scale: float = 0.7, return_logp: bool = False):
    """Random-walk Metropolis on the same log posterior, proposals from the
    Laplace covariance (scaled by ``scale * 2.4 / sqrt(d)``), in one lax.scan.
    Returns (samples (steps, d), acceptance rate[, log posterior per step])."""
    loss = make_loss(model, data, variant, rows, sigma_t=res.sigma_t, sigma_s=res.sigma_s, sigma_p=res.sigma_p)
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
        return (th, lp), (th, accept, lp)

    th0 = jnp.asarray(res.theta)
    keys = jax.random.split(jax.random.PRNGKey(seed), steps)
    _, (samples, acc, lps) = T.safe_jit(lambda k: jax.lax.scan(step, (th0, logp(th0)), k))(keys)
    if return_logp:
        return np.asarray(samples), float(np.mean(acc)), np.asarray(lps)
    return np.asarray(samples), float(np.mean(acc))


def refit_from(model, data, variant, rows, theta0, res: FitResult, maxiter: int = 200) -> FitResult:
    """The fit restarted from ``theta0`` (e.g. the best point a sampler met)
    at ``res``'s residual scales; ``res`` itself where that is no better."""
    bounds = [(PARAMS[n].lo, PARAMS[n].hi) for n in variant.free]
    vg_all, _, _ = _compiled(model, data, variant)
    w = _weights(data, rows)
    x, v = _lbfgs(lambda th: vg_all(th, w, res.sigma_t, res.sigma_s, res.sigma_p), np.asarray(theta0), bounds,
                  maxiter)
    if v >= res.loss:
        return res
    return res._replace(theta=np.asarray(x), loss=v)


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
    from temporl_jax.laser.measured import FrogSpectral, FrogTemporal, MeasuredConfig, MeasuredDataset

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
