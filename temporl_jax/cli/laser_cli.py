"""``python -m temporl_jax calibrate`` and ``predict``: the twin of a measured laser."""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys

from temporl_jax.runtime.arguments import ArgumentParser, UsageError, _check_plot_path, _protect_negative_numbers, finite_number, positive_int

CALIBRATE_HELP = """\
Fit the twin's unknowns to a FROG dataset (configs.json + the FROG software's
retrieval exports per stretcher setting) through the differentiable model, all
configurations jointly: B, the compressor's GDD/TOD/FOD and whatever else
leave-one-out prediction selects (the stretcher's fifth order, the amplified
spectrum's shape, a fifth-order residual of the fixed optics, the device's
beta calibration per order, its expansion centre). Writes LASER.json: the
laser file (docs/laser.md), with the posterior (Laplace, checked by Metropolis).

  python -m temporl_jax calibrate --data ../shared/data/L1PumpData --out laser.json
  python -m temporl_jax calibrate --data DIR --out laser.json --variants paper,beta5+shape --quick
"""

PREDICT_HELP = """\
The calibrated twin's pulse at a stretcher setting: the device's beta2 ps^2,
beta3 ps^3, beta4 ps^4 and optionally beta5 ps^5. --json prints one object:
time_fs and intensity (max 1, a window about the peak), fwhm_ps, x (peak over
energy relative to the transform limit of the input spectrum, the project's x),
x_frog (relative to the transform limit of the output spectrum, as a FROG's
FTL profile gives), their 90 % intervals from the laser file's posterior.
--measured FILE (a FROG temporal retrieval export) adds the comparison: the
area-normalised L1 (aligned by cross-correlation, the better time direction),
the measured FWHM and x.

  python -m temporl_jax predict --laser laser.json --beta 271.33 -6.11 0.233 0.363 --json
"""


def _x64(fn):
    """Run ``fn`` in float64 (the posterior's Hessian and the twin's fits want it), scoped: a caller in the
    same process (a notebook, a test) keeps its own precision afterwards."""
    @functools.wraps(fn)
    def in_x64(*args, **kwargs):
        import jax

        with jax.enable_x64(True):
            return fn(*args, **kwargs)
    return in_x64


def calibrate_parser():
    from temporl_jax.runtime.arguments import prog

    p = ArgumentParser(prog=prog("python -m temporl_jax calibrate"), description=CALIBRATE_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, metavar="DIR", help="dataset folder (configs.json + FROG exports)")
    p.add_argument("--out", required=True, metavar="LASER.json", help="laser file to write (atomically)")
    p.add_argument("--variants", metavar="A,B,...", help="candidate variants (default: all; see docs/laser.md)")
    p.add_argument("--starts", type=positive_int, default=6, help="multi-start fits of the final model (6)")
    p.add_argument("--loo-starts", type=positive_int, default=4, help="starts of each leave-one-out fit (4)")
    p.add_argument("--maxiter", type=positive_int, default=120, help="L-BFGS iterations per start (120)")
    p.add_argument("--mcmc-steps", type=positive_int, default=3000, help="Metropolis steps of the check (3000)")
    p.add_argument("--quick", action="store_true", help="2 starts, 40 iterations, 300 Metropolis steps (a smoke run)")
    p.add_argument("--seed", type=int, default=0)
    return p


def _variants(text):
    from temporl_jax.laser.calibrate import EXTRA_VARIANTS, VARIANTS

    if not text:
        return VARIANTS
    known = {v.name: v for v in VARIANTS + EXTRA_VARIANTS}
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise UsageError(f"--variants: unknown {bad or text!r}; expected a comma-separated list of {list(known)}")
    return tuple(known[n] for n in names)


