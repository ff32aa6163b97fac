"""Meet the laser (issue 36): the twin calibrated on the L1 pump's measured SHG-FROG pulses.

    python -m experiments.laser_l1 --data ../shared/data/L1PumpData --out results/laser-l1
    python -m experiments.laser_l1 --data DIR --out runs/laser-quick --quick        # a smoke run

Writes ``laser.json`` (the calibrated laser file), ``summary.json`` (scalars only: fitted numbers and
metrics; no measured array), ``report.md`` and its figures: per configuration measured vs nominal
model vs calibrated twin (temporal profiles, spectral phases, x, FWHM), the leave-one-out table
against the goals, the posterior (Laplace against Metropolis, the paper's B = 2 placed against it)
and the recommended stretcher setting with its predicted x and 90 % interval. The measured data are
read from ``--data`` and never written out (figures only).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from temporl_jax.runtime.arguments import ArgumentParser
from temporl_jax.runtime.files import write_atomic

GOAL_TEXT = "FWHM within 10 %, x within 0.05 (absolute), L1 <= 0.2"
# hypotheses the report also scores (calibrate's own default set is temporl_jax.laser.calibrate.VARIANTS):
# the device's WL offset the other way, and its setpoints in place of its beta estimates
REPORT_EXTRA = ("beta5+shape+wl-red", "setpoints", "setpoints+shape")


def _args(argv):
    p = ArgumentParser(prog="python -m experiments.laser_l1", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="dataset folder (configs.json + FROG exports)")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--variants", help="comma-separated candidate variants (default: calibrate's and the report's "
                   f"hypotheses {', '.join(REPORT_EXTRA)})")
    p.add_argument("--quick", action="store_true", help="few starts and iterations (a smoke run, not the report)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--loo-only", action="store_true",
                   help="only the leave-one-out scores of --variants at --seed (the multi-starts' draws), printed "
                        "and written to OUT/loo_seedN.json: how much a score owes to the starts")
    return p.parse_args(argv)


def _fig_profiles(path, res, ds):
    import matplotlib.pyplot as plt

    from temporl_jax.laser.twin import TwinParams

    pred, twin = res["predictor"], res["twin"]
    n = len(ds.configs)
    fig, axes = plt.subplots(1, n, figsize=(4 * n, 3.4), squeeze=False)
    for ax, cfg, nom, cal in zip(axes[0], ds.configs, res["nominal"], res["train"]):
        tm = cfg.temporal
        ax.plot(tm.time_ps, tm.intensity, "k.-", ms=3, lw=1, label=f"measured: {cal['fwhm_measured_ps']:.2f} ps, "
                                                                    f"x {cal['x_measured']:.3f}")
        for tw, row, style, lab in ((TwinParams(), nom, "C0--", "nominal"), (twin, cal, "C3-", "calibrated")):
            p = pred.pulse(tw, cfg.beta_ps)
            t = p["time_ps"]
            prof = p["intensity_frog"]
            if row["branch"] == "reversed":  # the lag was found on the reversed axis
                t, prof = -t[::-1], prof[::-1]
            ax.plot(t - row["shift_ps"], prof, style, lw=1.2,
                    label=f"{lab}: {row['fwhm_ps']:.2f} ps, x {row['x']:.3f}, L1 {row['l1']:.2f}")
        ax.set_xlim(-12, 12)
        ax.set_title(f"config {cfg.name}: beta = " + ", ".join(f"{b:.3g}" for b in cfg.beta_ps), fontsize=8)
        ax.set_xlabel("time (ps)")
        ax.legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_phases(path, res, ds):
    """Retrieved spectral phase (constant and linear parts removed; sign of the matched
    time direction) against the twin's output phase, over the measured band."""
    import matplotlib.pyplot as plt

    from temporl_jax.laser import twin as T
    from temporl_jax.laser.frog_compare import aligned_phase

    pred, twin = res["predictor"], res["twin"]
    model = pred.model
    f_model = np.asarray(model.omega_ps) / (2 * np.pi) + float(model.f0_thz)
    n = len(ds.configs)
    fig, axes = plt.subplots(1, n, figsize=(4 * n, 3.2), squeeze=False)
    for ax, cfg, nom, cal in zip(axes[0], ds.configs, res["nominal"], res["train"]):
        s = cfg.spectral
        f = s.frequency_thz
        sign = 1.0 if cal["branch"] == "direct" else -1.0
        w = 2 * np.pi * (f - float(model.f0_thz))
        ax.plot(f, aligned_phase(w, s.phase_rad, s.intensity, sign=sign), "k.", ms=3, label="retrieved")
        for tw, style, lab in ((T.TwinParams(), "C0--", "nominal"), (twin, "C3-", "calibrated")):
            e3 = np.asarray(T.twin_spectrum(model, tw, np.asarray(cfg.beta_ps)))
            ph = np.interp(f, f_model, np.unwrap(np.angle(e3)))
            amp = np.interp(f, f_model, np.abs(e3) ** 2)
            ax.plot(f, aligned_phase(w, ph, amp * (s.intensity > 0.02)), style, lw=1, label=lab)
        band = f[np.nan_to_num(s.intensity) > 0.02]
        ax.set_xlim(band.min(), band.max())
        ax.set_ylim(-8, 8)
        ax.set_title(f"config {cfg.name} ({cal['branch']} branch)", fontsize=8)
        ax.set_xlabel("frequency (THz)")
        ax.legend(fontsize=6)
    axes[0][0].set_ylabel("spectral phase (rad)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_posterior(path, res):
    import matplotlib.pyplot as plt

    from temporl_jax.laser import calibrate as CL

    best, samples, cov = res["best"], res["samples"], res["cov"]
    names = list(CL.XI)
    fig, axes = plt.subplots(1, 4, figsize=(14, 3))
    burn = samples[len(samples) // 4:]
    for ax, name in zip(axes, names):
        i = best.free.index(name)
        p = CL.PARAMS[name]
        x = p.base + p.scale * burn[:, i]
        ax.hist(x, bins=30, density=True, color="0.7", label="Metropolis")
        mu, sd = p.base + p.scale * res["theta"][i], p.scale * np.sqrt(cov[i, i])
        g = np.linspace(mu - 4 * sd, mu + 4 * sd, 200)
        ax.plot(g, np.exp(-0.5 * ((g - mu) / sd) ** 2) / (sd * np.sqrt(2 * np.pi)), "C3", label="Laplace")
        if name == "b_integral":
            ax.axvline(2.0, color="C0", ls="--", label="paper B = 2")
        ax.set_title(name, fontsize=9)
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _recommend(res, ds, draws=24, seed=0):
    """The twin's best device setting (beta5 held at the measured settings' mean)
    and x there under posterior draws."""
    from temporl_jax.laser.calibration import posterior_draws, twin_optimum

    pred, twin = res["predictor"], res["twin"]
    beta5 = float(np.mean([c.beta_ps[3] for c in ds.configs]))
    opt = twin_optimum(pred, twin, beta5=beta5)
    xs, xs_frog = [], []
    for tw in posterior_draws(res["best"], res["theta"], res["cov"], draws, seed):
        p = pred.pulse(tw, opt["beta_ps"])
        xs.append(p["x"])
        xs_frog.append(p["x_frog"])
    best_measured = max(res["train"], key=lambda r: r["x_measured"])
    cfg = next(c for c in ds.configs if c.name == best_measured["config"])
    at_best = pred.pulse(twin, cfg.beta_ps)
    return {**opt, "beta5_held_ps5": beta5, "x_interval_90": [float(np.quantile(xs, 0.05)),
                                                               float(np.quantile(xs, 0.95))],
            "x_frog_interval_90": [float(np.quantile(xs_frog, 0.05)), float(np.quantile(xs_frog, 0.95))],
            "draws": draws, "best_measured_config": cfg.name, "x_twin_at_best_measured": at_best["x"]}


def _fmt_row(r):
    ok = lambda b: "met" if b else "**not met**"  # noqa: E731
    from temporl_jax.laser.calibration import verdicts

    v = verdicts(r)
    return (f"| {r['config']} | {r['fwhm_measured_ps']:.3f} | {r['fwhm_ps']:.3f} | {100 * r['fwhm_rel_error']:+.1f} % "
            f"({ok(v['fwhm'])}) | {r['x_measured']:.3f} | {r['x']:.3f} | {r['x_error']:+.3f} ({ok(v['x'])}) | "
            f"{r['l1']:.3f} ({ok(v['l1'])}) | {r['branch']} |")


HEAD = ("| config | FWHM measured ps | FWHM twin ps | FWHM error | x measured | x twin | x error | L1 | branch |\n"
        "|---|---|---|---|---|---|---|---|---|")


def _net_gdd(cfg, branch, f0_thz):
    """The net GDD (ps^2) the FROG saw: twice the quadratic coefficient of the
    retrieved spectral phase (intensity-weighted fit, matched time direction)."""
    s = cfg.spectral
    w = 2 * np.pi * (s.frequency_thz - f0_thz)
    ph = (1.0 if branch == "direct" else -1.0) * s.phase_rad
    ok = np.isfinite(ph) & (np.nan_to_num(s.intensity) > 0.02)
    return float(2 * np.polyfit(w[ok], ph[ok], 2, w=np.sqrt(s.intensity[ok]))[0])


def _findings(res, ds):
    """What the data say the nominal model lacks, in numbers."""
    from temporl_jax.laser import twin as T

    f0 = float(res["predictor"].model.f0_thz)
    twin = res["twin"]
    scores = {k: v["score"] for k, v in res["loo"].items()}
    lines = ["## What the model lacked", "",
             "| config | net GDD seen by the FROG ps^2 | nominal model's ps^2 | calibrated twin's ps^2 |",
             "|---|---|---|---|"]
    for cfg, row in zip(ds.configs, res["train"]):
        nom = float(T.effective_stretcher(np.asarray(cfg.beta_ps), T.TwinParams())[0]) - 267.422
        cal = float(T.effective_stretcher(np.asarray(cfg.beta_ps), twin)[0]) + float(twin.compressor_gdd_ps2)
        lines.append(f"| {cfg.name} | {_net_gdd(cfg, row['branch'], f0):+.2f} | {nom:+.2f} | {cal:+.2f} |")
    lines += ["", "(The FROG's figure is the retrieved phase's curvature, self-phase modulation's share included; "
              "the model's are the linear optics' net GDD: stretcher as the twin applies it plus compressor.) "
              f"The nominal model's compressor leaves about +4 ps^2 of net GDD; the data ask for less "
              f"(compressor GDD {float(twin.compressor_gdd_ps2):.2f} ps^2 fitted against -267.42), and an "
              "intensity-only fit cannot tell the sign of the net GDD (the same intensity either side): the "
              "likelihood therefore takes the retrieved phase's curvature too.", "",
              "Leave-one-out scores of the candidates (lower is better; the nominal model's own structure is "
              f"`paper`): " + ", ".join(f"`{k}` {v:.2f}" for k, v in sorted(scores.items(), key=lambda kv: kv[1]))
              + "."]
    lines += [_compare(scores, "beta5", "paper", "the stretcher's fifth order beta5"),
              _compare(scores, "beta5+shape", "beta5", "the amplified spectrum's shape"),
              _compare(scores, "beta5+shape+scales", "beta5+shape", "the device's beta scale per order (on top of "
                       "the shape)"),
              _compare(scores, "beta5+shape+wl", "beta5+shape", "the device's beta taken about its stated "
                       "wavelength offset (0.4 nm to the blue of the spectrum's centre; on top of the shape)"),
              _compare(scores, "beta5+shape+wl-red", "beta5+shape", "the same offset to the red (the other sign)"),
              _compare(scores, "setpoints", "paper", "the device's setpoints D2-D4 with a fitted gain per order, "
                       "in place of its beta estimates (not eligible: a laser file's stretcher is the device's beta)"),
              _compare(scores, "setpoints+shape", "beta5+shape", "the same with the spectrum's shape"), ""]
    return [ln for ln in lines if ln is not None]


def _compare(scores, with_, without, what):
    if with_ not in scores or without not in scores:
        return None
    better = scores[with_] < scores[without]
    return (f"- {what}: leave-one-out score {scores[without]:.2f} -> {scores[with_]:.2f} "
            f"({'it helps a prediction' if better else 'it does not help a prediction'}).")


def _posterior_lines(res, best, cal):
    from temporl_jax.laser import calibrate as CL

    lines = []
    lines += ["", "## Posterior", "",
              f"Laplace approximation at the best of {len(cal['starts'])} starts (final losses "
              + ", ".join(f"{v:.0f}" for v in sorted(cal["starts"])) + "), residual scales estimated from the fit "
              f"(temporal {cal['sigma_temporal']:.4f} /ps, spectral intensity {cal['sigma_spectral']:.4f}, spectral "
              f"phase curvature {cal.get('sigma_phase', float('nan')):.4f} rad); checked by "
              f"{cal['metropolis']['steps']} Metropolis steps (acceptance {cal['metropolis']['acceptance']:.2f}, "
              "first quarter dropped). The intervals are conditional on the model: its residuals are model error "
              "more than FROG noise, so they understate the uncertainty of the laser itself.", "",
              "| parameter | fit | Laplace std | Metropolis mean | Metropolis 90 % |", "|---|---|---|---|---|"]
    std = {k: v["std"] for k, v in res["laser"]["xi"].items()}
    for i, name in enumerate(best.free):
        mc = cal["metropolis"]["summary"][name]
        sd = CL.PARAMS[name].scale * float(np.sqrt(res["cov"][i, i]))
        lines.append(f"| {name} | {cal['fitted'][name]:.4g} | {std.get(name, sd):.3g} | {mc['mean']:.4g} | "
                     f"{mc['q05']:.4g} .. {mc['q95']:.4g} |")
    burn = res["samples"][len(res["samples"]) // 4:]
    sd_l = np.sqrt(np.diag(res["cov"]))
    shift = np.max(np.abs(burn.mean(0) - res["theta"]) / sd_l)
    ratio = burn.std(0) / sd_l
    agree = shift < 1 and 0.5 < ratio.min() and ratio.max() < 2
    verdict = "in agreement" if agree else "NOT in agreement: the posterior is not Gaussian about the fit"
    refits = cal["metropolis"].get("refits")
    lines += ["", f"Check of the Laplace approximation by the sampler: the chain's means lie within {shift:.1f} "
              f"Laplace standard deviations of the fit, its standard deviations are {ratio.min():.2f} .. "
              f"{ratio.max():.2f} times Laplace's ({verdict})"
              + (f"; the sampler met better points {refits} time(s) and the fit was restarted from them" if refits
                 else "") + "."]
    return lines


def _report(out, res, ds, rec, summary):
    from temporl_jax.laser.calibration import verdicts

    best = res["best"]
    cal = res["laser"]["calibration"]
    lines = ["# Meet the laser: the twin calibrated on the L1 pump's SHG-FROG pulses (issue 36)", "",
             f"Data: `{cal['dataset']}` ({len(ds.configs)} configurations, FROG retrieval exports; not in the "
             "repository). Made by `python -m experiments.laser_l1 --data ../shared/data/L1PumpData --out "
             f"results/laser-l1` in {cal['seconds']:.0f} s (fits on a 20000-sample time grid, predictions on the "
             "35000-sample model). x: peak over energy relative to the transform limit of the same spectrum "
             "(for the twin: its output spectrum, as the FROG's FTL profile); FWHM by linear interpolation; L1: "
             "area-normalised profiles aligned by cross-correlation, the better SHG-FROG time direction "
             "(`branch`).", "", "## Per configuration: measured, nominal model, calibrated twin (training fit)", "",
             "Nominal: the paper's laser (B 2, compressor -267.422 ps^2 / 2.384 ps^3 / -0.0955 ps^4, the embedded "
             "spectrum), the stretcher at the device's beta2-beta4.", "", "Nominal model:", "", HEAD]
    lines += [_fmt_row(r) for r in res["nominal"]]
    lines += ["", f"Calibrated twin (variant `{best.name}`: {best.describe()}), fitted on all four:", "", HEAD]
    lines += [_fmt_row(r) for r in res["train"]]
    lines += ["", "![profiles](profiles.png)", "", "![spectral phases](phases.png)", ""] + _findings(res, ds)
    lines += [
              "## Leave-one-out (fit on three, predict the fourth, every way round)", "",
              f"Goals: {GOAL_TEXT}. Score: the mean over left-out configurations of the worst goal-normalised "
              "error (<= 1 would meet every goal on average); the variant with the lowest score is chosen "
              "(ties: fewer parameters).", "", "| variant | free parameters | score |", "|---|---|---|"]
    for name, v in sorted(res["loo"].items(), key=lambda kv: kv[1]["score"]):
        tag = " (chosen)" if name == best.name else "" if v.get("eligible", True) else " (not eligible)"
        lines.append(f"| `{name}`{tag} | {v['n_free']}: {v['describe']} | {v['score']:.3f} |")
    top = min(res["loo"].items(), key=lambda kv: kv[1]["score"])
    if top[0] != best.name:
        lines += ["", f"`{top[0]}` predicts better by leave-one-out ({top[1]['score']:.3f} against "
                  f"{res['loo'][best.name]['score']:.3f}) but is not eligible: a laser file's stretcher is the "
                  "device's beta (predict --beta, optimum), not its setpoints."]
    rows = res["loo"][best.name]["rows"]
    met = {k: sum(verdicts(r)[k] for r in rows) for k in ("fwhm", "x", "l1")}
    lines += ["", f"The chosen variant's predictions of each left-out configuration:", "", HEAD]
    lines += [_fmt_row(r) for r in rows]
    lines += ["", "### Verdicts (leave-one-out, the chosen variant)", "",
              f"- FWHM within 10 %: {met['fwhm']} of {len(rows)} ({'met' if met['fwhm'] == len(rows) else 'NOT met'}"
              f"; errors " + ", ".join(f"{100 * r['fwhm_rel_error']:+.0f} %" for r in rows) + ").",
              f"- x within 0.05: {met['x']} of {len(rows)} ({'met' if met['x'] == len(rows) else 'NOT met'}; "
              "errors " + ", ".join(f"{r['x_error']:+.3f}" for r in rows) + ").",
              f"- L1 <= 0.2: {met['l1']} of {len(rows)} ({'met' if met['l1'] == len(rows) else 'NOT met'}; "
              + ", ".join(f"{r['l1']:.3f}" for r in rows) + ")."]
    lines += _posterior_lines(res, best, cal)
    std = {k: v["std"] for k, v in res["laser"]["xi"].items()}
    b = cal["fitted"]["b_integral"]
    b_sd = std["b_integral"]
    lines += ["", f"The paper's B ~ 2 lies {(2.0 - b) / b_sd:+.1f} Laplace standard deviations from the fit "
              f"(B = {b:.2f} +- {b_sd:.2f} rad).", "", "![posterior](posterior.png)", "",
              "## Recommended stretcher setting", "",
              f"The twin's optimum over the device's beta2-beta4 (beta5 held at the measured settings' mean, "
              f"{rec['beta5_held_ps5']:.3f} ps^5): beta2 {rec['beta_ps'][0]:.3f} ps^2, beta3 {rec['beta_ps'][1]:.3f} "
              f"ps^3, beta4 {rec['beta_ps'][2]:.3f} ps^4; predicted x {rec['x']:.3f} (90 % interval over "
              f"{rec['draws']} posterior draws {rec['x_interval_90'][0]:.3f} .. {rec['x_interval_90'][1]:.3f}), "
              f"FWHM {rec['fwhm_ps']:.3f} ps. At the best measured setting (config {rec['best_measured_config']}) "
              f"the twin predicts x {rec['x_twin_at_best_measured']:.3f} (the project's x, against the input "
              "spectrum's transform limit).", ""]
    write_atomic(os.path.join(out, "report.md"), "\n".join(lines))


def main(argv=None) -> int:
    args = _args(sys.argv[1:] if argv is None else argv)
    import temporl_jax

    temporl_jax.configure_cpu()
    import jax

    with jax.enable_x64(True):  # the fits and the posterior's Hessian want float64; scoped to this study
        return _run(args)


def _loo_only(args, ds, variants) -> int:
    """calibrate's leave-one-out (its 4 starts x 120 iterations per fold) at another seed, nothing else."""
    from temporl_jax.laser import calibrate as CL
    from temporl_jax.laser import calibration as CA
    from temporl_jax.laser import twin as T
    from temporl_jax.physics.spectra import default_spectrum

    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    spectrum = default_spectrum(parity=True)
    fit_model = T.twin_model(spectrum, m=CA.FIT_M)
    pred = CA.Predictor(T.twin_model(spectrum))
    variants, inputs = CA._candidates(variants, ds, CL.prepare(ds, fit_model), fit_model, log)
    out = {}
    for v in variants:
        ds_v, data_v = inputs[v.stretcher_input]
        rows = CA._loo(fit_model, pred, ds_v, data_v, v, dict(starts=4, maxiter=120, seed=args.seed), log)
        out[v.name] = {"seed": args.seed, "score": CA.score(rows), "rows": rows}
        print(f"{v.name}: leave-one-out score {out[v.name]['score']:.3f} at seed {args.seed}", flush=True)
    write_atomic(os.path.join(args.out, f"loo_seed{args.seed}.json"), json.dumps(out, indent=1) + "\n")
    seed_note(args.out, args.seed)
    return 0


def seed_note(out: str, seed: int) -> None:
    """``OUT/loo_seedN.md``: the scores of ``loo_seedN.json`` beside the report's (summary.json, its seed),
    where both exist: how much a leave-one-out score owes to the multi-starts' draws."""
    try:
        with open(os.path.join(out, f"loo_seed{seed}.json")) as fh:
            other = json.load(fh)
        with open(os.path.join(out, "summary.json")) as fh:
            report = json.load(fh)["loo"]
    except (OSError, ValueError, KeyError):
        return
    lines = [f"# Leave-one-out scores at another draw of the multi-starts (seed {seed})", "",
             f"`python -m experiments.laser_l1 --data DIR --out OUT --loo-only --variants {','.join(other)} "
             f"--seed {seed}` against the report's scores (report.md; the same 4 starts x 120 iterations per "
             "fold, other start points). Lower is better; per fold the left-out configuration's FWHM error, x "
             "error and L1.", "", "| variant | report's score | score at seed %d | folds at seed %d |" % (seed, seed),
             "|---|---|---|---|"]
    for name, v in other.items():
        folds = "; ".join(f"{r['config']}: {100 * r['fwhm_rel_error']:+.0f} %, {r['x_error']:+.3f}, {r['l1']:.2f}"
                          for r in v["rows"])
        mine = report.get(name, {}).get("score")
        lines.append(f"| `{name}` | {'%.3f' % mine if mine is not None else '-'} | {v['score']:.3f} | {folds} |")
    write_atomic(os.path.join(out, f"loo_seed{seed}.md"), "\n".join(lines) + "\n")


def _run(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from temporl_jax.laser.calibration import calibrate
    from temporl_jax.cli.laser_cli import _variants
    from temporl_jax.laser.laser_file import save_laser
    from temporl_jax.laser.measured import load_dataset
    from temporl_jax.physics.spectra import default_spectrum

    ds = load_dataset(args.data)
    os.makedirs(args.out, exist_ok=True)
    kw = dict(starts=2, loo_starts=1, maxiter=30, mcmc_steps=200) if args.quick else {}
    from temporl_jax.laser.calibrate import VARIANTS

    variants = _variants(args.variants or ",".join([v.name for v in VARIANTS] + list(REPORT_EXTRA)))
    if args.loo_only:
        return _loo_only(args, ds, variants)
    res = calibrate(ds, default_spectrum(parity=True), variants=variants, seed=args.seed,
                    log=lambda s: print(s, file=sys.stderr, flush=True), **kw)
    rec = _recommend(res, ds, draws=4 if args.quick else 24, seed=args.seed)
    res["laser"]["calibration"]["recommended"] = rec
    save_laser(os.path.join(args.out, "laser.json"), res["laser"])
    strip = lambda rows: [{k: v for k, v in r.items()} for r in rows]  # noqa: E731  (scalars only)
    summary = {"nominal": strip(res["nominal"]), "calibrated": strip(res["train"]),
               "loo": {k: {**v, "rows": strip(v["rows"])} for k, v in res["loo"].items()},
               "chosen": res["best"].name, "recommended": rec}
    with open(os.path.join(args.out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    _fig_profiles(os.path.join(args.out, "profiles.png"), res, ds)
    _fig_phases(os.path.join(args.out, "phases.png"), res, ds)
    _fig_posterior(os.path.join(args.out, "posterior.png"), res)
    _report(args.out, res, ds, rec, summary)
    print(f"wrote {args.out}/report.md", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
