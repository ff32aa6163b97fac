"""The drift study's summary rows, report and figures (``experiments.studies.drift``).

Rows: one per (controller, laser, drift, noise, k): x / x*(xi_t) of the current setting at shot
k, median and IQR (75th - 25th percentile) over seeds x starts, with the fraction of shots below
0.9 x* and, for drifting lasers, the mean over shots 10-50 per run (median over runs). Goals
(issue #26), each stated with its numbers: the best controller reaches 0.98 x* in every still
cell within 10 shots and keeps 0.97 x*(xi_t) over shots 10-50 on the drifting lasers; the best
RL policy reaches 0.95 x* in every cell within 20 shots and is ahead of the best safe baseline at
10 and 20 shots in every cell (at 50 ahead or within 0.01); at B = 5 rad, 0.9 x* within 20 shots.
"""

from __future__ import annotations

import os

import numpy as np

from experiments.reports import figures
from temporl_jax.runtime.files import write_atomic
from temporl_jax.physics.ranges import TRAINING_B_RANGE_RAD, inside
from temporl_jax.physics.xi import XI_NAMES



def _kind(controller: str) -> str:
    """baseline, model, reference or rl (``temporl_jax.controllers.kind_of``; an unknown name is a ValueError)."""
    from temporl_jax.controllers import kind_of

    return kind_of(controller)


def unit_rows(results: list[dict], ks):
    """(unit, k, the row's first columns) for every unit and every k of ``ks`` within its shots: the columns
    a summary row of x / x* after k shots starts with (controller, kind)."""
    for u in results:
        sp = u["spec"]
        for k in ks:
            if k <= sp["shots"]:
                yield u, k, {"controller": sp["controller"], "kind": _kind(sp["controller"])}


def summary_rows(results: list[dict], ks) -> list[dict]:
    rows = []
    for u, k, head in unit_rows(results, ks):
        sp, i = u["spec"], k - 1
        row = {**head, "obs": u.get("obs"),
               **{f: sp["cell"][f] for f in XI_NAMES}, "drift": sp["drift"], "noise": sp["noise"], "shots": k,
               "x_star": u["x_star"][i], "x_over_x_star_median": u["median"][i],
               "x_over_x_star_iqr": u["q75"][i] - u["q25"][i], "seeds": u["seeds"], "starts": u["starts"],
               "below_0.9_fraction": u["below_0.9"], "late_mean_median": u["late_mean"]["median"],
               "max_step": u["max_step"]}
        if "terminated" in u:
            row["terminated_fraction"] = u["terminated"][i]
            row["x_over_x_star_median_terminating"] = u["median_terminating"][i]
        rows.append(row)
    return rows


def _pick(rows, **kw):
    return [r for r in rows if all(r.get(k) == v for k, v in kw.items())]


def _cell_label(r) -> str:
    extra = "".join(f", {n} {r[k] - d:+g}" for k, n, d in (("compressor_tod_ps3", "TOD", _nominal(2)),
                                                        ("compressor_fod_ps4", "FOD", _nominal(3)))
                    if abs(r[k] - d) > 1e-9)
    return f"B {r['b_integral']:g}, GDD {r['compressor_gdd_ps2']:g}{extra}"


def _nominal(i: int) -> float:
    from temporl_jax.physics import constants as K

    return float(K.COMPRESSOR_PS[i - 1])


def _still_cells(rows, noise):
    return sorted({(r["b_integral"], r["compressor_gdd_ps2"], r["compressor_tod_ps3"], r["compressor_fod_ps4"])
                   for r in rows if r["drift"] == "none" and r["noise"] == noise})


def _value(rows, controller, cell, drift, noise, k, key="x_over_x_star_median"):
    got = [r for r in rows if r["controller"] == controller and r["drift"] == drift and r["noise"] == noise
           and r["shots"] == k and (r["b_integral"], r["compressor_gdd_ps2"], r["compressor_tod_ps3"],
                                    r["compressor_fod_ps4"]) == cell]
    return got[0][key] if got else None


