"""``python -m temporl_jax control``: a controller on a laser, through the guard, into a shot log."""

from __future__ import annotations

import argparse
import json
import os
import sys

from temporl_jax.runtime.arguments import ArgumentParser, UsageError

HELP = """\
Run a controller on a laser for --shots shots: every setting passes the safety
guard (knob bounds, at most 10 % of each knob's range per shot, NaN / late
readings re-read then held, a stop when x collapses) and every shot is in the
--log (JSON lines, fsynced per shot). Run the same command again to resume
after a crash, a kill or a stop: nothing is lost and nothing fired twice.

  --controller bo | nelder-mead | cmaes | random | fd-gradient   a safe baseline
               policy:DIR[:SEED]   a trained RL policy (agents.runner checkpoint)
               model | model-frog  the model-based controller (scalar or FROG readings)
               or any registered name (temporl_jax.controllers): baseline:<method>,
               model:scalar, model:frog, rl:DIR[:SEED]; e.g. baseline:facility_nm, the
               facility's Nelder-Mead over GDD and TOD, each evaluation 50 readings
  --laser sim            the simulated laser in this process
          epics:PREFIX   EPICS Channel Access PVs under PREFIX (e.g. the simulator:
                         python -m temporl_jax.control.sim --prefix TEMPORL:), or a
                         facility's names with --pv-map FILE.json (docs/control.md)

One run per log (a second is refused, naming the run that holds it). A shot
counts as fired only when the device's shot counter says so; the last line
says "n of N shots fired; m invalid; k valid; best x ...". Exit status: 0 done,
1 stopped by the guard or the device, 2 bad input or a storage error (one
line), 3 no valid reading in the whole run, 130 Ctrl-C, 143 SIGTERM (logged
as a stop: run the same command again to resume).
"""


DEFAULT_TABLE = os.path.join("results", "optimum", "summary.json")


