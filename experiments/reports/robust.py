"""The robust-control study's report and figures (``experiments.studies.robust``).

From the study's summary rows (one per policy and laser cell, with
``x_T_over_x_star``), its evaluations (training curves, wall times) and its
x*(xi) table: ``report_md`` (the goal checked, one line per policy, what the
nominal-trained policies lose off-nominal, x_T / x* per cell, x*(xi), the
runs), ``write_figures`` (``figures/heatmap_<obs>.png``, ``training.png``,
``x_star.png``) and the console lines of ``main``.
"""

from __future__ import annotations

import os

import numpy as np

from experiments.reports import figures, intervals
from temporl_jax import OBSERVATION_SUFFIX as OBS_SUFFIX
from temporl_jax.physics import constants as K
from temporl_jax.physics.optimum import LASER_FIELDS, table_row

GOAL = 0.98  # best randomised-trained policy: x_T >= 0.98 x*(xi) in every cell (median over seeds)
NOMINAL_CELL = (2.0, -267.422)  # (B rad, compressor GDD ps^2) of the nominal laser
OBS_LABELS = {"knobs": "knobs (the paper's observation)", "measured": "knobs + measured FWHM and peak intensity",
              "frog": "SHG-FROG trace (conv encoder)"}


def cell_row(optimum: dict, b_integral: float, compressor_gdd_ps2: float) -> dict | None:
    """The row of an x*(xi) table (experiments.optimum_table's format) for a
    grid cell (compressor TOD and FOD nominal); None when it has none."""
    laser = dict(zip(LASER_FIELDS, (float(b_integral), float(compressor_gdd_ps2), *K.COMPRESSOR_PS[1:])))
    return table_row(optimum, laser)


# ----------------------------------------------------------------------------- figures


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
    """Left: x*(xi) over B x compressor GDD; right: the stretcher GDD at x*
    (also experiments.optimum_table's figure)."""
    plt = plt or figures.pyplot()
    bs, gs = optimum["b_grid"], optimum["compressor_gdd_grid_ps2"]
    x = np.array([[cell_row(optimum, b, g)["x_star"] for g in gs] for b in bs])
    gdd_knob = np.array([[cell_row(optimum, b, g)["knobs_ps"][0] for g in gs] for b in bs])
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    im = axes[0].imshow(x, origin="lower", aspect="auto", cmap="viridis")
    for (i, j), v in np.ndenumerate(x):
        axes[0].text(j, i, f"{v:.3f}", ha="center", va="center", color="w" if v < x.mean() else "k", fontsize=8)
    axes[0].set(xticks=range(len(gs)), xticklabels=[f"{g:g}" for g in gs], yticks=range(len(bs)),
                yticklabels=[f"{b:g}" for b in bs], xlabel="compressor GDD (ps$^2$)", ylabel="B-integral (rad)",
                title="x* = max over the cube of PI / PI$_{TL}$")
    axes[0].grid(False)
    fig.colorbar(im, ax=axes[0], label="x*")
    for i, b in enumerate(bs):
        axes[1].plot(gs, gdd_knob[i], "o-", label=f"B = {b:g} rad")
    axes[1].set(xlabel="compressor GDD (ps$^2$)", ylabel="stretcher GDD at x* (ps$^2$)",
                title="The best GDD knob follows the compressor")
    axes[1].legend(fontsize=8)
    return fig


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


