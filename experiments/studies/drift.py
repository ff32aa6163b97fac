"""Control a drifting laser, in laser shots (issue #26): every controller from the same starts on the same lasers.

    python -m experiments.drift --out results/drift                          # safe baselines + the model-based controller
    python -m experiments.drift --policies results/robust/... runs/robust-randomised-measured --out results/drift
    python -m experiments.drift --b-grid 2 --gdd-grid -267.422 --drift none --noise 0 --shots 20 --out runs/drift-tiny
    python -m experiments.drift --laser results/laser-l1/laser.json --b-grid 1 2 --out runs/drift-l1

Controllers (``--controllers``, the names of ``temporl_jax.controllers``; RL policies with ``--policies``,
sweep or checkpoint folders):

- ``baseline:<method>``: each method of ``temporl_jax.baselines`` in its safe variant (the default
  set and any other, e.g. ``baseline:facility_nm``, the facility's incumbent);
- ``model:scalar``, ``model:frog``: the controller that calibrates the digital twin online
  (``temporl_jax.baselines.model_based``) on (x, FWHM) readings or on SHG-FROG traces;
- ``oracle:now``, ``oracle:lag1``: references, not controllers: they know xi of this shot (the
  ceiling of any safe controller) or of the last one (what knowing the whole past allows when the
  laser moves unpredictably between shots) and step safely toward that laser's optimum;
- ``rl:<label>``: a trained policy (``baselines.policy.drift_rollout``), observing what it
  observed in training; each of its training seeds is one run of the seed axis.

Lasers: the cells B (``--b-grid``, rad) x compressor GDD (``--gdd-grid``, ps^2) x compressor TOD
and FOD offsets from nominal (``--tod`` ps^3, ``--fod`` ps^4), and B outside the training range
(``--b-out``, at the nominal compressor). Each cell runs still (``none``) and, for the grid cells,
drifting (``--drift``): ``random_walk`` (per shot B by 0.05 rad and GDD by 1 ps^2 standard
deviation, about 0.35 rad and 7 ps^2 over 50 shots) or ``ramp`` (a straight line to up to
+-0.5 rad and +-10 ps^2 after the last shot), each seed its own path. Every reading (x, FWHM) carries
``--noise`` relative noise, a FROG trace counting noise (``sensors.FROG_PEAK_COUNTS``, 1e4 counts at its
peak) where noise > 0.
Nothing terminates (on a laser a long pulse is a weak pulse); for RL policies the paper's
termination (FWHM >= 20 ps) is kept as a second column: its runs count as lost from then on.

``--laser FILE`` (a laser file, ``python -m temporl_jax calibrate``): the lasers are that one's (its
shaped spectrum for the plants and the controllers' twin, its compressor TOD and FOD the base of
``--tod`` / ``--fod``; ``--b-grid`` / ``--gdd-grid`` default to its B and GDD, ``--b-out`` to none);
each unit's spec holds the file's SHA-256 (``laser_file.laser_digest``), so a unit of another laser
(or of the paper's) is never taken for one of this laser.

Every shot is scored against x*(xi_t) of the laser at that shot (``drift.table_x_star``:
``find_optimum`` on a grid of B, cached in ``<out>/x_star_cache.json``). Every recorded move
is checked: no knob moves more than 10 % of its range between shots. Per (controller, laser,
drift, noise) one unit, ``units/<controller>/<unit>.json``: the quantiles of x / x*(xi_t) per shot
over seeds x starts; a rerun skips the units already there with the same spec (resumable).
``summary.json``: a row per (controller, laser, drift, noise, k) for k in ``KS``; ``report.md``:
tables per k, x / x* against shots, heat maps and each goal's verdict (``experiments.reports.drift``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from experiments.engine import folder, units
from experiments.engine.limits import (B_RANGE_RAD, COMPRESSOR_GDD_RANGE_PS2, INT32_MAX, bounded_int, check_memory,
                                      grid_value)
from temporl_jax.runtime.arguments import ArgumentParser, positive_int
from temporl_jax.physics.ranges import (COMPRESSOR_FOD_RANGE_PS4, COMPRESSOR_TOD_RANGE_PS3, DRIFT_X_STAR_B_GRID_RAD,
                                DRIFT_XI_HIGH, DRIFT_XI_LOW)

VERSION = 1  # of a unit's computation: a change here recomputes every unit
KS = (1, 5, 10, 20, 50)
B_GRID = (1.0, 2.0, 3.5)
GDD_GRID = (-287.0, -267.422, -247.0)
B_OUT = (4.0, 5.0, 6.0)
DRIFTS = ("none", "random_walk", "ramp")
# xi = (B rad, compressor GDD ps^2, TOD ps^3, FOD ps^4): per shot for the walk, over the run for the ramp
DRIFT_SCALE = {"random_walk": (0.05, 1.0, 0.0, 0.0), "ramp": (0.5, 10.0, 0.0, 0.0)}
X_STAR_B_GRID = DRIFT_X_STAR_B_GRID_RAD
CONTROLLERS = tuple(f"baseline:{m}" for m in ("nelder_mead", "bo", "cmaes", "random", "fd_gradient", "gradient")) \
    + ("model:scalar", "oracle:now", "oracle:lag1")


# ----------------------------------------------------------------------------- lasers and their schedules


def laser_cells(b_grid, gdd_grid, tods, fods, b_out, compressor_ps=None) -> list[dict]:
    """The lasers of the study (``grid`` True for the B x GDD grid's cells, which also drift); TOD and FOD
    offsets from ``compressor_ps`` (GDD ps^2, TOD ps^3, FOD ps^4; default the paper's compressor)."""
    from temporl_jax.physics import constants as K
    from temporl_jax.physics.xi import XI_NAMES

    nominal = dict(zip(XI_NAMES[1:], K.COMPRESSOR_PS if compressor_ps is None else compressor_ps))
    cells = [{"b_integral": float(b), "compressor_gdd_ps2": float(g),
              "compressor_tod_ps3": nominal["compressor_tod_ps3"] + float(t),
              "compressor_fod_ps4": nominal["compressor_fod_ps4"] + float(f), "grid": True}
             for b in b_grid for g in gdd_grid for t in tods for f in fods]
    cells += [dict(nominal, b_integral=float(b), grid=False) for b in b_out
              if not any(abs(c["b_integral"] - b) < 1e-9 and c["compressor_gdd_ps2"] == nominal["compressor_gdd_ps2"]
                         for c in cells)]
    return cells


def unhonoured(cell: dict, drift: str) -> str | None:
    """Why the study cannot run ``cell`` under ``drift`` as its name says, in one line (None where it can).
    Every shot is scored against x* from a table interpolated in B and clamped to its grid's ends, so B
    must lie in the grid's span, and a ramp's reach too (``DRIFT_SCALE``); a drifting laser starts where
    its schedule keeps it (``temporl_jax.physics.ranges.DRIFT_XI_*``: the schedule clips into them). A random
    walk may still wander below the table's first B (0.25 rad) down to the schedule's 0.1 rad."""
    b, (t0, t1) = cell["b_integral"], (float(X_STAR_B_GRID[0]), float(X_STAR_B_GRID[-1]))
    flag = "--b-grid" if cell.get("grid", True) else "--b-out"
    if not t0 <= b <= t1:
        return (f"{flag} {b:g}: B {b:g} rad is outside the x* table's span [{t0:g}, {t1:g}] rad "
                "(temporl_jax.physics.ranges.DRIFT_X_STAR_B_GRID_RAD), against which every shot is scored")
    if drift == "none":
        return None
    from temporl_jax.physics.optimum import LASER_FIELDS

    for key, low, high in zip(LASER_FIELDS, DRIFT_XI_LOW, DRIFT_XI_HIGH):
        if not low <= cell[key] <= high:
            return (f"{key} {cell[key]:g} drifting ({drift}): outside [{low:g}, {high:g}], where a drifting "
                    "laser is kept (temporl_jax.physics.ranges.DRIFT_XI_LOW/HIGH; the schedule would clip it)")
    reach = DRIFT_SCALE[drift][0] if drift == "ramp" else 0.0
    lo, hi = max(b - reach, DRIFT_XI_LOW[0]), min(b + reach, DRIFT_XI_HIGH[0])
    if lo < t0 or hi > t1:  # (a ramp stopped at the schedule's bound is kept where the table reaches it)
        ok = (t0 + reach if DRIFT_XI_LOW[0] < t0 else t0, t1 - reach if DRIFT_XI_HIGH[0] > t1 else t1)
        return (f"{flag} {b:g} --drift ramp: the ramp moves B by up to {reach:g} rad, to [{lo:g}, {hi:g}] rad, "
                f"outside the x* table's span [{t0:g}, {t1:g}] rad; a B in [{ok[0]:g}, {ok[1]:g}] rad ramps inside it")
    return None


def cell_name(cell: dict) -> str:
    return (f"B{cell['b_integral']:g}_gdd{cell['compressor_gdd_ps2']:g}_tod{cell['compressor_tod_ps3']:g}"
            f"_fod{cell['compressor_fod_ps4']:g}")


def plant_of(cell: dict, drift: str, seeds: int, shots: int, seed: int, noise: float = 0.0, setup=None):
    """The unit's plant (``temporl_jax.laser.plant.study_plant``): the cell's laser drifting by ``drift``, one run
    per seed (seed s's path a pure function of (``seed``, cell, drift, s)), ``shots`` shots, readings with
    relative ``noise``; its physics and knob bounds ``setup``'s env params (default: TempoRL-MDP2's)."""
    import jax

    from temporl_jax.laser.plant import study_plant

    params = _params() if setup is None else setup["params"]
    keys = jax.random.split(units.unit_key(seed, f"drift/{cell_name(cell)}/{drift}"), seeds)
    return study_plant(params.model, cell, drift, DRIFT_SCALE.get(drift, (0.0, 0.0, 0.0, 0.0)), keys, shots, noise,
                       low_ps=params.bounds_low_ps, high_ps=params.bounds_high_ps)


def schedules(cell: dict, drift: str, seeds: int, shots: int, seed: int):
    """xi of every shot of every seed's run: LaserParams with leaves (seeds, shots) (``plant_of``'s schedule)."""
    from temporl_jax.laser.plant import schedule

    return schedule(plant_of(cell, drift, seeds, shots, seed))


def _params(laser=None):
    from temporl_jax.envs.registry import make

    return make("TempoRL-MDP2", laser=laser)[1]


# ----------------------------------------------------------------------------- controllers
# every controller's batched driver is the registry's (temporl_jax.controllers.batch.run_batch)


# ----------------------------------------------------------------------------- one unit


def summarise(result: dict, x_star) -> dict:
    """Per-shot quantiles of x / x*(xi_t) over seeds x starts, the safety check, the drift metrics."""
    from temporl_jax.baselines.core import SAFE_STEP

    x = np.asarray(result["x"], np.float64)  # (seeds, starts, shots)
    ratio = x / np.asarray(x_star, np.float64)[:, None, :]
    pts = np.asarray(result["points"], np.float64)
    max_step = float(np.max(np.abs(np.diff(pts, axis=2)))) if pts.shape[2] > 1 else 0.0
    if max_step > SAFE_STEP + 1e-5:
        raise AssertionError(f"a recorded move of {max_step:.4f} exceeds the safe step {SAFE_STEP}")
    runs = ratio.reshape(-1, ratio.shape[-1])
    q25, q50, q75 = np.percentile(runs, [25, 50, 75], axis=0)
    late = runs[:, 9:] if runs.shape[1] > 10 else runs
    out = {"median": q50, "q25": q25, "q75": q75, "below_0.9": float(np.mean(runs < 0.9)),
           "late_mean": _quartiles(late.mean(axis=1)), "x_star": np.asarray(x_star).mean(axis=0),
           "max_step": max_step, "seeds": int(ratio.shape[0]), "starts": int(ratio.shape[1])}
    if "terminated" in result:  # the paper's rule: a run that terminates is lost from then on
        lost = np.cumsum(np.asarray(result["terminated"]).reshape(runs.shape), axis=1) > 0
        out["terminated"] = lost.mean(axis=0)
        out["median_terminating"] = np.median(np.where(lost, 0.0, runs), axis=0)
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in out.items()}


def _quartiles(v) -> dict:
    q25, q50, q75 = np.percentile(np.asarray(v, np.float64), [25, 50, 75])
    return {"median": float(q50), "q25": float(q25), "q75": float(q75)}


def unit_path(out: str, controller: str, name: str) -> str:
    return units.unit_path(out, "units", controller.replace(":", "-"), f"{name}.json")


# ----------------------------------------------------------------------------- the study


def build_setup(out: str, log, laser=None) -> dict:
    """The controllers' twin (``model``, the x* ``table``) and the env params the plants are built from
    (``laser``: a laser file's; its x* table at its compressor)."""
    from temporl_jax.laser.drift import build_optimum_table

    params = _params(laser)
    table = build_optimum_table(params.model, X_STAR_B_GRID, cache=os.path.join(out, "x_star_cache.json"), log=log,
                                base=None if laser is None else params.laser)
    return {"model": params.model, "table": table, "params": params}


def draw_starts(n: int, seed: int):
    """Starts 0.5 + 0.1 eps per knob clipped to the cube (``units.clipped_starts``)."""
    return units.clipped_starts(n, seed, "starts")


def units_of(args) -> list[tuple[dict, str, float]]:
    cells = laser_cells(args.b_grid, args.gdd_grid, args.tod, args.fod, args.b_out, getattr(args, "compressor_ps", None))
    return [(c, d, float(n)) for c in cells for d in args.drift if d == "none" or c["grid"] for n in args.noise]


def run_unit(controller: str, cell, drift, noise, setup, starts, args, loaded=None) -> dict:
    from temporl_jax.controllers.batch import plant_paths, policy_paths, run_batch
    from temporl_jax.laser.drift import table_x_star

    plant = plant_of(cell, drift, args.seeds, args.shots, args.seed, noise, setup)
    key = units.unit_key(args.seed, f"{controller}/{cell_name(cell)}/{drift}/{noise:g}")
    t0 = time.perf_counter()
    run, rows = None, None
    if loaded is not None:
        policy, run = loaded
        rows = policy.rows if policy.rows is not None else list(range(int(run.meta["num_seeds"])))
        if getattr(args, "laser", None):  # the policy acts on this laser's pulse model, not its training one's
            run = run._replace(env_params=run.env_params.replace(model=setup["params"].model))
    res = run_batch(controller, setup, plant, starts, key, loaded=run, rows=rows)
    lasers = plant_paths(plant) if rows is None else policy_paths(plant, rows)
    x_star = np.asarray(table_x_star(setup["table"], lasers))
    return dict(summarise(res, x_star), wall_s=time.perf_counter() - t0)


def controllers_of(args) -> list[tuple[str, object]]:
    """(name, (Policy, LoadedRun) or None) of every controller asked for; an RL policy's name is
    ``rl:<label>`` (``units.policies_in``: an export's folder name, a checkpoint's group)."""
    found = [(c, None) for c in args.controllers]
    for policy in units.policies_in(args.policies or []):
        found.append((f"rl:{policy.label}", (policy, units.load_run(policy))))
    return found


def spec_of(controller, loaded, cell, drift, noise, args) -> dict:
    spec = {"version": VERSION, "controller": controller, "cell": {k: v for k, v in cell.items() if k != "grid"},
            "drift": drift, "noise": noise, "shots": args.shots, "seeds": args.seeds, "starts": args.starts,
            "seed": args.seed}
    if getattr(args, "laser_sha256", None):  # absent for the paper's laser: the committed units stay valid
        spec["laser_sha256"] = args.laser_sha256
    if loaded is not None:
        policy, run = loaded
        spec.update(ckpt=os.path.abspath(policy.ckpt), rows=policy.rows, step=int(run.step))
    return spec


def run_study(args, log=print) -> list[dict]:
    from tqdm import tqdm

    from experiments.reports import drift as report

    os.makedirs(args.out, exist_ok=True)
    setup = build_setup(args.out, log, getattr(args, "laser", None))
    starts = draw_starts(args.starts, args.seed)
    ctrls = controllers_of(args)
    todo = units_of(args)
    results = []
    bar = tqdm(total=len(ctrls) * len(todo), unit="unit", desc="drift", disable=args.no_progress, dynamic_ncols=True)
    for controller, loaded in ctrls:
        for cell, drift, noise in todo:
            spec = spec_of(controller, loaded, cell, drift, noise, args)
            path = unit_path(args.out, controller, f"{cell_name(cell)}_{drift}_noise{noise:g}")

            def compute():
                bar.set_postfix_str(f"{controller} {cell_name(cell)} {drift}")
                return dict(run_unit(controller, cell, drift, noise, setup, starts, args, loaded), spec=spec,
                            obs=_obs_of(loaded), training=_training_of(loaded), format_version=folder.FORMAT_VERSION)

            results.append(units.cached_unit(path, spec, compute))
            bar.update()
    bar.close()
    return units.write_study(args, report, results, KS, "python -m experiments.drift")


def _training_of(loaded) -> dict | None:
    """What an RL policy's training cost, from its checkpoint or export (None for the others)."""
    if loaded is None:
        return None
    meta = loaded[1].meta
    return {"env_id": meta["env_id"], "algo": meta.get("algo"), "seeds": int(meta["num_seeds"]),
            "env_steps": meta.get("env_steps"), "wall_s": meta.get("wall_time_total")}


def _obs_of(loaded) -> str:
    if loaded is None:
        return "readings"
    from temporl_jax import env_spec

    return env_spec(loaded[1].meta["env_id"])[1]


def build_parser() -> argparse.ArgumentParser:
    from temporl_jax.physics import constants as K

    p = ArgumentParser(prog="python -m experiments.drift", description=__doc__.split("\n\n")[0],
                       epilog=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=os.path.join("results", "drift"), help="output folder (default results/drift)")
    p.add_argument("--controllers", nargs="*", default=list(CONTROLLERS), metavar="NAME",
                   help="baseline:<method>, model:scalar / model:frog, and the references oracle:now / "
                        "oracle:lag1 (they know xi of this shot / the last one; default: every safe baseline, "
                        "model:scalar and both references); give the flag alone for none")
    p.add_argument("--policies", nargs="+", metavar="DIR", help="RL policies: checkpoint folders (sweep, group or ckpt folders) or policy exports (results/drift/policies/*)")
    p.add_argument("--laser", metavar="LASER.json", help="a laser file (python -m temporl_jax calibrate): its "
                   "spectrum and compressor; default the paper's laser")
    p.add_argument("--b-grid", nargs="+", type=grid_value("rad", *B_RANGE_RAD), default=None,
                   help=f"B-integral (rad; default {' '.join(map(str, B_GRID))}, with --laser its B)")
    p.add_argument("--gdd-grid", nargs="+", type=grid_value("ps^2", *COMPRESSOR_GDD_RANGE_PS2), default=None,
                   help=f"compressor GDD (ps^2; default {' '.join(map(str, GDD_GRID))}, with --laser its GDD)")
    (tod0, fod0), tods, fods = K.COMPRESSOR_PS[1:], COMPRESSOR_TOD_RANGE_PS3, COMPRESSOR_FOD_RANGE_PS4
    p.add_argument("--tod", nargs="+", type=grid_value("ps^3 offset", tods[0] - tod0, tods[1] - tod0), default=[0.0],
                   help=f"compressor TOD offsets from the nominal {tod0:g} ps^3 (ps^3; the TOD stays in "
                        f"[{tods[0]:g}, {tods[1]:g}] ps^3)")
    p.add_argument("--fod", nargs="+", type=grid_value("ps^4 offset", fods[0] - fod0, fods[1] - fod0), default=[0.0],
                   help=f"compressor FOD offsets from the nominal {fod0:g} ps^4 (ps^4; the FOD stays in "
                        f"[{fods[0]:g}, {fods[1]:g}] ps^4)")
    p.add_argument("--b-out", nargs="*", type=grid_value("rad", *B_RANGE_RAD), default=None,
                   help=f"B outside the training range, at the nominal compressor (rad; default "
                        f"{' '.join(map(str, B_OUT))}, with --laser none)")
    p.add_argument("--drift", nargs="+", choices=DRIFTS, default=list(DRIFTS), help="drift schedules of the grid cells")
    p.add_argument("--noise", nargs="+", type=grid_value("relative", 0.0, 0.2), default=[0.02],
                   help="relative noise of the readings (default 0.02)")
    p.add_argument("--shots", type=_shots, default=50, help="shots per run (default 50)")
    p.add_argument("--seeds", type=bounded_int(1, 10_000, "--seeds"), default=5,
                   help="laser paths (and policy seeds) per unit (default 5)")
    p.add_argument("--starts", type=bounded_int(1, 100_000, "--starts"), default=16,
                   help="starts per seed, 0.5 + 0.1 eps per knob clipped to the cube (default 16)")
    p.add_argument("--seed", type=bounded_int(-2**31, INT32_MAX, "--seed"), default=0, help="PRNG seed of starts, paths, noise (default 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _shots(text):
    v = positive_int(text)
    if not 2 <= v <= 1000:
        raise argparse.ArgumentTypeError(f"shots must be in [2, 1000], got {v}")
    return v


def parse_args(argv) -> argparse.Namespace:
    """The parsed and checked arguments (argparse's exit 2 naming the option otherwise): no grid value twice,
    known controllers, and a unit that fits in memory."""
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(argv)
    _laser_defaults(args, parser)
    for name in ("b_grid", "gdd_grid", "tod", "fod", "b_out", "noise", "drift"):
        values = getattr(args, name)
        if len(set(values)) != len(values):
            parser.error(f"--{name.replace('_', '-')} has duplicates: {values}")
    from temporl_jax.controllers import resolve

    for c in args.controllers:  # an unknown name is an error, never taken for an RL policy
        try:
            if resolve(c).kind == "rl":
                raise ValueError(f"{c}: RL policies come with --policies DIR (their label is the folder's name)")
        except ValueError as e:
            parser.error(f"--controllers: {e}")
    for cell, drift, _ in units_of(args):  # never a unit that runs another laser than its name's
        why = unhonoured(cell, drift)
        if why:
            parser.error(why)
    try:  # side by side: x* of every (start, shot) of a laser path, and a policy's (seed, start) pairs
        check_memory(f"--starts {args.starts} x --shots {args.shots} / x --seeds {args.seeds}",
                     max(args.starts * args.shots, args.seeds * args.starts))
    except ValueError as e:
        parser.error(str(e))
    args.parser = parser
    return args


def _laser_defaults(args, parser) -> None:
    """The grids' defaults, and with ``--laser`` the laser file's values and digest (a bad file: one line)."""
    args.laser_sha256 = args.compressor_ps = None
    if args.laser is None:
        args.b_grid, args.gdd_grid = args.b_grid or list(B_GRID), args.gdd_grid or list(GDD_GRID)
        args.b_out = list(B_OUT) if args.b_out is None else args.b_out
        return
    from temporl_jax.laser.laser_file import laser_digest, load_laser

    try:
        laser = load_laser(args.laser)
        if float(laser.twin.compressor_ps5) != 0:
            raise ValueError(f"{args.laser}: compressor_ps5 is {float(laser.twin.compressor_ps5):g}; the study's "
                             "physics has no fifth-order compressor term")
        args.laser_sha256 = laser_digest(laser)
    except ValueError as e:  # LaserFileError names the file and the key
        parser.error(f"--laser: {e}")
    xi = laser.env_overrides
    args.compressor_ps = tuple(xi[k] for k in ("compressor_gdd_ps2", "compressor_tod_ps3", "compressor_fod_ps4"))
    args.b_grid = args.b_grid or [round(xi["b_integral"], 6)]
    args.gdd_grid = args.gdd_grid or [round(xi["compressor_gdd_ps2"], 6)]
    args.b_out = [] if args.b_out is None else args.b_out
    for name, k, span in (("TOD", 1, COMPRESSOR_TOD_RANGE_PS3), ("FOD", 2, COMPRESSOR_FOD_RANGE_PS4)):
        opt = getattr(args, name.lower())
        bad = [v for v in opt if not span[0] <= args.compressor_ps[k] + v <= span[1]]
        if bad:
            parser.error(f"--{name.lower()} {bad[0]:g}: the laser's compressor {name} {args.compressor_ps[k]:g} plus "
                         f"it leaves [{span[0]:g}, {span[1]:g}]")


def main(argv=None) -> int:
    return units.study_main(parse_args(sys.argv[1:] if argv is None else list(argv)), run_study, "drift")


if __name__ == "__main__":
    raise SystemExit(main())
