"""A model-based controller: calibrate the digital twin online, then go to its optimum.

The physics is differentiable in the laser parameters xi as well as in the
knobs, so a controller that knows the model up to xi can learn xi from the
shots it fires. After every shot it fits xi-hat to its readings through the
model, then moves (safely: no knob more than 10 % of its range per shot)
towards the twin's optimum x*(xi-hat), probing where the readings leave xi
ambiguous. Two kinds of reading: the scalars a photodiode and an
autocorrelator give (x = PI / PI_TL and the FWHM, ps), or an SHG-FROG trace.

The fit (``Settings`` sets every number below):

- unknowns theta: the fitted components of xi (``fit``, default B and the
  compressor GDD) in units of their prior standard deviation around the
  controller's belief, and with ``drift`` their velocity per shot (xi at a
  shot ``age`` shots before the newest is xi - age * velocity), kept inside
  [``xi_low``, ``xi_high``] (B also inside the table's grid);
- data: the last ``window`` shots, each a residual vector (log reading - log
  twin) / noise for scalars, (reading - twin) / its counting noise per pixel
  for FROG traces; shots that leave the window are folded into a Gaussian
  prior, linearised at the estimate of the moment (a sliding-window
  Gauss-Newton filter), and that prior is carried to the next shot by the
  drift dynamics plus ``process_std`` of random walk per shot, so nothing
  is forgotten on a still laser and old shots fade on a drifting one. A
  leaving shot whose residuals are out of line (chi^2 per reading above
  ``consistency``) is dropped rather than folded, and a whole fit out of line
  sends the prior back to the weak one: a linearisation at a wrong xi would
  otherwise lock it in;
- Levenberg-Marquardt in a ``lax.scan`` (``iterations`` evaluations per
  shot, damping raised on a rejected step, lowered on an accepted one), from
  ``hypotheses`` starts carried from shot to shot; after each fit the worst
  start is replaced, alternately by the best one's mirror image in the GDD
  (the scalar readings hardly tell a positive chirp from a negative one far
  from the crest) and by a draw from the weak prior; the first shot's starts
  are the best points of a ``init_grid`` (B x GDD) grid.

Scalar readings: the fit uses x alone by default (``use_fwhm`` adds the
FWHM). The FWHM reading is the reference's |t1| + |t2| (PHYSICS.md), which
jumps as side lobes cross half maximum and as both crossings fall on one
side of t = 0: fitted beside x at the same weight, it made the loss rugged
enough that 1-2 of 4 noiseless runs on a ramping laser locked into a wrong
xi (x / x* 0.67-0.93 over shots 10-50, against 0.999 with x alone).

The move: the target is the twin's optimum at the predicted xi of the next
shot, read from an ``drift.OptimumTable`` (find_optimum on a grid of B,
shifted for the compressor). Where the fit's curvature leaves the target
uncertain (its predicted standard deviation in normalised GDD or TOD above
``probe_threshold``), the next shot adds a probe of ``probe_gain`` times
that standard deviation (at most ``probe``) along GDD and TOD, signs
alternating shot by shot: on the flanks of the crest the readings tell
which way the optimum lies, at its tip they do not. While the fit disagrees
with its readings (chi^2 per reading above ``probe_chi2``), the probe has its
largest size: the readings so far do not tell the truth from a wrong xi.
Every move is clipped to ``SAFE_LIMIT`` per knob.

Pure JAX: ``first`` / ``ask`` / ``tell`` over pytrees in one ``lax.scan`` over shots vmapped over runs (``drive``;
``run`` fires on the twin, ``controllers.batch`` on a plant, the laser loop runs the three vmapped over one run:
its shots are the batch's bit for bit); the trace: per shot the knobs, reading, true x, xi-hat, probe.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from temporl_jax.physics import frog as F
from temporl_jax.laser.drift import OptimumTable, laser_vector, table_state, vector_laser
from temporl_jax.laser.sensors import FROG_BACKGROUND_COUNTS, FROG_PEAK_COUNTS, frog_noise, frog_variance, scalar_noise
from temporl_jax.physics.optimum import LASER_FIELDS
from temporl_jax.physics.pulse import LaserParams, PulseModel, denormalise, pulse_metrics
from temporl_jax.baselines.core import SAFE_LIMIT

__all__ = ["Settings", "Sensor", "ControlTrace", "run", "controller", "fit_window", "Fit", "Window", "Prior", "drive",
           "predictor", "reading", "READINGS", "make_twin", "first", "ask", "tell", "Pending", "Chosen", "shoot_twin"]

READINGS = ("scalar", "frog")


class Settings(NamedTuple):
    """The controller's static settings (module docstring); units of xi: rad, ps^2, ps^3, ps^4."""

    readings: str = "scalar"
    fit: tuple = ("b_integral", "compressor_gdd_ps2")
    drift: bool = True
    window: int = 4
    hypotheses: int = 3
    iterations: int = 3
    rel_noise: float = 0.02  # assumed relative noise of the scalar readings
    use_fwhm: bool = False  # fit the FWHM reading too (module docstring: why not by default)
    peak_counts: float = FROG_PEAK_COUNTS  # assumed FROG camera counts at the trace's maximum
    background_counts: float = FROG_BACKGROUND_COUNTS
    prior_std: tuple = (1.0, 15.0, 5.0, 0.02)  # around the belief, per xi component
    velocity_std: tuple = (0.02, 0.4, 0.2, 0.001)  # prior on the drift per shot
    process_std: tuple = (0.002, 0.02, 0.01, 0.0001)  # random walk per shot
    init_grid: tuple = (3, 16)  # first-shot starts: B levels x GDD levels over +-2 prior std
    probe_threshold: tuple = (7e-4, 3e-4)  # normalised GDD, TOD
    probe: tuple = (0.004, 0.002)  # largest probe, normalised GDD, TOD
    probe_gain: float = 1.0  # probe = min(probe, probe_gain * target std)
    trust: float = 1.0  # largest LM step per unknown, in prior standard deviations
    xi_low: tuple = (0.1, -300.0, -50.0, -1.0)  # the fit's bounds on xi
    xi_high: tuple = (6.0, -235.0, 50.0, 1.0)
    # residuals beyond ``robust`` sigma grow as c asinh(r / c) (inf: least squares; 3 lost 2 of 4 noiseless
    robust: float = float("inf")  # ramp runs: far from the truth the flattened loss stops pulling the fit back)
    probe_chi2: float = 4.0  # chi^2 per reading above which the controller probes (the fit is in doubt)
    consistency: float = 25.0  # chi^2 per reading above which a fit is out of line with its readings


