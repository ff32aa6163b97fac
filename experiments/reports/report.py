"""Tables and figures of a sweep folder, beside the paper's numbers.

    python -m experiments.report results/quick            # (the sweep also runs it at the end)
    python -m experiments.report results/paper-mdp2 --episodes 200

Writes into the folder:

- ``report.md``: one table per MDP and reward-coefficient pair in the
  paper's layout (MDP-2: FWHM_T, L1_T, x_T; MDP-1: L1_T and return), each
  cell the median (IQR) over seeds of the final evaluation's episode means,
  the best of each column in bold, the published value beside ours, and on
  MDP-2 x_T / x*, the final x_T over the model's optimum for the row's own
  environment (summary.json's ``x_star``); then the runs' budgets and wall
  times and the machine.
- ``figures/curves_mdp<m>_c<c1>-<c2>_gamma<g>.png``: training curves per
  algorithm (mean over seeds, exponentially smoothed with alpha = 0.18) of
  the evaluation return, terminal L1, FWHM_T and x_T.
- ``figures/gamma_mdp<m>_c<c1>-<c2>.png``: the paper's gamma comparison,
  each algorithm's curves at its finished gammas overlaid (return and x_T on
  MDP-2, return and terminal L1 on MDP-1), once it has two.
- ``figures/test_time_mdp<m>.png``: the best agent of each MDP (best median
  x_T on MDP-2, lowest median L1_T on MDP-1; its best seed), loaded from its
  checkpoint with ``load_policy`` and rolled out in many episodes at
  once (vmap): the mean temporal profile +- one standard deviation after 0,
  5, 10 and 50 steps, from rho_0 = N(mu, Sigma) and from Sigma_test = 50
  Sigma, with the transform-limited pulse for reference. Without the
  checkpoint (git keeps none), an earlier report's figure of the same agent
  and its note are kept.
"""

from __future__ import annotations

import os
import time

import numpy as np

from experiments.reports import claims, figures, intervals
from experiments.engine import paper
from experiments.reports.claims import QUASI_TL
from experiments.engine.summary import diverged_runs
from temporl_jax.runtime.arguments import ArgumentParser
from temporl_jax.runtime.files import fmt_number as _fmt
from temporl_jax.runtime.files import inside, read_json, write_atomic, write_json
from temporl_jax.runtime.arguments import prog
from experiments.engine import folder
from experiments.engine.folder import read_csv, run_csv_name

ALPHA = 0.18  # exponential smoothing of the training curves
PROFILE_STEPS = (0, 5, 10, 50)
WINDOW_PS = (-10.0, 10.0)
COLORS = {"ppo": "tab:blue", "trpo": "tab:orange", "sac": "tab:green"}  # the paper's three; others: the cycle
# metric -> (label with units, lower is better)
METRICS = {
    "fwhm_T": ("FWHM$_T$ (ps)", True),
    "l1_T": ("terminal L1 (a.u.)", True),
    "x_T": ("x$_T$ = PI / PI$_{TL}$", False),
    "return": ("episode return", False),
}


def _finish(plt, fig, path: str, paths: list):
    paths.append(figures.save(fig, path, dpi=110, layout=True))


def _plot_mean(ax, steps, runs, color, label: str):
    """The mean over seeds of (seeds, chunks) ``runs``: thin raw, thick smoothed."""
    mean = np.nanmean(runs, axis=0)
    ax.plot(steps, mean, color=color, alpha=0.4, lw=0.8)
    ax.plot(steps, smooth(mean), color=color, lw=2, label=label)


# --------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------


def _cell(median, iqr=None, bold=False, digits=4) -> str:
    if median is None:
        return "-"
    s = f"{median:.{digits}g}" + (f" ({iqr:.2g})" if iqr is not None else "")
    return f"**{s}**" if bold else s


def _best(values, lower: bool):
    vals = [v for v in values if v is not None and np.isfinite(v)]
    if not vals:
        return None
    return min(vals) if lower else max(vals)


