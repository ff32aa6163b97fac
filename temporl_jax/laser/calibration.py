"""Calibrate the twin on a FROG dataset, predict pulses, and find the stretcher's best setting.

``calibrate(ds)`` runs the whole of issue 36.3: every candidate ``Variant``
(which unknowns are free) is scored by leave-one-out prediction (fit on all
configurations but one, predict the one left out, every way round) against
the goals (FWHM within 10 %, x within 0.05, L1 <= 0.2); the variant with
the best score (ties: the fewer parameters) is fitted on every
configuration, its posterior taken by a Laplace approximation and checked by
a Metropolis run, and the laser file's document returned.

Predictions are computed on the full 35000-sample model; the fits run on a
20000-sample time grid (128 fs steps against the FROG's 273 fs: the same
physics, a coarser zero padding; a sample of the difference is reported).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from temporl_jax.laser import calibrate as CL
from temporl_jax.laser import frog_compare as FC
from temporl_jax.laser import twin as T
from temporl_jax.laser.laser_file import laser_document
from temporl_jax.laser.measured import MeasuredDataset

__all__ = ["GOALS", "Predictor", "score", "calibrate", "twin_optimum", "posterior_draws"]

GOALS = {"fwhm_rel": 0.10, "x_abs": 0.05, "l1": 0.2}
FIT_M = 20000


class Predictor:
    """The twin's pulse for device settings, on one model (jitted once)."""

    def __init__(self, model):
        self.model = model

        def parts(tw, b):
            e3 = T.twin_spectrum(model, tw, b)
            prof = T.P._layout_to_natural(T.P._raw_layout(model, e3))
            prof = prof / jnp.max(prof)
            seen = T.blur(model, prof, tw.frog_blur_ps)
            return (prof, seen / jnp.max(seen), T.tl_profile_of(model, T.twin_amplitude(model, tw)),
                    T.tl_profile_of(model, jnp.sqrt(T.P._abs2(e3))))

        self._parts = T.safe_jit(parts)

    def pulse(self, twin, beta) -> dict:
        """The laser's pulse (``intensity``, x against the input spectrum's TL,
        FWHM) and what a FROG would retrieve of it (``intensity_frog``, through
        the FROG's response; ``x_frog`` against the output spectrum's TL)."""
        b = jnp.asarray(beta, jnp.zeros(()).dtype)
        prof, seen, tl_in, tl_out = (np.asarray(v, np.float64) for v in self._parts(twin, b))
        t = np.asarray(self.model.time_ps, np.float64)
        return {"time_ps": t, "intensity": prof, "intensity_frog": seen, "x": FC.x_ratio(prof, tl_in),
                "x_frog": FC.x_ratio(seen, tl_out), "fwhm_ps": FC.fwhm_linear(t, prof),
                "fwhm_frog_ps": FC.fwhm_linear(t, seen)}

    def compare(self, twin, config) -> dict:
        """The twin's pulse at a measured configuration against its measurement."""
        p = self.pulse(twin, config.beta_ps)
        tm = config.temporal
        cm = FC.compare_profiles(tm.time_ps, tm.intensity, p["time_ps"], p["intensity_frog"])
        xm = FC.x_ratio(tm.intensity, tm.tl_intensity)
        fm = FC.fwhm_linear(tm.time_ps, tm.intensity)
        return {"config": config.name, "x": p["x_frog"], "x_project": p["x"], "x_measured": xm,
                "fwhm_ps": p["fwhm_frog_ps"], "fwhm_laser_ps": p["fwhm_ps"], "fwhm_measured_ps": fm, "l1": cm["l1"],
                "branch": cm["branch"], "shift_ps": cm["shift_ps"], "fwhm_rel_error": (p["fwhm_frog_ps"] - fm) / fm,
                "x_error": p["x_frog"] - xm}


def verdicts(row: dict) -> dict:
    return {"fwhm": abs(row["fwhm_rel_error"]) <= GOALS["fwhm_rel"], "x": abs(row["x_error"]) <= GOALS["x_abs"],
            "l1": row["l1"] <= GOALS["l1"]}


def score(rows) -> float:
    """Mean over configurations of the worst goal-normalised error (<= 1: every goal met)."""
    return float(np.mean([max(abs(r["fwhm_rel_error"]) / GOALS["fwhm_rel"], abs(r["x_error"]) / GOALS["x_abs"],
                              r["l1"] / GOALS["l1"]) for r in rows]))


