"""Command line: ``python -m temporl_jax pulse ...`` (pulse metrics for physicists)."""

from __future__ import annotations

import argparse
import json
import math
import sys

# (re-exported: other commands and tests import them from here too)
from temporl_jax.runtime.arguments import ArgumentParser, UsageError, _check_plot_path, _protect_negative_numbers, run
from temporl_jax.cli.checks import WINDOW_FRACTION, check_laser, window_warnings
from temporl_jax.physics.figures import pulse_figure
from temporl_jax.runtime.arguments import prog, version_line

PULSE_HELP = """\
Compute the compressed pulse of the L1 pump for one or more stretcher settings.

Controls (repeatable, combinable):
  --state GDD TOD FOD      normalised knobs in [0, 1]^3 (0 = lower bound, 1 = upper
                           bound of the feasible region; 0.5 0.5 0.5 is the pure
                           compressor match, -alpha)
  --states FILE.json       a JSON list of normalised triples
  --knobs GDD TOD FOD      physical stretcher dispersion: GDD in ps^2, TOD in ps^3,
                           FOD in ps^4 (feasible region: GDD 235.22..299.624 ps^2,
                           TOD -100.3635..95.5955 ps^3, FOD 0.04774..0.14323 ps^4)

Laser (defaults: the published L1 pump model):
  --spectrum FILE --gain FILE   measured spectrum (CSV: wavelength nm, counts) and
                                Yb:YAG gain (2 header lines, nm and gain); default:
                                the embedded parametric fit
  --b-integral B                DIRA self-phase modulation in rad (default 2)
  --compressor GDD TOD FOD      compressor dispersion, ps^2 ps^3 ps^4
                                (default -267.422 2.384 -0.0954893)

Metrics: FWHM in ps, peak-intensity ratio x = PI / PI_TL, peak-on-peak L1 to the
transform-limited pulse (sum over 35000 samples of normalised intensities).
Settings outside the feasible region are computed, with a warning.

--plot FILE.png draws each profile in units of the transform-limited peak (the
TL pulse peaks at 1, a profile at its x), FWHM and x in the legend.
"""

def _outside_feasible(controls, low, high):
    """A warning line per control outside the stretcher's feasible region."""
    names = ("GDD", "TOD", "FOD")
    lines = []
    for c in controls:
        out = [f"{n} {v:g}" for n, v, lo, hi in zip(names, c, low, high) if not lo <= v <= hi]
        if out:
            lines.append(f"warning: {', '.join(out)} outside the feasible region (GDD {low[0]:g}..{high[0]:g} ps^2, "
                         f"TOD {low[1]:g}..{high[1]:g} ps^3, FOD {low[2]:g}..{high[2]:g} ps^4): the pulse there is "
                         "computed all the same, far from anything the stretcher reaches")
    return lines


def _finite_triple(values, what):
    try:
        v = [float(x) for x in values]
    except (TypeError, ValueError):
        raise UsageError(f"{what} must be 3 numbers, got {values!r}")
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise UsageError(f"{what} must be 3 finite numbers, got {values!r}")
    return v


def _load_states_file(path):
    try:
        with open(path) as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise UsageError(f"--states file {path!r} does not exist")
    except json.JSONDecodeError as e:
        raise UsageError(f"--states file {path!r} is not valid JSON: {e}")
    if not isinstance(data, list) or not data:
        raise UsageError(f"--states file {path!r} must hold a non-empty JSON list of [GDD, TOD, FOD] triples")
    return [_finite_triple(t, f"entry {i} of {path}") for i, t in enumerate(data)]


def _plot(path, t, tl, profiles, out, b_integral):
    pulse_figure(t, tl, profiles, out, b_integral).savefig(path, dpi=120, bbox_inches="tight")


def _print_table(spec, laser, out: dict):
    print(f"spectrum: {spec.source}  f0 = {spec.f0_thz:.6f} THz  B = {float(laser.b_integral):g} rad  "
          f"TL FWHM = {out['tl_fwhm_ps']:.4f} ps")
    print(f"{'GDD ps^2':>10s} {'TOD ps^3':>10s} {'FOD ps^4':>10s} {'FWHM ps':>9s} {'x':>7s} {'L1 to TL':>9s}")
    for r in out["results"]:
        g, t, f = r["control"]
        print(f"{g:10.4f} {t:10.4f} {f:10.6f} {r['fwhm_ps']:9.4f} {r['peak_intensity_ratio']:7.4f} {r['l1_to_tl']:9.3f}")