def _color(algo: str, rows) -> str:
    others = sorted({r["algo"] for r in rows} - set(COLORS))
    return COLORS.get(algo) or f"C{3 + others.index(algo) % 7}"


def _sort_rows(rows):
    order = {a: i for i, a in enumerate(claims.algo_order({r["algo"] for r in rows}))}
    return sorted(rows, key=lambda r: (r["gamma"], order[r["algo"]]))  # stable: variants in preset order


def _label(r: dict) -> str:
    """The algorithm's name, with the row's variant where the preset has a variant axis."""
    name = claims.algo_label(r["algo"])
    return f"{name} {r['variant']}" if r.get("variant") else name


def _seeds_cell(r: dict) -> str:
    """The seed count; with diverged runs, how many the medians are over."""
    bad = r.get("seeds_diverged") or []
    return f"{r['seeds'] - len(bad)} of {r['seeds']} ({len(bad)} diverged)" if bad else str(r["seeds"])


def table_markdown(rows: list[dict], mdp: int) -> str:
    """One Markdown table for the rows of one (MDP, c) block."""
    rows = _sort_rows(rows)
    metrics = ["fwhm_T", "l1_T", "x_T", "return"] if mdp == 2 else ["l1_T", "return"]
    # x_T / x*: where the summary has x* (summaries written before it existed: no column)
    with_ratio = mdp == 2 and any(r.get("x_T_over_x_star_median") is not None for r in rows)
    best_ratio = _best([r.get("x_T_over_x_star_median") for r in rows], False)
    best = {m: _best([r.get(f"{m}_median") for r in rows], METRICS[m][1]) for m in metrics}
    pbest = {m: _best([r.get("paper", {}).get(m, {}).get("median") for r in rows], METRICS[m][1]) for m in metrics}
    # a paper column only where the paper reports that metric for some row
    with_paper = {m: any(r.get("paper", {}).get(m) for r in rows) for m in metrics}
    with_iqm = {m: any(f"{m}_iqm" in r for r in rows) for m in metrics}  # rows through intervals.attach
    head = ["Algorithm", "γ"]
    for m in metrics:
        name = {"fwhm_T": "FWHM_T (ps)", "l1_T": "L1_T", "x_T": "x_T", "return": "Return"}[m]
        head += [f"{name} ours"] + ([f"{name} IQM [95 % CI]"] if with_iqm[m] else []) \
            + ([f"{name} paper"] if with_paper[m] else [])
        if m == "x_T" and with_ratio:
            head.append("x_T / x*")
    if mdp == 2:
        head.append("first step x_T ≥ 0.856")
    head += ["seeds", "steps"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [_label(r), _fmt(r["gamma"])]
        for m in metrics:
            med = r.get(f"{m}_median")
            cells.append(_cell(med, r.get(f"{m}_iqr"), bold=med is not None and med == best[m]))
            cells += [intervals.row_cell(r, m)] if with_iqm[m] else []
            p = r.get("paper", {}).get(m)
            if with_paper[m]:
                cells.append(_cell(p["median"], p.get("iqr"), bold=p["median"] == pbest[m]) if p else "-")
            if m == "x_T" and with_ratio:
                ratio = r.get("x_T_over_x_star_median")
                cells.append(_cell(ratio, r.get("x_T_over_x_star_iqr"), bold=ratio is not None and ratio == best_ratio))
        if mdp == 2:
            step = r.get("first_step_x_T_0856")
            cells.append(f"{step:,}" if step is not None else "never")
        cells += [_seeds_cell(r), f"{r['steps']:,}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def tables_markdown(rows: list[dict]) -> str:
    out = []
    blocks = sorted({(r["mdp"], r["c1"], r["c2"]) for r in rows}, key=lambda b: (-b[0], -b[1], -b[2]))
    for mdp, c1, c2 in blocks:
        title = {1: "MDP-1 (shape matching)", 2: "MDP-2 (physics-informed)"}[mdp]
        out.append(f"### {title}, c = ({_fmt(c1)}, {_fmt(c2)})\n")
        out.append(table_markdown([r for r in rows if (r["mdp"], r["c1"], r["c2"]) == (mdp, c1, c2)], mdp))
        out.append("")
    return "\n".join(out)


# --------------------------------------------------------------------------
# Training curves
# --------------------------------------------------------------------------


def smooth(y, alpha: float = ALPHA):
    """Exponential moving average s_t = alpha y_t + (1 - alpha) s_{t-1}, s_0 = y_0."""
    y = np.asarray(y, dtype=np.float64)
    s = np.empty_like(y)
    acc = None
    for i, v in enumerate(y):
        acc = v if acc is None or not np.isfinite(acc) else alpha * v + (1 - alpha) * acc
        s[i] = acc
    return s


def _series(out: str, group: dict, gamma: float):
    """(env_steps, {metric: (seeds, chunks)}) of one gamma of one group."""
    gdir = os.path.join(folder.group_dir(out, group["name"]), folder.RUNS)
    runs = [read_csv(os.path.join(gdir, run_csv_name(g, s))) for g, s in group["rows"] if g == gamma]
    steps = runs[0]["env_steps"]
    return steps, {m: np.stack([r[m] for r in runs]) for m in METRICS if m in runs[0]}


def _figure_path(out: str, name: str) -> str:
    """``out/figures/name``, the name checked to be a plain one: it is made of
    values read from summary.json (a crafted MDP or c of "/../../x" led a
    figure outside the folder)."""
    return inside(out, folder.FIGURES, name, what=f"{out}: figure name")


def plot_curves(out: str, cfg: dict, rows: list[dict]) -> list[str]:
    plt = figures.pyplot()
    groups = {g["name"]: g for g in cfg["groups"]}
    paths = []
    blocks = sorted({(r["mdp"], r["c1"], r["c2"], r["gamma"]) for r in rows})
    for mdp, c1, c2, gamma in blocks:
        these = _sort_rows([r for r in rows if (r["mdp"], r["c1"], r["c2"], r["gamma"]) == (mdp, c1, c2, gamma)])
        fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True)
        panels = [("return", axes[0, 0]), ("l1_T", axes[0, 1]), ("fwhm_T", axes[1, 0]), ("x_T", axes[1, 1])]
        variants = any(r.get("variant") for r in these)  # one color per row then
        for i, r in enumerate(these):
            steps, series = _series(out, groups[r["group"]], gamma)
            for m, ax in panels:
                if m not in series:
                    continue
                color = f"C{i % 10}" if variants else _color(r["algo"], rows)
                _plot_mean(ax, steps, series[m], color, f"{_label(r)} ({r['seeds']} seeds)")
        for m, ax in panels:
            label, _ = METRICS[m]
            ax.set_ylabel(label)
            ax.set_title({"return": "evaluation return", "l1_T": "terminal L1 to the TL target",
                          "fwhm_T": "terminal FWHM", "x_T": "terminal peak-intensity ratio"}[m])
            ax.grid(alpha=0.3)
        if mdp == 2:
            x_star = _x_star(these)
            axes[1, 1].axhline(x_star, color="k", ls=":", lw=1, label=f"model optimum x* = {x_star:.4g}")
            axes[1, 1].axhline(paper.X_TARGET, color="gray", ls="--", lw=1, label="paper SAC x_T = 0.856")
            axes[1, 0].axhline(paper.X_STAR_FWHM_PS, color="k", ls=":", lw=1, label="FWHM at x*")
        for ax in axes[1]:
            ax.set_xlabel("environment steps per run")
            figures.steps_axis(ax)
        for ax in axes.flat:
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="best", fontsize=8)
        fig.suptitle(
            f"MDP-{mdp}, c = ({_fmt(c1)}, {_fmt(c2)}), γ = {_fmt(gamma)}: training curves, mean over seeds "
            f"(thin: raw; thick: exponential smoothing α = {ALPHA})"
        )
        _finish(plt, fig, _figure_path(out, f"curves_mdp{mdp}_c{_fmt(c1)}-{_fmt(c2)}_gamma{_fmt(gamma)}.png"),
                paths)
    return paths


