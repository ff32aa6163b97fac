"""The mismatch study's summary rows, report and figures (``experiments.studies.mismatch``).

Rows: one per (controller, plant, k): x / x*(plant) of the current setting after k shots, median and
IQR (75th - 25th percentile) over seeds x starts, with the plant's family and severity, and the laser
time to 0.95 x*(plant) at the facility's pace. The report: per family a table of every controller at
k = 10, 20, 50 (the matched plant beside the family's severities), the laser times, the goals of issue
37 with their numbers, x / x* against shots per family and a controller x family heat map.
"""

from __future__ import annotations

import os

import numpy as np

from experiments.reports import figures
from experiments.reports.drift import _kind, unit_rows  # the registry's kind; a unit's rows after k shots
from temporl_jax.runtime.files import write_atomic

MATCHED = "matched"
INCUMBENT = "baseline:facility_nm"


def summary_rows(results: list[dict], ks) -> list[dict]:
    rows = []
    for u, k, head in unit_rows(results, ks):
        sp, i = u["spec"], k - 1
        rows.append({**head, "plant": sp["plant"],
                     "family": sp["family"], "severity": sp["severity"], "shots": k, "x_star": u["x_star"][i],
                     "x_over_x_star_median": u["median"][i], "x_over_x_star_iqr": u["q75"][i] - u["q25"][i],
                     "seeds": u["seeds"], "starts": u["starts"], "max_step": u["max_step"],
                     "time_to_0.95_median_s": u["laser_time"]["median_s"],
                     "reached_0.95_fraction": u["laser_time"]["reached"]})
    return rows


def _pick(rows, **kw):
    return [r for r in rows if all(r.get(k) == v for k, v in kw.items())]


def _families(rows):
    return sorted({r["family"] for r in rows if r["family"] != MATCHED})


def _plants_of(rows, family):
    """(plant, severity) of the matched plant(s) and the family's, by severity."""
    got = {(r["plant"], r["severity"]) for r in rows if r["family"] in (MATCHED, family)}
    return sorted(got, key=lambda p: (p[1], p[0]))


def _controllers(rows):
    order = {"baseline": 1, "model": 0, "rl": 2, "reference": 3}
    names = sorted({r["controller"] for r in rows}, key=lambda c: (order.get(_kind(c), 4), c))
    return [c for c in names if c == INCUMBENT] + [c for c in names if c != INCUMBENT]


def _value(rows, controller, plant, k, key="x_over_x_star_median"):
    got = _pick(rows, controller=controller, plant=plant, shots=k)
    return got[0][key] if got else None


def _fmt(v, spec=".3f"):
    return "-" if v is None else format(v, spec)


def family_table(rows, family, k) -> list[str]:
    plants = _plants_of(rows, family)
    head = "| controller | " + " | ".join(f"{p} (sev {s:g})" for p, s in plants) + " |"
    md = [head, "|" + "---|" * (len(plants) + 1)]
    for c in _controllers(rows):
        cells = []
        for p, _ in plants:
            v, iqr = _value(rows, c, p, k), _value(rows, c, p, k, "x_over_x_star_iqr")
            cells.append("-" if v is None else f"{v:.3f} ({iqr:.3f})")
        md.append(f"| `{c}` | " + " | ".join(cells) + " |")
    return md


def time_table(rows, k_last) -> list[str]:
    plants = sorted({(r["plant"], r["family"], r["severity"]) for r in rows}, key=lambda p: (p[1] != MATCHED, p[1], p[2]))
    md = ["| controller | " + " | ".join(p for p, _, _ in plants) + " |", "|" + "---|" * (len(plants) + 1)]
    for c in _controllers(rows):
        cells = []
        for p, _, _ in plants:
            got = _pick(rows, controller=c, plant=p, shots=k_last)
            if not got:
                cells.append("-")
                continue
            t, f = got[0]["time_to_0.95_median_s"], got[0]["reached_0.95_fraction"]
            cells.append(f"{t:.0f} s ({f:.0%})" if t is not None else f"never ({f:.0%})")
        md.append(f"| `{c}` | " + " | ".join(cells) + " |")
    return md


def goal_lines(rows) -> list[str]:
    """Issue 37's goals with their numbers (those this study's controllers can answer)."""
    ctrls = [c for c in _controllers(rows) if _kind(c) != "reference"]
    worst_plants = []
    for fam in _families(rows):
        sev = max(r["severity"] for r in rows if r["family"] == fam)
        worst_plants += sorted({r["plant"] for r in rows if r["family"] == fam and r["severity"] == sev})
    md = []
    for k, goal in ((20, 0.95), (50, 0.98)):
        if not any(r["shots"] == k for r in rows):
            continue
        bad = []
        for p in worst_plants:
            vals = [(v, c) for c in ctrls if (v := _value(rows, c, p, k)) is not None]
            if vals:
                v, c = max(vals)
                if v < goal:
                    bad.append(f"{p} ({v:.3f}, `{c}`)")
        verdict = "met" if not bad else "**not met** on " + ", ".join(bad)
        md.append(f"- The best controller >= {goal} x*(plant) after {k} shots on every family's largest severity "
                  f"(incl. the L1 plant): {verdict}.")
    nm = INCUMBENT
    for c in [c for c in ctrls if _kind(c) == "model"]:
        below = [p for p in {r["plant"] for r in rows}
                 if (a := _value(rows, c, p, 50)) is not None and (b := _value(rows, nm, p, 50)) is not None and a < b]
        md.append(f"- `{c}` never below `{nm}` at 50 shots: " + ("met." if not below else
                                                                   "**not met** on " + ", ".join(sorted(below)) + "."))
    return md