def _physical(variant, theta):
    return {n: float(CL.PARAMS[n].base + CL.PARAMS[n].scale * t) for n, t in zip(variant.free, theta)}


def posterior_draws(variant, mean, cov, n, seed=0):
    """Draws of TwinParams from the Gaussian posterior over scaled theta."""
    rng = np.random.default_rng(seed)
    th = rng.multivariate_normal(mean, cov, size=n)
    lo = np.array([CL.PARAMS[k].lo for k in variant.free])
    hi = np.array([CL.PARAMS[k].hi for k in variant.free])
    th = np.clip(th, lo, hi)
    return [CL.theta_to_twin(jnp.asarray(t), variant) for t in th]


def _loo(fit_model, pred, ds, data, variant, fit_kw, log):
    rows = []
    for k, cfg in enumerate(ds.configs):
        train = [r for r in range(len(ds.configs)) if r != k]
        res = CL.fit(fit_model, data, variant, train, **fit_kw)
        row = pred.compare(CL.theta_to_twin(jnp.asarray(res.theta), variant), cfg)
        row["fitted"] = _physical(variant, res.theta)
        rows.append(row)
        log(f"  {variant.name}: left out {cfg.name}: FWHM {row['fwhm_ps']:.3f} ps (measured "
            f"{row['fwhm_measured_ps']:.3f}), x {row['x']:.3f} ({row['x_measured']:.3f}), L1 {row['l1']:.3f}")
    return rows


def _candidates(variants, ds, data, fit_model, log):
    """The variants that apply to the dataset (dataset-read values filled in: ``CL.resolve_variant``; a
    setpoint-input one needs the setpoints) and {stretcher input: (dataset, its arrays)}."""
    inputs = {"beta": (ds, data)}
    out = []
    for v in variants:
        try:
            r = CL.resolve_variant(v, ds, float(fit_model.f0_thz))
            if r is not None and r.stretcher_input not in inputs:
                sp = CL.setpoint_dataset(ds)
                inputs[r.stretcher_input] = (sp, CL.prepare(sp, fit_model))
        except ValueError as e:
            log(f"{v.name}: skipped ({e})")
            continue
        if r is None:
            log(f"{v.name}: skipped ({v.describe()}: the dataset states no such value)")
        else:
            out.append(r)
    if not any(v.stretcher_input == "beta" for v in out):
        raise ValueError("no candidate variant on the device's beta applies to this dataset")
    return out, inputs