def plot_gamma_curves(out: str, cfg: dict, rows: list[dict]) -> list[str]:
    """The paper's gamma comparison: per (MDP, c), one row of panels per
    algorithm with two or more finished gammas, its curves at each gamma
    overlaid (mean over seeds, smoothed as above): the evaluation return and
    the MDP's headline metric (x_T on MDP-2, terminal L1 on MDP-1)."""
    plt = figures.pyplot()
    groups = {g["name"]: g for g in cfg["groups"]}
    plain = [r for r in rows if not r.get("variant")]
    paths = []
    for mdp, c1, c2 in sorted({(r["mdp"], r["c1"], r["c2"]) for r in plain}):
        block = [r for r in plain if (r["mdp"], r["c1"], r["c2"]) == (mdp, c1, c2)]
        algos = [a for a in claims.algo_order({r["algo"] for r in block})
                 if len({r["gamma"] for r in block if r["algo"] == a}) >= 2]
        if not algos:
            continue
        headline = "x_T" if mdp == 2 else "l1_T"
        fig, axes = plt.subplots(len(algos), 2, figsize=(11, 3.4 * len(algos)), sharex=True, squeeze=False)
        for i, algo in enumerate(algos):
            these = sorted((r for r in block if r["algo"] == algo), key=lambda r: r["gamma"])
            for j, r in enumerate(these):
                steps, series = _series(out, groups[r["group"]], r["gamma"])
                color = plt.cm.viridis(j / max(len(these) - 1, 1) * 0.85)
                for m, ax in zip(("return", headline), axes[i]):
                    if m not in series:
                        continue
                    _plot_mean(ax, steps, series[m], color, f"γ {_fmt(r['gamma'])} ({r['seeds']} seeds)")
            for m, ax in zip(("return", headline), axes[i]):
                ax.set_ylabel(METRICS[m][0])
                ax.set_title(f"{claims.algo_label(algo)}: " + ("evaluation return" if m == "return" else
                             {"x_T": "terminal peak-intensity ratio", "l1_T": "terminal L1 to the TL target"}[m]))
                ax.grid(alpha=0.3)
                ax.legend(loc="best", fontsize=8)
            if mdp == 2:
                axes[i, 1].axhline(_x_star(block), color="k", ls=":", lw=1)
            else:
                axes[i, 1].axhline(paper.X_STAR_L1, color="k", ls=":", lw=1)
                axes[i, 1].set_yscale("log")  # from ~100 at the start to L1* = 3.22
        for ax in axes[-1]:
            ax.set_xlabel("environment steps per run")
            figures.steps_axis(ax)
        fig.suptitle(f"MDP-{mdp}, c = ({_fmt(c1)}, {_fmt(c2)}): each algorithm at every finished γ, mean over seeds "
                     f"(thin: raw; thick: smoothed, α = {ALPHA}; dotted: the model's optimum)")
        _finish(plt, fig, _figure_path(out, f"gamma_mdp{mdp}_c{_fmt(c1)}-{_fmt(c2)}.png"), paths)
    return paths


