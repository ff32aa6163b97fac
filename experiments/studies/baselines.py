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
against x* = ``temporl_jax.optimum.find_optimum`` at the env's laser.
RL policies (checkpoint folders, ``--policies DIR[:SEED]``; default: the
``ckpt`` folders of ``results/paper-mdp2/groups/*`` where present) roll out
from the same starts, one shot per step.

Output folder (``--out``; default ``results/baselines`` for ``full``,
``runs/baselines-quick`` for ``quick``), every file written atomically::

    optimum.json                    x* and its state for the laser used
    runs/<set>/<method>_<variant>_b<budget>.json   one unit: its spec, metrics, curves, histograms
    runs/<set>/rl_<name>.json       one policy folder, all its seeds pooled
    summary.json                    every unit's metrics (no curves, no histograms)
    report.md                       tables, BO's step fractions against the paper's claim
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
import glob
import os
import sys
import time
import zlib

from experiments.engine.folder import FORMAT_VERSION
from experiments.engine.overrides import positive_int
from experiments.reports import figures

BASELINES_VERSION = 1  # bump when a method's behaviour changes: stored units are recomputed
START_SETS = ("rho0", "ood")
START_SET_LABELS = {"rho0": "rho_0 = N(0.5, 0.1 I)", "ood": "Sigma_test = 50 Sigma"}
VARIANTS = ("unconstrained", "safe")
PRESETS = {
    "quick": {"starts": 16, "budgets": (50, 200), "out": os.path.join("runs", "baselines-quick")},
    "full": {"starts": 64, "budgets": (50, 200, 1000), "out": os.path.join("results", "baselines")},
}
DEFAULT_POLICY_GLOB = os.path.join("results", "paper-mdp2", "groups", "*", "ckpt")
FIGURE_BUDGET = 50  # the step histograms: one RL episode's worth of shots


# ----------------------------------------------------------------------------- setup


def _budget(text):
    v = positive_int(text)
    if v < 2:
        raise argparse.ArgumentTypeError(f"a budget is at least 2 shots, got {text!r}")
    return v


def parse_args(argv=None):
    from temporl_jax.baselines import METHODS

    p = argparse.ArgumentParser(prog="python -m experiments.baselines", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=sorted(PRESETS), default="quick")
    p.add_argument("--out", help="output folder (default: per preset)")
    p.add_argument("--methods", nargs="+", choices=METHODS, help="subset of methods (default: all)")
    p.add_argument("--variants", nargs="+", choices=VARIANTS, help="default: both")
    p.add_argument("--budgets", nargs="+", type=_budget, help="shot budgets (default: per preset)")
    p.add_argument("--starts", type=positive_int, help="starts per start set (default: per preset)")
    p.add_argument("--start-sets", nargs="+", choices=START_SETS, help="default: both")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the starts and the methods (default 0)")
    p.add_argument("--policies", nargs="*", metavar="DIR[:SEED]",
                   help="RL checkpoint folders (a sweep group folder or its ckpt/), optionally one seed index; "
                        f"default: {DEFAULT_POLICY_GLOB} where present; give the flag alone for none")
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
    args.methods = list(args.methods or METHODS)
    args.variants = list(args.variants or VARIANTS)
    args.budgets = sorted(set(args.budgets or preset["budgets"]))
    args.starts = args.starts or preset["starts"]
    args.start_sets = list(args.start_sets or START_SETS)
    args.out = args.out or preset["out"]
    if args.figure_budget is None:
        args.figure_budget = FIGURE_BUDGET if FIGURE_BUDGET in args.budgets else args.budgets[0]
    return args


def parse_policy_specs(specs):
    """``DIR[:SEED]`` -> [(ckpt_dir, seed_index or None)]; a folder with a
    ``ckpt/`` inside (a sweep group) means its ``ckpt``."""
    out = []
    for spec in specs:
        path, seed = spec, None
        head, sep, tail = spec.rpartition(":")
        if sep and tail.lstrip("-").isdigit():
            path, seed = head, int(tail)
        if os.path.isdir(os.path.join(path, "ckpt")):
            path = os.path.join(path, "ckpt")
        out.append((os.path.normpath(path), seed))
    return out


def discover_policies(pattern=DEFAULT_POLICY_GLOB):
    """The default policies: every checkpoint folder matching ``pattern`` that holds a step."""
    found = []
    for d in sorted(glob.glob(pattern)):
        if os.path.isdir(d) and any(name.isdigit() for name in os.listdir(d)):
            found.append((os.path.normpath(d), None))
    return found


def _unit_key(seed: int, name: str):
    import jax

    return jax.random.fold_in(jax.random.key(seed), zlib.crc32(name.encode()) & 0x7FFFFFFF)


def draw_starts(env, params, n: int, seed: int, start_set: str):
    """``n`` starts of ``start_set`` with the env's own reset (rho_0, or 50x its variance)."""
    import jax

    from temporl_jax.envs import ood_params

    p = params if start_set == "rho0" else ood_params(params)
    keys = jax.random.split(_unit_key(seed, f"starts/{start_set}"), n)
    return jax.vmap(env.reset_env, in_axes=(0, None))(keys, p)[0]


def _laser_dict(laser):
    return {k: float(getattr(laser, k)) for k in ("b_integral", "compressor_gdd_ps2", "compressor_tod_ps3",
                                                  "compressor_fod_ps4")}


def optimum(out: str, model, params, spectrum_name: str, log) -> dict:
    """x* at the env's laser, cached in ``optimum.json`` (with the committed
    table's value beside it, where results/optimum/summary.json has the cell)."""
    import numpy as np

    from temporl_jax.files import read_json, write_json

    spec = {"spectrum": spectrum_name, "laser": _laser_dict(params.laser),
            "bounds_low_ps": [float(v) for v in np.asarray(params.bounds_low_ps)],
            "bounds_high_ps": [float(v) for v in np.asarray(params.bounds_high_ps)]}
    path = os.path.join(out, "optimum.json")
    if os.path.exists(path):
        stored = read_json(path)
        if stored.get("spec") == spec:
            return stored
    from temporl_jax.optimum import find_optimum

    t0 = time.perf_counter()
    opt = find_optimum(model, params.laser, bounds_low_ps=params.bounds_low_ps,
                       bounds_high_ps=params.bounds_high_ps)
    res = {"spec": spec, "x_star": float(opt.x_star), "state": [float(v) for v in np.asarray(opt.state)],
           "knobs_ps": [float(v) for v in np.asarray(opt.knobs_ps)], "fwhm_ps": float(opt.fwhm_ps),
           "l1": float(opt.l1), "wall_s": time.perf_counter() - t0, "source": "temporl_jax.optimum.find_optimum"}
    table = os.path.join("results", "optimum", "summary.json")
    if os.path.exists(table):
        try:
            from experiments.studies.optimum_table import lookup

            row = lookup(read_json(table), spec["laser"]["b_integral"], spec["laser"]["compressor_gdd_ps2"])
            if row is not None and read_json(table).get("spectrum") == spectrum_name:
                res["table_x_star"] = row["x_star"]
        except Exception as e:  # the table is a cross-check only
            log(f"note: could not read {table}: {e}")
    write_json(path, res)
    log(f"x* = {res['x_star']:.4f} at state {np.round(res['state'], 4).tolist()} ({res['wall_s']:.1f} s)")
    return res


# ----------------------------------------------------------------------------- units


def unit_path(out, start_set, name):
    return os.path.join(out, "runs", start_set, f"{name}.json")


def _stored(path, spec):
    from temporl_jax.files import read_json

    if not os.path.exists(path):
        return None
    try:
        data = read_json(path)
    except (OSError, ValueError):  # a unit a kill cut short: computed again
        return None
    return data if data.get("spec") == spec and data.get("format_version") == FORMAT_VERSION else None


def run_unit(method, variant, budget, start_set, starts, *, problem, x_star, low, high, seed):
    import jax
    import numpy as np

    from temporl_jax import baselines as BL
    from temporl_jax.baselines import metrics as M

    safe = variant == "safe"
    t0 = time.perf_counter()
    key = _unit_key(seed, f"{start_set}/{method}/{variant}/{budget}")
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

    from temporl_jax.agents.runner import load_policy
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


def _policy_label(path):
    parts = os.path.normpath(path).split(os.sep)
    if parts[-1] == "ckpt" and len(parts) >= 2:
        parts = parts[:-1]
    tail = [p for p in parts[-3:] if p not in ("groups",)]
    return "_".join(tail).replace(os.sep, "_")


# ----------------------------------------------------------------------------- main


def main(argv=None):
    # LAPACK (the GP's Cholesky and solves) runs on scipy's OpenBLAS, whose
    # threads fight the XLA runtime for a small CPU: one thread is 10-60x faster here.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    args = parse_args(argv)
    if args.report_only:
        return rebuild_report(args.out)
    import temporl_jax

    temporl_jax.configure_cpu()
    import jax
    import numpy as np
    from tqdm import tqdm

    from temporl_jax.baselines import LABELS
    from temporl_jax.baselines import metrics as M
    from temporl_jax.files import write_json

    log = (lambda msg: None) if args.no_progress else (lambda msg: print(msg, file=sys.stderr, flush=True))
    os.makedirs(args.out, exist_ok=True)
    env, params = temporl_jax.make("TempoRL-MDP2", spectrum_path=args.spectrum, gain_path=args.gain)
    spectrum_name = "embedded default" if args.spectrum is None else os.path.basename(args.spectrum)
    opt = optimum(args.out, params.model, params, spectrum_name, log)
    x_star = opt["x_star"]
    from temporl_jax.baselines import laser_problem

    problem = laser_problem(params.model, params.laser, params.bounds_low_ps, params.bounds_high_ps)
    low, high = np.asarray(params.bounds_low_ps), np.asarray(params.bounds_high_ps)
    starts = {s: draw_starts(env, params, args.starts, args.seed, s) for s in args.start_sets}

    if args.policies is None:
        policies = discover_policies()
        policy_note = None if policies else (
            f"No RL checkpoints were given (--policies) or found under {DEFAULT_POLICY_GLOB} (git ignores "
            "checkpoints; regenerate one with the sweep, e.g. `python -m experiments.sweep --preset paper-mdp2 "
            "--gammas 0.7 --algos sac --group-by-gamma --out DIR`, and pass --policies "
            "DIR/groups/sac_mdp2_c1-1_gamma0.7/ckpt): the RL rows are left out.")
    else:
        policies = parse_policy_specs(args.policies)
        policy_note = None if policies else "RL policies switched off (--policies given without folders)."
    for path, _ in policies:
        if not os.path.isdir(path):
            raise SystemExit(f"experiments.baselines: no checkpoint folder at {path!r}")

    base_spec = {"version": BASELINES_VERSION, "n_starts": args.starts, "seed": args.seed, "x_star": x_star,
                 "spectrum": spectrum_name, "laser": _laser_dict(params.laser)}
    units = [(s, m, v, b) for s in args.start_sets for m in args.methods for v in args.variants for b in args.budgets]
    max_budget = max(args.budgets)
    total = sum(args.starts * b for *_, b in units) + len(policies) * len(args.start_sets) * args.starts * max_budget
    bar = tqdm(total=total, unit="shot", unit_scale=True, desc="baselines", disable=args.no_progress,
               dynamic_ncols=True)
    results, policy_results = [], []
    t_all = time.perf_counter()
    try:
        for s, m, v, b in units:
            name = f"{m}_{v}_b{b}"
            spec = dict(base_spec, method=m, variant=v, budget=b, start_set=s)
            path = unit_path(args.out, s, name)
            data = _stored(path, spec)
            if data is None:
                bar.set_postfix_str(f"{s} {name}")
                res = run_unit(m, v, b, s, starts[s], problem=problem, x_star=x_star, low=low, high=high,
                               seed=args.seed)
                data = {"spec": spec, "label": LABELS[m], **M.clean(res)}
                write_json(path, dict(data, format_version=FORMAT_VERSION))
            results.append(data)
            bar.update(args.starts * b)
        for path, seed in policies:
            label = _policy_label(path)
            for s in args.start_sets:
                spec = dict(base_spec, policy=path, seed_index=seed, budgets=args.budgets, start_set=s)
                upath = unit_path(args.out, s, f"rl_{label}" + ("" if seed is None else f"_seed{seed}"))
                data = _stored(upath, spec)
                if data is None:
                    bar.set_postfix_str(f"{s} rl {label}")
                    from temporl_jax.agents.runner import load_run

                    n = load_run(path).meta["num_seeds"] if seed is None else None
                    seeds = list(range(n)) if seed is None else [seed]
                    res = run_policy_unit(path, seeds, args.budgets, starts[s], problem=problem, x_star=x_star,
                                          low=low, high=high)
                    data = {"spec": spec, "label": f"RL {res['algo'] or ''} ({label})".replace("  ", " "),
                            "seeds": seeds, **M.clean(res)}
                    write_json(upath, dict(data, format_version=FORMAT_VERSION))
                policy_results.append(data)
                bar.update(args.starts * max_budget)
    finally:
        bar.close()
    wall = time.perf_counter() - t_all
    summary = build_summary(args, opt, results, policy_results, policy_note, wall)
    write_json(os.path.join(args.out, "summary.json"), summary)
    figures = make_figures(args.out, results, policy_results, x_star, args.figure_budget)
    from temporl_jax.files import write_atomic

    write_atomic(os.path.join(args.out, "report.md"), report_md(summary, figures))
    log(f"wrote {args.out}/summary.json, report.md and {len(figures)} figures ({wall:.0f} s)")
    return summary


# ----------------------------------------------------------------------------- summary and report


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
    from temporl_jax.files import read_json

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


def _figure_paths(summary: dict, out: str) -> list[str]:
    """The figures ``make_figures`` wrote for this summary, in its order, where present."""
    fb = summary["figure_budget"]
    names = [f"steps_{r['method']}_{r['variant']}.png" for r in summary["rows"]
             if r["start_set"] == "rho0" and r["budget"] == fb]
    names += [f"steps_rl_{_policy_label(r['policy'])}.png" for r in summary["rl_rows"]
              if r["start_set"] == "rho0" and r["budget"] == fb]
    sets = sorted({r["start_set"] for r in summary["rows"]}, key=START_SETS.index)
    names += [f"x_vs_shots_{s}.png" for s in sets]
    paths = [os.path.join("figures", n) for n in dict.fromkeys(names)]
    return [p for p in paths if os.path.exists(os.path.join(out, p))]


def rebuild_report(out: str) -> dict:
    """``--report-only``: the stored summary with a fresh ``rl_reference``, and its report."""
    from temporl_jax.files import read_json, write_atomic, write_json

    path = os.path.join(out, "summary.json")
    if not os.path.exists(path):
        raise SystemExit(f"experiments.baselines: no {path} to rebuild the report from (run the study first)")
    summary = read_json(path)
    summary["rl_reference"] = rl_reference()
    write_json(path, summary)
    write_atomic(os.path.join(out, "report.md"), report_md(summary, _figure_paths(summary, out)))
    print(f"rewrote {out}/summary.json (rl_reference) and report.md", file=sys.stderr)
    return summary


def _q(d, fmt="{:.3f}"):
    """'median (IQR)' of a quartiles dict; '-' where missing or infinite."""
    if not d or d.get("median") is None:
        return "never" if d else "-"
    iqr = None if d.get("q75") is None or d.get("q25") is None else d["q75"] - d["q25"]
    return fmt.format(d["median"]) + ("" if iqr is None else f" ({fmt.format(iqr)})")


def _shots(d):
    if not d:
        return "-"
    med = "never" if d.get("median") is None else f"{d['median']:.0f}"
    return f"{med} ({100 * d['reached']:.0f}%)"


def _pct(x):
    return "-" if x is None else f"{100 * x:.0f}%"


def _find(rows, **kw):
    return [r for r in rows if all(r.get(k) == v for k, v in kw.items())]


def report_md(summary: dict, figures: list[str]) -> str:
    xs = summary["x_star"]
    rows, rl_rows = summary["rows"], summary["rl_rows"]
    budgets, sets = summary["budgets"], list(summary["start_sets"])
    b50 = 50 if 50 in budgets else budgets[0]
    L = ["# Black-box baselines against the RL agents, in laser shots", "",
         f"Preset `{summary['preset']}`: {summary['n_starts']} starts per start set, budgets "
         f"{', '.join(map(str, budgets))} shots, seed {summary['seed']}. Every evaluation of the model is one "
         "laser shot; shot 1 is the start itself (the optimisers measure it first; an RL policy's shot k is the "
         "setting after its k-th action). Safe variants never move a knob by more than 10% of its range "
         "between successive shots (checked on every recorded step).", "",
         f"x* = {xs:.4f} (`find_optimum` at the nominal laser, state "
         f"{', '.join(f'{v:.3f}' for v in summary['optimum']['state'])}; FWHM {summary['optimum']['fwhm_ps']:.3f} ps)"
         + (f"; the committed table has {summary['optimum']['table_x_star']:.4f}."
            if summary["optimum"].get("table_x_star") else "."), ""]
    L += ["Methods (`temporl_jax.baselines`; each module's docstring has the details):", "",
          "- BO: GP (tinygp, Matern-5/2, one length scale per knob by marginal likelihood, at most 64 points: "
          "the 32 best and 32 most recent), expected improvement over 384 random candidates a shot, no initial "
          "design; safe: candidates only in the box of half-width 0.1 around the last shot (proximal BO).",
          "- CMA-ES: evosax, population 7, sigma 0.25 (safe: 0.1), candidates clipped into the cube.",
          "- Nelder-Mead: standard coefficients, initial simplex 0.25 (safe: 0.05), restart at collapse.",
          "- random search: uniform in the cube; safe: uniform within 0.049 of the best point so far.",
          "- FD gradient: central differences (h = 0.01, 6 shots a gradient), Adam, step 0.05 cosine-decayed "
          "over the budget; exact gradient: the same Adam on the model's gradient, one shot a step. Their steps "
          "stay under 0.1 anyway, so the safe clip rarely or never binds and both variants nearly coincide.",
          "- Safe variants of CMA-ES and Nelder-Mead ramp to far targets in steps of at most 0.1 per knob; every "
          "ramp shot counts (column `ramp`).", ""]
    # --- the paper's claim
    L += ["## BO's step sizes against the paper's claim", "",
          "The paper (Figures 1 and 2) says BO proposes one-step changes over 10% of a knob's range more than "
          "half of the time. Fraction of BO's steps over 10% of the range (unconstrained):", "",
          "| start set | budget | GDD | TOD | FOD | any knob | claim (> 50% on a knob) |", "|---|---|---|---|---|---|---|"]
    verdicts = []
    for s in sets:
        for b in budgets:
            for r in _find(rows, method="bo", variant="unconstrained", start_set=s, budget=b):
                o = r["steps"]["over_10pct"]
                per_knob = max(o["gdd"], o["tod"], o["fod"])
                holds = per_knob > 0.5
                verdicts.append((s, b, holds, o))
                L.append(f"| {s} | {b} | {_pct(o['gdd'])} | {_pct(o['tod'])} | {_pct(o['fod'])} | {_pct(o['any'])} | "
                         f"{'holds' if holds else 'does not hold'} |")
    if verdicts:
        n_hold = sum(v[2] for v in verdicts)
        L += ["", f"The claim holds in {n_hold} of {len(verdicts)} (start set, budget) cells: per knob, BO's "
              f"steps exceed 10% of the range {min(max(v[3]['gdd'], v[3]['tod'], v[3]['fod']) for v in verdicts):.0%}"
              f" to {max(max(v[3]['gdd'], v[3]['tod'], v[3]['fod']) for v in verdicts):.0%} of the time on the "
              f"knob that moves most, and {min(v[3]['any'] for v in verdicts):.0%} to "
              f"{max(v[3]['any'] for v in verdicts):.0%} of the time on at least one knob."]
        cur = [r["current_x"][str(r["budget"])]["median"] for r in _find(rows, method="bo", variant="unconstrained")]
        if cur:
            L += ["", f"Expected improvement keeps exploring: BO's current x (the x of its latest shot) has a median "
                  f"of {min(cur):.3f} to {max(cur):.3f} at the end of its runs, while its best-so-far is what it "
                  "delivers (the setting a user would return to)."]
    # --- safe within 50 shots
    L += ["", f"## What each safe variant reaches within {b50} shots", "",
          f"Best x after {b50} shots, median (IQR) over starts, and as a fraction of x*; the unconstrained "
          "variant beside it for reference.", "",
          "| method | " + " | ".join(f"safe, {s} | unconstrained, {s}" for s in sets) + " |",
          "|---" * (1 + 2 * len(sets)) + "|"]
    for m in summary["methods"]:
        cells = []
        for s in sets:
            for v in ("safe", "unconstrained"):
                r = _find(rows, method=m, variant=v, start_set=s, budget=b50)
                if r:
                    bx = r[0]["best_x"][str(b50)]
                    cells.append(f"{_q(bx)}, {100 * bx['median'] / xs:.1f}%")
                else:
                    cells.append("-")
        label = (_find(rows, method=m) or [{"label": m}])[0]["label"]
        L.append(f"| {label} | " + " | ".join(cells) + " |")
    # --- RL
    L += ["", "## The RL policies", ""]
    if not rl_rows:
        L.append(summary.get("rl_note") or "No RL policies were evaluated.")
    else:
        L += ["x after k shots (one shot per step, no optimisation shots), median (IQR) over seeds x starts:", "",
              "| policy | start set | best x after 50 | current x after 50 | x / x* | shots to 0.98 x* | steps > 10% |",
              "|---|---|---|---|---|---|---|"]
        for r in _find(rl_rows, budget=b50):
            L.append(f"| {r['label']} | {r['start_set']} | {_q(r['best_x'][str(b50)])} | "
                     f"{_q(r['current_x'][str(b50)])} | {100 * r['current_x'][str(b50)]['median'] / xs:.1f}% | "
                     f"{_shots(r['shots_to']['0.98'])} | {_pct(r['steps']['over_10pct']['any'])} |")
        L += ["", "Against the best safe baseline after the same 50 shots:", ""]
        for s in sets:
            safe = [(r["best_x"][str(b50)]["median"], r["label"]) for r in
                    _find(rows, variant="safe", start_set=s, budget=b50)]
            for r in _find(rl_rows, budget=b50, start_set=s):
                if safe:
                    best = max(safe)
                    L.append(f"- {s}: {r['label']} current x {r['current_x'][str(b50)]['median']:.4f}, best safe "
                             f"baseline {best[1]} best-so-far {best[0]:.4f}.")
    # The committed sweep's numbers for every agent, with or without a checkpoint here.
    ref = summary.get("rl_reference")
    if ref:
        safe = {r["label"]: r for r in _find(rows, variant="safe", start_set="rho0", budget=b50)}
        L += ["", f"For reference, the committed sweep's final evaluations ({ref[0]['source']}: deterministic "
              "50-step episodes from rho_0, other draws than these starts; x_T is the x where the episode "
              "ends, i.e. a policy's current x after 50 shots; median (IQR) over seeds of each seed's mean over its "
              "evaluation episodes):", ""]
        for r in ref:
            # x_T / x*: over the sweep environment's own x* where its summary has it (the same laser)
            rxs = r.get("x_star") or xs
            L.append(f"- {r['algo'].upper()} (gamma {r['gamma']:g}, {r['seeds']} seeds): x_T {r['x_T_median']:.4f} "
                     f"({r['x_T_iqr']:.3f}), x_T / x* = {r['x_T_median'] / rxs:.3f} "
                     f"({100 * r['x_T_median'] / rxs:.1f}% of x*"
                     + (f" = {rxs:.4f}, {r['x_star_source']}" if r.get("x_star_source") else "") + ")")
        if safe and b50 == 50:
            lines = [f"{lab} best {r['best_x']['50']['median']:.4f} / current {r['current_x']['50']['median']:.4f}"
                     for lab, r in safe.items()]
            L += ["", "against the safe baselines after 50 shots from rho_0 (best-so-far / current x, "
                  "medians): " + "; ".join(lines) + "."]
    # --- full tables
    L += ["", "## All methods", "",
          "best x, current x: median (IQR) over starts after the budget; shots to 0.98 / 0.995 x*: median over "
          "starts (never-reached count as infinite) and the fraction of starts that reach it; steps > 10%: "
          "fraction of one-step changes over 10% of the range on at least one knob; ramp: fraction of shots "
          "spent ramping to a safe variant's far target; wall: seconds per unit, compilation included (the "
          "first start set compiles, the second reuses it). x* is accurate to about 1e-4 (float32), so a "
          "best / x* of 1.000 can hide a best x a hair above x*.", ""]
    for s in sets:
        for b in budgets:
            L += [f"### {START_SET_LABELS.get(s, s)} ({s}), {b} shots", "",
                  "| method | variant | best x | best / x* | current x | to 0.98 x* | to 0.995 x* | steps > 10% | "
                  "ramp | wall (s) |", "|---|---|---|---|---|---|---|---|---|---|"]
            for r in _find(rows, start_set=s, budget=b) + _find(rl_rows, start_set=s, budget=b):
                L.append(f"| {r['label']} | {r['variant']} | {_q(r['best_x'][str(b)])} | "
                         f"{_q(r['best_over_x_star'])} | {_q(r['current_x'][str(b)])} | "
                         f"{_shots(r['shots_to']['0.98'])} | {_shots(r['shots_to']['0.995'])} | "
                         f"{_pct(r['steps']['over_10pct']['any'])} | {_pct(r.get('ramp_fraction'))} | "
                         f"{r.get('wall_s', float('nan')):.0f} |")
            L.append("")
    L += ["## Figures", ""]
    L += [f"![{os.path.basename(f)}]({f})" for f in figures]
    L += ["", f"Step histograms: start set rho0, {summary['figure_budget']}-shot runs, all starts pooled; bars "
          "beyond +-10% in red (Figure 1: % of the knob's previous value in ps^n, clipped to +-200%; Figure 2: % "
          "of its range).", "",
          f"Wall time {summary['wall_s']:.0f} s for this invocation (units already stored are not rerun); "
          f"jax {summary['jax']}, {'float64' if summary['x64'] else 'float32'}.", ""]
    return "\n".join(L)


# ----------------------------------------------------------------------------- figures


def _hist_axes(ax, edges, counts, title, xlabel):
    import numpy as np

    edges, counts = np.asarray(edges), np.asarray(counts, float)
    total = max(counts.sum(), 1.0)
    centres = 0.5 * (edges[1:] + edges[:-1])
    red = np.abs(centres) > 10.0
    width = np.diff(edges)
    ax.bar(centres[~red], 100 * counts[~red] / total, width[~red], color="tab:blue", label="|step| <= 10%")
    ax.bar(centres[red], 100 * counts[red] / total, width[red], color="tab:red", label="|step| > 10%")
    ax.set(title=title, xlabel=xlabel, ylabel="steps (%)")
    ax.axvline(-10, color="k", lw=0.6, ls=":")
    ax.axvline(10, color="k", lw=0.6, ls=":")


def step_figure(hist, title):
    plt = figures.pyplot()
    from temporl_jax.baselines.metrics import KNOBS

    names = {"gdd": "GDD", "tod": "TOD", "fod": "FOD"}
    fig, axes = plt.subplots(2, 3, figsize=(11, 5.6))
    for j, k in enumerate(KNOBS):
        _hist_axes(axes[0, j], hist["prev_edges"], hist["prev"][k], f"{names[k]}: Fig. 1 style",
                   "change (% of previous value)")
        _hist_axes(axes[1, j], hist["range_edges"], hist["range"][k], f"{names[k]}: Fig. 2 style",
                   "change (% of knob range)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(title)
    return fig


def curves_figure(results, policy_results, x_star, start_set, budget):
    import numpy as np

    plt = figures.pyplot()
    from temporl_jax.baselines import LABELS, METHODS

    colors = dict(zip(METHODS, ("tab:red", "tab:blue", "tab:orange", "tab:gray", "tab:green", "tab:purple")))
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True, sharey="row")
    for col, variant in enumerate(VARIANTS):
        for row, kind in enumerate(("best", "current")):
            ax = axes[row, col]
            for d in results:
                sp = d["spec"]
                if sp["start_set"] != start_set or sp["variant"] != variant or sp["budget"] != budget:
                    continue
                c = d["curve"]
                k = np.asarray(c["k"])
                q = c[kind]
                med = np.asarray(q["median"], float)
                ax.plot(k, med, color=colors.get(sp["method"]), label=LABELS.get(sp["method"], sp["method"]))
                ax.fill_between(k, np.asarray(q["q25"], float), np.asarray(q["q75"], float),
                                color=colors.get(sp["method"]), alpha=0.15, lw=0)
            for i, d in enumerate(policy_results):
                if d["spec"]["start_set"] != start_set:
                    continue
                r = d["budgets"].get(str(budget)) or d["budgets"][max(d["budgets"], key=int)]
                c = r["curve"]
                ax.plot(np.asarray(c["k"]), np.asarray(c[kind]["median"], float), ls="--", color="k",
                        alpha=0.5 + 0.5 * (i % 2), label=d["label"])
            ax.axhline(x_star, color="k", lw=0.8, label="x*")
            ax.axhline(0.98 * x_star, color="k", lw=0.6, ls=":", label="0.98 x*")
            ax.set_xscale("log")
            ax.set(title=f"{variant}: {kind} x", xlabel="shots", ylabel=f"{kind} x (median, IQR band)")
    axes[0, 0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"x against shots, {START_SET_LABELS.get(start_set, start_set)}, budget {budget}")
    return fig


def make_figures(out, results, policy_results, x_star, figure_budget) -> list[str]:
    """Write the figures; returns their paths relative to ``out``."""
    made = []

    def save(name, fn, *a):
        figures.save(fn(*a), os.path.join(out, "figures", name), dpi=80, tight=False, layout=True)
        made.append(os.path.join("figures", name))

    for d in results:
        sp = d["spec"]
        if sp["start_set"] == "rho0" and sp["budget"] == figure_budget:
            o = d["steps"]["over_10pct"]
            title = (f"{d['label']}, {sp['variant']}: one-step changes, {sp['budget']} shots from rho_0 "
                     f"({100 * o['any']:.0f}% of steps over 10% of range on a knob)")
            save(f"steps_{sp['method']}_{sp['variant']}.png", step_figure, d["histograms"], title)
    for d in policy_results:
        if d["spec"]["start_set"] == "rho0":
            b = str(figure_budget) if str(figure_budget) in d["budgets"] else min(d["budgets"], key=int)
            r = d["budgets"][b]
            name = _policy_label(d["spec"]["policy"])
            save(f"steps_rl_{name}.png", step_figure, r["histograms"],
                 f"{d['label']}: one-step changes, {b} steps from rho_0")
    sets = sorted({d["spec"]["start_set"] for d in results}, key=START_SETS.index)
    budget = max((d["spec"]["budget"] for d in results), default=None)
    for s in sets:
        save(f"x_vs_shots_{s}.png", curves_figure, results, policy_results, x_star, s, budget)
    return made


if __name__ == "__main__":
    main()