def _pulse_parser() -> argparse.ArgumentParser:
    ap = ArgumentParser(
        prog=prog("python -m temporl_jax pulse"), description=PULSE_HELP, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--state", nargs=3, action="append", default=[], metavar=("GDD", "TOD", "FOD"), help=argparse.SUPPRESS)
    ap.add_argument("--states", metavar="FILE.json", help=argparse.SUPPRESS)
    ap.add_argument("--knobs", nargs=3, action="append", default=[], metavar=("GDD", "TOD", "FOD"), help=argparse.SUPPRESS)
    ap.add_argument("--spectrum", metavar="FILE", help=argparse.SUPPRESS)
    ap.add_argument("--gain", metavar="FILE", help=argparse.SUPPRESS)
    ap.add_argument("--b-integral", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--compressor", nargs=3, metavar=("GDD", "TOD", "FOD"), help=argparse.SUPPRESS)
    ap.add_argument("--correct", action="store_true", help="use the physically correct conventions instead of the reference's (parity) ones")
    ap.add_argument("--x64", action="store_true", help="compute in float64")
    ap.add_argument("--json", action="store_true", help="print JSON: {tl_fwhm_ps, results: [{control, fwhm_ps, peak_intensity_ratio, l1_to_tl}]}")
    ap.add_argument("--plot", metavar="FILE.png", help="draw the profiles against the TL pulse")
    return ap


def pulse_inputs(argv):
    """The pulse command's arguments, checked, nothing computed: (args,
    normalised states, physical knobs, LaserParams overrides); UsageError (or
    argparse's exit 2) naming the option otherwise."""
    ap = _pulse_parser()
    args = ap.parse_args(_protect_negative_numbers(argv))
    if args.plot:
        _check_plot_path(args.plot)
    if args.x64:  # before any array exists
        import jax

        jax.config.update("jax_enable_x64", True)
    states = [_finite_triple(s, "--state") for s in args.state]
    if args.states:
        states += _load_states_file(args.states)
    for s in states:
        if not all(0.0 <= x <= 1.0 for x in s):
            raise UsageError(f"normalised state {s} must lie in [0, 1]^3 (use --knobs for physical units)")
    knobs = [_finite_triple(k, "--knobs") for k in args.knobs]
    if not states and not knobs:
        states = [[0.5, 0.5, 0.5]]
    if bool(args.spectrum) != bool(args.gain):
        raise UsageError("give both --spectrum and --gain (or neither, for the embedded default)")
    laser = {}
    if args.b_integral is not None:
        if not math.isfinite(args.b_integral) or args.b_integral < 0:
            raise UsageError(f"--b-integral must be a finite number >= 0 (rad), got {args.b_integral}")
        check_laser(b_integral=args.b_integral, what="--b-integral: ")
        laser["b_integral"] = args.b_integral
    if args.compressor:
        c = _finite_triple(args.compressor, "--compressor")
        check_laser(compressor=c, what="--compressor: ")
        laser.update(compressor_gdd_ps2=c[0], compressor_tod_ps3=c[1], compressor_fod_ps4=c[2])
    return args, states, knobs, laser


def _pulse_results(model, laser, controls) -> list[dict]:
    """FWHM, x and L1 of each control; UsageError where one is not finite."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from temporl_jax.physics import pulse as P

    met = jax.jit(jax.vmap(lambda u: P.pulse_metrics(model, laser, u)))(jnp.asarray(np.stack(controls)))
    results = [{"control": [float(v) for v in controls[i]], "fwhm_ps": float(met.fwhm_ps[i]),
                "peak_intensity_ratio": float(met.x[i]), "l1_to_tl": float(met.l1[i])} for i in range(len(controls))]
    bad = [r["control"] for r in results if not all(math.isfinite(r[k]) for k in ("fwhm_ps", "peak_intensity_ratio"))]
    if bad:
        raise UsageError(f"the pulse of knobs {' '.join(f'{v:g}' for v in bad[0])} (ps^2 ps^3 ps^4) is not finite: "
                         "its phase overflows float32; settings far outside the feasible region are computed, with "
                         "a warning, while their phase stays finite")
    return results


def pulse_main(argv):
    args, states, knobs, laser_kw = pulse_inputs(argv)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from temporl_jax.physics import constants as K
    from temporl_jax.physics import pulse as P
    from temporl_jax.physics.spectra import SpectrumError, default_spectrum, load_spectrum

    parity = not args.correct
    try:
        spec = load_spectrum(args.spectrum, args.gain, parity=parity) if args.spectrum else default_spectrum(parity=parity)
    except SpectrumError as e:
        raise UsageError(f"{e}")
    laser = P.LaserParams().replace(**laser_kw)
    model = P.build_pulse_model(spec)
    controls = [np.asarray(P.denormalise(jnp.asarray(s), K.BOUNDS_LOW_PS, K.BOUNDS_HIGH_PS), float) for s in states]
    controls += [np.asarray(k, float) for k in knobs]
    for line in _outside_feasible(controls, K.BOUNDS_LOW_PS, K.BOUNDS_HIGH_PS):
        print(line, file=sys.stderr)
    results = _pulse_results(model, laser, controls)
    out = {"tl_fwhm_ps": float(model.tl_fwhm_ps), "results": results}
    laser_text = (f"B {float(laser.b_integral):g} rad, compressor {float(laser.compressor_gdd_ps2):g} ps^2 "
                  f"{float(laser.compressor_tod_ps3):g} ps^3 {float(laser.compressor_fod_ps4):g} ps^4")
    for line in window_warnings(model.time_ps, [r["fwhm_ps"] for r in results],
                                [f"{laser_text}, knobs " + " ".join(f"{v:g}" for v in r["control"]) for r in results]):
        print(line, file=sys.stderr)
    if args.json:
        print(json.dumps(out))
    else:
        _print_table(spec, laser, out)
    if args.plot:
        profiles = jax.jit(jax.vmap(lambda u: P.temporal_profile(model, laser, u)))(jnp.asarray(np.stack(controls)))
        _plot(args.plot, np.asarray(model.time_ps), np.asarray(model.target), np.asarray(profiles), out,
              float(laser.b_integral))
        print(f"wrote {args.plot}", file=sys.stderr)
    return out


def _pulse_command(argv) -> int:
    pulse_main(argv)
    return 0


def main(argv=None):
    """``python -m temporl_jax``'s commands, also when called in process: the expected errors (a bad file, a
    folder, a value, Ctrl-C) as one line and an exit status (``exits.run_command``), never a traceback."""
    from temporl_jax.runtime.exits import run_command

    return run_command(_dispatch, argv)


def _dispatch(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    from temporl_jax.runtime.cpu import configure_cpu

    configure_cpu()  # before jax runs anything
    if argv and argv[0] == "--version":
        print(version_line("temporl-jax"))
        return 0
    if not argv or argv[0] in ("-h", "--help"):
        me = prog("python -m temporl_jax")
        print(f"usage: {me} {{pulse,optimum,control}} [options]   (see: {me} pulse --help; {me} --version)")
        print("\ncommands:\n  pulse     pulse metrics (FWHM ps, x, L1) for stretcher settings; --plot draws them"
              "\n  optimum   the best pulse over the control cube (x*, its knobs, FWHM, L1, L1*) per laser setting"
              "\n  control   a controller on a laser (simulated, or EPICS process variables) behind the safety guard"
              "\n  calibrate fit the twin to a measured FROG dataset; writes a laser file (LASER.json)"
              "\n  predict   the calibrated twin's pulse at a stretcher setting (--measured compares)")
        return 0
    if argv[0] == "pulse":
        return run(_pulse_command, argv[1:])
    if argv[0] == "optimum":
        from temporl_jax.cli.optimum_cli import main as optimum_main

        return run(optimum_main, argv[1:])
    if argv[0] in ("calibrate", "predict"):  # the twin of a measured laser (laser_cli)
        from temporl_jax.cli import laser_cli

        return run(laser_cli.run_calibrate if argv[0] == "calibrate" else laser_cli.run_predict, argv[1:])
    if argv[0] == "control":
        from temporl_jax.control.cli import main as control_main

        return control_main(argv[1:])
    print(f"error: unknown command {argv[0]!r}; expected one of pulse, optimum, control, calibrate, predict",
          file=sys.stderr)
    return 2