# --------------------------------------------------------------------------
# Test-time profiles of the best agent
# --------------------------------------------------------------------------


def profile_rollouts(env, params_list, act, state, key, episodes: int, steps=PROFILE_STEPS, window=WINDOW_PS):
    """Temporal profiles of the policy's episodes after each of ``steps``.

    For each env params in ``params_list`` (same shapes: rho_0 and the OOD
    one), ``episodes`` deterministic episodes run in one vmap (frozen once
    terminated, as in evaluation), and the profile of the state after t
    actions is cropped to ``window`` (ps). Returns the time axis and, per
    params, (profiles (len(steps), episodes, W), fwhm (len(steps),
    episodes), x (...))."""
    import jax
    import jax.numpy as jnp

    from temporl_jax.agents import evaluate
    from temporl_jax.envs import episode_laser
    from temporl_jax.physics.pulse import profile_metrics, temporal_profile

    model = params_list[0].model
    t = np.asarray(model.time_ps)
    sel = np.nonzero((t >= window[0]) & (t <= window[1]))[0]
    i0, i1 = int(sel[0]), int(sel[-1]) + 1
    horizon = min(max(steps), int(params_list[0].max_steps_in_episode))
    take = jnp.asarray([min(s, horizon) for s in steps])

    @jax.jit
    def run(state, key, params):
        traj = evaluate.episode_states(env, params, lambda obs: act(state, obs), key, episodes, horizon)
        # the laser of each episode (drawn at reset where the env randomises it, else params.laser)
        lasers = jax.vmap(episode_laser, in_axes=(0, None))(jax.tree.map(lambda x: x[:, 0], traj), params)
        if getattr(params, "xi_low", None) is None:  # a fixed laser: params.laser itself
            lasers = None

        def one(s01, laser):
            laser = params.laser if laser is None else laser
            prof = temporal_profile(params.model, laser, env.control_ps(s01, params))
            m = profile_metrics(params.model, prof, with_l1=False)
            return prof[i0:i1], m.fwhm_ps, m.x

        prof, fwhm, x = jax.vmap(jax.vmap(one, in_axes=(0, None)), in_axes=(0, None if lasers is None else 0))(
            traj.state[:, take], lasers)
        return jnp.swapaxes(prof, 0, 1), fwhm.T, x.T

    results = [jax.device_get(run(state, key, p)) for p in params_list]
    return t[i0:i1], results