def write_figures(out: str, rows: list[dict], results: list[dict], optimum: dict, b_grid, gdd_grid) -> list[str]:
    """The heat maps (one per observation evaluated), the training curves
    (where a policy has them) and x*(xi) in ``out/figures``; their paths."""
    plt = figures.pyplot()
    paths = []

    def save(fig, name):
        paths.append(figures.save(fig, os.path.join(out, "figures", name)))

    for obs in OBS_SUFFIX:
        if any(r["obs"] == obs for r in rows):
            save(heatmap_figure(rows, obs, b_grid, gdd_grid, plt), f"heatmap_{obs}.png")
    if any(r.get("training") for r in results):
        save(training_figure(results, plt), "training.png")
    save(x_star_figure(optimum, plt), "x_star.png")
    curves = {}  # per policy: a task per cell, its seeds' x_T / x*(xi) the runs
    for p in _policy_order(rows):
        cells = [np.asarray(r["x_T_seeds"], float) / r["x_star"] for r in rows
                 if r["policy"] == p["policy"] and r.get("x_T_seeds") and r.get("x_star")]
        if cells:
            curves[p["policy"]] = cells
    if curves:
        paths.append(intervals.profile_figure(os.path.join(out, "figures", "profile.png"), curves,
                                              label="x_T / x*(xi)", lower=False,
                                              title="performance profile over seeds and laser cells"))
    return paths


# ----------------------------------------------------------------------------- tables


def _fmt(v, digits=3):
    return "-" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def _is_nominal(r: dict) -> bool:
    return abs(r["b_integral"] - NOMINAL_CELL[0]) < 1e-9 and abs(r["compressor_gdd_ps2"] - NOMINAL_CELL[1]) < 1e-6


def policy_stats(rows: list[dict], b_grid, gdd_grid) -> list[dict]:
    """Per policy (``_policy_order``): x_T / x* at the nominal cell, its mean
    off-nominal and over all cells, its worst cell and the cells at GOAL."""
    stats = []
    for p in _policy_order(rows):
        grid = ratio_grid(rows, p["policy"], b_grid, gdd_grid)
        finite = grid[np.isfinite(grid)]
        mine = [r for r in rows if r["policy"] == p["policy"]]
        nom = [r["x_T_over_x_star"] for r in mine if _is_nominal(r)]
        off = [r["x_T_over_x_star"] for r in mine if r["x_T_over_x_star"] is not None and not _is_nominal(r)]
        i, j = np.unravel_index(np.nanargmin(grid), grid.shape) if finite.size else (0, 0)
        at_nominal = [np.asarray(r["x_T_seeds"], float) / r["x_star"] for r in mine
                      if _is_nominal(r) and r.get("x_T_seeds") and r.get("x_star")]
        stats.append({"policy": p["policy"], "obs": p["obs"], "train_xi": p["train_xi"], "algo": p["algo"],
                      "nominal_iqm": intervals.summary(at_nominal[0]) if at_nominal else None,
                      "seeds": p["seeds"], "steps": p["steps"], "complete": p["complete"],
                      "nominal": nom[0] if nom else None, "off_nominal_mean": float(np.mean(off)) if off else None,
                      "mean": float(finite.mean()) if finite.size else None,
                      "min": float(finite.min()) if finite.size else None,
                      "min_cell": (b_grid[i], gdd_grid[j]) if finite.size else None,
                      "cells_met": int(np.sum(finite >= GOAL)), "cells": int(grid.size)})
    return stats


