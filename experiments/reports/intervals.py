"""IQM and 95 % stratified-bootstrap intervals beside a report's medians.

A report that aggregates seeds keeps its median (IQR) and adds, per cell, the
interquartile mean with its interval (``experiments.engine.stats``), and per
study a performance profile. The bootstrap draws come from ``SEED``, fixed:
regenerating a report from the same runs gives the same bytes.

``attach(out, rows)`` reads each sweep row's per-seed finals from its group's
done.json (the summary keeps only medians) and adds ``<m>_iqm``,
``<m>_ci_low`` and ``<m>_ci_high`` over the row's finite seeds; the other
reports call ``summary(values)`` on the per-run values they already hold.
"""

from __future__ import annotations

import math
import os

import numpy as np

from experiments.engine import folder, stats
from experiments.reports import figures

SEED = 0  # every interval of every report: one fixed stream, so a regenerated report is byte-identical
METRICS = ("fwhm_T", "x_T", "l1_T", "return")


def summary(values) -> dict | None:
    """``{"iqm", "ci_low", "ci_high", "runs"}`` of the finite ``values`` (None when none is)."""
    v = np.asarray(values, np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    return stats.iqm_ci(v, seed=SEED)


def cell(s: dict | None, digits: int = 4) -> str:
    """'IQM [low, high]' of a ``summary`` for a Markdown table."""
    if s is None:
        return "-"
    return f"{s['iqm']:.{digits}g} [{s['ci_low']:.{digits}g}, {s['ci_high']:.{digits}g}]"


def row_cell(row: dict, metric: str, digits: int = 4) -> str:
    """The cell of an ``attach``-ed sweep row's ``metric``."""
    if row.get(f"{metric}_iqm") is None:
        return "-"
    return cell({"iqm": row[f"{metric}_iqm"], "ci_low": row[f"{metric}_ci_low"],
                 "ci_high": row[f"{metric}_ci_high"]}, digits)


def seed_finals(out: str, row: dict) -> dict:
    """{metric: per-seed finals} of a summary row's gamma, finite seeds only, from its group's done.json;
    none where the group has no done.json (a summary row of a group not in this folder: no interval, the
    median still reported)."""
    path = folder.group_dir(out, row["group"])
    if not os.path.isfile(os.path.join(path, folder.DONE)):
        return {}
    done = folder.read_done(path)
    keep = [i for i, ((g, _), bad) in enumerate(zip(done["rows"], done["diverged_at"]))
            if bad is None and math.isclose(g, row["gamma"])]
    return {m: [done["final"][m][i] for i in keep] for m in METRICS if m in done["final"]}


def attach(out: str, rows: list[dict]) -> list[dict]:
    """Copies of the summary ``rows`` with each metric's IQM and interval (and the runs, ``<m>_runs``)."""
    found = []
    for r in rows:
        r = dict(r)
        for m, v in seed_finals(out, r).items():
            s = summary(v)
            r[f"{m}_runs"] = [float(x) for x in v if math.isfinite(x)]
            r[f"{m}_iqm"], r[f"{m}_ci_low"], r[f"{m}_ci_high"] = (
                (s["iqm"], s["ci_low"], s["ci_high"]) if s else (None, None, None))
        found.append(r)
    return found


def separated(a: dict, b: dict, metric: str) -> bool | None:
    """Whether two rows' IQM intervals of ``metric`` are disjoint (None: a row has none)."""
    keys = (f"{metric}_ci_low", f"{metric}_ci_high")
    if any(r.get(k) is None for r in (a, b) for k in keys):
        return None
    return a[keys[1]] < b[keys[0]] or b[keys[1]] < a[keys[0]]


def profile_figure(path: str, curves: dict, *, label: str, lower: bool, title: str) -> str:
    """A performance profile: per curve (label -> list of per-task run scores)
    the fraction of runs better than tau, with its 95 % stratified-bootstrap
    band; ``lower``: better is below tau (L1, FWHM)."""
    plt = figures.pyplot()
    pooled = np.concatenate([np.ravel(t) for tasks in curves.values() for t in tasks])
    lo, hi = float(np.min(pooled)), float(np.max(pooled))
    pad = 0.05 * (hi - lo) or 0.05 * abs(hi) or 1.0
    taus = np.linspace(lo - pad, hi + pad, 101)
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for i, (name, tasks) in enumerate(curves.items()):
        sign = -1.0 if lower else 1.0
        frac, band_lo, band_hi = stats.performance_profile([sign * np.asarray(t, np.float64) for t in tasks],
                                                           sign * taus, seed=SEED)
        runs = sum(len(t) for t in tasks)
        ax.plot(taus, frac, color=f"C{i % 10}", lw=2, label=f"{name} ({runs} runs)")
        ax.fill_between(taus, band_lo, band_hi, color=f"C{i % 10}", alpha=0.2, lw=0)
    ax.set_xlabel(label + (" (τ: runs below)" if lower else " (τ: runs above)"))
    ax.set_ylabel("fraction of runs " + ("< τ" if lower else "> τ"))
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return figures.save(fig, path, dpi=110, layout=True)


PROFILE_NOTE = ("IQM [95 % CI]: the interquartile mean over seeds (the middle 3 of 5 runs) with its 95 % "
                "stratified-bootstrap interval (2000 resamples, seed 0; Agarwal et al. 2021)")


def sweep_profiles(out: str, rows: list[dict], path_of) -> list[str]:
    """One performance profile per MDP of an ``attach``-ed sweep: a curve per
    algorithm (and variant), its (c, gamma) rows the tasks; x_T on MDP-2,
    terminal L1 on MDP-1. ``path_of(name)``: the figure's checked path."""
    from experiments.reports.claims import algo_label, algo_order

    paths = []
    for mdp in sorted({r["mdp"] for r in rows}, reverse=True):
        metric, lower, label = ("x_T", False, "x_T = PI / PI_TL") if mdp == 2 else ("l1_T", True, "terminal L1")
        these = [r for r in rows if r["mdp"] == mdp and r.get(f"{metric}_runs")]
        curves = {}
        for algo in algo_order({r["algo"] for r in these}):
            for r in (r for r in these if r["algo"] == algo):
                name = algo_label(algo) + (f" {r['variant']}" if r.get("variant") else "")
                curves.setdefault(name, []).append(r[f"{metric}_runs"])
        if curves:
            paths.append(profile_figure(path_of(f"profile_mdp{mdp}.png"), curves, label=label, lower=lower,
                                        title=f"MDP-{mdp}: performance profile over seeds, c and γ"))
    return paths