@_x64
def calibrate_main(argv=None) -> int:
    args = calibrate_parser().parse_args(argv)
    variants = _variants(args.variants)
    out_dir = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(out_dir):
        raise UsageError(f"--out {args.out}: folder {out_dir} does not exist")
    if os.path.isdir(args.out) or not os.access(out_dir, os.W_OK):  # refused before the fit, not after minutes of it
        raise UsageError(f"--out {args.out}: " + ("is a folder; give the laser file's name (LASER.json)"
                                                  if os.path.isdir(args.out) else f"folder {out_dir} is not writable"))
    if not 0 <= args.seed < 2**32:
        raise UsageError(f"--seed must be an integer in [0, 2^32), got {args.seed}")
    import jax

    from temporl_jax.laser.calibration import calibrate
    from temporl_jax.laser.laser_file import save_laser
    from temporl_jax.laser.measured import FrogDataError, load_dataset
    from temporl_jax.physics.spectra import default_spectrum

    try:
        ds = load_dataset(args.data)
    except FrogDataError as e:
        raise UsageError(str(e)) from None
    _check_dataset_window(ds)
    kw = dict(starts=args.starts, loo_starts=args.loo_starts, maxiter=args.maxiter, mcmc_steps=args.mcmc_steps)
    if args.quick:
        kw = dict(starts=2, loo_starts=1, maxiter=40, mcmc_steps=300)
    res = calibrate(ds, default_spectrum(parity=True), variants=variants, seed=args.seed,
                    log=lambda s: print(s, file=sys.stderr), **kw)
    save_laser(args.out, res["laser"])
    xi = res["laser"]["xi"]
    print(f"wrote {args.out}: variant {res['best'].name}; " + ", ".join(
        f"{k} {v['value']:.4g} +- {v['std']:.2g}" for k, v in xi.items()))
    return 0


def predict_parser():
    from temporl_jax.runtime.arguments import prog

    p = ArgumentParser(prog=prog("python -m temporl_jax predict"), description=PREDICT_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--laser", required=True, metavar="LASER.json", help="a laser file (calibrate writes one)")
    p.add_argument("--beta", required=True, nargs="+", type=finite_number, metavar="B",
                   help="the stretcher's beta2 ps^2, beta3 ps^3, beta4 ps^4 [, beta5 ps^5]")
    p.add_argument("--measured", metavar="FILE", help="a FROG temporal retrieval export to compare with")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="draw the predicted profile (and the measured one)")
    p.add_argument("--draws", type=positive_int, default=32, help="posterior draws for the intervals (32)")
    return p


def predict_inputs(argv):
    args = predict_parser().parse_args(_protect_negative_numbers(argv))
    if len(args.beta) not in (3, 4):
        raise UsageError(f"--beta takes 3 or 4 numbers (beta2 ps^2, beta3 ps^3, beta4 ps^4 [, beta5 ps^5]), "
                         f"got {len(args.beta)}")
    if args.plot:
        _check_plot_path(args.plot)
    from temporl_jax.laser.laser_file import LaserFileError, load_laser

    try:
        laser = load_laser(args.laser)
    except LaserFileError as e:
        raise UsageError(str(e)) from None
    measured = None
    if args.measured:
        from temporl_jax.laser.measured import FrogDataError, read_temporal_export

        try:
            measured = read_temporal_export(args.measured)
        except FrogDataError as e:
            raise UsageError(str(e)) from None
    return args, laser, measured


def _intervals(pred, laser, beta, n):
    import numpy as np

    from temporl_jax.laser import twin as T
    from temporl_jax.laser.calibration import Predictor  # noqa: F401  (pred is one)

    if laser.covariance is None or not laser.covariance_names:
        return {}
    rng = np.random.default_rng(0)
    names = laser.covariance_names
    mean = np.array([_twin_value(laser.twin, k) for k in names])
    draws = rng.multivariate_normal(mean, laser.covariance, size=n)
    xs, fw = [], []
    for d in draws:
        twin = _with_values(laser.twin, dict(zip(names, d)))
        p = pred.pulse(twin, beta)
        xs.append(p["x"])
        fw.append(p["fwhm_ps"])
    q = lambda a: [float(np.quantile(a, 0.05)), float(np.quantile(a, 0.95))]  # noqa: E731
    del T
    return {"x_interval_90": q(xs), "fwhm_interval_90_ps": q(fw), "draws": n}


