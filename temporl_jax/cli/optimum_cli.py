"""``python -m temporl_jax optimum``: the best pulse the stretcher can give a laser."""

from __future__ import annotations

import argparse
import json
import math
import sys

from temporl_jax.runtime.arguments import ArgumentParser, UsageError, _protect_negative_numbers, finite_number, run

from temporl_jax.cli.checks import check_laser, window_warnings
from temporl_jax.physics.xi import XI_NAMES

OPTIMUM_HELP = """\
The model's optimum over the control cube for one or more laser settings
xi = (B, compressor GDD, TOD, FOD): x* = max of the peak-intensity ratio
x = PI / PI_TL, the state that reaches it (normalised knobs and GDD ps^2,
TOD ps^3, FOD ps^4), its FWHM (ps) and L1, and L1* = the smallest L1 over
the cube (MDP-1's optimum). Multi-start projected gradient ascent through the
physics, one jit for every setting (temporl_jax.physics.optimum).

  python -m temporl_jax optimum                          # nominal laser (B = 2)
  python -m temporl_jax optimum --b-integral 3 --json
  python -m temporl_jax optimum --xi settings.json       # [{"b_integral": 1.5, "compressor_gdd_ps2": -277}, ...]
  python -m temporl_jax optimum --laser laser.json       # a measured laser's twin (calibrate): where to set
                                                         # its stretcher (device beta2-beta4) and x there
"""