def _kept_test_time(out: str, mdp: int, row: dict):
    """(figure path, note) of an earlier report's test-time figure of the same
    best agent (group and gamma), where both the figure and report.md's note
    are there; else None. Lets a report be rebuilt where git kept no checkpoint."""
    path = _figure_path(out, f"test_time_mdp{mdp}.png")
    report = os.path.join(out, "report.md")
    if not (os.path.exists(path) and os.path.exists(report)):
        return None
    prefix = f"- MDP-{mdp} best agent: {row['group']}, γ {_fmt(row['gamma'])}, seed "
    with open(report, encoding="utf-8") as f:
        for line in f:
            if line.startswith(prefix):
                return path, line.rstrip("\n")[2:]
    return None


def _test_time_figure(plt, model, t, res, res_ood, row: dict, mdp: int, seed: int, episodes: int):
    """Mean +- sigma temporal profiles at PROFILE_STEPS from both start distributions, beside the TL pulse."""
    from temporl_jax.physics.pulse import transform_limited_profile

    tl = np.asarray(transform_limited_profile(model))
    tt = np.asarray(model.time_ps)
    tl_w = tl[(tt >= t[0]) & (tt <= t[-1])]
    fig, axes = plt.subplots(2, len(PROFILE_STEPS), figsize=(4 * len(PROFILE_STEPS), 7), sharex=True, sharey=True)
    for r_i, (name, (prof, fwhm, x)) in enumerate([("Σ (training distribution)", res), ("Σ_test = 50 Σ", res_ood)]):
        for c_i, step in enumerate(PROFILE_STEPS):
            ax = axes[r_i, c_i]
            mean, std = prof[c_i].mean(0), prof[c_i].std(0)
            ax.plot(t, tl_w, color="k", ls="--", lw=1, label="transform limit")
            ax.fill_between(t, mean - std, mean + std, color="tab:red", alpha=0.25, label="± σ")
            ax.plot(t, mean, color="tab:red", lw=1.5, label="mean profile")
            ax.set_title(f"{name}, step {step}\nFWHM {np.mean(fwhm[c_i]):.3g} ± {np.std(fwhm[c_i]):.2g} ps, "
                         f"x {np.mean(x[c_i]):.3g} ± {np.std(x[c_i]):.2g}", fontsize=9)
            ax.grid(alpha=0.3)
            if r_i == 1:
                ax.set_xlabel("time (ps)")
            if c_i == 0:
                ax.set_ylabel("intensity (normalised to peak)")
    axes[0, 0].legend(fontsize=8, loc="upper left")
    fig.suptitle(
        f"Best agent on MDP-{mdp}: {claims.algo_label(row['algo'])}, γ = {_fmt(row['gamma'])}, "
        f"c = ({_fmt(row['c1'])}, {_fmt(row['c2'])}), seed {seed}, {row['steps']:,} steps: "
        f"temporal profiles over {episodes} deterministic episodes"
    )
    return fig


