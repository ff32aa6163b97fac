"""Black-box baselines against the RL agents, measured in laser shots (issue #12).

    python -m experiments.baselines --preset quick          # 16 starts, 50 and 200 shots: a few minutes
    python -m experiments.baselines --preset full           # 64 starts, 50, 200 and 1000 shots (results/baselines)
    python -m experiments.baselines --preset full --policies results/paper-mdp2/groups/sac_mdp2_c1-1_gamma0.7 DIR:2

Every method of ``temporl_jax.baselines`` (BO, CMA-ES, Nelder-Mead, random
search, finite-difference and exact gradient ascent), unconstrained and safe
(no knob moves more than 10% of its range between successive shots), runs
for each budget from the same starts as the agents' episodes: rho_0 = N(0.5,
0.1 I) clipped (``rho0``) and Sigma_test = 50 Sigma (``ood``), drawn with the
MDP-2 env's own ``reset_env`` from explicit keys (``--seed``). x is measured
against x* at the env's laser (``temporl_jax.physics.optimum.x_star_lookup``,
computed with ``find_optimum``).
RL policies (``--policies DIR[:SEED]``: a sweep folder, a group folder or a
checkpoint folder, ``experiments.engine.folder.checkpoints_in``; default:
the checkpoints of ``results/paper-mdp2`` where present) roll out from the
same starts, one shot per step.

Output folder (``--out``; default ``results/baselines`` for ``full``,
``runs/baselines-quick`` for ``quick``), every file written atomically::

    optimum.json                    x* and its state for the laser used
    runs/<set>/<method>_<variant>_b<budget>.json   one unit: its spec, metrics, curves, histograms
    runs/<set>/rl_<name>.json       one policy folder, all its seeds pooled
    summary.json                    every unit's metrics (no curves, no histograms)
    report.md                       tables, BO's step fractions against the paper's claim
                                    (report and figures: experiments.reports.baselines)
    figures/steps_<method>_<variant>.png   the paper's Figures 1 and 2, per knob, steps over 10% in red
    figures/x_vs_shots_<set>.png    best-so-far and current x against shots

Rerunning the same command skips every unit whose file holds the same spec
(method, variant, budget, start set, starts, seed, x*, code version), so an
interrupted run resumes where it stopped; a changed setting recomputes only
the units it touches. ``--report-only`` runs nothing: it refreshes the
summary's quote of the committed sweep (``rl_reference``, with each row's
x_T / x*) and rewrites report.md from the stored summary.json and figures.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import NamedTuple

from temporl_jax.runtime.arguments import ArgumentParser, positive_int

from experiments.engine import folder, units
from experiments.reports import baselines as report
from experiments.reports.baselines import START_SET_LABELS, START_SETS, VARIANTS, policy_label
from experiments.engine.limits import INT32_MAX, bounded_int, check_memory, checked
from temporl_jax.cli import UsageError

BASELINES_VERSION = 1  # bump when a method's behaviour changes: stored units are recomputed
PRESETS = {
    "quick": {"starts": 16, "budgets": (50, 200), "out": os.path.join("runs", "baselines-quick")},
    "full": {"starts": 64, "budgets": (50, 200, 1000), "out": os.path.join("results", "baselines")},
}
DEFAULT_SWEEP = os.path.join("results", "paper-mdp2")  # its groups' checkpoints are the default policies
FIGURE_BUDGET = 50  # the step histograms: one RL episode's worth of shots
X_STAR_TABLE = os.path.join("results", "optimum", "summary.json")


# ----------------------------------------------------------------------------- setup


_budget = checked(positive_int, lambda v: v >= 2, "a budget of at least 2 shots")


def _method(text):
    """A method of ``temporl_jax.baselines`` from ``baseline:<method>`` (``temporl_jax.controllers``'s name) or the
    method alone; argparse's error naming it otherwise."""
    from temporl_jax.controllers import resolve

    try:
        entry = resolve(text if text.startswith("baseline:") else f"baseline:{text}")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return entry.id


def parse_args(argv=None):
    from temporl_jax.baselines import DEFAULT_METHODS, METHODS

    p = ArgumentParser(prog="python -m experiments.baselines", description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=sorted(PRESETS), default="quick")
    p.add_argument("--out", help="output folder (default: per preset)")
    p.add_argument("--methods", nargs="+", type=_method, metavar="METHOD",
                   help=f"methods, by the registry's name baseline:<method> or the method alone (one of "
                        f"{', '.join(METHODS)}; default: {' '.join(DEFAULT_METHODS)}; facility_nm is the facility's "
                        "incumbent, temporl_jax.baselines.facility)")
    p.add_argument("--variants", nargs="+", choices=VARIANTS, help="default: both")
    p.add_argument("--budgets", nargs="+", type=_budget, help="shot budgets (default: per preset)")
    p.add_argument("--starts", type=positive_int, help="starts per start set (default: per preset)")
    p.add_argument("--start-sets", nargs="+", choices=START_SETS, help="default: both")
    p.add_argument("--seed", type=bounded_int(-2**31, INT32_MAX, "--seed"), default=0, help="PRNG seed of the starts and the methods (default 0)")
    p.add_argument("--policies", nargs="*", metavar="DIR[:SEED]",
                   help="RL checkpoints: a sweep folder, a group folder or its ckpt/, optionally one seed index; "
                        f"default: {DEFAULT_SWEEP}'s groups where present; give the flag alone for none")
    p.add_argument("--spectrum", help="measured spectrum CSV (with --gain; default: the embedded spectrum)")
    p.add_argument("--gain", help="measured gain file")
    p.add_argument("--figure-budget", type=_budget, default=None,
                   help=f"budget whose steps the histograms show (default {FIGURE_BUDGET}, or the smallest run)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--report-only", action="store_true",
                   help="run nothing: refresh the sweep quote in --out's summary.json and rewrite its report.md")
    args = p.parse_args(argv)
    if bool(args.spectrum) != bool(args.gain):
        p.error("give both --spectrum and --gain")
    preset = PRESETS[args.preset]
    args.methods = list(args.methods or DEFAULT_METHODS)
    args.variants = list(args.variants or VARIANTS)
    args.budgets = sorted(set(args.budgets or preset["budgets"]))
    args.starts = args.starts or preset["starts"]
    args.start_sets = list(args.start_sets or START_SETS)
    args.out = args.out or preset["out"]
    if args.figure_budget is None:
        args.figure_budget = FIGURE_BUDGET if FIGURE_BUDGET in args.budgets else args.budgets[0]
    try:  # every unit runs its starts side by side, each with its whole trace
        check_memory(f"--starts {args.starts} x --budgets {max(args.budgets)}", args.starts, max(args.budgets))
    except ValueError as e:
        p.error(str(e))
    return args


parse_policy_specs = units.policy_specs  # --policies DIR[:SEED] -> [(checkpoint folder, seed index or None)]


def check_policies(policies):
    """Every (ckpt, seed index) readable, its seed index one of its seeds, and
    no two of them sharing a unit file name (``policy_label``: the folder's
    last names); ValueError naming the folder otherwise. Reads each
    checkpoint's metadata only (``folder.checkpoint_meta``), and refuses one
    naming a file outside its folder (``checkpoint.files_inside``)."""
    names = {}
    for path, seed in policies:
        name = f"rl_{policy_label(path)}" + ("" if seed is None else f"_seed{seed}")
        other = names.setdefault(name, path)
        if os.path.abspath(other) != os.path.abspath(path):
            raise ValueError(f"--policies {other} and {path} would share the unit name {name!r} (the folders' last "
                             "names are the label): give folders whose last names differ")
    from temporl_jax.agents.checkpoint import files_inside

    for path, seed in policies:
        meta = folder.checkpoint_meta(path)
        files_inside(meta, os.path.abspath(path))  # a file its metadata names outside the folder: refused unread
        n = meta["num_seeds"]
        if seed is not None and not seed < n:
            raise ValueError(f"--policies {path}:{seed}: seed index {seed} is out of range: this checkpoint holds "
                             f"{n} seed(s), 0..{n - 1}")


def discover_policies(sweep=DEFAULT_SWEEP):
    """The default policies: every checkpoint of ``sweep``'s groups that holds a step (none without the folder)."""
    if not os.path.isdir(os.path.join(sweep, folder.GROUPS)):
        return []
    return [(ckpt, None) for ckpt in folder.checkpoints_in(sweep)]


def choose_policies(specs):
    """(policies, the report's note where there are none) for ``--policies``
    (None: the default sweep's); UsageError (exit 2) naming a folder without a
    readable checkpoint, a seed index out of range or two folders of one label."""
    if specs is None:
        policies = discover_policies()
        return policies, None if policies else (
            f"No RL checkpoints were given (--policies) or found under {DEFAULT_SWEEP}/groups (git ignores "
            "checkpoints; regenerate one with the sweep, e.g. `python -m experiments.sweep --preset paper-mdp2 "
            "--gammas 0.7 --algos sac --group-by-gamma --out DIR`, and pass --policies "
            "DIR/groups/sac_mdp2_c1-1_gamma0.7/ckpt): the RL rows are left out.")
    try:
        policies = list(dict.fromkeys(units.policy_specs(specs)))  # the same folder and seed twice: once
        check_policies(policies)
    except (FileNotFoundError, ValueError) as e:  # CheckpointError: a folder without a readable step
        raise UsageError(f"experiments.baselines: {e}") from None
    return policies, None if policies else "RL policies switched off (--policies given without folders)."


def draw_starts(env, params, n: int, seed: int, start_set: str):
    """``n`` starts of ``start_set`` with the env's own reset (rho_0, or 50x its variance)."""
    from temporl_jax.envs import ood_params

    p = params if start_set == "rho0" else ood_params(params)
    return units.reset_starts(env, p, n, seed, f"starts/{start_set}")


def _laser_dict(laser):
    from temporl_jax.physics.xi import XI_NAMES

    return {k: float(getattr(laser, k)) for k in XI_NAMES}



def optimum(out: str, model, params, spectrum_name: str, log) -> dict:
    """x* at the env's laser (``x_star_lookup``, computed), cached in
    ``optimum.json`` (with the committed table's value beside it, where
    results/optimum/summary.json has the cell)."""
    import numpy as np

    from temporl_jax.runtime.files import read_json, write_json
    from temporl_jax.physics.optimum import table_row, x_star_lookup

    spec = {"spectrum": spectrum_name, "laser": _laser_dict(params.laser),
            "bounds_low_ps": [float(v) for v in np.asarray(params.bounds_low_ps)],
            "bounds_high_ps": [float(v) for v in np.asarray(params.bounds_high_ps)]}
    path = os.path.join(out, "optimum.json")
    if os.path.exists(path):
        try:
            stored = read_json(path)
        except (OSError, ValueError) as e:  # a cache a kill cut short: computed again
            log(f"note: {path} is not readable ({type(e).__name__}); x* is computed again")
            stored = {}
        if isinstance(stored, dict) and stored.get("spec") == spec:
            return stored
    t0 = time.perf_counter()
    xs = x_star_lookup(model, params.laser, bounds_low_ps=params.bounds_low_ps, bounds_high_ps=params.bounds_high_ps)
    res = {"spec": spec, "x_star": float(xs.x_star), "state": xs.state.tolist(), "knobs_ps": xs.knobs_ps.tolist(),
           "fwhm_ps": float(xs.fwhm_ps), "l1": float(xs.l1), "wall_s": time.perf_counter() - t0,
           "source": "temporl_jax.physics.optimum.find_optimum"}
    if os.path.exists(X_STAR_TABLE):
        try:
            table = read_json(X_STAR_TABLE)
            row = table_row(table, spec["laser"])
            if row is not None and table.get("spectrum") == spectrum_name:
                res["table_x_star"] = row["x_star"]
        except Exception as e:  # the table is a cross-check only
            log(f"note: could not read {X_STAR_TABLE}: {e}")
    write_json(path, res)
    log(f"x* = {res['x_star']:.4f} at state {np.round(res['state'], 4).tolist()} ({res['wall_s']:.1f} s)")
    return res


# ----------------------------------------------------------------------------- units


def unit_path(out, start_set, name):
    return units.unit_path(out, "runs", start_set, f"{name}.json")


def run_unit(method, variant, budget, start_set, starts, *, problem, x_star, low, high, seed):
    import jax
    import numpy as np

    from temporl_jax import baselines as BL
    from temporl_jax.baselines import metrics as M

    safe = variant == "safe"
    t0 = time.perf_counter()
    key = units.unit_key(seed, f"{start_set}/{method}/{variant}/{budget}")
    trace = jax.device_get(BL.run_method(method, BL.laser_x, problem, starts, key, budget, safe=safe))
    wall = time.perf_counter() - t0
    out = M.summarise(trace.values, trace.points, x_star, low, high, arrived=trace.arrived)
    if safe:  # the guarantee, checked on every recorded step
        assert out["steps"]["max_range_pct"] <= 100.0 * BL.SAFE_STEP, (method, out["steps"]["max_range_pct"])
    out["wall_s"] = wall
    out["final_state_median"] = np.median(trace.points[:, -1], axis=0)
    return out


def run_policy_unit(path, seeds, budgets, starts, *, problem, x_star, low, high):
    import jax
    import numpy as np

    from temporl_jax.agents.loading import load_policy
    from temporl_jax.baselines import metrics as M
    from temporl_jax.baselines.policy import rollout

    t0 = time.perf_counter()
    values, points, per_seed, meta = [], [], [], None
    for s in seeds:
        pol = load_policy(path, s)
        meta = pol.meta
        tr = jax.device_get(rollout(pol, problem, starts, max(budgets)))
        values.append(tr.values)
        points.append(tr.points)
        per_seed.append(float(np.median(tr.values[:, min(50, max(budgets)) - 1])))
    values, points = np.concatenate(values), np.concatenate(points)
    start_points = np.tile(np.asarray(starts), (len(seeds), 1))
    res = {"budgets": {}}
    for b in sorted(budgets):  # the policy does not know a budget: every one is a prefix of the longest
        res["budgets"][str(b)] = M.summarise(values[:, :b], points[:, :b], x_star, low, high,
                                             start_points=start_points)
    res["per_seed_x_after_50"] = per_seed
    res["wall_s"] = time.perf_counter() - t0
    res["algo"] = meta.get("algo") if meta else None
    res["env_id"] = meta.get("env_id") if meta else None
    return res



# ----------------------------------------------------------------------------- main


class Setting(NamedTuple):
    """What every unit of one call shares."""

    problem: object  # temporl_jax.baselines.laser_problem at the env's laser
    opt: dict  # optimum(): x* and its state
    low: object  # knob bounds (ps^n)
    high: object
    starts: dict  # start set -> (n, 3) normalised starts
    base_spec: dict  # what a stored unit's spec must hold to be reused


def setting_of(args, log) -> Setting:
    """The env, x*, the problem and the starts of ``args``."""
    import numpy as np

    import temporl_jax
    from temporl_jax.baselines import laser_problem

    env, params = temporl_jax.make("TempoRL-MDP2", spectrum_path=args.spectrum, gain_path=args.gain)
    os.makedirs(args.out, exist_ok=True)  # once the spectrum reads: bad input leaves no folder behind
    spectrum_name = "embedded default" if args.spectrum is None else os.path.basename(args.spectrum)
    opt = optimum(args.out, params.model, params, spectrum_name, log)
    problem = laser_problem(params.model, params.laser, params.bounds_low_ps, params.bounds_high_ps)
    starts = {s: draw_starts(env, params, args.starts, args.seed, s) for s in args.start_sets}
    base_spec = {"version": BASELINES_VERSION, "n_starts": args.starts, "seed": args.seed, "x_star": opt["x_star"],
                 "spectrum": spectrum_name, "laser": _laser_dict(params.laser)}
    return Setting(problem, opt, np.asarray(params.bounds_low_ps), np.asarray(params.bounds_high_ps), starts,
                   base_spec)


def method_unit(args, st: Setting, start_set, method, variant, budget, bar) -> dict:
    """One method's unit: the stored one where its spec matches, else run and stored."""
    from temporl_jax.baselines import LABELS
    from temporl_jax.baselines import metrics as M

    name = f"{method}_{variant}_b{budget}"
    spec = dict(st.base_spec, method=method, variant=variant, budget=budget, start_set=start_set)
    path = unit_path(args.out, start_set, name)
    data = units.stored_unit(path, spec)
    if data is None:
        bar.set_postfix_str(f"{start_set} {name}")
        res = run_unit(method, variant, budget, start_set, st.starts[start_set], problem=st.problem,
                       x_star=st.opt["x_star"], low=st.low, high=st.high, seed=args.seed)
        data = {"spec": spec, "label": LABELS[method], **M.clean(res)}
        units.write_unit(path, data)
    return data


def policy_unit(args, st: Setting, path, seed, start_set, bar) -> dict:
    """One policy folder's unit (its seeds pooled, or seed index ``seed``): stored, or rolled out and stored."""
    from temporl_jax.baselines import metrics as M

    label = policy_label(path)
    spec = dict(st.base_spec, policy=path, seed_index=seed, budgets=args.budgets, start_set=start_set)
    upath = unit_path(args.out, start_set, f"rl_{label}" + ("" if seed is None else f"_seed{seed}"))
    data = units.stored_unit(upath, spec)
    if data is None:
        bar.set_postfix_str(f"{start_set} rl {label}")
        seeds = list(range(folder.checkpoint_meta(path)["num_seeds"])) if seed is None else [seed]
        try:
            res = run_policy_unit(path, seeds, args.budgets, st.starts[start_set], problem=st.problem,
                                  x_star=st.opt["x_star"], low=st.low, high=st.high)
        except (FileNotFoundError, ValueError) as e:  # CheckpointError: no intact step left
            raise UsageError(f"experiments.baselines: policy {path}: {e}") from None
        data = {"spec": spec, "label": f"RL {res['algo'] or ''} ({label})".replace("  ", " "),
                "seeds": seeds, **M.clean(res)}
        units.write_unit(upath, data)
    return data


def run_all(args, st: Setting, policies) -> tuple[list, list, float]:
    """Every (start set, method, variant, budget) unit, then every policy per
    start set: (method units, policy units, wall seconds)."""
    from tqdm import tqdm

    units = [(s, m, v, b) for s in args.start_sets for m in args.methods for v in args.variants for b in args.budgets]
    total = sum(args.starts * b for *_, b in units) + len(policies) * len(args.start_sets) * args.starts * max(
        args.budgets)
    bar = tqdm(total=total, unit="shot", unit_scale=True, desc="baselines", disable=args.no_progress,
               dynamic_ncols=True)
    results, policy_results = [], []
    t_all = time.perf_counter()
    try:
        for s, m, v, b in units:
            results.append(method_unit(args, st, s, m, v, b, bar))
            bar.update(args.starts * b)
        for path, seed in policies:
            for s in args.start_sets:
                policy_results.append(policy_unit(args, st, path, seed, s, bar))
                bar.update(args.starts * max(args.budgets))
    finally:
        bar.close()
    return results, policy_results, time.perf_counter() - t_all


def study(argv=None) -> dict:
    """The whole study for ``argv`` (or ``--report-only``'s rebuild): its summary."""
    # LAPACK (the GP's Cholesky and solves) runs on scipy's OpenBLAS, whose
    # threads fight the XLA runtime for a small CPU: one thread is 10-60x faster here.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    args = parse_args(argv)
    if args.report_only:
        return rebuild_report(args.out)
    import temporl_jax

    temporl_jax.configure_cpu()
    from temporl_jax.runtime.files import write_atomic, write_json

    log = (lambda msg: None) if args.no_progress else (lambda msg: print(msg, file=sys.stderr, flush=True))
    policies, policy_note = choose_policies(args.policies)  # a bad folder is refused before anything runs
    st = setting_of(args, log)
    results, policy_results, wall = run_all(args, st, policies)
    summary = build_summary(args, st.opt, results, policy_results, policy_note, wall)
    write_json(os.path.join(args.out, "summary.json"), summary)
    paths = report.make_figures(args.out, results, policy_results, st.opt["x_star"], args.figure_budget)
    write_atomic(os.path.join(args.out, "report.md"), report.report_md(summary, paths))
    log(f"wrote {args.out}/summary.json, report.md and {len(paths)} figures ({wall:.0f} s)")
    return summary


def main(argv=None) -> int:
    try:
        study(argv)
    except UsageError as e:  # a bad folder or value named in one line, exit 2 (argparse's)
        print(e, file=sys.stderr)
        return 2
    return 0


# ----------------------------------------------------------------------------- summary


def _row(data: dict) -> dict:
    keep = ("best_x", "current_x", "best_x_final", "best_over_x_star", "shots_to", "steps", "ramp_fraction",
            "n_starts", "budget", "wall_s")
    return {k: data[k] for k in keep if k in data}


def build_summary(args, opt, results, policy_results, policy_note, wall) -> dict:
    import jax

    rows = []
    for d in results:
        sp = d["spec"]
        rows.append({"method": sp["method"], "label": d["label"], "variant": sp["variant"], "budget": sp["budget"],
                     "start_set": sp["start_set"], **_row(d)})
    rl_rows = []
    for d in policy_results:
        sp = d["spec"]
        for b, r in d["budgets"].items():
            rl_rows.append({"method": "rl", "label": d["label"], "policy": sp["policy"], "seeds": d["seeds"],
                            "algo": d.get("algo"), "variant": "policy", "budget": int(b),
                            "start_set": sp["start_set"], "per_seed_x_after_50": d.get("per_seed_x_after_50"),
                            **_row(r)})
    return {
        "rl_reference": rl_reference(), "preset": args.preset, "methods": args.methods, "variants": args.variants, "budgets": args.budgets,
        "start_sets": {s: START_SET_LABELS[s] for s in args.start_sets}, "n_starts": args.starts,
        "seed": args.seed, "x_star": opt["x_star"], "optimum": opt, "figure_budget": args.figure_budget,
        "safe_step": 0.1, "thresholds": [0.98, 0.995],
        "rows": rows, "rl_rows": rl_rows, "rl_note": policy_note, "wall_s": wall,
        "jax": jax.__version__, "x64": bool(jax.config.jax_enable_x64),
    }


RL_REFERENCE = os.path.join("results", "paper-mdp2", "summary.json")


def rl_reference(path=RL_REFERENCE):
    """The committed sweep's final evaluations (x_T after a 50-step episode from
    rho_0, median and IQR over seeds), quoted where no checkpoint is at hand;
    with the sweep's x* and x_T / x* where its summary has them."""
    from temporl_jax.runtime.files import read_json

    if not os.path.exists(path):
        return None
    try:
        rows = read_json(path)
        keep = ("x_star", "x_star_source", "x_T_over_x_star_median", "x_T_over_x_star_iqr")
        return [{"algo": r["algo"], "gamma": r["gamma"], "seeds": r["seeds"], "x_T_median": r["x_T_median"],
                 "x_T_iqr": r["x_T_iqr"], "source": path, **{k: r[k] for k in keep if r.get(k) is not None}}
                for r in rows if r.get("mdp") == 2]
    except (OSError, ValueError, KeyError, TypeError):
        return None



def rebuild_report(out: str) -> dict:
    """``--report-only``: the stored summary with a fresh ``rl_reference``, and its report."""
    from temporl_jax.runtime.files import read_json, write_atomic, write_json

    path = os.path.join(out, "summary.json")
    if not os.path.exists(path):
        raise UsageError(f"experiments.baselines: no {path} to rebuild the report from (run the study first)")
    try:
        summary = read_json(path)
    except (OSError, ValueError) as e:
        raise UsageError(f"experiments.baselines: {path}: not a readable summary ({type(e).__name__}: {e}); "
                         "run the study again to rebuild it") from None
    if not isinstance(summary, dict) or not isinstance(summary.get("rows"), list):
        raise UsageError(f"experiments.baselines: {path}: not a baselines summary (a JSON object with 'rows')")
    summary["rl_reference"] = rl_reference()
    write_json(path, summary)
    write_atomic(os.path.join(out, "report.md"), report.report_md(summary, report.figure_paths(summary, out)))
    print(f"rewrote {out}/summary.json (rl_reference) and report.md", file=sys.stderr)
    return summary


if __name__ == "__main__":
    raise SystemExit(main())