def curves_figure(results, family):
    """x / x*(plant) against shots per controller, one panel per plant of the family (matched first)."""
    plt = figures.pyplot()
    units = [u for u in results if u["spec"]["family"] in (MATCHED, family)]
    plants = sorted({(u["spec"]["severity"], u["spec"]["plant"]) for u in units})
    fig, axes = plt.subplots(1, len(plants), figsize=(3.2 * len(plants), 3.4), sharey=True, constrained_layout=True,
                             squeeze=False)
    for ax, (sev, plant) in zip(axes[0], plants):
        for u in sorted((u for u in units if u["spec"]["plant"] == plant), key=lambda u: u["spec"]["controller"]):
            c = u["spec"]["controller"]
            style = {"baseline": dict(lw=1.0, ls="--"), "reference": dict(lw=1.0, ls=":", color="0.35")}
            if c == INCUMBENT:
                style["baseline"] = dict(lw=2.0, ls="-", color="k")
            m = np.asarray(u["median"])
            ax.plot(np.arange(1, len(m) + 1), m, label=c, **style.get(_kind(c), dict(lw=1.8, ls="-")))
        ax.axhline(0.95, color="k", lw=0.5, ls=":")
        ax.set(xscale="log", xlabel="shots", title=f"{plant} (severity {sev:g})", ylim=(0.0, 1.02))
    axes[0][0].set_ylabel("x / x*(plant), median over runs")
    axes[0][-1].legend(fontsize=6, loc="center left", bbox_to_anchor=(1.02, 0.5))
    return fig


def heatmap_figure(rows, k):
    """Controller x family: the median x / x*(plant) after k shots at each family's largest severity."""
    plt = figures.pyplot()
    ctrls = _controllers(rows)
    cols = [(MATCHED, None)]
    for fam in _families(rows):
        sev = max(r["severity"] for r in rows if r["family"] == fam)
        cols.append((fam, sorted({r["plant"] for r in rows if r["family"] == fam and r["severity"] == sev})[0]))
    matched = sorted({r["plant"] for r in rows if r["family"] == MATCHED})
    grid = np.full((len(ctrls), len(cols)), np.nan)
    for i, c in enumerate(ctrls):
        for j, (fam, plant) in enumerate(cols):
            plant = plant if plant is not None else (matched[0] if matched else None)
            v = _value(rows, c, plant, k) if plant else None
            grid[i, j] = np.nan if v is None else v
    fig, ax = plt.subplots(figsize=(1.1 * len(cols) + 3.0, 0.36 * len(ctrls) + 1.6), constrained_layout=True)
    im = ax.imshow(grid, aspect="auto", cmap="viridis", vmin=min(0.5, np.nanmin(grid)) if np.isfinite(grid).any()
                   else 0.5, vmax=1.0)
    for (i, j), v in np.ndenumerate(grid):
        if np.isfinite(v):
            ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=7, color="k" if v > 0.85 else "w")
    ax.set(xticks=range(len(cols)), xticklabels=[f for f, _ in cols], yticks=range(len(ctrls)), yticklabels=ctrls,
           title=f"x / x*(plant) after {k} shots (largest severity)")
    ax.tick_params(axis="x", labelrotation=30, labelsize=7)
    ax.tick_params(axis="y", labelsize=7)
    fig.colorbar(im, ax=ax)
    return fig


def write_report(out: str, rows: list[dict], results: list[dict], *, command: str) -> str:
    ks = sorted({r["shots"] for r in rows})
    k_last = ks[-1]
    first = results[0]["spec"] if results else {}
    md = ["# Controllers on a laser that is not the model (issue 37)", "", f"Command: `{command}`", "",
          f"Size: {first.get('seeds')} runs (B jitter and noise draws) x {first.get('starts')} starts per "
          f"(controller, plant), {first.get('shots')} shots. Every controller unchanged (its twin the nominal "
          "model), from the same starts on every plant; x / x*(plant): the current setting's x over the optimum "
          "searched on the plant itself; median (IQR) over runs x starts. "
          f"Safety: the largest recorded move is {max((r['max_step'] for r in rows), default=0):.4f} (limit 0.1). "
          "`baseline:gradient` follows the gradient of the plant itself (no laser offers one) and `oracle:now` "
          "steps to the twin's optimum at the plant's xi: references, not controllers a laser can run.",
          "", "## Goals", "", *goal_lines(rows), ""]
    fig_dir = os.path.join(out, "figures")
    os.makedirs(fig_dir, exist_ok=True)
    for fam in _families(rows):
        md += [f"## {fam}", ""]
        for k in [k for k in (10, 20, 50) if k in ks]:
            md += [f"After {k} shots:", "", *family_table(rows, fam, k), ""]
        name = f"curves_{fam}.png"
        figures.save(curves_figure(results, fam), os.path.join(fig_dir, name))
        md += [f"![{fam}](figures/{name})", ""]
    figures.save(heatmap_figure(rows, k_last if k_last < 20 else 20), os.path.join(fig_dir, "heatmap.png"))
    md += ["## Controller x family", "", "![heat map](figures/heatmap.png)", "",
           f"## Laser time to 0.95 x*(plant) (median over runs; the fraction that got there in {k_last} shots)", "",
           f"At the facility's pace: {first.get('settle_s')} s settling per change of setting, a reading the "
           f"average of {first.get('reading_shots')} shots at {first.get('rep_rate_hz'):g} Hz.", "",
           *time_table(rows, k_last), ""]
    path = os.path.join(out, "report.md")
    write_atomic(path, "\n".join(md) + "\n")
    return path
