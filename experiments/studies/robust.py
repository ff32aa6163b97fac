"""Robust control (issue #13): trained policies over the laser grid, against x*(xi).

    python -m experiments.sweep --preset robust --out runs/robust          # train (CPU hours: see results/robust)
    python -m experiments.robust --policies runs/robust --out results/robust
    python -m experiments.robust --policies runs/robust-quick --out runs/robust-quick/robust   # the tiny preset

Every policy (a checkpoint folder: a sweep folder with ``groups/*/ckpt``, one
group folder, or a ``ckpt`` folder itself; every seed in it) runs
``--episodes`` (25) deterministic episodes from rho_0 in every cell of the
laser grid, B in {1, 1.5, 2, 2.5, 3, 3.5} rad x compressor GDD in {-287, -277,
-267.422, -257, -247} ps^2 (TOD and FOD nominal): the env's laser parameters
are fixed to the cell (``envs.make_params(params, b_integral=B,
compressor_gdd_ps2=G)``), whatever the policy was trained on, and the policy
observes what it observed in training (knobs, knobs + measured pulse
quantities, or the SHG-FROG trace). All seeds x cells x episodes of a policy
are one jitted program (``temporl_jax.agents.evaluate.evaluate_grid``:
``lax.map`` over seeds, ``vmap`` over cells and episodes); every policy and
cell sees the same episode starts (the same keys).

Per (policy, cell): each seed's mean over its episodes of the terminal x_T
(and FWHM_T); ``x_T_median`` and ``x_T_iqr`` are the median and the
interquartile range (75th - 25th percentile, numpy's linear interpolation)
over seeds of those means; ``x_star`` is the model's optimum x*(xi) of the
cell (``temporl_jax.physics.optimum.x_star_lookup``: the committed
``results/optimum/summary.json`` where it has the cell and the policies use
the embedded spectrum, else computed once and kept in ``<out>/x_star.json``).

Output (``--out``, default results/robust; every file written atomically)::

    summary.json            one row per (policy, cell): policy, train_xi, obs, algo, b_integral,
                            compressor_gdd_ps2, x_T_median, x_T_iqr, fwhm_T_median, x_star, seeds, steps
                            (and x_T_over_x_star, x_T_seeds, fwhm_T_iqr, env_id, group, gamma)
    optimum.json            x*(xi) on the grid (the optimum_table format)
    x_star.json             the cells' x* computed here (x_star_lookup's cache; none where the table has all)
    policies/<label>.json   each policy's evaluation, kept: a later call with other policies
                            reports these too (their checkpoints may be gone; --fresh: not)
    report.md               the gap to x*(xi) per cell and policy, the goal checked (experiments.reports.robust)
    figures/heatmap_<obs>.png   x_T / x*(xi) per cell, nominal- and randomised-trained side by side
    figures/x_star.png      x*(xi) and the stretcher GDD that reaches it
    figures/training.png    training curves (x_T of the periodic evaluations) from the sweep groups' CSVs
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import time

import numpy as np

from experiments.engine import folder, units
from experiments.engine.folder import Policy, discover
from experiments.engine.summary import median_iqr
from experiments.reports import robust as report
from experiments.engine.limits import (B_RANGE_RAD, COMPRESSOR_GDD_RANGE_PS2, INT32_MAX, bounded_int, check_memory,
                                      grid_value)
from experiments.studies.optimum_table import B_GRID, COMPRESSOR_GDD_GRID, read_table
from temporl_jax.runtime.arguments import ArgumentParser
from temporl_jax.runtime.files import inside

__all__ = ["Policy", "discover", "train_xi_of", "evaluate_policy", "optimum_on_grid", "summary_rows",
           "store_result", "stored_results", "write_results", "main"]

EPISODES = 25
DEFAULT_OPTIMUM = os.path.join("results", "optimum", "summary.json")


def train_xi_of(env_kwargs: dict | None) -> str:
    """"randomised" when the env the policy trained on draws any laser
    parameter from a range (a ``*_range*`` keyword with low < high), else "nominal"."""
    for k, v in (env_kwargs or {}).items():
        if "_range" in k and v is not None:
            lo, hi = (float(x) for x in v)
            if lo < hi:
                return "randomised"
    return "nominal"


# ----------------------------------------------------------------------------- evaluation


EVAL_METRICS = ("x_T", "fwhm_T", "return", "terminated")  # kept per (seed, cell) in policies/<label>.json


def evaluate_policy(policy: Policy, b_grid, gdd_grid, *, episodes: int = EPISODES, seed: int = 0) -> dict:
    """Load ``policy`` and evaluate it over the grid: its description and the
    {metric: (seeds, cells)} arrays."""
    import jax

    from temporl_jax import env_spec
    from temporl_jax.agents.evaluate import cell_params, evaluate_grid

    loaded = units.load_run(policy)  # an error names the policy (CheckpointError: no intact step)
    states = loaded.states
    meta = loaded.meta
    idx = policy.rows if policy.rows is not None else list(range(int(meta["num_seeds"])))
    states = jax.tree.map(lambda x: x[np.asarray(idx)], states)
    seed_list = policy.seeds or [(meta.get("seeds") or list(range(int(meta["num_seeds"]))))[i] for i in idx]
    cells, axes = _batched_cells(*cell_params(loaded.env_params, b_grid, gdd_grid), len(b_grid) * len(gdd_grid))
    t0 = time.perf_counter()
    metrics = evaluate_grid(loaded.env, loaded.trainer.act, states, cells, axes, jax.random.key(seed), episodes,
                            metrics=EVAL_METRICS)
    train_wall, curves = folder.training_of(policy.ckpt, policy.gamma, seed_list)
    return {
        "policy": policy.label, "group": policy.group, "gamma": policy.gamma, "ckpt": policy.ckpt,
        "algo": meta["algo"], "env_id": meta["env_id"], "env_kwargs": meta.get("env_kwargs"),
        "obs": env_spec(meta["env_id"])[1], "train_xi": train_xi_of(meta.get("env_kwargs")),
        "seed_list": seed_list, "steps": int(meta.get("env_steps", 0)),
        "complete": int(meta.get("chunk", 0)) == int(meta.get("num_chunks", -1)),
        "spectrum": {k: (meta.get("env_kwargs") or {}).get(k) for k in ("spectrum_path", "gain_path", "parity")},
        "metrics": metrics, "wall_s": time.perf_counter() - t0, "train_wall_s": train_wall, "training": curves,
    }


def _batched_cells(cells, axes, n: int):
    """``cell_params``' cells with a cell axis on at least one leaf: where every
    cell is the same laser (a one-cell grid, such as ``--b 2 --gdd -267.422``)
    no leaf differs, and ``vmap`` refused ("vmap must have at least one
    non-None value in in_axes"); the B-integral leaf then carries the axis."""
    import jax
    import jax.numpy as jnp

    if jax.tree.leaves(axes):
        return cells, axes
    laser = cells.laser.replace(b_integral=jnp.broadcast_to(jnp.asarray(cells.laser.b_integral), (n,)))
    laser_axes = jax.tree.map(lambda _: None, cells.laser).replace(b_integral=0)
    return cells.replace(laser=laser), axes.replace(laser=laser_axes)


def store_result(out: str, result: dict, grid: dict):
    """Keep one policy's evaluation in ``out/policies/<label>.json``: its
    checkpoint (git keeps none) may be gone when a later call reports it."""
    from temporl_jax.runtime.files import write_json

    data = dict(result, grid=grid, metrics={k: np.asarray(v).tolist() for k, v in result["metrics"].items()},
                format_version=folder.FORMAT_VERSION)
    write_json(inside(out, "policies", f"{result['policy']}.json", what="policy label"), data)


def stored_results(out: str, grid: dict) -> list[dict]:
    """The evaluations kept in ``out/policies`` on the same grid, episodes and seed."""
    found = []
    for path in sorted(glob.glob(os.path.join(out, "policies", "*.json"))):
        data = folder.read_versioned(path, "robust evaluation")
        if data.get("grid") == grid:
            found.append(dict(data, metrics={k: np.asarray(v) for k, v in data["metrics"].items()}))
    return found


# ----------------------------------------------------------------------------- x*(xi)


def optimum_on_grid(b_grid, gdd_grid, *, spectrum=None, committed: str | None = DEFAULT_OPTIMUM,
                    cache: str | None = None, search: dict | None = None, log=print) -> dict:
    """x*(xi) of every cell in experiments.optimum_table's format, from
    ``temporl_jax.physics.optimum.x_star_lookup``: the ``committed`` table's row where
    it holds the cell and applies (the embedded spectrum, the default
    search), else the ``cache`` file's answer, else computed (and added to
    ``cache``). All cells from the table: the table itself (with ``source``)."""
    import jax

    import temporl_jax
    from temporl_jax.physics.optimum import laser_grid, x_star_lookup

    search = dict(search or {})
    spectrum = {k: v for k, v in (spectrum or {}).items() if v is not None and k != "parity"} or None
    name = "embedded default" if spectrum is None else os.path.basename(spectrum["spectrum_path"])
    table = read_table(committed) if committed and os.path.exists(committed) else None
    _, params = temporl_jax.make("TempoRL-MDP2", **(spectrum or {}))
    lasers = laser_grid(b_grid, gdd_grid)
    t0 = time.perf_counter()
    xs = x_star_lookup(params.model, lasers, table=table, cache=cache, search=search,
                       log=lambda msg: log(f"[robust] {msg} ({name} spectrum)"))
    sources = set(xs.source.ravel())
    if sources == {"table"}:
        return dict(table, source=committed)
    rows = [{"b_integral": float(b), "compressor_gdd_ps2": float(g),
             "compressor_tod_ps3": float(lasers.compressor_tod_ps3[i, j]),
             "compressor_fod_ps4": float(lasers.compressor_fod_ps4[i, j]),
             "x_star": float(xs.x_star[i, j]), "state": [float(v) for v in xs.state[i, j]],
             "knobs_ps": [float(v) for v in xs.knobs_ps[i, j]], "fwhm_ps": float(xs.fwhm_ps[i, j]),
             "l1": float(xs.l1[i, j]), "l1_min": float(xs.l1_min[i, j])}
            for i, b in enumerate(b_grid) for j, g in enumerate(gdd_grid)]
    summary = {"spectrum": name, "b_grid": [float(b) for b in b_grid],
               "compressor_gdd_grid_ps2": [float(g) for g in gdd_grid], "wall_s": time.perf_counter() - t0,
               "jax": jax.__version__, "x64": bool(jax.config.jax_enable_x64), "search": search, "rows": rows}
    if "table" in sources:
        summary["source"] = f"{committed} where it holds the cell, else temporl_jax.physics.optimum.find_optimum"
    return summary


# ----------------------------------------------------------------------------- rows


def summary_rows(result: dict, b_grid, gdd_grid, optimum: dict) -> list[dict]:
    """One summary.json row per cell of one evaluated policy."""
    rows = []
    m = result["metrics"]
    for c, (b, g) in enumerate((b, g) for b in b_grid for g in gdd_grid):
        x_star = report.cell_row(optimum, b, g)["x_star"]
        x_med, x_iqr = median_iqr(m["x_T"][:, c])
        f_med, f_iqr = median_iqr(m["fwhm_T"][:, c])
        rows.append({
            "policy": result["policy"], "train_xi": result["train_xi"], "obs": result["obs"],
            "algo": result["algo"], "b_integral": float(b), "compressor_gdd_ps2": float(g),
            "x_T_median": x_med, "x_T_iqr": x_iqr, "fwhm_T_median": f_med, "x_star": float(x_star),
            "seeds": len(result["seed_list"]), "steps": result["steps"],
            "x_T_over_x_star": None if x_med is None else x_med / x_star,
            "x_T_seeds": [float(v) for v in m["x_T"][:, c]], "fwhm_T_iqr": f_iqr,
            "terminated_mean": float(np.mean(m["terminated"][:, c])) if "terminated" in m else None,
            "env_id": result["env_id"], "group": result["group"], "gamma": result["gamma"],
            "seed_list": result["seed_list"], "complete": result["complete"],
        })
    return rows


def write_results(out: str, results: list[dict], optimum: dict, b_grid, gdd_grid, *, episodes: int,
                  command: str, figures: bool = True) -> list[dict]:
    """summary.json, optimum.json, report.md and (``figures``) the figures in ``out``; returns the rows."""
    from temporl_jax.runtime.files import write_atomic, write_json

    rows = [row for r in results for row in summary_rows(r, b_grid, gdd_grid, optimum)]
    write_json(os.path.join(out, "summary.json"), rows)
    write_json(os.path.join(out, "optimum.json"), optimum)
    paths = report.write_figures(out, rows, results, optimum, b_grid, gdd_grid) if figures and rows else []
    write_atomic(os.path.join(out, "report.md"),
                 report.report_md(rows, results, optimum, b_grid, gdd_grid, episodes, paths, command))
    return rows


# ----------------------------------------------------------------------------- command line


def build_parser():
    p = ArgumentParser(prog="python -m experiments.robust", description=__doc__.split("\n\n")[0],
                       epilog=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policies", nargs="+", metavar="DIR", default=["runs/robust"],
                   help="sweep folders (groups/*/ckpt), group folders or checkpoint folders (default runs/robust)")
    p.add_argument("--out", metavar="DIR", default=os.path.join("results", "robust"),
                   help="output folder (default results/robust)")
    p.add_argument("--episodes", type=bounded_int(1, 100_000, "--episodes"), default=EPISODES,
                   help=f"episodes per seed and cell (default {EPISODES})")
    p.add_argument("--b", nargs="+", type=grid_value("rad", *B_RANGE_RAD), metavar="RAD", default=list(B_GRID),
                   help=f"B-integral grid (rad, in [{B_RANGE_RAD[0]:g}, {B_RANGE_RAD[1]:g}])")
    p.add_argument("--gdd", nargs="+", type=grid_value("ps^2", *COMPRESSOR_GDD_RANGE_PS2), metavar="PS2",
                   default=list(COMPRESSOR_GDD_GRID),
                   help=f"compressor GDD grid (ps^2, in [{COMPRESSOR_GDD_RANGE_PS2[0]:g}, "
                        f"{COMPRESSOR_GDD_RANGE_PS2[1]:g}])")
    p.add_argument("--optimum", metavar="FILE", default=DEFAULT_OPTIMUM,
                   help=f"x*(xi) table read for the cells it has (default {DEFAULT_OPTIMUM}; 'none': compute all)")
    p.add_argument("--seed", type=bounded_int(-2**31, INT32_MAX, "--seed"), default=0, help="PRNG seed of the episode starts (default 0)")
    p.add_argument("--fresh", action="store_true",
                   help="report only the policies given, not the earlier evaluations kept in OUT/policies")
    p.add_argument("--no-figures", action="store_true", help="skip the heat maps")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def evaluate_all(args, policies: list[Policy], grid: dict, log) -> list[dict]:
    """The evaluations kept in ``args.out`` (unless ``--fresh``) of policies not
    given, then each given policy evaluated and kept (``store_result``)."""
    from tqdm import tqdm

    command = "python -m experiments.robust --policies " + " ".join(args.policies) + f" --out {args.out}"
    given = {pol.label for pol in policies}
    kept = [] if args.fresh else [r for r in stored_results(args.out, grid) if r["policy"] not in given]
    if kept:
        log(f"[robust] kept the earlier evaluations of {', '.join(r['policy'] for r in kept)} "
            f"({os.path.join(args.out, 'policies')}; --fresh drops them)")
    results = []
    bar = tqdm(policies, unit="policy", desc="robust", disable=args.no_progress, dynamic_ncols=True)
    for pol in bar:
        bar.set_postfix_str(pol.label)
        results.append(dict(evaluate_policy(pol, grid["b_integral"], grid["compressor_gdd_ps2"],
                                            episodes=args.episodes, seed=args.seed), command=command))
        store_result(args.out, results[-1], grid)
    bar.close()
    return kept + results


def common_spectrum(results: list[dict]) -> dict | None:
    """The measured spectrum files every policy trained on (None: the embedded
    spectrum); ValueError when they differ (x*(xi) would differ too)."""
    spectra = {tuple(sorted((k, v) for k, v in r["spectrum"].items() if v is not None and k != "parity"))
               for r in results}
    if len(spectra) > 1:
        raise ValueError(f"the policies use different spectra {sorted(spectra)}: evaluate them separately")
    return (dict(next(iter(spectra))) or None) if spectra else None


def check_grid(args):
    """ValueError naming the option where a grid repeats a value (its cells'
    rows would repeat) or the evaluation would not fit in memory."""
    for flag, values in (("--b", args.b), ("--gdd", args.gdd)):
        dup = sorted({v for v in values if values.count(v) > 1})
        if dup:
            raise ValueError(f"{flag} lists {', '.join(f'{v:g}' for v in dup)} more than once: give each value once")
    check_memory(f"--episodes {args.episodes} on {len(args.b)} x {len(args.gdd)} cells",
                 args.episodes * len(args.b) * len(args.gdd))


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    import temporl_jax

    temporl_jax.configure_cpu()
    log = (lambda msg: None) if args.no_progress else (lambda msg: print(msg, file=sys.stderr, flush=True))
    committed = None if args.optimum.lower() == "none" else args.optimum
    try:
        check_grid(args)
        if committed and os.path.exists(committed):
            read_table(committed)  # a broken table is named now, not after every policy's evaluation
        policies = discover(args.policies)
    except (FileNotFoundError, ValueError) as e:
        parser.error(str(e))
    b_grid, gdd_grid = [float(b) for b in args.b], [float(g) for g in args.gdd]
    grid = {"b_integral": b_grid, "compressor_gdd_ps2": gdd_grid, "episodes": args.episodes, "seed": args.seed}
    try:  # a policy folder without an intact step, a kept evaluation or --optimum table not readable: one line
        results = evaluate_all(args, policies, grid, log)
        spectrum = common_spectrum(results)
        optimum = optimum_on_grid(b_grid, gdd_grid, spectrum=spectrum, committed=committed,
                                  cache=os.path.join(args.out, folder.X_STAR), log=log)
    except (FileNotFoundError, ValueError) as e:
        parser.error(str(e))
    command = "`; `".join(dict.fromkeys(r.get("command", "?") for r in results))  # kept ones: their own calls
    rows = write_results(args.out, results, optimum, b_grid, gdd_grid, episodes=args.episodes, command=command,
                         figures=not args.no_figures)
    print(f"[robust] {len(rows)} rows ({len(results)} policies x {len(b_grid) * len(gdd_grid)} cells) in "
          f"{os.path.join(args.out, 'summary.json')}")
    print("\n".join(report.console_lines(report.policy_stats(rows, b_grid, gdd_grid))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
