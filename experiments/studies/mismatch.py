"""Controllers on a laser that is not the model (issue 37): every controller, unchanged, on every plant.

    python -m experiments.mismatch --out results/mismatch                  # the shipped families, every controller
    python -m experiments.mismatch --plants my_laser.json --controllers baseline:facility_nm model:frog
    python -m experiments.mismatch --policies results/drift/policies/sac_mdp2_c1-1_adaptive-frog --seeds 2

Plants (``--plants FILE ...``, plant files of ``temporl_jax.laser.plant_file``, docs/plants.md; default:
every file of ``results/mismatch/plants``): each a laser the controllers are tested on, differing from
their twin by a family of mismatch (the stretcher's calibration, a residual spectral phase, the spectrum's
shape, shot-to-shot B jitter, the sensors' faults, the calibrated L1 laser) at a severity; the matched
plant (the twin itself) sits beside every family.

Controllers (``--controllers``, the names of ``temporl_jax.controllers``; RL policies with ``--policies``):
their twins stay the nominal model and its x* table (``experiments.studies.drift.build_setup``); they run
from the same starts (``drift.draw_starts``) on every plant, safely (no knob moves more than 10 % of its
range between shots: checked on every recorded move), reading through the plant's sensors
(``experiments.studies.mismatch_drive``). The facility's incumbent (``baseline:facility_nm``) is in the
default set and in every table.

Scores: x / x*(plant) of the current setting after k = 1, 5, 10, 20, 50 shots, x*(plant) from the optimum
search (``physics.optimum.find_optimum``) on the plant itself over the knobs' true range (cached in
``<out>/x_star_plants.json`` by the plant's digest), median and IQR over seeds x starts; and the laser
time to 0.95 x*(plant) at the facility's pace: every change of setting waits ``--settle-s`` (5 s) to
stabilise and every reading averages ``--reading-shots`` shots at ``--rep-rate-hz`` (1 kHz).
Per (controller, plant) one unit, ``units/<controller>/<plant>.json``, resumable (a rerun skips the units
whose spec is unchanged), written atomically. ``summary.json``: a row per (controller, plant, k);
``report.md`` and ``figures/`` (``experiments.reports.mismatch``).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time

import numpy as np

from experiments.engine import units
from experiments.engine.limits import INT32_MAX, bounded_int, check_memory, checked
from experiments.studies import drift
from temporl_jax.runtime.arguments import ArgumentParser, finite_number
from temporl_jax.runtime.files import write_json

VERSION = 1  # of a unit's computation: a change here recomputes every unit
KS = drift.KS
PLANTS_DIR = os.path.join("results", "mismatch", "plants")
CONTROLLERS = tuple(f"baseline:{m}" for m in ("nelder_mead", "facility_nm", "bo", "cmaes", "random", "fd_gradient",
                                              "gradient")) + ("model:scalar", "model:frog", "oracle:now")
SEARCH = dict(grid=15, starts=6, steps=100)  # find_optimum's defaults, stated in the cache key


def plant_files(paths) -> list[str]:
    """The plant files of ``--plants`` (files, or folders of *.json)."""
    out = []
    for p in paths:
        out += sorted(glob.glob(os.path.join(p, "*.json"))) if os.path.isdir(p) else [p]
    return out


def load_plants(paths):
    """(PlantSpec, unit name) of every plant file; a bad file is a PlantFileError naming it and the field."""
    from temporl_jax.laser.plant_file import load_plant

    specs = [load_plant(p) for p in plant_files(paths)]
    names = [os.path.splitext(os.path.basename(s.path))[0] for s in specs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"--plants: two plant files share the name {dup[0]!r} (a unit is named by its file)")
    return list(zip(specs, names))


def plant_x_star(spec, plant, out: str, log=print) -> float:
    """x*(plant): the optimum search on the plant's own laser at shot 0 over its knobs' true range (a still
    plant's x* at every shot; cached by the plant's digest)."""
    from temporl_jax.physics.optimum import find_optimum

    path = os.path.join(out, "x_star_plants.json")
    cache = {}
    if os.path.exists(path):
        try:
            with open(path, encoding="utf-8") as fh:
                cache = json.load(fh)
        except (OSError, ValueError):  # cut short: searched again
            cache = {}
    key = f"{spec.physics_digest}/{json.dumps(SEARCH, sort_keys=True)}"
    if key not in cache:
        log(f"[mismatch] x* of {os.path.basename(spec.path)} ...")
        found = find_optimum(plant.model, plant.laser0, bounds_low_ps=plant.low_ps, bounds_high_ps=plant.high_ps,
                             **SEARCH)
        cache[key] = {"x_star": float(found.x_star), "state": np.asarray(found.state, np.float64).tolist(),
                      "plant": os.path.basename(spec.path)}
        write_json(path, cache)
    return float(cache[key]["x_star"])


def x_star_path(spec, plant, out, setup, log, runs: int):
    """x*(plant) of every shot of every run (runs, shots): constant for a still plant; for a drifting one
    the table of the plant's own model over B (``drift.build_optimum_table``) at its schedule."""
    from temporl_jax.controllers.batch import plant_paths
    from temporl_jax.laser.drift import build_optimum_table, table_x_star

    if spec.drift_kind == "none":
        return np.full((runs, plant.shots), plant_x_star(spec, plant, out, log))
    table = build_optimum_table(plant.model, drift.X_STAR_B_GRID, base=plant.laser0, bounds_low_ps=plant.low_ps,
                                bounds_high_ps=plant.high_ps, log=log)
    xs = np.asarray(table_x_star(table, plant_paths(plant)))
    return xs[np.arange(runs) % xs.shape[0]]