def _twin_value(twin, name):
    import numpy as np

    if name.startswith("scale"):
        return float(np.asarray(twin.stretcher_scale)[int(name[5:]) - 2])
    if name.startswith("shape"):
        return float(np.asarray(twin.shape)[int(name[5:])])
    return float(getattr(twin, name))


def _with_values(twin, values):
    import numpy as np

    scale = np.asarray(twin.stretcher_scale, np.float64).copy()
    shape = np.asarray(twin.shape, np.float64).copy()
    direct = {}
    for k, v in values.items():
        if k.startswith("scale"):
            scale[int(k[5:]) - 2] = v
        elif k.startswith("shape"):
            shape[int(k[5:])] = v
        elif k == "b_integral":
            direct[k] = max(float(v), 0.0)
        else:
            direct[k] = float(v)
    return twin.replace(stretcher_scale=tuple(scale), shape=tuple(shape), **direct)


def _check_window(time_ps, fwhm_ps, beta, twin, what="--beta"):
    """UsageError naming ``what`` (--beta) where the twin's pulse does not fit the model's time window: its FWHM and x
    there are the window's, not the laser's (--beta 1e300 0 0 printed FWHM 2405 ps, x 0.005, exit 0)."""
    from temporl_jax.cli.checks import WINDOW_FRACTION

    window = float(time_ps[-1] - time_ps[0])
    if not (math.isfinite(fwhm_ps) and fwhm_ps <= WINDOW_FRACTION * window):
        got = f"FWHM {fwhm_ps:.1f} ps" if math.isfinite(fwhm_ps) else "a non-finite FWHM"
        raise UsageError(f"{what} {' '.join(f'{b:g}' for b in beta)}: the twin's pulse ({got}) does not fit the "
                         f"model's time window (it holds pulses up to FWHM {WINDOW_FRACTION * window:.0f} ps of its "
                         f"{window:.0f} ps); give the stretcher near the setting that cancels the compressor "
                         f"(beta2 ~ {-float(twin.compressor_gdd_ps2):.0f} ps^2)")


def _check_dataset_window(ds):
    """Every configuration's stretcher setting, on the paper's laser, gives a pulse the model's time window
    holds; UsageError naming the configuration otherwise (a beta2 of 1e300 ps^2 was calibrated on, exit 0)."""
    from temporl_jax.laser import twin as T
    from temporl_jax.laser.calibration import Predictor
    from temporl_jax.physics.spectra import default_spectrum

    pred, paper = Predictor(T.twin_model(default_spectrum(parity=True))), T.TwinParams(fifth_order=True)
    for c in ds.configs:
        p = pred.pulse(paper, list(c.beta_ps))
        _check_window(p["time_ps"], p["fwhm_ps"], c.beta_ps, paper,
                      what=f"{os.path.join(ds.folder, 'configs.json')}: configs.{c.name}.beta")