def _parser():
    from temporl_jax.runtime.arguments import prog

    ap = ArgumentParser(prog=prog("python -m temporl_jax control"), description=HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--controller", required=True)
    ap.add_argument("--laser", required=True, help="sim or epics:PREFIX")
    ap.add_argument("--shots", type=int, required=True)
    ap.add_argument("--log", required=True, metavar="FILE.jsonl")
    ap.add_argument("--dry-run", action="store_true", help="write nothing to the laser: log what would be set")
    ap.add_argument("--seed", type=int, default=0, help="the controller's seed")
    ap.add_argument("--pv-map", metavar="FILE.json", help="{role: PV name} for a facility's laser (epics.ROLES)")
    ap.add_argument("--pi-tl", type=float, default=None, help="W/m^2 of the transform limit, when only PEAK is read")
    ap.add_argument("--timeout", type=float, default=5.0, help="seconds a shot's reading may take")
    ap.add_argument("--retries", type=int, default=2, help="re-reads of a late or NaN reading")
    ap.add_argument("--max-invalid", type=int, default=3, help="invalid shots in a row that stop the run")
    ap.add_argument("--collapse-fraction", type=float, default=0.5)
    ap.add_argument("--collapse-shots", type=int, default=5, help="shots below fraction x best that stop the run")
    ap.add_argument("--optimum-table", metavar="FILE.json", default=None,
                    help="x* table for the model-based controller (default: the committed "
                    f"{DEFAULT_TABLE}, if here; else x* is computed)")
    ap.add_argument("--sim-seed", type=int, default=0)
    ap.add_argument("--sim-noise", type=float, default=0.0)
    ap.add_argument("--sim-drift", default="none")
    ap.add_argument("--sim-drift-scale", type=float, nargs=4, default=(0.0, 0.0, 0.0, 0.0))
    ap.add_argument("--no-progress", action="store_true")
    return ap


def _model_table(model, path_table: str, log_path: str):
    """The model-based controller's OptimumTable on B = 1 .. 3.5 (``drift.build_optimum_table`` on the committed
    x* table's B grid, read from the table where present, else computed and cached beside the log)."""
    from temporl_jax.laser.drift import build_optimum_table
    from temporl_jax.physics.ranges import OPTIMUM_B_GRID_RAD

    table = None
    path_table = path_table or (DEFAULT_TABLE if os.path.isfile(DEFAULT_TABLE) else None)
    if path_table:
        try:
            with open(path_table) as f:
                table = json.load(f)
        except (OSError, ValueError) as e:
            raise UsageError(f"--optimum-table {path_table}: not a readable JSON file ({_first_line(e)})") from None
    try:
        return build_optimum_table(model, OPTIMUM_B_GRID_RAD, table=table, cache=log_path + ".x_star.json",
                                   log=lambda m: print(m, file=sys.stderr))
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise UsageError(f"--optimum-table {path_table}: not an x* table ({type(e).__name__}: {_first_line(e)})"
                         if table is not None else f"x* for the model-based controller: {_first_line(e)}") from None


def _first_line(e: BaseException) -> str:
    lines = str(e).strip().splitlines()
    return (lines[0] if lines else type(e).__name__)[:500]


def make_controller(spec: str, shots: int, seed: int, *, model=None, table_path: str = "", log_path: str = ""):
    """The controller named on the command line (HELP): a name of ``temporl_jax.controllers`` or one of the
    older spellings it reads (``controllers.canonical``); UsageError naming the spec otherwise."""
    from temporl_jax.controllers import canonical, shot_controller

    try:
        canonical(spec)
    except ValueError:
        raise UsageError(f"--controller {spec!r}: expected one of bo, nelder-mead, cmaes, random, fd-gradient, "
                         "policy:DIR[:SEED], model or model-frog, or a registered name (baseline:<method>, "
                         "model:scalar, model:frog, rl:DIR[:SEED]; python -m temporl_jax control --help)") from None
    try:  # the loaders name the file and what is wrong (ExportError, CheckpointError: ValueErrors)
        return shot_controller(spec, shots, seed, model=model, table=lambda: _model_table(model, table_path, log_path))
    except (ValueError, OSError, IndexError, KeyError) as e:
        raise UsageError(f"--controller {spec}: {_first_line(e)}") from None


def _sim_settings(args, frog: bool):
    from temporl_jax.control.simlaser import SimSettings, option_error

    try:
        return SimSettings(seed=args.sim_seed, noise_rel=args.sim_noise, drift=args.sim_drift,
                           drift_scale=tuple(args.sim_drift_scale), frog=frog)
    except ValueError as e:
        raise UsageError(option_error(e, "--sim-")) from None


def _pv_map(path):
    """The --pv-map file: a JSON object {role: PV name}, else UsageError naming the file."""
    if path is None:
        return None
    try:
        with open(path) as f:
            pv_map = json.load(f)
    except (OSError, ValueError) as e:
        raise UsageError(f"--pv-map {path}: not a readable JSON file ({_first_line(e)})") from None
    if not isinstance(pv_map, dict) or not all(isinstance(k, str) and isinstance(v, str) and v.strip()
                                               for k, v in pv_map.items()):
        raise UsageError(f"--pv-map {path}: expected a JSON object of role: PV name strings, got {pv_map!r:.120}")
    return pv_map


def _laser(args, needs_frog: bool, physics, pv_map):
    if args.laser == "sim":
        from temporl_jax.control.simlaser import SimLaser

        settings = _sim_settings(args, needs_frog)
        return SimLaser(settings, physics), {"laser": "sim", "sim": settings.to_json()}
    from temporl_jax.control.epics import EpicsLaser, address_list
    from temporl_jax.controllers.protocol import DeviceError

    print(f"Channel Access searches {address_list()}", file=sys.stderr)
    try:
        laser = EpicsLaser(args.laser[len("epics:"):], pv_map=pv_map, frog=needs_frog, pi_tl=args.pi_tl,
                           timeout_s=min(args.timeout, 5.0))
    except (DeviceError, ValueError) as e:
        raise UsageError(f"--laser {args.laser}: {e}") from None
    return laser, {"laser": args.laser, "pv_map": pv_map}


# What a controller keeps per shot (a key, BO's points and values, the model's
# plan: under 64 B) and the programs' int32 shot counters bound --shots.
BYTES_PER_SHOT = 64
MAX_SHOTS = 2**31 - 1


def _memory_bytes() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 8 << 30


def _check_args(args):
    """Every value the run takes, checked before the log is touched (UsageError naming the option)."""
    import math

    if not 1 <= args.shots <= MAX_SHOTS:
        raise UsageError(f"--shots must be an integer in [1, {MAX_SHOTS}], got {args.shots}")
    half = _memory_bytes() // 2
    if args.shots * BYTES_PER_SHOT > half:
        raise UsageError(f"--shots {args.shots}: the controller keeps ~{BYTES_PER_SHOT} B per shot "
                         f"({args.shots * BYTES_PER_SHOT / 1e9:.3g} GB), more than half of this machine's memory "
                         f"({half / 1e9:.3g} GB): at most {half // BYTES_PER_SHOT} shots per run")
    for name in ("seed", "sim_seed"):
        v = getattr(args, name)
        if not -2**63 <= v < 2**63:
            raise UsageError(f"--{name.replace('_', '-')} must be a 64-bit integer, got {v}")
    if args.pi_tl is not None and not (math.isfinite(args.pi_tl) and args.pi_tl > 0):
        raise UsageError(f"--pi-tl (the transform-limited peak, W/m^2) must be a finite number > 0, got {args.pi_tl}")
    if args.laser != "sim" and not args.laser.startswith("epics:"):
        raise UsageError(f"--laser {args.laser!r}: expected sim or epics:PREFIX")
    if args.laser == "sim":
        _sim_settings(args, False)
    if args.optimum_table is not None:
        if not os.path.isfile(args.optimum_table):
            raise UsageError(f"--optimum-table {args.optimum_table}: no such file")
        try:
            with open(args.optimum_table) as f:
                json.load(f)
        except (OSError, ValueError) as e:
            raise UsageError(f"--optimum-table {args.optimum_table}: not a readable JSON file ({_first_line(e)})") from None


def main(argv=None) -> int:
    """The command's exit status: 0 done, 1 stopped by the guard, 2 bad input or
    a storage error (one line on stderr), 3 no valid reading in the whole run,
    130 / 143 interrupted by SIGINT / SIGTERM (a ``stop`` event logged)."""
    from temporl_jax.runtime.exits import run_command

    return run_command(_usage_errors, sys.argv[1:] if argv is None else argv)


def _usage_errors(argv) -> int:
    try:
        return _main(argv)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def _main(argv) -> int:
    args = _parser().parse_args(argv)
    from temporl_jax.control.guard import GuardSettings
    from temporl_jax.control.shotlog import LogError, ShotLog

    _check_args(args)
    try:
        settings = GuardSettings(timeout_s=args.timeout, retries=args.retries, max_invalid=args.max_invalid,
                                 collapse_fraction=args.collapse_fraction, collapse_shots=args.collapse_shots,
                                 dry_run=args.dry_run)
    except ValueError as e:
        raise UsageError(f"{e}") from None
    pv_map = _pv_map(args.pv_map)
    try:  # the log's lock first: a second run on the same log stops before it computes anything
        log = ShotLog(args.log)
    except (LogError, OSError) as e:
        raise UsageError(f"--log {args.log}: {e}") from None
    if log.note:
        print(f"note: {log.note}", file=sys.stderr)
    try:
        return _run(args, settings, log, pv_map)
    finally:
        log.close()


def _run(args, settings, log, pv_map) -> int:
    import signal

    from temporl_jax.runtime.exits import Terminated, _on_sigterm
    from temporl_jax.control.loop import run_control
    from temporl_jax.control.shotlog import LogError

    physics = None
    if args.laser == "sim" or args.controller.startswith("model"):
        from temporl_jax.control.simlaser import SimPhysics

        physics = SimPhysics()
    controller = make_controller(args.controller, args.shots, args.seed, model=None if physics is None else physics.model,
                                 table_path=args.optimum_table, log_path=args.log)
    laser, laser_spec = _laser(args, controller.needs_frog, physics, pv_map)
    spec = {"controller": args.controller, "seed": args.seed, **laser_spec}
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        out = run_control(controller, laser, log, args.shots, spec=spec, settings=settings,
                          progress=not args.no_progress)
    except LogError as e:
        raise UsageError(f"--log {args.log}: {e}") from None
    except KeyboardInterrupt as e:
        reason = getattr(e, "reason", "interrupted (SIGINT, Ctrl-C)")
        print(f"stopped: {reason}; the log {args.log} holds every shot so far: run the same command again to "
              "resume", file=sys.stderr)
        return 143 if isinstance(e, Terminated) else 130
    except OSError as e:  # a full or read-only disk under the log
        raise UsageError(f"--log {args.log}: {e.strerror or e} writing it; free space (or make it writable) and "
                         "run the same command again to resume") from None
    finally:
        signal.signal(signal.SIGTERM, previous)
        laser.close()
    print(out.line(args.shots, dry_run=args.dry_run) + f"; log {args.log}")
    if not out.xs:
        print("error: no valid reading in the whole run (every shot invalid, unfired or its wish not finite): "
              "see the log", file=sys.stderr)
        return 3
    return 0 if out.stopped is None else 1