def laser_time(points, ratio, settle_s: float, reading_s: float, target: float = 0.95) -> dict:
    """Laser time (s) until the current setting first reaches ``target`` x*: per run (seed x start), the
    settle time of every change of setting plus the reading time of every shot up to that shot; quartiles
    over runs with the never-reached ones counted as infinite (JSON null), and the fraction that reached."""
    pts = np.asarray(points, np.float64).reshape((-1,) + np.shape(points)[-2:])
    r = np.asarray(ratio, np.float64).reshape(-1, np.shape(ratio)[-1])
    moved = np.concatenate([np.zeros((pts.shape[0], 1), bool), np.any(np.diff(pts, axis=1) != 0, axis=2)], axis=1)
    clock = np.cumsum(moved * settle_s + reading_s, axis=1)[:, -r.shape[1]:]
    hit = r >= target
    t = np.where(hit.any(axis=1), clock[np.arange(len(r)), np.argmax(hit, axis=1)], np.inf)
    q = np.quantile(t, [0.25, 0.5, 0.75], method="inverted_cdf")  # an order statistic: inf stays inf
    return {"target": target, "reached": float(np.mean(np.isfinite(t))),
            **{k: (float(v) if np.isfinite(v) else None) for k, v in zip(("q25_s", "median_s", "q75_s"), q)}}


def run_unit(controller, spec, setup, starts, args, loaded=None, log=print) -> dict:
    import jax

    from experiments.studies.mismatch_drive import run_on_plant

    keys = jax.random.split(units.unit_key(args.seed, "mismatch/runs"), args.seeds)
    params = setup["params"]
    plant = spec.plant(params.model, keys, args.shots, low_ps=params.bounds_low_ps, high_ps=params.bounds_high_ps)
    key = units.unit_key(args.seed, f"{controller}/mismatch")  # the same draws on every plant: paired
    t0 = time.perf_counter()
    run, rows = None, None
    if loaded is not None:
        policy, run = loaded
        rows = policy.rows if policy.rows is not None else list(range(int(run.meta["num_seeds"])))
    res = run_on_plant(controller, setup, plant, starts, key, loaded=run, rows=rows)
    n = args.seeds if rows is None else len(rows)
    x_star = x_star_path(spec, plant, args.out, setup, log, n)
    out = drift.summarise(res, x_star)
    pts = np.asarray(res["points"])[:, :, 1:] if res.get("starts_in_points") else np.asarray(res["points"])
    ratio = np.asarray(res["x"], np.float64) / x_star[:, None, :]
    out["laser_time"] = laser_time(pts, ratio, args.settle_s, args.reading_shots / args.rep_rate_hz)
    return dict(out, wall_s=time.perf_counter() - t0)


def spec_of(controller, loaded, spec, name, args) -> dict:
    out = {"version": VERSION, "controller": controller, "plant": name, "plant_digest": spec.digest,
           "family": spec.family, "severity": spec.severity, "shots": args.shots, "seeds": args.seeds,
           "starts": args.starts, "seed": args.seed, "settle_s": args.settle_s, "reading_shots": args.reading_shots,
           "rep_rate_hz": args.rep_rate_hz}
    if loaded is not None:
        policy, run = loaded
        out.update(ckpt=os.path.abspath(policy.ckpt), rows=policy.rows, step=int(run.step))
    return out


def _controllers(args):
    found = [(c, None) for c in args.controllers]
    for policy in units.policies_in(args.policies or []):
        found.append((f"rl:{policy.label}", (policy, units.load_run(policy))))
    return found