@_x64
def predict_main(argv=None) -> dict:
    args, laser, measured = predict_inputs(argv)
    import jax

    import numpy as np

    from temporl_jax.laser.frog_compare import compare_profiles, fwhm_linear, x_ratio
    from temporl_jax.laser.calibration import Predictor

    pred = Predictor(laser.model())
    beta = list(args.beta)
    p = pred.pulse(laser.twin, beta)
    t, prof = p["time_ps"], p["intensity"]
    _check_window(t, p["fwhm_ps"], beta, laser.twin)
    half = max(20.0, 4 * p["fwhm_ps"]) if math.isfinite(p["fwhm_ps"]) else 40.0
    c = t[int(np.argmax(prof))]
    keep = (t >= c - half) & (t <= c + half)
    out = {"laser": os.path.basename(args.laser), "beta_ps": beta, "fwhm_ps": p["fwhm_ps"], "x": p["x"],
           "x_frog": p["x_frog"], **_intervals(pred, laser, beta, args.draws),
           "time_fs": [round(float(v) * 1e3, 3) for v in t[keep] - c], "intensity": [float(v) for v in prof[keep]]}
    if measured is not None:
        cm = compare_profiles(measured.time_ps, measured.intensity, t, prof)
        xm = x_ratio(measured.intensity, measured.tl_intensity) if measured.tl_intensity is not None else None
        fm = fwhm_linear(measured.time_ps, measured.intensity)
        out["measured"] = {"file": os.path.basename(args.measured), "l1": cm["l1"], "branch": cm["branch"],
                           "fwhm_ps": fm, "x": xm, "fwhm_rel_error": (p["fwhm_ps"] - fm) / fm,
                           "x_error": None if xm is None else p["x_frog"] - xm}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"beta {' '.join(f'{b:g}' for b in beta)}: FWHM {p['fwhm_ps']:.3f} ps, x {p['x']:.3f} "
              f"(x against the output spectrum's TL {p['x_frog']:.3f})"
              + (f", x 90 % interval {out['x_interval_90'][0]:.3f}-{out['x_interval_90'][1]:.3f}"
                 if "x_interval_90" in out else ""))
        if measured is not None:
            m = out["measured"]
            print(f"measured {m['file']}: FWHM {m['fwhm_ps']:.3f} ps, x {m['x']:.3f}; L1 {m['l1']:.3f} "
                  f"({m['branch']} time direction)")
    if args.plot:
        _plot(args.plot, out, measured, cm if measured is not None else None)
        print(f"wrote {args.plot}", file=sys.stderr)
    return out


def _plot(path, out, measured, cm):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(7, 4))
    t = np.asarray(out["time_fs"]) * 1e-3
    ax.plot(t, out["intensity"], label=f"twin: FWHM {out['fwhm_ps']:.2f} ps, x {out['x_frog']:.3f}")
    if measured is not None:
        tm = measured.time_ps
        tm = tm if cm["branch"] == "direct" else -tm[::-1]
        im = measured.intensity if cm["branch"] == "direct" else measured.intensity[::-1]
        ax.plot(tm + float(t[np.argmax(out["intensity"])]) - tm[np.argmax(im)], im, "k.-", ms=3,
                label=f"measured ({cm['branch']}): L1 {cm['l1']:.3f}")
    ax.set_xlabel("time (ps)")
    ax.set_ylabel("intensity (max 1)")
    ax.set_xlim(-12, 12)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_calibrate(argv) -> int:
    return calibrate_main(argv)


def run_predict(argv) -> int:
    predict_main(argv)
    return 0


@_x64
def laser_optimum(laser_path, *, beta5=None, draws=24, as_json=False) -> dict:
    """``optimum --laser FILE``: where the measured laser's stretcher should be
    set (the device's beta2-beta4, beta5 held) and the twin's x there, with
    its 90 % interval over posterior draws of the laser file."""
    from temporl_jax.laser.laser_file import LaserFileError, load_laser

    try:
        laser = load_laser(laser_path)
    except LaserFileError as e:
        raise UsageError(str(e)) from None
    import jax

    from temporl_jax.laser.calibration import Predictor, twin_optimum

    if beta5 is None:
        rec = laser.document.get("calibration", {}).get("recommended", {})
        beta5 = float(rec.get("beta5_held_ps5", 0.0))
    pred = Predictor(laser.model())
    opt = twin_optimum(pred, laser.twin, beta5=beta5)
    out = {"laser": os.path.basename(laser_path), **opt, "beta5_held_ps5": beta5,
           **_intervals(pred, laser, opt["beta_ps"], draws)}
    if as_json:
        print(json.dumps({"results": [out]}))
    else:
        b = opt["beta_ps"]
        iv = out.get("x_interval_90")
        print(f"{laser_path}: set the stretcher to beta2 {b[0]:.3f} ps^2, beta3 {b[1]:.3f} ps^3, beta4 {b[2]:.3f} "
              f"ps^4 (beta5 {beta5:.3f} ps^5 held): the twin predicts x {opt['x']:.3f}"
              + (f" (90 % interval {iv[0]:.3f}-{iv[1]:.3f} over {out['draws']} posterior draws)" if iv else "")
              + f", FWHM {opt['fwhm_ps']:.3f} ps")
    return out