def table_at(rows, k: int, noise: float, drift: str = "none") -> list[str]:
    """x / x* at shot k, a row per controller, a column per laser cell."""
    cells = _still_cells(rows, noise) if drift == "none" else sorted(
        {(r["b_integral"], r["compressor_gdd_ps2"], r["compressor_tod_ps3"], r["compressor_fod_ps4"])
         for r in rows if r["drift"] == drift and r["noise"] == noise})
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    head = "| controller | " + " | ".join(_cell_label(dict(zip(XI_NAMES, c))) for c in cells) + " |"
    lines = [head, "|---" * (len(cells) + 1) + "|"]
    for c in ctrls:
        vals = [_value(rows, c, cell, drift, noise, k) for cell in cells]
        if all(v is None for v in vals):
            continue
        lines.append(f"| {c} | " + " | ".join("-" if v is None else f"{v:.3f}" for v in vals) + " |")
    return lines


def _worst(rows, controller, cells, noise, k, drift="none", key="x_over_x_star_median"):
    vals = [_value(rows, controller, c, drift, noise, k, key) for c in cells]
    vals = [v for v in vals if v is not None]
    return min(vals) if len(vals) == len(cells) and vals else None


def goal_lines(rows, noise: float, b_out: float = 5.0) -> list[str]:
    """Each goal of issue #26 with its verdict and numbers."""
    cells = [c for c in _still_cells(rows, noise) if inside(c[0], TRAINING_B_RANGE_RAD)]
    every = list(dict.fromkeys(r["controller"] for r in rows))
    ctrls = [c for c in every if _kind(c) != "reference"]  # the oracles know xi: no laser has them
    out = []
    best = max(ctrls, key=lambda c: _worst(rows, c, cells, noise, 10) or -1.0) if ctrls else None
    w10 = _worst(rows, best, cells, noise, 10) if best else None
    drift_cells = sorted({(r["b_integral"], r["compressor_gdd_ps2"], r["compressor_tod_ps3"], r["compressor_fod_ps4"])
                          for r in rows if r["drift"] != "none" and r["noise"] == noise})
    late = _late(rows, best, noise, DRIFTING)
    if best and w10 is not None:
        ok = w10 >= 0.98 and (late is None or late >= 0.97)
        out.append(f"- Best controller `{best}`: worst still cell after 10 shots {w10:.3f} x* (goal 0.98); "
                   + (f"mean x / x*(xi_t) over shots 10-50 on the {len(drift_cells)} drifting cells x schedules "
                      f"{late:.3f} (goal 0.97)" if late is not None else "no drifting lasers run")
                   + f": **{'met' if ok else 'not met'}**.")
        out += _ceiling_lines(rows, best, [c for c in every if _kind(c) == "reference"], noise)
    rl = [c for c in ctrls if _kind(c) == "rl"]
    if not rl:
        out.append("- RL goals (0.95 x* in every cell within 20 shots, ahead of the best safe baseline at 10 and "
                   "20 shots): not checkable, no policy evaluated (--policies).")
        return out
    best_rl = max(rl, key=lambda c: _worst(rows, c, cells, noise, 20) or -1.0)
    w20 = _worst(rows, best_rl, cells, noise, 20)
    baselines = [c for c in ctrls if _kind(c) == "baseline"]
    ahead = {}
    for k in (10, 20, 50):
        margins = []
        for cell in cells:
            r = _value(rows, best_rl, cell, "none", noise, k)
            b = max((v for v in (_value(rows, c, cell, "none", noise, k) for c in baselines) if v is not None),
                    default=None)
            if r is not None and b is not None:
                margins.append(r - b)
        ahead[k] = min(margins) if margins else None
    ok = (w20 is not None and w20 >= 0.95 and all(ahead[k] is not None and ahead[k] > 0 for k in (10, 20))
          and ahead[50] is not None and ahead[50] >= -0.01)
    fmt = lambda v: "-" if v is None else f"{v:+.3f}"
    out.append(f"- Best RL policy `{best_rl}`: worst cell after 20 shots {w20 if w20 is None else round(w20, 3)} x* "
               f"(goal 0.95); smallest margin over the best safe baseline in a cell at 10 / 20 / 50 shots "
               f"{fmt(ahead[10])} / {fmt(ahead[20])} / {fmt(ahead[50])} (goal > 0, > 0, >= -0.01): "
               f"**{'met' if ok else 'not met'}**.")
    at5 = [(_value(rows, c, cell, "none", noise, 20), c) for c in ctrls for cell in _still_cells(rows, noise)
           if abs(cell[0] - b_out) < 1e-9]
    at5 = [(v, c) for v, c in at5 if v is not None and _kind(c) == "rl"]
    if at5:
        v, c = max(at5)
        out.append(f"- B = {b_out:g} rad (outside training): best RL `{c}` {v:.3f} x* after 20 shots (goal 0.9): "
                   f"**{'met' if v >= 0.9 else 'not met'}**.")
    return out