def plot_test_time(out: str, cfg: dict, rows: list[dict], episodes: int = 64, log=print) -> list[str]:
    import jax

    from temporl_jax.agents.loading import load_policy
    from temporl_jax.envs import ood_params

    plt = figures.pyplot()
    paths, notes = [], []
    stored_path = os.path.join(out, "test_time.json")
    stored = read_json(stored_path) if os.path.exists(stored_path) else {}
    quasi = {}  # MDP -> the best agent's steps to quasi-TL (claims.quasi_tl_lines)
    for mdp in sorted({r["mdp"] for r in rows}, reverse=True):
        best = folder.best_agent(out, rows, mdp)
        if best is None:
            continue
        row, index, seed, done = best
        ckpt = folder.ckpt_dir(out, row["group"])
        if not done.get("checkpoint") or not os.path.isdir(ckpt):
            kept = _kept_test_time(out, mdp, row)
            if kept:
                paths.append(kept[0])
                notes.append(kept[1])
                log(f"[report] MDP-{mdp}: no checkpoint for {row['group']}: kept the earlier test-time figure")
            else:
                notes.append(f"MDP-{mdp}: no checkpoint for {row['group']} (deleted?), no test-time figure")
            old = stored.get(str(mdp))
            if old and (old["group"], old["gamma"]) == (row["group"], row["gamma"]):
                quasi[mdp] = old
            continue
        policy = load_policy(ckpt, seed_index=index)
        env, params = policy.env, policy.env_params  # the evaluation env of the run
        params_ood = ood_params(params)
        # Every step of the episode (the quasi-TL claim); the figure shows PROFILE_STEPS of them.
        every = tuple(range(max(PROFILE_STEPS) + 1))
        t, both = profile_rollouts(
            env, [params, params_ood], policy.trainer.act, policy.state, jax.random.key(12345), episodes, steps=every
        )
        x_star = row.get("x_star") or paper.X_STAR
        quasi[mdp] = {"group": row["group"], "gamma": row["gamma"], "seed": seed, "x_star": x_star,
                      "threshold": QUASI_TL, "steps_to_quasi_tl": {
                          name: _steps_to(x, QUASI_TL * x_star) for name, (_, _, x) in zip(("rho0", "ood"), both)}}
        pick = list(PROFILE_STEPS)
        res, res_ood = [tuple(a[pick] for a in r) for r in both]
        fig = _test_time_figure(plt, params.model, t, res, res_ood, row, mdp, seed, episodes)
        paths.append(figures.save(fig, _figure_path(out, f"test_time_mdp{mdp}.png"), dpi=110, layout=True))
        final = {"Σ": (res[1][-1], res[2][-1]), "Σ_test": (res_ood[1][-1], res_ood[2][-1])}
        notes.append(
            f"MDP-{mdp} best agent: {row['group']}, γ {_fmt(row['gamma'])}, seed {seed}; after "
            f"{PROFILE_STEPS[-1]} steps: "
            + "; ".join(f"{k}: FWHM {np.mean(f):.4g} ± {np.std(f):.2g} ps, x {np.mean(xx):.4g} ± {np.std(xx):.2g}"
                        for k, (f, xx) in final.items())
        )
    if quasi:
        write_json(stored_path, {str(m): q for m, q in quasi.items()})
    return paths, notes, quasi