def _seed_table_cache(out: str) -> None:
    """The twin's x* table is the drift study's: start from its committed cache (same keys) where ours has none."""
    import shutil

    mine = os.path.join(out, "x_star_cache.json")
    theirs = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "results", "drift", "x_star_cache.json")
    if not os.path.exists(mine) and os.path.exists(theirs):
        shutil.copy(theirs, mine)


def run_study(args, log=print) -> list[dict]:
    from tqdm import tqdm

    from experiments.reports import mismatch as report

    os.makedirs(args.out, exist_ok=True)
    plants = load_plants(args.plants)
    _seed_table_cache(args.out)
    setup = drift.build_setup(args.out, log)
    starts = drift.draw_starts(args.starts, args.seed)
    ctrls = _controllers(args)
    results = []
    bar = tqdm(total=len(ctrls) * len(plants), unit="unit", desc="mismatch", disable=args.no_progress,
               dynamic_ncols=True)
    for spec, name in plants:  # plant-major: one plant's x* and compilations serve every controller
        for controller, loaded in ctrls:
            uspec = spec_of(controller, loaded, spec, name, args)
            path = units.unit_path(args.out, "units", controller.replace(":", "-"), f"{name}.json")

            def compute():
                bar.set_postfix_str(f"{controller} {name}")
                return dict(run_unit(controller, spec, setup, starts, args, loaded, log), spec=uspec,
                            plant_name=spec.name)

            results.append(units.cached_unit(path, uspec, compute))
            bar.update()
    bar.close()
    return units.write_study(args, report, results, KS, "python -m experiments.mismatch")


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m experiments.mismatch", description=__doc__.split("\n\n")[0],
                       epilog=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=os.path.join("results", "mismatch"), help="output folder (default results/mismatch)")
    p.add_argument("--plants", nargs="+", default=[PLANTS_DIR], metavar="FILE",
                   help=f"plant files or folders of them (docs/plants.md; default {PLANTS_DIR})")
    p.add_argument("--controllers", nargs="*", default=list(CONTROLLERS), metavar="NAME",
                   help="registered controllers (baseline:<method>, model:scalar / model:frog, oracle:now ...; "
                        "default: every safe baseline incl. the facility's incumbent, both model-based and oracle:now)")
    p.add_argument("--policies", nargs="+", metavar="DIR", help="RL policies: checkpoint folders or policy exports")
    p.add_argument("--shots", type=drift._shots, default=50, help="shots per run (default 50)")
    p.add_argument("--seeds", type=bounded_int(1, 10_000, "--seeds"), default=3,
                   help="runs per unit: B jitter and noise draws (and policy seeds) (default 3)")
    p.add_argument("--starts", type=bounded_int(1, 100_000, "--starts"), default=4,
                   help="starts per run, the drift study's (default 4)")
    p.add_argument("--seed", type=bounded_int(-2**31, INT32_MAX, "--seed"), default=0, help="PRNG seed (default 0)")
    p.add_argument("--settle-s", type=_nonnegative, default=5.0,
                   help="seconds a change of setting waits to stabilise (default 5, the facility's)")
    p.add_argument("--reading-shots", type=bounded_int(1, 100_000, "--reading-shots"), default=50,
                   help="laser shots a reading averages (default 50, the facility's)")
    p.add_argument("--rep-rate-hz", type=_positive, default=1000.0, help="the laser's repetition rate (default 1000 Hz)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


_nonnegative = checked(finite_number, lambda v: v >= 0, "a number of seconds >= 0")
_positive = checked(finite_number, lambda v: v > 0, "a number > 0")


def parse_args(argv) -> argparse.Namespace:
    """Parsed and checked arguments (exit 2 naming the option otherwise): known controllers, readable plant
    files, a unit that fits in memory."""
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(argv)
    from temporl_jax.controllers import resolve
    from temporl_jax.laser.plant_file import PlantFileError

    for c in args.controllers:
        try:
            if resolve(c).kind == "rl":
                raise ValueError(f"{c}: RL policies come with --policies DIR (their label is the folder's name)")
        except ValueError as e:
            parser.error(f"--controllers: {e}")
    if len(set(args.controllers)) != len(args.controllers):
        parser.error(f"--controllers has duplicates: {args.controllers}")
    try:
        if not plant_files(args.plants):
            raise ValueError(f"--plants: no plant file in {args.plants}")
        load_plants(args.plants)
        check_memory(f"--starts {args.starts} x --shots {args.shots} / x --seeds {args.seeds}",
                     max(args.starts * args.shots, args.seeds * args.starts))
    except (PlantFileError, ValueError) as e:
        parser.error(str(e))
    args.parser = parser
    return args


def main(argv=None) -> int:
    return units.study_main(parse_args(sys.argv[1:] if argv is None else list(argv)), run_study, "mismatch")


if __name__ == "__main__":
    raise SystemExit(main())