def build_parser() -> argparse.ArgumentParser:
    from temporl_jax.runtime.arguments import prog

    p = ArgumentParser(prog=prog("python -m temporl_jax optimum"), description=OPTIMUM_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--spectrum", metavar="FILE", help="measured spectrum CSV (wavelength nm, counts)")
    p.add_argument("--gain", metavar="FILE", help="gain file (2 header lines, then nm and gain)")
    p.add_argument("--correct", action="store_true", help="correct conventions instead of the reference's (parity)")
    p.add_argument("--b-integral", type=finite_number, metavar="B", help="B-integral in rad (default 2)")
    p.add_argument("--compressor", type=finite_number, nargs=3, metavar=("GDD", "TOD", "FOD"),
                   help="compressor dispersion in ps^2 ps^3 ps^4 (default -267.422 2.384 -0.0954893)")
    p.add_argument("--xi", metavar="FILE.json",
                   help='a JSON list of laser settings {"b_integral": B, "compressor_gdd_ps2": G, '
                        '"compressor_tod_ps3": T, "compressor_fod_ps4": F}; missing keys take the defaults '
                        "(or --b-integral / --compressor)")
    p.add_argument("--laser", metavar="LASER.json",
                   help="a calibrated laser file: the best device setting (beta2 ps^2, beta3 ps^3, beta4 ps^4) of "
                        "its twin and the predicted x with its 90 %% interval (the other laser options do not apply)")
    p.add_argument("--beta5", type=finite_number, metavar="B5",
                   help="with --laser: the device's beta5 (ps^5) held during the search (default: the laser file's)")
    p.add_argument("--x64", action="store_true", help="float64 (default float32)")
    p.add_argument("--json", action="store_true", help="print JSON: {\"results\": [...]}")
    return p


_KEYS = XI_NAMES  # an --xi item's keys


def _settings(args) -> list[dict]:
    from temporl_jax.physics import constants as K

    base = dict(zip(_KEYS, (K.B_INTEGRAL, *K.COMPRESSOR_PS)))
    if args.b_integral is not None:
        base["b_integral"] = args.b_integral
    if args.compressor is not None:
        base.update(zip(_KEYS[1:], args.compressor))
    if args.xi is None:
        return [base]
    try:
        with open(args.xi) as f:
            items = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise UsageError(f"--xi {args.xi}: cannot read a JSON list ({e})")
    if not isinstance(items, list) or not items:
        raise UsageError(f"--xi {args.xi}: expected a non-empty JSON list of objects, got {type(items).__name__}")
    out = []
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise UsageError(f"--xi {args.xi}: item {i} must be an object, got {item!r}")
        unknown = sorted(set(item) - set(_KEYS))
        if unknown:
            raise UsageError(f"--xi {args.xi}: item {i} has unknown keys {unknown}; expected some of {list(_KEYS)}")
        row = dict(base)
        for k, v in item.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise UsageError(f"--xi {args.xi}: item {i}: {k} must be a finite number, got {v!r}")
            row[k] = float(v)
        if row["b_integral"] < 0:
            raise UsageError(f"--xi {args.xi}: item {i}: b_integral must be >= 0 rad, got {row['b_integral']}")
        check_laser(row["b_integral"], [row[k] for k in _KEYS[1:]], what=f"--xi {args.xi}: item {i}: ")
        out.append(row)
    return out


def checked_settings(argv):
    """(args, laser settings) of the command line, checked, nothing computed;
    UsageError (or argparse's exit 2) naming the option or file otherwise."""
    args = build_parser().parse_args(_protect_negative_numbers(sys.argv[1:] if argv is None else argv))
    if bool(args.spectrum) != bool(args.gain):
        raise UsageError("give both --spectrum and --gain (measured spectrum and gain files)")
    if args.b_integral is not None and args.b_integral < 0:
        raise UsageError(f"--b-integral must be >= 0 rad, got {args.b_integral}")
    if args.xi is None:
        check_laser(args.b_integral, args.compressor, what="--b-integral / --compressor: ")
    return args, _settings(args)


def main(argv=None) -> int:
    args, settings = checked_settings(argv)
    if args.laser:
        if args.spectrum or args.xi or args.b_integral is not None or args.compressor is not None:
            raise UsageError("--laser takes the laser from its file; drop --spectrum/--gain/--xi/--b-integral/"
                             "--compressor")
        from temporl_jax.cli.laser_cli import laser_optimum

        laser_optimum(args.laser, beta5=args.beta5, as_json=args.json)
        return 0
    if args.beta5 is not None:
        raise UsageError("--beta5 applies only with --laser")
    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import numpy as np

    from temporl_jax.physics import pulse as P
    from temporl_jax.physics.optimum import find_optimum
    from temporl_jax.physics.spectra import SpectrumError, default_spectrum, load_spectrum

    parity = not args.correct
    try:
        spectrum = (load_spectrum(args.spectrum, args.gain, parity=parity) if args.spectrum
                    else default_spectrum(parity=parity))
    except SpectrumError as e:
        raise UsageError(str(e)) from None
    model = P.build_pulse_model(spectrum)
    laser = P.LaserParams(**{k: np.asarray([s[k] for s in settings]) for k in _KEYS})
    opt = jax.device_get(find_optimum(model, laser))
    results = []
    for i, s in enumerate(settings):
        results.append({
            "b_integral": s["b_integral"],
            "compressor_gdd_ps2": s["compressor_gdd_ps2"],
            "compressor_tod_ps3": s["compressor_tod_ps3"],
            "compressor_fod_ps4": s["compressor_fod_ps4"],
            "x_star": float(opt.x_star[i]),
            "state": [float(v) for v in opt.state[i]],
            "knobs_ps": [float(v) for v in opt.knobs_ps[i]],
            "fwhm_ps": float(opt.fwhm_ps[i]),
            "l1": float(opt.l1[i]),
            "l1_min": float(opt.l1_min[i]),
        })
    for line in window_warnings(model.time_ps, [r["fwhm_ps"] for r in results],
                                [f"B {r['b_integral']:g} rad, compressor {r['compressor_gdd_ps2']:g} ps^2 "
                                 f"{r['compressor_tod_ps3']:g} ps^3 {r['compressor_fod_ps4']:g} ps^4 (x*)"
                                 for r in results]):
        print(line, file=sys.stderr)
    if args.json:
        json.dump({"results": results}, sys.stdout, indent=1)
        print()
        return 0
    print(f"{'B rad':>6} {'comp GDD ps^2':>13}  {'x*':>7} {'FWHM ps':>8} {'L1':>7} {'L1*':>7}  "
          "state (GDD, TOD, FOD in [0,1])  knobs (ps^2, ps^3, ps^4)")
    for r in results:
        st = ", ".join(f"{v:.4f}" for v in r["state"])
        kn = ", ".join(f"{v:.5g}" for v in r["knobs_ps"])
        print(f"{r['b_integral']:6.3g} {r['compressor_gdd_ps2']:13.6g}  {r['x_star']:7.4f} {r['fwhm_ps']:8.4f} "
              f"{r['l1']:7.3f} {r['l1_min']:7.3f}  ({st})  ({kn})")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main, sys.argv[1:]))