def _steps_to(x, threshold: float) -> dict:
    """Steps (actions taken) until x >= threshold per episode, x: (steps, episodes):
    the median over episodes (None when most never get there) and how many do."""
    hit = np.asarray(x) >= threshold
    first = np.where(hit.any(0), hit.argmax(0), np.inf)
    med = float(np.median(first))
    return {"median": med if np.isfinite(med) else None, "reached": int(np.isfinite(first).sum()),
            "episodes": int(first.size)}


# --------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------


def _x_star(rows: list[dict]) -> float:
    """The rows' x* (their environments' optimum) where they share one; else
    the paper's (the measured spectrum at B = 2)."""
    values = {r.get("x_star") for r in rows}
    return values.pop() if len(values) == 1 and None not in values else paper.X_STAR


def _x_star_sentence(rows: list[dict]) -> str:
    """Which x* the x_T / x* column divides by."""
    found = sorted({(r["x_star"], r.get("x_star_source") or "?") for r in rows if r.get("x_star") is not None})
    if not found:
        return ""
    which = "; ".join(f"{x:.4f} ({src})" for x, src in found)
    return (" x_T / x*: each row's x_T over the optimum of its own environment's laser and spectrum, x* = "
            f"{which}; IQR in brackets scaled alike.")


def _diverged_section(rows: list[dict]) -> list[str]:
    runs = diverged_runs(rows)
    if not runs:
        return []
    return ["## Diverged runs", "", "Their metrics became NaN or infinite; the medians above leave them out.", ""] \
        + [f"- {r}" for r in runs] + [""]


def _runs_table(rows: list[dict], cfg: dict, out: str) -> str:
    lines = ["| group | runs in one jit | env steps per run | wall (s) | env steps/s (all runs) | devices | machine |",
             "|---|---|---|---|---|---|---|"]
    for g in cfg["groups"]:
        path = folder.done_path(out, g["name"])
        if not os.path.exists(path):
            lines.append(f"| {g['name']} | {len(g['rows'])} | unfinished | - | - | - | - |")
            continue
        d = folder.read_done(os.path.dirname(path))
        n = len(d["rows"])
        lines.append(
            f"| {g['name']} | {n} (+{d['padding']} padding) | {d['env_steps']:,} | {d['wall_s']:.0f} | "
            f"{n * d['env_steps'] / max(d['wall_s'], 1e-9):,.0f} | "
            f"{d['devices_per_process']} x {d['processes']} process(es) | {claims.machine_label(d['machine'])} |"
        )
    return "\n".join(lines)


CLAIMS = ["<claims>"]  # placeholder of the claims section in write_report


def _stored_quasi(out: str, cfg: dict, rows: list[dict]) -> dict:
    """test_time.json's entries (an earlier report's rollouts) that are still of each MDP's best agent."""
    path = os.path.join(out, "test_time.json")
    if not os.path.exists(path) or not rows:
        return {}
    found = {}
    for key, q in read_json(path).items():
        best = folder.best_agent(out, rows, int(key))
        if best is not None and (best[0]["group"], best[0]["gamma"]) == (q["group"], q["gamma"]):
            found[int(key)] = q
    return found


