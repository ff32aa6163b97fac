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
are one jitted program (``lax.map`` over seeds, ``vmap`` over cells and
episodes); every policy and cell sees the same episode starts (the same keys).

Per (policy, cell): each seed's mean over its episodes of the terminal x_T
(and FWHM_T); ``x_T_median`` and ``x_T_iqr`` are the median and the
interquartile range (75th - 25th percentile, numpy's linear interpolation)
over seeds of those means; ``x_star`` is the model's optimum x*(xi) of the
cell (``temporl_jax.optimum.find_optimum``; the committed
``results/optimum/summary.json`` where it covers the grid and the policies use
the embedded spectrum, else computed and kept in ``<out>/optimum.json``).

Output (``--out``, default results/robust; every file written atomically)::

    summary.json            one row per (policy, cell): policy, train_xi, obs, algo, b_integral,
                            compressor_gdd_ps2, x_T_median, x_T_iqr, fwhm_T_median, x_star, seeds, steps
                            (and x_T_over_x_star, x_T_seeds, fwhm_T_iqr, env_id, group, gamma)
    optimum.json            x*(xi) on the grid (the optimum_table format)
    policies/<label>.json   each policy's evaluation, kept: a later call with other policies
                            reports these too (their checkpoints may be gone; --fresh: not)
    report.md               the gap to x*(xi) per cell and policy, the goal checked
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

from experiments.engine import folder
from experiments.engine.folder import Policy, discover
from experiments.engine.overrides import positive_int
from experiments.engine.presets import OBS_SUFFIX
from experiments.engine.summary import median_iqr
from experiments.reports import figures
from experiments.studies.optimum_table import B_GRID, COMPRESSOR_GDD_GRID
from temporl_jax.files import inside

__all__ = ["Policy", "discover", "train_xi_of", "obs_of", "cell_params", "evaluate_grid", "evaluate_policy",
           "optimum_on_grid", "summary_rows", "store_result", "stored_results", "write_results", "main"]

EPISODES = 25
GOAL = 0.98  # best randomised-trained policy: x_T >= 0.98 x*(xi) in every cell (median over seeds)
DEFAULT_OPTIMUM = os.path.join("results", "optimum", "summary.json")
OBS_LABELS = {"knobs": "knobs (the paper's observation)", "measured": "knobs + measured FWHM and peak intensity",
              "frog": "SHG-FROG trace (conv encoder)"}


def train_xi_of(env_kwargs: dict | None) -> str:
    """"randomised" when the env the policy trained on draws any laser
    parameter from a range (a ``*_range*`` keyword with low < high), else "nominal"."""
    for k, v in (env_kwargs or {}).items():
        if "_range" in k and v is not None:
            lo, hi = (float(x) for x in v)
            if lo < hi:
                return "randomised"
    return "nominal"


def obs_of(env_id: str) -> str:
    """The observation variant of an env id (presets.OBS_SUFFIX)."""
    for obs, suffix in sorted(OBS_SUFFIX.items(), key=lambda kv: -len(kv[1])):
        if suffix and env_id.endswith(suffix):
            return obs
    return "knobs"


# ----------------------------------------------------------------------------- evaluation


def cell_params(params, b_grid, gdd_grid):
    """The env params of every cell, (len(B) * len(GDD)) cells B-major, as
    (params with a leading cell axis on the leaves that differ, vmap in_axes)."""
    import jax
    import jax.numpy as jnp

    from temporl_jax.envs import make_params

    cells = [make_params(params, b_integral=float(b), compressor_gdd_ps2=float(g)) for b in b_grid for g in gdd_grid]
    leaves = [jax.tree.leaves(c) for c in cells]
    treedef = jax.tree.structure(cells[0])
    stacked, axes = [], []
    for i, first in enumerate(leaves[0]):
        column = [np.asarray(lv[i]) for lv in leaves]
        if all(c.shape == column[0].shape and np.array_equal(c, column[0]) for c in column[1:]):
            stacked.append(first)  # the same in every cell (the pulse model, ...): not batched
            axes.append(None)
        else:
            stacked.append(jnp.stack([jnp.asarray(c) for c in column]))
            axes.append(0)
    return jax.tree.unflatten(treedef, stacked), jax.tree.unflatten(treedef, axes)


EVAL_METRICS = ("x_T", "fwhm_T", "return", "terminated")


def evaluate_grid(env, act, states, cells, cell_axes, key, episodes: int = EPISODES):
    """Means over ``episodes`` deterministic episodes of ``act(state, obs)``
    for every seed (leading axis of ``states``) and cell: {metric: (seeds,
    cells)}. One jit: ``lax.map`` over seeds, ``vmap`` over cells (and, in
    ``agents.common.evaluate``, episodes). The same ``key`` for every seed
    and cell: the same episode starts everywhere."""
    import jax

    from temporl_jax.agents import common

    def one_cell(state, params):
        m = common.evaluate(env, params, lambda obs: act(state, obs), key, episodes)
        return {k: m[k] for k in EVAL_METRICS if k in m}

    @jax.jit
    def run(states, cells):
        return jax.lax.map(lambda s: jax.vmap(one_cell, in_axes=(None, cell_axes))(s, cells), states)

    return {k: np.asarray(v) for k, v in jax.device_get(run(states, cells)).items()}


def evaluate_policy(policy: Policy, b_grid, gdd_grid, *, episodes: int = EPISODES, seed: int = 0) -> dict:
    """Load ``policy`` and evaluate it over the grid: its description and the
    {metric: (seeds, cells)} arrays."""
    import jax

    from temporl_jax.agents import runner

    loaded = runner.load_run(policy.ckpt)
    states = loaded.states
    meta = loaded.meta
    idx = policy.rows if policy.rows is not None else list(range(int(meta["num_seeds"])))
    states = jax.tree.map(lambda x: x[np.asarray(idx)], states)
    seed_list = policy.seeds or [(meta.get("seeds") or list(range(int(meta["num_seeds"]))))[i] for i in idx]
    cells, axes = cell_params(loaded.env_params, b_grid, gdd_grid)
    t0 = time.perf_counter()
    metrics = evaluate_grid(loaded.env, loaded.trainer.act, states, cells, axes, jax.random.key(seed), episodes)
    train_wall, curves = folder.training_of(policy.ckpt, policy.gamma, seed_list)
    return {
        "policy": policy.label, "group": policy.group, "gamma": policy.gamma, "ckpt": policy.ckpt,
        "algo": meta["algo"], "env_id": meta["env_id"], "env_kwargs": meta.get("env_kwargs"),
        "obs": obs_of(meta["env_id"]), "train_xi": train_xi_of(meta.get("env_kwargs")),
        "seed_list": seed_list, "steps": int(meta.get("env_steps", 0)),
        "complete": int(meta.get("chunk", 0)) == int(meta.get("num_chunks", -1)),
        "spectrum": {k: (meta.get("env_kwargs") or {}).get(k) for k in ("spectrum_path", "gain_path", "parity")},
        "metrics": metrics, "wall_s": time.perf_counter() - t0, "train_wall_s": train_wall, "training": curves,
    }


def store_result(out: str, result: dict, grid: dict):
    """Keep one policy's evaluation in ``out/policies/<label>.json``: its
    checkpoint (git keeps none) may be gone when a later call reports it."""
    from temporl_jax.files import write_json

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


def _optimum_summary(model, b_grid, gdd_grid, spectrum: str, search: dict) -> dict:
    """x*(xi) on the grid in experiments.optimum_table's format."""
    import jax

    from temporl_jax.optimum import find_optimum, laser_grid

    lasers = laser_grid(b_grid, gdd_grid)
    t0 = time.perf_counter()
    opt = jax.device_get(find_optimum(model, lasers, **search))
    rows = []
    for i, b in enumerate(b_grid):
        for j, g in enumerate(gdd_grid):
            rows.append({
                "b_integral": float(b), "compressor_gdd_ps2": float(g),
                "compressor_tod_ps3": float(lasers.compressor_tod_ps3[i, j]),
                "compressor_fod_ps4": float(lasers.compressor_fod_ps4[i, j]),
                "x_star": float(opt.x_star[i, j]), "state": [float(v) for v in opt.state[i, j]],
                "knobs_ps": [float(v) for v in opt.knobs_ps[i, j]], "fwhm_ps": float(opt.fwhm_ps[i, j]),
                "l1": float(opt.l1[i, j]), "l1_min": float(opt.l1_min[i, j]),
            })
    return {"spectrum": spectrum, "b_grid": [float(b) for b in b_grid],
            "compressor_gdd_grid_ps2": [float(g) for g in gdd_grid], "wall_s": time.perf_counter() - t0,
            "jax": jax.__version__, "x64": bool(jax.config.jax_enable_x64), "search": search, "rows": rows}


def _covers(summary: dict, b_grid, gdd_grid) -> bool:
    from experiments.studies.optimum_table import lookup

    return all(lookup(summary, float(b), float(g)) is not None for b in b_grid for g in gdd_grid)


def optimum_on_grid(b_grid, gdd_grid, *, spectrum=None, committed: str | None = DEFAULT_OPTIMUM,
                    cache: str | None = None, search: dict | None = None, log=print) -> dict:
    """x*(xi) of every cell: the ``committed`` table where the spectrum is the
    embedded one (``spectrum`` None) and it covers the grid, else the
    ``cache`` file where it matches, else computed (and written to ``cache``)."""
    from temporl_jax.files import read_json, write_json

    search = dict(search or {})
    spectrum = {k: v for k, v in (spectrum or {}).items() if v is not None and k != "parity"} or None
    name = "embedded default" if spectrum is None else os.path.basename(spectrum["spectrum_path"])
    if spectrum is None and not search and committed and os.path.exists(committed):
        summary = read_json(committed)
        if _covers(summary, b_grid, gdd_grid):
            return dict(summary, source=committed)
    if cache and os.path.exists(cache):
        summary = read_json(cache)
        if summary.get("spectrum") == name and summary.get("search", {}) == search and _covers(summary, b_grid, gdd_grid):
            return summary
    import temporl_jax

    log(f"[robust] computing x*(xi) on {len(b_grid)} x {len(gdd_grid)} cells ({name} spectrum)")
    _, params = temporl_jax.make("TempoRL-MDP2", **(spectrum or {}))
    summary = _optimum_summary(params.model, b_grid, gdd_grid, name, search)
    if cache:
        write_json(cache, summary)
    return summary


# ----------------------------------------------------------------------------- rows


def summary_rows(result: dict, b_grid, gdd_grid, optimum: dict) -> list[dict]:
    """One summary.json row per cell of one evaluated policy."""
    from experiments.studies.optimum_table import lookup

    rows = []
    m = result["metrics"]
    for c, (b, g) in enumerate((b, g) for b in b_grid for g in gdd_grid):
        x_star = lookup(optimum, float(b), float(g))["x_star"]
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


# ----------------------------------------------------------------------------- figures and report


def ratio_grid(rows: list[dict], policy: str, b_grid, gdd_grid) -> np.ndarray:
    """x_T_median / x* of ``policy`` as a (len(B), len(GDD)) array (NaN where missing)."""
    out = np.full((len(b_grid), len(gdd_grid)), np.nan)
    for r in rows:
        if r["policy"] != policy or r["x_T_over_x_star"] is None:
            continue
        i = int(np.argmin(np.abs(np.asarray(b_grid, float) - r["b_integral"])))
        j = int(np.argmin(np.abs(np.asarray(gdd_grid, float) - r["compressor_gdd_ps2"])))
        out[i, j] = r["x_T_over_x_star"]
    return out


def _policy_order(rows: list[dict]) -> list[dict]:
    """One description per policy: nominal-trained first, then randomised, by label."""
    seen = {}
    for r in rows:
        seen.setdefault(r["policy"], r)
    return sorted(seen.values(), key=lambda r: (list(OBS_SUFFIX).index(r["obs"]) if r["obs"] in OBS_SUFFIX else 9,
                                                r["train_xi"] != "nominal", r["policy"]))


def heatmap_figure(rows: list[dict], obs: str, b_grid, gdd_grid, plt=None):
    """x_T / x*(xi) of every policy observing ``obs``, side by side, one shared colour scale."""
    plt = plt or figures.pyplot()
    pols = [p for p in _policy_order(rows) if p["obs"] == obs]
    grids = [ratio_grid(rows, p["policy"], b_grid, gdd_grid) for p in pols]
    lo = float(np.nanmin([np.nanmin(g) for g in grids])) if grids else 0.0
    vmin = min(0.9, np.floor(lo * 20) / 20) if np.isfinite(lo) else 0.0
    fig, axes = plt.subplots(1, len(pols), figsize=(4.2 * len(pols) + 1.2, 3.8), squeeze=False,
                             constrained_layout=True)
    im = None
    for ax, p, grid in zip(axes[0], pols, grids):
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", vmin=vmin, vmax=1.0)
        for (i, j), v in np.ndenumerate(grid):
            if np.isfinite(v):
                ax.text(j, i, f"{v:.3f}", ha="center", va="center", fontsize=7,
                        color="k" if v > vmin + 0.6 * (1 - vmin) else "w",
                        fontweight="bold" if v >= GOAL else "normal")
        ax.set(xticks=range(len(gdd_grid)), xticklabels=[f"{g:g}" for g in gdd_grid], yticks=range(len(b_grid)),
               yticklabels=[f"{b:g}" for b in b_grid], xlabel="compressor GDD (ps$^2$)",
               ylabel="B-integral (rad)")
        ax.set_title(f"{p['policy']}\ntrained {p['train_xi']}, {p['seeds']} seeds x {p['steps']:,} steps",
                     fontsize=9)
        ax.grid(False)
    if im is not None:
        fig.colorbar(im, ax=axes[0].tolist(), label="x$_T$ / x*($\\xi$)  (median over seeds)")
    fig.suptitle(f"Observation: {OBS_LABELS.get(obs, obs)}; bold: >= {GOAL:g} x*", fontsize=10)
    return fig


def x_star_figure(optimum: dict, plt=None):
    """x*(xi) over the grid and the GDD knob at x* (experiments.optimum_table's figure)."""
    from experiments.studies.optimum_table import x_star_figure as table_figure

    return table_figure(optimum, plt or figures.pyplot())


def training_figure(results: list[dict], plt=None):
    """x_T of the periodic evaluations during training (median and IQR over
    seeds) per policy: on each policy's own training laser, so a randomised
    policy's curve is its mean over the distribution, not a grid cell."""
    plt = plt or figures.pyplot()
    with_curves = [r for r in results if r.get("training")]
    fig, ax = plt.subplots(figsize=(7.5, 4.2), constrained_layout=True)
    for r in sorted(with_curves, key=lambda r: r["policy"]):
        t = r["training"]
        steps, x = np.asarray(t["env_steps"]), np.asarray(t["x_T"])
        q25, med, q75 = np.percentile(x, [25, 50, 75], axis=0)
        line, = ax.plot(steps, med, label=f"{r['policy']} ({r['obs']}, {r['train_xi']})", lw=1.5)
        ax.fill_between(steps, q25, q75, color=line.get_color(), alpha=0.2, lw=0)
    ax.set(xlabel="environment steps", ylabel="x$_T$ of the evaluation episodes (median, IQR over seeds)",
           title="Training curves, each on its own training laser (nominal, or xi drawn per episode)")
    ax.legend(fontsize=8, loc="lower right")
    return fig


def _fmt(v, digits=3):
    return "-" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def policy_table(rows: list[dict], b_grid, gdd_grid) -> tuple[str, list[dict]]:
    """The comparison table (one line per policy) and its numbers."""
    nominal = (2.0, -267.422)
    stats = []
    for p in _policy_order(rows):
        grid = ratio_grid(rows, p["policy"], b_grid, gdd_grid)
        finite = grid[np.isfinite(grid)]
        nom = [r["x_T_over_x_star"] for r in rows if r["policy"] == p["policy"]
               and abs(r["b_integral"] - nominal[0]) < 1e-9 and abs(r["compressor_gdd_ps2"] - nominal[1]) < 1e-6]
        off = [r["x_T_over_x_star"] for r in rows if r["policy"] == p["policy"] and r["x_T_over_x_star"] is not None
               and not (abs(r["b_integral"] - nominal[0]) < 1e-9 and abs(r["compressor_gdd_ps2"] - nominal[1]) < 1e-6)]
        i, j = np.unravel_index(np.nanargmin(grid), grid.shape) if finite.size else (0, 0)
        stats.append({"policy": p["policy"], "obs": p["obs"], "train_xi": p["train_xi"], "algo": p["algo"],
                      "seeds": p["seeds"], "steps": p["steps"], "complete": p["complete"],
                      "nominal": nom[0] if nom else None, "off_nominal_mean": float(np.mean(off)) if off else None,
                      "mean": float(finite.mean()) if finite.size else None,
                      "min": float(finite.min()) if finite.size else None,
                      "min_cell": (b_grid[i], gdd_grid[j]) if finite.size else None,
                      "cells_met": int(np.sum(finite >= GOAL)), "cells": int(grid.size)})
    lines = ["| policy | obs | trained | seeds x steps | x_T/x* at nominal (B 2, GDD -267.422) | mean off-nominal "
             "| mean | min (cell) | cells >= 0.98 x* |", "|---|---|---|---|---|---|---|---|---|"]
    for s in stats:
        cell = "" if s["min_cell"] is None else f" (B {s['min_cell'][0]:g}, GDD {s['min_cell'][1]:g})"
        budget = f"{s['seeds']} x {s['steps']:,}" + ("" if s["complete"] else " (unfinished)")
        lines.append(f"| {s['policy']} | {s['obs']} | {s['train_xi']} | {budget} | {_fmt(s['nominal'])} | "
                     f"{_fmt(s['off_nominal_mean'])} | {_fmt(s['mean'])} | {_fmt(s['min'])}{cell} | "
                     f"{s['cells_met']} / {s['cells']} |")
    return "\n".join(lines), stats


def grid_table(rows: list[dict], policy: str, b_grid, gdd_grid) -> str:
    by = {(r["b_integral"], r["compressor_gdd_ps2"]): r for r in rows if r["policy"] == policy}
    head = "| B (rad) \\ compressor GDD (ps^2) | " + " | ".join(f"{g:g}" for g in gdd_grid) + " |"
    lines = [head, "|---" * (len(gdd_grid) + 1) + "|"]
    for b in b_grid:
        cells = []
        for g in gdd_grid:
            r = by.get((float(b), float(g)))
            if r is None or r["x_T_median"] is None:
                cells.append("-")
                continue
            ratio = r["x_T_over_x_star"]
            s = f"{ratio:.3f} ({r['x_T_median']:.3f} ± {r['x_T_iqr']:.2g})"
            cells.append(f"**{s}**" if ratio >= GOAL else s)
        lines.append(f"| {b:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def goal_verdict(stats: list[dict]) -> str:
    rand = [s for s in stats if s["train_xi"] == "randomised" and s["min"] is not None]
    if not rand:
        return "No randomised-trained policy was evaluated: the goal cannot be checked."
    best = max(rand, key=lambda s: (s["min"], s["mean"]))
    met = best["cells_met"] == best["cells"]
    cell = best["min_cell"]
    verdict = "**met**" if met else "**not met**"
    text = (f"Goal (the best randomised-trained policy reaches x_T >= {GOAL:g} x*(xi) in every cell, median over "
            f"seeds): {verdict}. Best randomised-trained policy by its worst cell: `{best['policy']}` "
            f"({best['obs']} observation, {best['seeds']} seeds x {best['steps']:,} steps): worst cell "
            f"x_T / x* = {best['min']:.3f} at B = {cell[0]:g} rad, GDD = {cell[1]:g} ps^2; "
            f"{best['cells_met']} of {best['cells']} cells at or above {GOAL:g}; mean over cells {best['mean']:.3f}.")
    if not all(s["complete"] for s in rand):
        text += " Some randomised-trained policies are from unfinished runs."
    return text


def nominal_gap_text(stats: list[dict]) -> list[str]:
    out = []
    for obs in OBS_SUFFIX:
        nom = [s for s in stats if s["obs"] == obs and s["train_xi"] == "nominal" and s["off_nominal_mean"] is not None]
        rnd = [s for s in stats if s["obs"] == obs and s["train_xi"] == "randomised" and s["off_nominal_mean"] is not None]
        if not nom:
            continue
        n = nom[0]
        line = (f"- {obs}: nominal-trained `{n['policy']}` reaches {_fmt(n['nominal'])} x* at the nominal laser and "
                f"{_fmt(n['off_nominal_mean'])} x* on average off-nominal (worst {_fmt(n['min'])})")
        if rnd:
            r = max(rnd, key=lambda s: s["off_nominal_mean"])
            line += (f"; randomised-trained `{r['policy']}`: {_fmt(r['nominal'])} at nominal, "
                     f"{_fmt(r['off_nominal_mean'])} off-nominal (worst {_fmt(r['min'])})")
        out.append(line + ".")
    return out


def report_md(rows, results, optimum, b_grid, gdd_grid, episodes, figures, command) -> str:
    table, stats = policy_table(rows, b_grid, gdd_grid)
    above = [r for r in rows if r["x_T_over_x_star"] is not None and r["x_T_over_x_star"] > 1.0]
    L = ["# Robust control over the laser grid (issue #13)", "",
         "Regenerate: `bash experiments/tools/robust_grid.sh` (trains and evaluates each variant not yet kept in "
         "`policies/`, resumable; `VARIANTS=...` picks some). The evaluations as they ran: "
         f"`{command}`", "",
         f"Each policy runs {episodes} deterministic episodes from rho_0 in every cell of B in "
         f"{{{', '.join(f'{b:g}' for b in b_grid)}}} rad x compressor GDD in "
         f"{{{', '.join(f'{g:g}' for g in gdd_grid)}}} ps^2 (compressor TOD and FOD nominal), the laser fixed to "
         "the cell whatever the policy trained on; every policy and cell sees the same episode starts. "
         "For each seed, the mean over its episodes of the terminal x_T; the tables give the median over seeds "
         "of those means divided by the cell's optimum x*(xi) (in brackets: the median x_T and its IQR over "
         f"seeds, 75th - 25th percentile). x*(xi): {optimum.get('source', 'computed')} "
         f"({optimum['spectrum']} spectrum).", "",
         "## The goal", "", goal_verdict(stats), "",
         "## Every policy", "", table, ""]
    gap = nominal_gap_text(stats)
    if gap:
        L += ["## What the nominal-trained policies lose off-nominal", "", *gap, ""]
    L += ["## x_T / x*(xi) per cell", "",
          "Bold: at or above 0.98 x*.", ""]
    for s in stats:
        L += [f"### {s['policy']} ({s['obs']}, trained {s['train_xi']}, {s['seeds']} seeds x {s['steps']:,} steps)",
              "", grid_table(rows, s["policy"], b_grid, gdd_grid), ""]
    L += ["## x*(xi)", "", "| B (rad) \\ compressor GDD (ps^2) | " + " | ".join(f"{g:g}" for g in gdd_grid) + " |",
          "|---" * (len(gdd_grid) + 1) + "|"]
    from experiments.studies.optimum_table import lookup

    for b in b_grid:
        L.append(f"| {b:g} | " + " | ".join(f"{lookup(optimum, b, g)['x_star']:.4f}" for g in gdd_grid) + " |")
    L.append("")
    if above:
        L += [f"{len(above)} cells have x_T above x* (by at most "
              f"{max(r['x_T_over_x_star'] for r in above) - 1:.2%}): x* is a numerical search's best, "
              "not a proof.", ""]
    if figures:
        L += ["## Figures", "", *[f"- `{os.path.relpath(p, os.path.dirname(figures[0]) + '/..')}`" for p in figures],
              ""]
    L += ["## Runs", "", "Wall times on the machine that ran them (training: the sweep group's, summed over resumes).",
          "Training x_T: the sweep's last periodic evaluation, on the policy's own training laser (median over "
          "seeds; in brackets the median of the 5 evaluations before the last 5, to show whether it still rose).",
          "", "| policy | checkpoint | env | training x_T at the end | training wall (s) | evaluation wall (s) |",
          "|---|---|---|---|---|---|"]
    for r in results:
        train, curves = r.get("train_wall_s"), r.get("training")
        end = "-"
        if curves:
            x = np.median(np.asarray(curves["x_T"]), axis=0)
            end = f"{x[-1]:.3f}" + (f" ({np.median(x[-10:-5]):.3f})" if len(x) >= 10 else "")
        L.append(f"| {r['policy']} | `{r['ckpt']}` | {r['env_id']} {r['env_kwargs'] or {}} | {end} | "
                 f"{'-' if train is None else f'{train:,.0f}'} | {r['wall_s']:.1f} |")
    L.append("")
    return "\n".join(L)


def write_results(out: str, results: list[dict], optimum: dict, b_grid, gdd_grid, *, episodes: int,
                  command: str, figures: bool = True) -> list[dict]:
    """summary.json, optimum.json, report.md and (``figures``) the heat maps in ``out``; returns the rows."""
    from temporl_jax.files import write_atomic, write_json

    rows = [row for r in results for row in summary_rows(r, b_grid, gdd_grid, optimum)]
    write_json(os.path.join(out, "summary.json"), rows)
    write_json(os.path.join(out, "optimum.json"), optimum)
    paths = []
    if figures and rows:
        plt = figures.pyplot()

        def save(fig, name):
            paths.append(figures.save(fig, os.path.join(out, "figures", name)))

        for obs in OBS_SUFFIX:
            if any(r["obs"] == obs for r in rows):
                save(heatmap_figure(rows, obs, b_grid, gdd_grid, plt), f"heatmap_{obs}.png")
        if any(r.get("training") for r in results):
            save(training_figure(results, plt), "training.png")
        save(x_star_figure(optimum, plt), "x_star.png")
    write_atomic(os.path.join(out, "report.md"),
                 report_md(rows, results, optimum, b_grid, gdd_grid, episodes, paths, command))
    return rows


# ----------------------------------------------------------------------------- command line


def build_parser():
    p = argparse.ArgumentParser(prog="python -m experiments.robust", description=__doc__.split("\n\n")[0],
                                epilog=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policies", nargs="+", metavar="DIR", default=["runs/robust"],
                   help="sweep folders (groups/*/ckpt), group folders or checkpoint folders (default runs/robust)")
    p.add_argument("--out", metavar="DIR", default=os.path.join("results", "robust"),
                   help="output folder (default results/robust)")
    p.add_argument("--episodes", type=positive_int, default=EPISODES, help=f"episodes per seed and cell (default {EPISODES})")
    p.add_argument("--b", nargs="+", type=float, metavar="RAD", default=list(B_GRID), help="B-integral grid (rad)")
    p.add_argument("--gdd", nargs="+", type=float, metavar="PS2", default=list(COMPRESSOR_GDD_GRID),
                   help="compressor GDD grid (ps^2)")
    p.add_argument("--optimum", metavar="FILE", default=DEFAULT_OPTIMUM,
                   help=f"x*(xi) table to use where it covers the grid (default {DEFAULT_OPTIMUM}; 'none': compute)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the episode starts (default 0)")
    p.add_argument("--fresh", action="store_true",
                   help="report only the policies given, not the earlier evaluations kept in OUT/policies")
    p.add_argument("--no-figures", action="store_true", help="skip the heat maps")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    import temporl_jax

    temporl_jax.configure_cpu()
    from tqdm import tqdm

    log = (lambda msg: None) if args.no_progress else (lambda msg: print(msg, file=sys.stderr, flush=True))
    try:
        policies = discover(args.policies)
    except (FileNotFoundError, ValueError) as e:
        parser.error(str(e))
    b_grid, gdd_grid = [float(b) for b in args.b], [float(g) for g in args.gdd]
    command = "python -m experiments.robust --policies " + " ".join(args.policies) + f" --out {args.out}"
    grid = {"b_integral": b_grid, "compressor_gdd_ps2": gdd_grid, "episodes": args.episodes, "seed": args.seed}
    given = {pol.label for pol in policies}
    kept = [] if args.fresh else [r for r in stored_results(args.out, grid) if r["policy"] not in given]
    if kept:
        log(f"[robust] kept the earlier evaluations of {', '.join(r['policy'] for r in kept)} "
            f"({os.path.join(args.out, 'policies')}; --fresh drops them)")
    results = []
    bar = tqdm(policies, unit="policy", desc="robust", disable=args.no_progress, dynamic_ncols=True)
    for pol in bar:
        bar.set_postfix_str(pol.label)
        results.append(dict(evaluate_policy(pol, b_grid, gdd_grid, episodes=args.episodes, seed=args.seed),
                            command=command))
        store_result(args.out, results[-1], grid)
    bar.close()
    results = kept + results
    spectra = {tuple(sorted((k, v) for k, v in r["spectrum"].items() if v is not None and k != "parity"))
               for r in results}
    if len(spectra) > 1:
        parser.error(f"the policies use different spectra {sorted(spectra)}: evaluate them separately")
    spectrum = dict(next(iter(spectra))) if spectra else None
    optimum = optimum_on_grid(b_grid, gdd_grid, spectrum=spectrum,
                              committed=None if args.optimum.lower() == "none" else args.optimum,
                              cache=os.path.join(args.out, "optimum.json"), log=log)
    command = "`; `".join(dict.fromkeys(r.get("command", "?") for r in results))  # kept ones: their own calls
    rows = write_results(args.out, results, optimum, b_grid, gdd_grid, episodes=args.episodes, command=command,
                         figures=not args.no_figures)
    _, stats = policy_table(rows, b_grid, gdd_grid)
    print(f"[robust] {len(rows)} rows ({len(results)} policies x {len(b_grid) * len(gdd_grid)} cells) in "
          f"{os.path.join(args.out, 'summary.json')}")
    for s in stats:
        print(f"  {s['policy']}: x_T/x* nominal {_fmt(s['nominal'])}, mean {_fmt(s['mean'])}, "
              f"min {_fmt(s['min'])}, {s['cells_met']}/{s['cells']} cells >= {GOAL:g}")
    print(goal_verdict(stats).replace("**", ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