DRIFTING = ("random_walk", "ramp")


def _late(rows, controller, noise, drifts):
    """Mean over the cells x schedules of ``drifts`` of the per-run mean x / x*(xi_t) over shots 10-50
    (median over runs; one value per unit, read off its last-shot row)."""
    last = max(r["shots"] for r in rows)
    v = [r["late_mean_median"] for r in rows if r["controller"] == controller and r["drift"] in drifts
         and r["noise"] == noise and r["shots"] == last]
    return float(np.mean(v)) if v else None


def _ceiling_lines(rows, best, references, noise) -> list[str]:
    """The drifting goal per schedule, beside what knowing xi allows (the oracles)."""
    out = []
    for drift in [d for d in DRIFTING if any(r["drift"] == d for r in rows)]:
        mine = _late(rows, best, noise, (drift,))
        refs = [(c, _late(rows, c, noise, (drift,))) for c in references]
        refs = [(c, v) for c, v in refs if v is not None]
        if mine is None:
            continue
        text = f"  - {drift}: `{best}` {mine:.3f} x*(xi_t) over shots 10-50 (goal 0.97)"
        if refs:
            text += "; " + ", ".join(f"`{c}` {v:.3f}" for c, v in refs)
            lag = dict(refs).get("oracle:lag1")
            if lag is not None and lag < 0.97:
                text += (f": knowing every past shot's laser exactly gives {lag:.3f}, so 0.97 is out of reach of any "
                         f"controller that cannot foresee the next step; `{best}` has {mine / lag:.1%} of that")
        out.append(text + ".")
    return out


def curves_figure(results: list[dict], noise: float, drift: str):
    """x / x*(xi_t) against shots per controller: the median over the units' medians (still or drifting)."""
    plt = figures.pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.4), constrained_layout=True)
    by = {}
    for u in results:
        sp = u["spec"]
        if sp["noise"] == noise and sp["drift"] == drift and inside(sp["cell"]["b_integral"], TRAINING_B_RANGE_RAD):
            by.setdefault(sp["controller"], []).append(u["median"])
    for c, curves in sorted(by.items()):
        m = np.median(np.asarray(curves), axis=0)
        style = {"baseline": dict(lw=1.2, ls="--"), "reference": dict(lw=1.0, ls=":", color="0.35")}
        ax.plot(np.arange(1, len(m) + 1), m, label=c, **style.get(_kind(c), dict(lw=2.0, ls="-")))
    ax.axhline(0.98, color="k", lw=0.6, ls=":")
    ax.set(xscale="log", xlabel="shots", ylabel="x / x*($\\xi_t$) (median over cells of the median over runs)",
           title=f"{'still' if drift == 'none' else drift} lasers, B in [{TRAINING_B_RANGE_RAD[0]:g}, "
                 f"{TRAINING_B_RANGE_RAD[1]:g}] rad, noise {noise:g}")
    ax.legend(fontsize=7, loc="lower right")
    return fig