class ControlTrace(NamedTuple):
    """Every shot of a batch of runs: leading axes (runs, shots), as ``core.Trace`` plus what the twin saw."""

    points: jax.Array  # (S, B, 3) normalised knobs of each shot
    values: jax.Array  # (S, B) true x at each shot
    arrived: jax.Array  # (S, B) True: every shot is the controller's own
    readings: jax.Array  # (S, B, 2) (x, FWHM ps) read, or (S, B, n_freq, n_delay) FROG traces
    xi_hat: jax.Array  # (S, B, 4) xi-hat the shot was chosen with (fitted to the shots before it; shot 1: the belief)
    probed: jax.Array  # (S, B) bool: the shot's setting carried a probe
    target_sd: jax.Array  # (S, B, 2) predicted std of the target's normalised GDD, TOD when the shot was chosen
    fit_loss: jax.Array  # (S, B) the fit's loss per reading (chi^2 / readings; ~1 when twin and noise are right)


def _check(settings: Settings):
    if settings.readings not in READINGS:
        raise ValueError(f"readings must be one of {READINGS}, got {settings.readings!r}")
    fit = settings.fit
    if not fit or any(k not in LASER_FIELDS for k in fit) or len(set(fit)) != len(fit):
        raise ValueError(f"fit must be distinct names from {LASER_FIELDS}, got {settings.fit!r}")
    for name, v in (("window", settings.window), ("hypotheses", settings.hypotheses),
                    ("iterations", settings.iterations)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    if settings.hypotheses < 2:
        raise ValueError(f"hypotheses must be >= 2 (one is re-seeded every shot), got {settings.hypotheses}")


def _fit_index(settings: Settings):
    return np.asarray([LASER_FIELDS.index(k) for k in settings.fit])


def reading(model: PulseModel, laser: LaserParams, state, low, high, kind: str, with_fwhm: bool = True):
    """The noiseless reading of one shot and its true x: ((2,) x and FWHM ps, or
    the FROG trace (n_freq, n_delay)), x. ``with_fwhm`` False: (1,) x alone."""
    control = denormalise(state, low, high)
    if kind == "frog":
        met, trace = F.pulse_frog_trace(model, laser, control, with_l1=False, with_fwhm=False)
        return trace, met.x
    met = pulse_metrics(model, laser, control, with_l1=False, with_fwhm=with_fwhm)
    return (jnp.stack([met.x, met.fwhm_ps]) if with_fwhm else met.x[None]), met.x


def _fitted(settings: Settings, y):
    """What the fit compares of a reading: the trace; log x (and log FWHM with
    ``use_fwhm``): logs, so that multiplicative noise is additive."""
    if settings.readings == "frog":
        return y
    return jnp.log(jnp.maximum(y[:2] if settings.use_fwhm else y[:1], 1e-6))


def _sigma(settings: Settings, y_meas):
    """Standard deviation of each fitted reading (from the measured one: fixed weights)."""
    if settings.readings == "frog":
        return jnp.sqrt(frog_variance(y_meas, settings.peak_counts, settings.background_counts))
    return jnp.full((2 if settings.use_fwhm else 1,), settings.rel_noise, y_meas.dtype)


class Window(NamedTuple):
    """The shots the fit sees, newest first (age 0)."""

    states: jax.Array  # (W, 3)
    readings: jax.Array  # (W, ...) transformed readings
    sigmas: jax.Array  # (W, ...) their standard deviations
    valid: jax.Array  # (W,) bool


class Prior(NamedTuple):
    """Gaussian on theta: the weak belief plus every shot that left the window."""

    mean: jax.Array  # (p,)
    cov: jax.Array  # (p, p)


def _unpack(theta, n_fit, drift):
    return (theta[:n_fit], theta[n_fit:]) if drift else (theta, jnp.zeros_like(theta))


def _xi_of(theta, age, base, scale, idx, drift):
    """xi (4,) at a shot ``age`` shots before the newest under hypothesis theta."""
    u, v = _unpack(theta, idx.size, drift)
    return base.at[idx].add(scale * (u - age * v))


def _robust(r, c):
    """c asinh(r / c): a residual of a few sigma as it is, a far larger one grows
    only logarithmically (c = inf: plain least squares)."""
    return r if np.isinf(c) else c * jnp.arcsinh(r / c)


def _residuals_one(predict, theta, age, state, y, sigma, base, scale, idx, drift, robust=np.inf):
    """One shot's weighted residuals and their Jacobian in theta: (k,), (k, p)."""
    xi = _xi_of(theta, age, base, scale, idx, drift)

    def f(xi_fit):
        r = _robust(((predict(xi.at[idx].set(xi_fit), state) - y) / sigma).reshape(-1), robust)
        return r, r

    jac, r = jax.jacfwd(f, has_aux=True)(xi[idx])  # forward mode: one pass, a tangent per unknown
    # theta -> xi_fit is linear: d xi / d u = scale, d xi / d v = -age * scale
    dth = jnp.diag(scale) if not drift else jnp.concatenate([jnp.diag(scale), -age * jnp.diag(scale)], 1)
    return r, jac @ dth


def _normal_equations(predict, theta, window: Window, prior: Prior, base, scale, idx, drift, robust):
    """Loss, gradient (half), Gauss-Newton Hessian (half) of theta on the window and
    the prior, and the window's residuals and Jacobians ((W, k), (W, k, p); zero where invalid)."""
    ages = jnp.arange(window.valid.shape[0], dtype=theta.dtype)
    r, jac = jax.vmap(_residuals_one, in_axes=(None, None, 0, 0, 0, 0, None, None, None, None, None))(
        predict, theta, ages, window.states, window.readings, window.sigmas, base, scale, idx, drift, robust)
    ok = window.valid[:, None]
    r = jnp.where(ok, r, 0.0)
    jac = jnp.where(ok[..., None], jac, 0.0)
    prec = jnp.linalg.inv(prior.cov)
    d = theta - prior.mean
    loss = jnp.sum(r**2) + d @ prec @ d
    grad = jnp.einsum("wk,wkp->p", r, jac) + prec @ d
    hess = jnp.einsum("wkp,wkq->pq", jac, jac) + prec
    return loss, grad, hess, r, jac


class Fit(NamedTuple):
    """The best point of each start's Levenberg-Marquardt run (leading axis: starts)."""

    theta: jax.Array  # (M, p)
    loss: jax.Array  # (M,)
    hess: jax.Array  # (M, p, p) Gauss-Newton Hessian (half) there
    residuals: jax.Array  # (M, W, k) the window's residuals there
    jac: jax.Array  # (M, W, k, p)


def fit_window(predict, thetas, window: Window, prior: Prior, base, scale, idx, drift: bool, iterations: int,
               trust: float = 1.0, robust: float = np.inf, box=None) -> Fit:
    """Levenberg-Marquardt from every row of ``thetas`` (M, p) on the window and the
    prior, ``iterations`` evaluations each (the start is the first);
    ``predict(xi (4,), state (3,)) -> fitted reading``; ``robust``: see
    ``Settings.robust``; ``box``: (low, high) (p,) bounds of theta, each
    candidate clipped into them (default: none)."""
    lo, hi = (-jnp.inf, jnp.inf) if box is None else box
    eq = functools.partial(_normal_equations, predict, window=window, prior=prior, base=base, scale=scale, idx=idx,
                           drift=drift, robust=robust)

    k = window.readings.reshape(window.valid.shape[0], -1).shape[1]
    p = thetas.shape[1]

    def run_one(theta0):
        dt = theta0.dtype
        empty = Fit(theta0, jnp.asarray(jnp.inf, dt), jnp.eye(p, dtype=dt), jnp.zeros((window.valid.shape[0], k), dt),
                    jnp.zeros((window.valid.shape[0], k, p), dt))

        def body(carry, _):
            cand, best, grad, mu = carry
            lc, gc, hc, rc, jc = eq(cand)
            better = lc < best.loss
            pick = lambda new, old: jnp.where(better, new, old)
            best = jax.tree.map(pick, Fit(cand, lc, hc, rc, jc), best)
            grad = pick(gc, grad)
            mu = jnp.where(better, mu / 3, mu * 4)
            step = -jnp.linalg.solve(best.hess + mu * jnp.diag(jnp.diag(best.hess)), grad)
            return (jnp.clip(best.theta + jnp.clip(step, -trust, trust), lo, hi), best, grad, mu), None

        init = (theta0, empty, jnp.zeros((p,), dt), jnp.asarray(1e-3, dt))
        (_, best, _, _), _ = jax.lax.scan(body, init, None, length=iterations)
        return best

    return jax.vmap(run_one)(thetas)


def _loss_only(predict, theta, window: Window, prior: Prior, base, scale, idx, drift, robust=np.inf):
    ages = jnp.arange(window.valid.shape[0], dtype=theta.dtype)

    def one(age, state, y, sigma):
        xi = _xi_of(theta, age, base, scale, idx, drift)
        return jnp.sum(_robust((predict(xi, state) - y) / sigma, robust) ** 2)

    r2 = jax.vmap(one)(ages, window.states, window.readings, window.sigmas)
    d = theta - prior.mean
    return jnp.sum(jnp.where(window.valid, r2, 0.0)) + d @ jnp.linalg.solve(prior.cov, d)


def _fold(prior: Prior, theta, r, jac, valid) -> Prior:
    """The prior with one shot folded in, its residuals ``r`` (k,) and Jacobian (k, p) taken at ``theta``."""
    prec = jnp.linalg.inv(prior.cov)
    cov = jnp.linalg.inv(prec + jac.T @ jac)
    folded = Prior(cov @ (prec @ prior.mean + jac.T @ (jac @ theta - r)), 0.5 * (cov + cov.T))
    return jax.tree.map(lambda a, b: jnp.where(valid, a, b), folded, prior)


def _update_prior(settings: Settings, prior: Prior, fit: Fit, i, leaving, chi2, prior0: Prior) -> Prior:
    """The oldest shot leaves the window: folded into the prior, linearised at the
    best fit, unless its residuals are out of line (|r|^2 / k > ``consistency``:
    a linearisation there would lock a wrong xi in); a fit out of line as a
    whole means the prior itself is wrong: back to the weak one (``prior0``)."""
    r = fit.residuals[i, -1]
    ok = leaving & (jnp.mean(r**2) < settings.consistency)
    folded = _fold(prior, fit.theta[i], r, fit.jac[i, -1], ok)
    return jax.tree.map(lambda a, b: jnp.where(chi2 < settings.consistency, a, b), folded, prior0)


def _dynamics(settings: Settings, idx, dtype):
    """theta -> theta one shot later (F) and the process noise (Q), in prior units."""
    n = idx.size
    q = (np.asarray(settings.process_std, np.float64) / np.asarray(settings.prior_std, np.float64))[idx] ** 2
    if not settings.drift:
        return jnp.eye(n, dtype=dtype), jnp.asarray(np.diag(q), dtype)
    f = np.block([[np.eye(n), np.eye(n)], [np.zeros((n, n)), np.eye(n)]])
    qv = 1e-6 * (np.asarray(settings.velocity_std, np.float64) / np.asarray(settings.prior_std, np.float64))[idx] ** 2
    return jnp.asarray(f, dtype), jnp.asarray(np.diag(np.concatenate([q, qv])), dtype)


def _initial_prior(settings: Settings, idx, dtype) -> Prior:
    var = np.ones(idx.size)
    if settings.drift:
        var = np.concatenate([var, (np.asarray(settings.velocity_std) / np.asarray(settings.prior_std))[idx] ** 2])
    return Prior(jnp.zeros(var.size, dtype), jnp.asarray(np.diag(var), dtype))


def _grid_starts(settings: Settings, idx, dtype):
    """The first shot's candidate starts: B levels x GDD levels over +-2 prior std (others at the belief)."""
    nb, ng = settings.init_grid
    p = idx.size * (2 if settings.drift else 1)
    out = np.zeros((nb * ng, p))
    levels = lambda k: np.linspace(-2, 2, k) if k > 1 else np.zeros(1)
    for j, name in ((0, "b_integral"), (1, "compressor_gdd_ps2")):
        if name in (LASER_FIELDS[i] for i in idx):
            col = [LASER_FIELDS[i] for i in idx].index(name)
            grid = np.meshgrid(levels(nb), levels(ng), indexing="ij")[j].ravel()
            out[:, col] = grid
    return jnp.asarray(out, dtype)


class _Carry(NamedTuple):
    state: jax.Array  # (3,) knobs of the newest shot
    window: Window  # up to the newest shot
    prior: Prior  # every older shot, at the newest shot's time
    hyps: jax.Array  # (M, p) starts of the next fit


class Sensor(NamedTuple):
    """The true measurement noise (``sensors.scalar_noise`` / ``sensors.frog_noise``); 0: noiseless."""

    rel_std: float = 0.0  # scalar readings
    peak_counts: float = 0.0  # FROG: counts at the maximum (<= 0: noiseless)
    background_counts: float = FROG_BACKGROUND_COUNTS


class _Twin(NamedTuple):
    """What every shot of a run shares (static settings aside)."""

    model: PulseModel
    table: OptimumTable
    base: jax.Array  # (4,) the belief: xi of the unfitted components, prior mean of the fitted ones
    scale: jax.Array  # (n_fit,) prior std of the fitted components
    sensor: Sensor


def predictor(settings: Settings, model: PulseModel, low_ps, high_ps):
    """The twin's reading as the fit sees it: ``predict(xi (4,), state (3,))`` -> log x (and log FWHM) or the trace."""
    def predict(xi, state):
        y, _ = reading(model, vector_laser(xi), state, low_ps, high_ps, settings.readings, settings.use_fwhm)
        return _fitted(settings, y)

    return predict


def shoot_twin(settings: Settings, twin: _Twin, laser: LaserParams, state, key, t=None):
    """One shot on the twin itself (``run``'s laser), read by its ``Sensor``: (the whole noisy reading, the true x)."""
    y, x = reading(twin.model, laser, state, twin.table.low_ps, twin.table.high_ps, settings.readings)
    sen = twin.sensor
    if settings.readings == "frog":
        noisy = frog_noise(key, y, jnp.maximum(sen.peak_counts, 1.0), sen.background_counts)
        y = jnp.where(sen.peak_counts > 0, noisy, y)
    else:
        y = scalar_noise(key, y, sen.rel_std)
    return y, x


def _target(settings: Settings, twin: _Twin, idx, theta):
    xi = _xi_of(theta, 0.0, twin.base, twin.scale, idx, settings.drift)
    return table_state(twin.table, vector_laser(xi))


def _move(settings: Settings, twin: _Twin, idx, state, theta, cov, chi2, t):
    """The next shot's knobs: safely towards the optimum at the predicted xi, with
    a probe where the target is uncertain, or of the largest size in both knobs
    while the fit disagrees with its readings (chi^2 per reading above
    ``probe_chi2``: the readings so far do not tell the truth from a wrong xi,
    new ones elsewhere may). Returns (knobs, probed, target std)."""
    f, q = _dynamics(settings, idx, theta.dtype)
    theta, cov = f @ theta, f @ cov @ f.T + q
    target = _target(settings, twin, idx, theta)
    jac = jax.jacfwd(functools.partial(_target, settings, twin, idx))(theta)  # (3, p)
    sd = jnp.sqrt(jnp.maximum(jnp.einsum("ip,pq,iq->i", jac, cov, jac), 0.0))[:2]
    doubt = chi2 > settings.probe_chi2
    need = (sd > jnp.asarray(settings.probe_threshold, sd.dtype)) | doubt
    signs = jnp.stack([jnp.where(t % 2 == 0, 1.0, -1.0), jnp.where((t // 2) % 2 == 0, 1.0, -1.0)]).astype(sd.dtype)
    largest = jnp.asarray(settings.probe, sd.dtype)
    amp = jnp.where(doubt, largest, jnp.minimum(largest, settings.probe_gain * sd))
    probe = jnp.where(need, signs * amp, 0.0)
    dest = jnp.clip(target + jnp.concatenate([probe, jnp.zeros((1,), sd.dtype)]), 0.0, 1.0)
    step = jnp.clip(dest - state, -SAFE_LIMIT, SAFE_LIMIT)
    return jnp.clip(state + step, 0.0, 1.0), jnp.any(need), sd


def _box(settings: Settings, twin: _Twin, idx):
    """Bounds of theta: the fitted components within [xi_low, xi_high] (B also
    within the table's grid, outside which the target would not move), any
    velocity within 3 prior standard deviations."""
    low = np.asarray(settings.xi_low, np.float64)[idx]
    high = np.asarray(settings.xi_high, np.float64)[idx]
    lo, hi = jnp.asarray(low, twin.base.dtype), jnp.asarray(high, twin.base.dtype)
    if "b_integral" in settings.fit:
        col = list(settings.fit).index("b_integral")
        lo = lo.at[col].max(twin.table.b_grid[0])
        hi = hi.at[col].min(twin.table.b_grid[-1])
    lo, hi = (lo - twin.base[idx]) / twin.scale, (hi - twin.base[idx]) / twin.scale
    if settings.drift:
        v = 3 * jnp.asarray((np.asarray(settings.velocity_std) / np.asarray(settings.prior_std))[idx], lo.dtype)
        lo, hi = jnp.concatenate([lo, -v]), jnp.concatenate([hi, v])
    return lo, hi


def _reseed(settings: Settings, twin: _Twin, idx, fit: Fit, newest_state, prior0: Prior, key, t):
    """The next fit's starts: every start's best, the worst replaced (by the best's
    mirror in GDD on even shots, a draw from the weak prior ``prior0`` on odd ones)."""
    i_best, i_worst = jnp.argmin(fit.loss), jnp.argmax(fit.loss)
    best = fit.theta[i_best]
    mirror = best
    names = [LASER_FIELDS[i] for i in idx]
    if "compressor_gdd_ps2" in names:
        col = names.index("compressor_gdd_ps2")
        span = twin.table.high_ps[0] - twin.table.low_ps[0]
        d = (newest_state[0] - _target(settings, twin, idx, best)[0]) * span  # ps^2 off the crest
        mirror = best.at[col].add(-2 * d / twin.scale[col])
    draw = prior0.mean + jnp.sqrt(jnp.diag(prior0.cov)) * jax.random.normal(key, best.shape, best.dtype)
    seed = jnp.clip(jnp.where(t % 2 == 0, mirror, draw), *_box(settings, twin, idx))
    return fit.theta.at[i_worst].set(jnp.where(i_worst == i_best, fit.theta[i_worst], seed)), i_best


class Pending(NamedTuple):
    """What ``ask`` hands to ``tell`` about the shot it chose."""

    fit: Fit
    best: jax.Array  # int: the start whose fit was best
    hyps: jax.Array  # (M, p) the next fit's starts (before the dynamics)


class Chosen(NamedTuple):
    """What the trace records of a chosen shot."""

    xi_hat: jax.Array  # (4,)
    probed: jax.Array  # bool
    target_sd: jax.Array  # (2,)
    fit_loss: jax.Array  # ()


def first(settings: Settings, twin: _Twin, x0, raw0) -> _Carry:
    """The controller after shot 1 (at the start ``x0``, its whole reading ``raw0``): the fit's window,
    prior and starts (the best points of the first-shot grid)."""
    idx = _fit_index(settings)
    predict = predictor(settings, twin.model, twin.table.low_ps, twin.table.high_ps)
    dtype = x0.dtype
    y0, s0 = _fitted(settings, raw0), _sigma(settings, raw0)
    w = settings.window
    window = Window(jnp.zeros((w, 3), dtype).at[0].set(x0), jnp.zeros((w,) + y0.shape, dtype).at[0].set(y0),
                    jnp.ones((w,) + y0.shape, dtype).at[0].set(s0), jnp.arange(w) == 0)
    prior = _initial_prior(settings, idx, dtype)
    grid = _grid_starts(settings, idx, dtype)
    losses = jax.vmap(lambda th: _loss_only(predict, th, window, prior, twin.base, twin.scale, idx,
                                            settings.drift, settings.robust))(grid)
    return _Carry(x0, window, prior, grid[jnp.argsort(losses)[: settings.hypotheses]])


def ask(settings: Settings, twin: _Twin, carry: _Carry, t, key):
    """The knobs of shot ``t`` (0-based; t >= 1): fit the window from every start, reseed (``key``), move
    safely towards the twin's optimum. Returns (knobs (3,), Pending for ``tell``, Chosen for the trace)."""
    idx = _fit_index(settings)
    predict = predictor(settings, twin.model, twin.table.low_ps, twin.table.high_ps)
    prior0 = _initial_prior(settings, idx, carry.state.dtype)
    fit = fit_window(predict, carry.hyps, carry.window, carry.prior, twin.base, twin.scale, idx, settings.drift,
                     settings.iterations, settings.trust, settings.robust, _box(settings, twin, idx))
    hyps, i = _reseed(settings, twin, idx, fit, carry.state, prior0, key, t)
    best = fit.theta[i]
    xi_hat = _xi_of(best, 0.0, twin.base, twin.scale, idx, settings.drift)
    n_read = jnp.sum(carry.window.valid) * fit.residuals.shape[-1]
    state, probed, sd = _move(settings, twin, idx, carry.state, best, jnp.linalg.inv(fit.hess[i]),
                              fit.loss[i] / n_read, t)
    return state, Pending(fit, i, hyps), Chosen(xi_hat, probed, sd, fit.loss[i] / n_read)


def tell(settings: Settings, twin: _Twin, carry: _Carry, pending: Pending, point, raw) -> _Carry:
    """The controller after the shot ``ask`` chose was fired at ``point`` (where it really was) and read
    ``raw``: the reading enters the window, the oldest shot is folded into the prior."""
    idx = _fit_index(settings)
    f, q = _dynamics(settings, idx, point.dtype)
    prior0 = _initial_prior(settings, idx, point.dtype)
    fit, i = pending.fit, pending.best
    y, sig = _fitted(settings, raw), _sigma(settings, raw)
    n_read = jnp.sum(carry.window.valid) * fit.residuals.shape[-1]
    prior = _update_prior(settings, carry.prior, fit, i, carry.window.valid[-1], fit.loss[i] / n_read, prior0)
    prior = Prior(f @ prior.mean, f @ prior.cov @ f.T + q)  # to the new shot's time
    shift = lambda a, new: jnp.concatenate([new[None], a[:-1]])
    window = Window(shift(carry.window.states, point), shift(carry.window.readings, y),
                    shift(carry.window.sigmas, sig), shift(carry.window.valid, jnp.asarray(True)))
    return _Carry(point, window, prior, pending.hyps @ f.T)


def _run_one(settings: Settings, shoot, twin: _Twin, side, lasers: LaserParams, x0, key):
    """One run of the batched driver: shot 1 at the start, then ask, ``shoot``, tell per shot."""
    k0, k_loop = jax.random.split(key)
    raw0, v0 = shoot(settings, side, jax.tree.map(lambda a: a[0], lasers), x0, k0, 0)
    carry0 = first(settings, twin, x0, raw0)

    def body(carry: _Carry, inp):
        t, laser, k = inp  # t: the shot about to be fired (0-based)
        k_shot, k_seed = jax.random.split(k)
        state, pending, chosen = ask(settings, twin, carry, t, k_seed)
        raw, x = shoot(settings, side, laser, state, k_shot, t)
        return tell(settings, twin, carry, pending, state, raw), (state, x, raw, chosen)

    budget = lasers.b_integral.shape[0]
    steps = (jnp.arange(1, budget), jax.tree.map(lambda a: a[1:], lasers), jax.random.split(k_loop, budget - 1))
    _, (pts, xs, raws, ch) = jax.lax.scan(body, carry0, steps)
    cat = lambda first, rest: jnp.concatenate([first[None], rest])
    return ControlTrace(points=cat(x0, pts), values=cat(v0, xs), arrived=jnp.ones((budget,), bool),
                        readings=cat(raw0, raws), xi_hat=cat(twin.base, ch.xi_hat),
                        probed=cat(jnp.asarray(False), ch.probed),
                        target_sd=cat(jnp.full((2,), jnp.nan, x0.dtype), ch.target_sd),
                        fit_loss=cat(jnp.asarray(jnp.nan, x0.dtype), ch.fit_loss))


@functools.lru_cache(maxsize=None)
def _program(backend: str):
    # single-threaded FFTs on the CPU: concurrent FFTs can deadlock XLA's pool (optimum module docstring)
    options = {"xla_cpu_multi_thread_eigen": False} if backend == "cpu" else None

    def batch(settings, shoot, twin, side, lasers, starts, keys, laser_axis):
        one = functools.partial(_run_one, settings, shoot)
        return jax.vmap(one, in_axes=(None, None, laser_axis, 0, 0))(twin, side, lasers, starts, keys)

    return jax.jit(batch, static_argnums=(0, 1, 7), compiler_options=options)


def drive(settings: Settings, twin: _Twin, lasers: LaserParams, starts, keys, *, shoot=shoot_twin, side=None):
    """The batched driver: run i (``starts[i]``, ``keys[i]``) one ``lax.scan`` of ``first`` / ``ask`` / ``tell`` on
    ``lasers`` (leaves (B,) or (S, B)), vmapped; ``shoot(settings, side, laser, state, key, t)`` -> (whole
    reading, true x) fires each shot (static), ``side`` its data (default: the twin, read by its Sensor)."""
    side = twin if side is None else side
    laser_axis = 0 if jnp.ndim(lasers.b_integral) == 2 else None
    return _program(jax.default_backend())(settings, shoot, twin, side, lasers, starts, keys, laser_axis)


def make_twin(settings: Settings, model: PulseModel, table: OptimumTable, *, sensor: Sensor = Sensor(),
              belief: LaserParams | None = None) -> _Twin:
    """What every shot of a run shares: the twin's model and optimum table, the belief (prior mean; default
    nominal) and its scale, the simulated sensor (``first`` / ``ask`` / ``tell`` take it)."""
    _check(settings)
    base = laser_vector(LaserParams() if belief is None else belief)
    scale = jnp.asarray(np.asarray(settings.prior_std, np.float64)[_fit_index(settings)], base.dtype)
    return _Twin(model, table, base, scale, Sensor(*(jnp.asarray(v, base.dtype) for v in sensor)))


def run(settings: Settings, model: PulseModel, table: OptimumTable, lasers: LaserParams, starts, key, *,
        sensor: Sensor = Sensor(), belief: LaserParams | None = None) -> ControlTrace:
    """The controller from every row of ``starts`` (S, 3) on the laser ``lasers`` at each shot, fired on the
    twin itself: leaves (B,) (one schedule for all runs, e.g. ``drift.linear_ramp``) or (S, B) (a schedule
    per run); B shots, shot 1 at the start. ``table``: the twin's optimum (its knob bounds are the
    problem's); ``sensor``: the true noise; ``belief``: the laser the controller expects (prior mean;
    default nominal). ``key``: one PRNG key for the batch (run i gets the i-th of ``split(key, S)``)."""
    _check(settings)
    starts = jnp.asarray(starts, jnp.zeros(()).dtype)
    if starts.ndim != 2 or starts.shape[1] != 3:
        raise ValueError(f"starts must be shaped (S, 3), got {starts.shape}")
    leaves = laser_vector(lasers)
    if leaves.ndim not in (2, 3) or leaves.shape[-2] < 2 or (leaves.ndim == 3 and leaves.shape[0] != starts.shape[0]):
        raise ValueError(f"lasers must have leaves (B,) or (S, B) with B >= 2 and S = {starts.shape[0]} runs, "
                         f"got xi shaped {leaves.shape}")
    twin = make_twin(settings, model, table, sensor=sensor, belief=belief)
    return drive(settings, twin, vector_laser(leaves), starts, jax.random.split(key, starts.shape[0]))


def controller(model: PulseModel, table: OptimumTable, lasers: LaserParams, starts, key, *, readings: str = "scalar",
               sensor: Sensor = Sensor(), belief: LaserParams | None = None, **settings) -> ControlTrace:
    """``run`` with ``Settings(readings=readings, **settings)``: the controller beside
    ``baselines.run_method`` (same starts (S, 3), one key; a trace of every shot)."""
    unknown = set(settings) - set(Settings._fields)
    if unknown:
        raise TypeError(f"unknown controller settings {sorted(unknown)}; see model_based.Settings")
    return run(Settings(readings=readings, **settings), model, table, lasers, starts, key, sensor=sensor,
               belief=belief)