def write_report(out: str, *, figures: bool = True, test_time: bool = True, episodes: int = 64, log=print) -> str:
    cfg = folder.read_config(out)
    rows = intervals.attach(out, folder.read_summary(out))
    spec = cfg["spec"]
    env = cfg.get("environment", {})
    md = [
        f"# Sweep `{spec['preset']}`",
        "",
        f"Algorithms {', '.join(claims.algo_label(a) for a in spec['algos'])}; MDPs {spec['mdps']}; "
        f"γ {spec['gammas']}; c {[tuple(c) for c in spec['coefs']]}; seeds {spec['seeds']}"
        + "".join(f"; plus {', '.join(claims.algo_label(a) for a in b['algos'])} at c "
                  f"{[tuple(c) for c in b['coefs']]}, γ {list(b['gammas'])}" for b in spec.get("extra") or []) + ". "
        f"Created {cfg.get('created', '?')}; report {time.strftime('%Y-%m-%dT%H:%M:%S')}.",
        "",
        "Each cell: median (IQR) over seeds of the final evaluation's means over "
        f"{cfg['groups'][0]['config'].get('eval_episodes', '?')} deterministic episodes (terminal-state metrics); "
        f"best of each column in **bold**; {intervals.PROFILE_NOTE}. Paper: Capuano et al. 2023 (25 episodes, 5 seeds, 700k steps); "
        # The two facts are stated, not cited: their source (the shared spec's
        # PHYSICS.md sections 10 and 12) is not part of this repository.
        "its MDP-1 runs used c = (1, 1) whatever its tables say (the reference training script passed the "
        "coefficients under a key its environment never read), so they stand beside our "
        f"c = (1, 1) rows. Model optimum on MDP-2: x* = {paper.X_STAR} (FWHM {paper.X_STAR_FWHM_PS} ps, "
        f"L1 {paper.X_STAR_L1}; the measured spectrum, which does not ship, at B = 2, as `python -m temporl_jax "
        "optimum --spectrum FILE --gain FILE` finds it)." + _x_star_sentence(rows),
        "",
        tables_markdown(rows) if rows else "_no finished groups yet_",
        "",
        *CLAIMS,
        *_diverged_section(rows),
        "## Runs",
        "",
        _runs_table(rows, cfg, out),
        "",
        f"Machine that created the folder (and trained every group the machine column gives no other for): "
        f"{env.get('processor', '?')}, {env.get('cpu_count', '?')} CPUs, {env.get('platform', '?')}; "
        f"jax {env.get('jax', '?')} ({env.get('backend', '?')}, devices {env.get('local_devices', '?')}).",
        "",
    ]
    notes = [n for g in cfg["groups"] for n in (f"{g['name']}: {x}" for x in g.get("notes", []))]
    quasi = _stored_quasi(out, cfg, rows)
    if figures and rows:
        md += ["## Figures", ""]
        for p in plot_curves(out, cfg, rows) + plot_gamma_curves(out, cfg, rows) + intervals.sweep_profiles(
                out, rows, lambda name: _figure_path(out, name)):
            md += [f"![{os.path.basename(p)}](figures/{os.path.basename(p)})", ""]
        if test_time:
            paths, tnotes, quasi = plot_test_time(out, cfg, rows, episodes=episodes, log=log)
            for p in paths:
                md += [f"![{os.path.basename(p)}](figures/{os.path.basename(p)})", ""]
            notes += tnotes
    at = md.index(CLAIMS[0])  # the claims need the test-time rollouts: filled in last
    md[at: at + len(CLAIMS)] = claims.claims_markdown(rows, cfg, quasi) if rows else []
    if notes:
        md += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    path = os.path.join(out, "report.md")
    write_atomic(path, "\n".join(md))
    return path


def main(argv=None) -> int:
    p = ArgumentParser(prog=prog("python -m experiments.report"), description=__doc__.split("\n\n")[0])
    p.add_argument("dir", help="a sweep results folder (with config.json and summary.json)")
    p.add_argument("--episodes", type=int, default=64, help="episodes of the test-time figure (default 64)")
    p.add_argument("--no-test-time", action="store_true", help="skip the test-time figure (no checkpoint loading)")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    args = p.parse_args(argv)
    for f in ("config.json", "summary.json"):
        if not os.path.exists(os.path.join(args.dir, f)):
            p.error(f"{args.dir} has no {f}: not a sweep folder (python -m experiments.sweep writes them)")
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    try:
        path = write_report(args.dir, figures=not args.no_figures, test_time=not args.no_test_time,
                            episodes=args.episodes)
    except ValueError as e:  # FormatError (a truncated or older file) or a name that is not plain: named
        p.error(str(e))
    except OSError as e:  # a full or read-only disk: one line, not the writer's traceback
        p.error(f"cannot write the report into {args.dir}: {e.strerror or e} ({e.filename or ''})")
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