def heatmap_figure(rows, controller: str, noise: float, k: int):
    plt = figures.pyplot()
    sel = [r for r in _pick(rows, controller=controller, drift="none", noise=noise, shots=k)
           if inside(r["b_integral"], TRAINING_B_RANGE_RAD)]
    bs = sorted({r["b_integral"] for r in sel})
    gs = sorted({r["compressor_gdd_ps2"] for r in sel})
    grid = np.full((len(bs), len(gs)), np.nan)
    for r in sel:
        grid[bs.index(r["b_integral"]), gs.index(r["compressor_gdd_ps2"])] = r["x_over_x_star_median"]
    fig, ax = plt.subplots(figsize=(4.6, 3.6), constrained_layout=True)
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", vmin=min(0.8, np.nanmin(grid)), vmax=1.0)
    for (i, j), v in np.ndenumerate(grid):
        if np.isfinite(v):
            ax.text(j, i, f"{v:.3f}", ha="center", va="center", fontsize=8, color="k" if v > 0.92 else "w")
    ax.set(xticks=range(len(gs)), xticklabels=[f"{g:g}" for g in gs], yticks=range(len(bs)),
           yticklabels=[f"{b:g}" for b in bs], xlabel="compressor GDD (ps$^2$)", ylabel="B-integral (rad)",
           title=f"{controller}: x / x* after {k} shots")
    fig.colorbar(im, ax=ax)
    return fig


def training_lines(results: list[dict]) -> list[str]:
    """A line per RL policy: what its training took (one group, its seeds in one jit(vmap))."""
    seen = {}
    for u in results:
        if u.get("training"):
            seen.setdefault(u["spec"]["controller"], u["training"])
    if not seen:
        return []
    out = ["## Trainings", "", "Each policy's group trained at once (its seeds vmapped in one program) on this "
           "project's 2-core CPU; wall time summed over resumes, compilation included.", ""]
    for c, t in seen.items():
        steps = f"{t['env_steps']:,}" if t.get("env_steps") is not None else "?"
        wall = f"{t['wall_s'] / 3600:.2f} h" if t.get("wall_s") is not None else "not recorded"
        out.append(f"- `{c}`: {str(t.get('algo') or '').upper()} on {t['env_id']}, {t['seeds']} seeds x {steps} "
                   f"env steps, {wall}.")
    return out + [""]


def write_report(out: str, rows: list[dict], results: list[dict], *, command: str) -> str:
    noises = sorted({r["noise"] for r in rows})
    drifts = [d for d in ("none", "random_walk", "ramp") if any(r["drift"] == d for r in rows)]
    ks = sorted({r["shots"] for r in rows})
    md = ["# Control a drifting laser, in laser shots", "", f"Command: `{command}`", "",
          "x / x*(xi_t): the current setting's x at shot k over the optimum of the laser at that shot; median "
          "over seeds x starts (every controller from the same starts on the same laser paths). "
          f"Safety: the largest recorded move of any controller is {max(r['max_step'] for r in rows):.4f} "
          "(normalised; the limit is 0.1).", ""]
    for noise in noises:
        md += [f"## Noise {noise:g}", "", "### Goals", "", *goal_lines(rows, noise), ""]
        for drift in drifts:
            for k in ks:
                md += [f"### {'Still lasers' if drift == 'none' else drift}, after {k} shots", "",
                       *table_at(rows, k, noise, drift), ""]
    wall = sum(u.get("wall_s", 0.0) for u in results)
    md += training_lines(results)
    md += ["## Figures", ""]
    for noise in noises:
        for drift in drifts:
            name = f"x_vs_shots_{drift}_noise{noise:g}.png"
            figures.save(curves_figure(results, noise, drift), os.path.join(out, "figures", name))
            md.append(f"![{name}](figures/{name})")
        for c in dict.fromkeys(r["controller"] for r in rows):
            name = f"heatmap_{c.replace(':', '-')}_noise{noise:g}.png"
            if _pick(rows, controller=c, drift="none", noise=noise, shots=10):
                figures.save(heatmap_figure(rows, c, noise, 10), os.path.join(out, "figures", name))
                md.append(f"![{name}](figures/{name})")
    md += ["", f"Units: {len(results)}, {wall:.0f} s of computation in total (compilation included).", ""]
    path = os.path.join(out, "report.md")
    write_atomic(path, "\n".join(md))
    return path