def policy_table(rows: list[dict], b_grid, gdd_grid) -> tuple[str, list[dict]]:
    """The comparison table (one line per policy) and its numbers (``policy_stats``)."""
    stats = policy_stats(rows, b_grid, gdd_grid)
    lines = ["| policy | obs | trained | seeds x steps | x_T/x* at nominal (B 2, GDD -267.422) | at nominal: IQM "
             "[95 % CI] over seeds | mean off-nominal | mean | min (cell) | cells >= 0.98 x* |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for s in stats:
        cell = "" if s["min_cell"] is None else f" (B {s['min_cell'][0]:g}, GDD {s['min_cell'][1]:g})"
        budget = f"{s['seeds']} x {s['steps']:,}" + ("" if s["complete"] else " (unfinished)")
        lines.append(f"| {s['policy']} | {s['obs']} | {s['train_xi']} | {budget} | {_fmt(s['nominal'])} | {intervals.cell(s['nominal_iqm'], 3)} | "
                     f"{_fmt(s['off_nominal_mean'])} | {_fmt(s['mean'])} | {_fmt(s['min'])}{cell} | "
                     f"{s['cells_met']} / {s['cells']} |")
    return "\n".join(lines), stats


def _grid_head(gdd_grid) -> list[str]:
    return ["| B (rad) \\ compressor GDD (ps^2) | " + " | ".join(f"{g:g}" for g in gdd_grid) + " |",
            "|---" * (len(gdd_grid) + 1) + "|"]


def grid_table(rows: list[dict], policy: str, b_grid, gdd_grid) -> str:
    """x_T / x* of ``policy`` per cell (in brackets the median x_T and its IQR), bold at GOAL."""
    by = {(r["b_integral"], r["compressor_gdd_ps2"]): r for r in rows if r["policy"] == policy}
    lines = _grid_head(gdd_grid)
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
    """Whether the best randomised-trained policy (by its worst cell) reaches GOAL x* everywhere."""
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
    """Per observation: the nominal-trained policy at and off the nominal laser, beside the best randomised one."""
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


def console_lines(stats: list[dict]) -> list[str]:
    """What ``python -m experiments.robust`` prints per policy, then the goal."""
    return [f"  {s['policy']}: x_T/x* nominal {_fmt(s['nominal'])}, mean {_fmt(s['mean'])}, "
            f"min {_fmt(s['min'])}, {s['cells_met']}/{s['cells']} cells >= {GOAL:g}" for s in stats] + [
        goal_verdict(stats).replace("**", "")]


# ----------------------------------------------------------------------------- report.md


def _intro(optimum, b_grid, gdd_grid, episodes, command) -> list[str]:
    return ["# Robust control over the laser grid (issue #13)", "",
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
            f"({optimum['spectrum']} spectrum).", ""]


def _x_star_section(rows, optimum, b_grid, gdd_grid) -> list[str]:
    L = ["## x*(xi)", "", *_grid_head(gdd_grid)]
    for b in b_grid:
        L.append(f"| {b:g} | " + " | ".join(f"{cell_row(optimum, b, g)['x_star']:.4f}" for g in gdd_grid) + " |")
    L.append("")
    above = [r for r in rows if r["x_T_over_x_star"] is not None and r["x_T_over_x_star"] > 1.0]
    if above:
        L += [f"{len(above)} cells have x_T above x* (by at most "
              f"{max(r['x_T_over_x_star'] for r in above) - 1:.2%}): x* is a numerical search's best, "
              "not a proof.", ""]
    return L


def _runs_section(results) -> list[str]:
    L = ["## Runs", "", "Wall times on the machine that ran them (training: the sweep group's, summed over resumes).",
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
    return L


def report_md(rows, results, optimum, b_grid, gdd_grid, episodes, figure_paths, command) -> str:
    """report.md: the study's setting, the goal, every policy, the per-cell tables, x*(xi), figures, runs."""
    table, stats = policy_table(rows, b_grid, gdd_grid)
    L = _intro(optimum, b_grid, gdd_grid, episodes, command)
    L += ["## The goal", "", goal_verdict(stats), "", "## Every policy", "", table, ""]
    gap = nominal_gap_text(stats)
    if gap:
        L += ["## What the nominal-trained policies lose off-nominal", "", *gap, ""]
    L += ["## x_T / x*(xi) per cell", "", "Bold: at or above 0.98 x*.", ""]
    for s in stats:
        L += [f"### {s['policy']} ({s['obs']}, trained {s['train_xi']}, {s['seeds']} seeds x {s['steps']:,} steps)",
              "", grid_table(rows, s["policy"], b_grid, gdd_grid), ""]
    L += _x_star_section(rows, optimum, b_grid, gdd_grid)
    if figure_paths:
        top = os.path.dirname(figure_paths[0]) + "/.."
        L += ["## Figures", "", *[f"- `{os.path.relpath(p, top)}`" for p in figure_paths], ""]
    L += _runs_section(results)
    return "\n".join(L)
