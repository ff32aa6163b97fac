"""The black-box baselines study's report and figures (``experiments.studies.baselines``).

From the study's summary (``summary.json``: one row per method, variant,
budget and start set, the RL policies' rows, the committed sweep's quote) and
its stored units (curves, step histograms): ``report_md`` (the setting and the
methods, BO's step sizes against the paper's claim, what the safe variants
reach within 50 shots, the RL policies, every method's table, the figures)
and ``make_figures`` (``figures/steps_<method>_<variant>.png``, the paper's
Figures 1 and 2 per knob; ``figures/x_vs_shots_<set>.png``).
"""

from __future__ import annotations

import os

import numpy as np

from experiments.reports import figures, intervals

START_SETS = ("rho0", "ood")
START_SET_LABELS = {"rho0": "rho_0 = N(0.5, 0.1 I)", "ood": "Sigma_test = 50 Sigma"}
VARIANTS = ("unconstrained", "safe")


def policy_label(path):
    """A policy folder's short name (its sweep group's, with the folder above): unit and figure file names."""
    parts = os.path.normpath(path).split(os.sep)
    if parts[-1] == "ckpt" and len(parts) >= 2:
        parts = parts[:-1]
    tail = [p for p in parts[-3:] if p not in ("groups",)]
    return "_".join(tail).replace(os.sep, "_")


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


# ----------------------------------------------------------------------------- report.md


def _intro(summary: dict, b50: int) -> list[str]:
    """The setting, x* and the methods."""
    xs, budgets = summary["x_star"], summary["budgets"]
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
    return L


def _bo_claim(summary: dict) -> list[str]:
    """BO's one-step changes over 10% of the range, against the paper's claim (Figures 1 and 2)."""
    rows, budgets, sets = summary["rows"], summary["budgets"], list(summary["start_sets"])
    L = ["## BO's step sizes against the paper's claim", "",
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
    return L


def _safe_within(summary: dict, b50: int) -> list[str]:
    """Each safe variant's best x within ``b50`` shots beside the unconstrained one."""
    xs, rows, sets = summary["x_star"], summary["rows"], list(summary["start_sets"])
    L = ["", f"## What each safe variant reaches within {b50} shots", "",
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
    return L


def _rl_policies(summary: dict, b50: int) -> list[str]:
    """The RL policies' rows, and each against the best safe baseline."""
    xs, rows, rl_rows, sets = summary["x_star"], summary["rows"], summary["rl_rows"], list(summary["start_sets"])
    L = ["", "## The RL policies", ""]
    if not rl_rows:
        L.append(summary.get("rl_note") or "No RL policies were evaluated.")
    else:
        L += ["x after k shots (one shot per step, no optimisation shots), median (IQR) over seeds x starts; "
              "per seed its median over starts after 50 shots, and their IQM over seeds (the mean of the middle "
              "3 of 5) with its 95 % stratified-bootstrap interval (2000 resamples, seed 0; Agarwal et al. 2021):",
              "",
              "| policy | start set | best x after 50 | current x after 50 | x after 50: IQM [95 % CI] over seeds | "
              "x / x* | shots to 0.98 x* | steps > 10% |", "|---|---|---|---|---|---|---|---|"]
        for r in _find(rl_rows, budget=b50):
            per_seed = intervals.summary(r["per_seed_x_after_50"]) if r.get("per_seed_x_after_50") else None
            L.append(f"| {r['label']} | {r['start_set']} | {_q(r['best_x'][str(b50)])} | "
                     f"{_q(r['current_x'][str(b50)])} | {intervals.cell(per_seed)} | "
                     f"{100 * r['current_x'][str(b50)]['median'] / xs:.1f}% | "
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
    return L


def _rl_reference(summary: dict, b50: int) -> list[str]:
    """The committed sweep's final evaluations, quoted where no checkpoint is at hand."""
    xs, rows = summary["x_star"], summary["rows"]
    L = []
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
    return L


def _all_methods(summary: dict) -> list[str]:
    """Every method's table per start set and budget."""
    rows, rl_rows = summary["rows"], summary["rl_rows"]
    budgets, sets = summary["budgets"], list(summary["start_sets"])
    L = ["", "## All methods", "",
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
    return L


def _figures_section(summary: dict, figure_paths: list[str]) -> list[str]:
    """The figures' links and how the histograms were made."""
    L = ["## Figures", ""]
    L += [f"![{os.path.basename(f)}]({f})" for f in figure_paths]
    L += ["", f"Step histograms: start set rho0, {summary['figure_budget']}-shot runs, all starts pooled; bars "
          "beyond +-10% in red (Figure 1: % of the knob's previous value in ps^n, clipped to +-200%; Figure 2: % "
          "of its range).", "",
          f"Wall time {summary['wall_s']:.0f} s for this invocation (units already stored are not rerun); "
          f"jax {summary['jax']}, {'float64' if summary['x64'] else 'float32'}.", ""]
    return L


def report_md(summary: dict, figure_paths: list[str]) -> str:
    """report.md of a baselines summary, linking ``figure_paths`` (relative to its folder)."""
    b50 = 50 if 50 in summary["budgets"] else summary["budgets"][0]
    L = _intro(summary, b50) + _bo_claim(summary) + _safe_within(summary, b50) + _rl_policies(summary, b50)
    L += _rl_reference(summary, b50) + _all_methods(summary) + _figures_section(summary, figure_paths)
    return "\n".join(L)


# ----------------------------------------------------------------------------- figures


def _hist_axes(ax, edges, counts, title, xlabel):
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
    """One unit's one-step changes per knob: % of the previous value (Figure 1) and of the range (Figure 2)."""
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
    """Best-so-far and current x against shots (median, IQR band) per variant, the policies dashed."""
    plt = figures.pyplot()
    from temporl_jax.baselines import LABELS, METHODS

    colors = dict(zip(METHODS, ("tab:red", "tab:blue", "tab:orange", "tab:gray", "tab:green", "tab:purple",
                                   "tab:brown")))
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
            name = policy_label(d["spec"]["policy"])
            save(f"steps_rl_{name}.png", step_figure, r["histograms"],
                 f"{d['label']}: one-step changes, {b} steps from rho_0")
    sets = sorted({d["spec"]["start_set"] for d in results}, key=START_SETS.index)
    budget = max((d["spec"]["budget"] for d in results), default=None)
    for s in sets:
        save(f"x_vs_shots_{s}.png", curves_figure, results, policy_results, x_star, s, budget)
    return made


def figure_paths(summary: dict, out: str) -> list[str]:
    """The figures ``make_figures`` wrote for this summary, in its order, where present."""
    fb = summary["figure_budget"]
    names = [f"steps_{r['method']}_{r['variant']}.png" for r in summary["rows"]
             if r["start_set"] == "rho0" and r["budget"] == fb]
    names += [f"steps_rl_{policy_label(r['policy'])}.png" for r in summary["rl_rows"]
              if r["start_set"] == "rho0" and r["budget"] == fb]
    sets = sorted({r["start_set"] for r in summary["rows"]}, key=START_SETS.index)
    names += [f"x_vs_shots_{s}.png" for s in sets]
    # names made of summary.json's values: only plain ones are looked up (a crafted method name of
    # "../../x" would make the report link, and probe, a file outside the folder)
    paths = [os.path.join("figures", n) for n in dict.fromkeys(names) if _plain(n)]
    return [p for p in paths if os.path.exists(os.path.join(out, p))]


def _plain(name: str) -> bool:
    from temporl_jax.runtime.files import plain_name

    try:
        plain_name(name)
        return True
    except ValueError:
        return False