def calibrate(ds: MeasuredDataset, spectrum, *, variants=CL.VARIANTS, starts=6, maxiter=120, loo_starts=4,
              mcmc_steps=3000, seed=0, log=print, fit_m=FIT_M) -> dict:
    """The calibration of issue 36.3 on a dataset; returns a dict with the
    laser document (``"laser"``) and everything the report shows."""
    t_start = time.time()
    fit_model = T.twin_model(spectrum, m=fit_m)
    pred = Predictor(T.twin_model(spectrum))
    data = CL.prepare(ds, fit_model)
    nominal = [pred.compare(T.TwinParams(), c) for c in ds.configs]
    loo = {}
    variants, inputs = _candidates(variants, ds, data, fit_model, log)
    for v in variants:
        ds_v, data_v = inputs[v.stretcher_input]
        rows = _loo(fit_model, pred, ds_v, data_v, v, dict(starts=loo_starts, maxiter=maxiter, seed=seed), log)
        loo[v.name] = {"variant": v.name, "describe": v.describe(), "n_free": len(v.free), "score": score(rows),
                       "rows": rows, "eligible": v.stretcher_input == "beta"}
        log(f"{v.name}: leave-one-out score {loo[v.name]['score']:.3f} ({v.describe()})")
    # a laser file's stretcher is the device's beta (predict --beta, optimum): a setpoint-input variant is
    # scored, and said when it predicts better, but not chosen
    eligible = [v for v in variants if v.stretcher_input == "beta"]
    best = min(eligible, key=lambda v: (round(loo[v.name]["score"], 3), len(v.free)))
    log(f"chosen by leave-one-out: {best.name}")
    res = CL.fit(fit_model, data, best, range(len(ds.configs)), starts=starts, maxiter=maxiter, seed=seed)
    rows = range(len(ds.configs))
    mean, cov = CL.laplace(fit_model, data, best, rows, res)
    samples, acc, lps = CL.metropolis(fit_model, data, best, rows, res, cov, steps=mcmc_steps, seed=seed,
                                      return_logp=True)
    # the sampler can meet a better point than the multi-start fit (the loss has
    # kinks: the cross-correlation lag, the time direction); then refit from it
    # and check again
    refits = 0
    while -float(np.max(lps)) < res.loss - 1.0 and refits < 2:
        new = CL.refit_from(fit_model, data, best, rows, samples[int(np.argmax(lps))], res)
        if new is res:
            break
        log(f"Metropolis met a better point (loss {-float(np.max(lps)):.1f} < {res.loss:.1f}): refitted from it, "
            f"loss {new.loss:.1f}")
        res, refits = new, refits + 1
        mean, cov = CL.laplace(fit_model, data, best, rows, res)
        samples, acc, lps = CL.metropolis(fit_model, data, best, rows, res, cov, steps=mcmc_steps,
                                          seed=seed + refits, return_logp=True)
    twin = CL.theta_to_twin(jnp.asarray(res.theta), best)
    scales = np.array([CL.PARAMS[n].scale for n in best.free])
    cov_phys = cov * np.outer(scales, scales)
    std = dict(zip(best.free, np.sqrt(np.diag(cov_phys))))
    burn = samples[len(samples) // 4:]
    mc = {n: {"mean": float(CL.PARAMS[n].base + CL.PARAMS[n].scale * burn[:, i].mean()),
              "std": float(CL.PARAMS[n].scale * burn[:, i].std()),
              "q05": float(CL.PARAMS[n].base + CL.PARAMS[n].scale * np.quantile(burn[:, i], 0.05)),
              "q95": float(CL.PARAMS[n].base + CL.PARAMS[n].scale * np.quantile(burn[:, i], 0.95))}
          for i, n in enumerate(best.free)}
    train = [pred.compare(twin, c) for c in ds.configs]
    calibration = {
        "dataset": ds.folder.rstrip("/").split("/")[-1], "configs": ds.names, "variant": best.name,
        "describe": best.describe(), "free": list(best.free), "fitted": _physical(best, res.theta),
        "sigma_temporal": res.sigma_t, "sigma_spectral": res.sigma_s, "sigma_phase": res.sigma_p, "loss": res.loss,
        "starts": [f for _, f in res.starts], "loo_scores": {k: v["score"] for k, v in loo.items()},
        "metropolis": {"steps": mcmc_steps, "acceptance": acc, "summary": mc, "refits": refits},
        "seconds": round(time.time() - t_start, 1)}
    doc = laser_document(twin, name=f"calibrated on {calibration['dataset']}", xi_std=std,
                         covariance_names=best.free, covariance=cov_phys, calibration=calibration)
    return {"laser": doc, "nominal": nominal, "train": train, "loo": loo, "best": best, "theta": res.theta,
            "cov": cov, "samples": samples, "acceptance": acc, "twin": twin, "predictor": pred}


def twin_optimum(pred: Predictor, twin, *, beta5=0.0, box=((266.0, 277.0), (-12.0, 8.0), (-10.0, 10.0)),
                 grid=(23, 21, 5)) -> dict:
    """The device setting (beta2, beta3, beta4; beta5 held) that maximises the
    twin's x: a grid over ``box`` then L-BFGS-B from the best few cells."""
    from scipy.optimize import minimize

    model = pred.model
    dtype = jnp.zeros(()).dtype

    def neg_x(b):
        full = jnp.concatenate([b, jnp.asarray([beta5], dtype)])
        return -T.twin_metrics(model, twin, full)[0]

    scan_grid = T.safe_jit(lambda c: jax.lax.map(neg_x, c, batch_size=64))
    vg = T.safe_jit(jax.value_and_grad(neg_x))
    axes = [np.linspace(lo, hi, n) for (lo, hi), n in zip(box, grid)]
    cells = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    vals = np.asarray(scan_grid(jnp.asarray(cells, dtype)))
    best_x, best_b = -np.inf, None
    for i in np.argsort(vals)[:4]:
        r = minimize(lambda b: tuple(np.asarray(v, np.float64) for v in vg(jnp.asarray(b, dtype))), cells[i],
                     jac=True, method="L-BFGS-B", bounds=box)
        if -r.fun > best_x:
            best_x, best_b = -float(r.fun), r.x
    beta = [*map(float, best_b), float(beta5)]
    p = pred.pulse(twin, beta)
    return {"beta_ps": beta, "x": best_x, "fwhm_ps": p["fwhm_ps"], "x_frog": p["x_frog"]}
