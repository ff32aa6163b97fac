"""The paper's qualitative claims, checked against a sweep folder (issue #11.3).

Each check returns markdown bullet lines for the report, with the numbers it
rests on, and says "not checkable yet" where the folder lacks the rows:

- smaller gamma does better (the paper's MDP-2 curves; its MDP-1 table):
  per (MDP, c, algorithm) the final median at each gamma (x_T on MDP-2, L1_T
  on MDP-1), the best gamma, whether the order is monotone, and whether the
  best gamma's lead over the runner-up exceeds the seeds' IQR;
- PPO's return hides its terminal loss on MDP-1 (the paper: return 46.93
  against TRPO's 48.88 at gamma 0.7 while its L1_T is 4.9x TRPO's);
- "quasi transform-limited in less than 10 interactions": the steps until
  x >= 0.98 x* of the best agent's episodes from rho_0 and Sigma_test (the
  report's test-time rollouts, kept in ``test_time.json``);
- "three hours of simulation" per run: our wall time per group, per run and
  for the folder.

Then what the issue asks beyond the paper: the reward as the paper writes it
(MDP-1 at c = (0.1, 1) and (0, 1)) against the c = (1, 1) the published runs
used, on the terminal metrics (returns of different rewards are not on one
scale); SAC's terminal L1 on MDP-1 at gamma 0.7 within 3.5 (the model's L1* is
3.22, the paper's best 6.01); and each algorithm's best-gamma row against the
paper's best row for it.
"""

from __future__ import annotations

import itertools
import math

from experiments.engine import paper
from temporl_jax.runtime.files import fmt_number as _fmt



def algo_label(algo: str) -> str:
    """An algorithm's name in tables and text: its table name in capitals (a new agent needs no entry)."""
    return algo.upper()


def table_algos(table: dict) -> set:
    return {a for t in table.values() for a in t}


def algo_order(algos) -> list:
    """The paper's order (PPO, TRPO, SAC), then any other algorithm by name."""
    algos = set(algos)
    return [a for a in paper.ALGO_ORDER if a in algos] + sorted(algos - set(paper.ALGO_ORDER))


QUASI_TL = 0.98  # x >= 0.98 x*: "quasi transform-limited"
QUASI_TL_STEPS = 10  # "in less than 10 interactions"
PAPER_RUN_S = 3 * 3600.0  # "three hours of simulation" per training run
# The discrepancy as the paper shows it: PPO's return within 10 % of TRPO's
# while its terminal L1 is at least twice TRPO's.
RETURN_CLOSE, L1_FAR = 0.9, 2.0
SAC_L1_GOAL = 3.5  # MDP-1, gamma 0.7: within ~9 % of the model's L1* = 3.22 (the paper's best: 6.01)


def _metric(mdp: int):
    return ("x_T", False) if mdp == 2 else ("l1_T", True)


def _key(r):
    return (r["mdp"], r["c1"], r["c2"], r.get("variant") or "")


def gamma_lines(rows: list[dict]) -> list[str]:
    """Smaller gamma does better: per (MDP, c, algorithm) with two or more gammas."""
    out = []
    rows = [r for r in rows if r.get(f"{_metric(r['mdp'])[0]}_median") is not None]
    for (key, algo), rs in itertools.groupby(sorted(rows, key=lambda r: (_key(r), r["algo"], r["gamma"])),
                                             key=lambda r: (_key(r), r["algo"])):
        rs = list(rs)
        if len(rs) < 2:
            continue
        mdp, c1, c2, variant = key
        metric, lower = _metric(mdp)
        vals = [(r["gamma"], r[f"{metric}_median"]) for r in rs]
        better = (lambda a, b: a <= b) if lower else (lambda a, b: a >= b)
        # Best first; a stable sort keeps the smaller gamma ahead on a tie.
        top, runner = sorted(rs, key=lambda r: r[f"{metric}_median"], reverse=not lower)[:2]
        best = top["gamma"]
        monotone = all(better(vals[i][1], vals[i + 1][1]) for i in range(len(vals) - 1))
        if monotone:
            verdict = "**yes**, at every step down in γ"
        elif best == vals[0][0]:
            verdict = f"**yes** for the best (γ {_fmt(best)}), not at every step"
        else:
            verdict = f"**no**, best at γ {_fmt(best)}"
        # Five seeds scatter: the best gamma's lead over the runner-up counts
        # only where their IQM intervals are disjoint (rows without intervals:
        # where it exceeds both rows' IQR, the written-reward rule).
        lead = abs(top[f"{metric}_median"] - runner[f"{metric}_median"])
        spread = max(top.get(f"{metric}_iqr") or 0.0, runner.get(f"{metric}_iqr") or 0.0)
        apart = _apart(top, runner, metric)
        if apart is not None:
            verdict += f"; against γ {_fmt(runner['gamma'])}, IQM {_ci(top, metric)} vs {_ci(runner, metric)}: " + (
                "intervals disjoint" if apart else "intervals overlap, **no clear difference**")
        elif lead < spread:
            verdict += (f"; ahead of γ {_fmt(runner['gamma'])} by {lead:.2g}, within the seeds' IQR of {spread:.2g}: "
                        "**no clear difference**")
        elif spread > 0:
            verdict += f"; ahead of γ {_fmt(runner['gamma'])} by {lead:.2g}, more than the seeds' IQR of {spread:.2g}"
        paper_note = ""
        if mdp == 1 and (c1, c2) == (1.0, 1.0):
            pub = [(g, paper.MDP1[g][algo]["l1_T"].median) for g in sorted(paper.MDP1) if algo in paper.MDP1[g]]
            if pub:
                pbest = min(pub, key=lambda v: v[1])[0]
                paper_note = f"; the paper's best: γ {_fmt(pbest)} (" + ", ".join(
                    f"{v:.4g}" for _, v in pub) + ")"
        out.append(f"- MDP-{mdp}, c = ({_fmt(c1)}, {_fmt(c2)}){' ' + variant if variant else ''}, "
                   f"{algo_label(algo)}: {metric} " + ", ".join(f"{v:.4g} (γ {_fmt(g)})" for g, v in vals)
                   + f"; smaller γ better: {verdict}{paper_note}")
    return out or ["- smaller γ better: not checkable yet (no algorithm has two finished gammas)"]


def ppo_discrepancy_lines(rows: list[dict]) -> list[str]:
    """PPO's return against its terminal L1 on MDP-1, beside TRPO's, per gamma."""
    out = []
    mdp1 = {(r["algo"], r["gamma"]): r for r in rows
            if r["mdp"] == 1 and (r["c1"], r["c2"]) == (1.0, 1.0) and r.get("l1_T_median") is not None}
    for gamma in sorted({g for _, g in mdp1}):
        ppo, trpo = mdp1.get(("ppo", gamma)), mdp1.get(("trpo", gamma))
        if ppo is None or trpo is None:
            continue
        r_ratio = ppo["return_median"] / trpo["return_median"] if trpo["return_median"] else math.nan
        l_ratio = ppo["l1_T_median"] / trpo["l1_T_median"]
        seen = r_ratio >= RETURN_CLOSE and l_ratio >= L1_FAR
        pub = paper.MDP1.get(gamma, {})
        pnote = ""
        if "ppo" in pub and "trpo" in pub:
            pnote = (f" (paper: return {pub['ppo']['return'].median:.4g} vs {pub['trpo']['return'].median:.4g}, "
                     f"L1_T {pub['ppo']['l1_T'].median / pub['trpo']['l1_T'].median:.2g}x)")
        out.append(f"- γ {_fmt(gamma)}: PPO return {ppo['return_median']:.4g} vs TRPO {trpo['return_median']:.4g} "
                   f"({r_ratio:.2f}x), PPO L1_T {ppo['l1_T_median']:.4g} vs TRPO {trpo['l1_T_median']:.4g} "
                   f"({l_ratio:.2g}x){pnote}: discrepancy (return within {1 - RETURN_CLOSE:.0%}, L1_T >= "
                   f"{L1_FAR:g}x) **{'reproduced' if seen else 'not reproduced'}**")
    return out or ["- PPO's return vs terminal loss on MDP-1: not checkable yet (no gamma with both PPO and TRPO)"]


def quasi_tl_lines(test_time: dict) -> list[str]:
    """Steps until x >= 0.98 x* of each MDP's best agent (the report's rollouts)."""
    out = []
    for mdp, t in sorted(test_time.items(), reverse=True):
        parts, fast = [], True
        for name, label in (("rho0", "ρ_0"), ("ood", "Σ_test")):
            s = t["steps_to_quasi_tl"][name]
            med = "never" if s["median"] is None else f"{s['median']:g}"
            parts.append(f"{med} from {label} (reached in {s['reached']}/{s['episodes']} episodes)")
            fast &= s["median"] is not None and s["median"] < QUASI_TL_STEPS
        out.append(f"- MDP-{mdp}, best agent {t['group']} γ {_fmt(t['gamma'])} seed {t['seed']}: steps until x >= "
                   f"{QUASI_TL:g} x* (x* = {t['x_star']:.4f}), median over episodes: " + "; ".join(parts)
                   + f"; quasi-TL in less than {QUASI_TL_STEPS} interactions: **{'yes' if fast else 'no'}**")
    return out or ["- quasi-TL in less than 10 interactions: not checkable (no test-time rollouts: the best "
                   "agent's checkpoint is needed once)"]


def machine_label(machine: dict) -> str:
    """Where a group trained: its done.json's ``machine`` (a migrated folder's older groups
    carry the machine that created the folder, where they ran)."""
    if machine and machine.get("backend") not in (None, "cpu"):
        n = machine.get("local_devices", 1) * machine.get("processes", 1)
        return f"{n} x {machine.get('device_kind', machine['backend'])}" if n > 1 else \
            str(machine.get("device_kind", machine["backend"]))
    return f"{machine.get('cpu_count', '?')}-CPU {machine.get('backend', '?')} machine"


def wall_lines(rows: list[dict], cfg: dict) -> list[str]:
    """Our wall time per group, per run and for the folder, beside the paper's ~3 h per run:
    one line per machine where the folder's groups trained on several."""
    groups = {}
    for r in rows:
        groups.setdefault(r["group"], r)
    by_machine = {}
    for r in groups.values():
        by_machine.setdefault(machine_label(r["machine"]), []).append(r)
    out = []
    for label, rs in by_machine.items():
        total = sum(r["wall_s"] for r in rs)
        runs = sum(r["group_runs"] for r in rs)
        per_run = [r["wall_s"] / r["group_runs"] for r in rs]
        out.append(f"- \"three hours of simulation\" per run (paper, {PAPER_RUN_S / 3600:.0f} h = {PAPER_RUN_S:,.0f} s): "
                   f"here {len(rs)} groups, {runs} runs of ~{max(r['steps'] for r in rs):,} steps, "
                   f"{total / 3600:.2f} h, the sum of the groups' wall times ({label}); per run (a group's wall "
                   f"over its runs, trained at once): {min(per_run):,.0f}-{max(per_run):,.0f} s, "
                   f"{PAPER_RUN_S / max(per_run):.1f}-{PAPER_RUN_S / min(per_run):.1f}x less than the paper's")
    return out


def _ci(r: dict, metric: str) -> str:
    return f"{r[f'{metric}_iqm']:.4g} [{r[f'{metric}_ci_low']:.4g}, {r[f'{metric}_ci_high']:.4g}]"


def _apart(a: dict, b: dict, metric: str):
    """Whether two rows' 95 % IQM intervals of ``metric`` are disjoint; None where a row has none."""
    if any(r.get(f"{metric}_ci_low") is None or r.get(f"{metric}_ci_high") is None for r in (a, b)):
        return None
    return a[f"{metric}_ci_high"] < b[f"{metric}_ci_low"] or b[f"{metric}_ci_high"] < a[f"{metric}_ci_low"]


def _beyond(r: dict, metric: str, value: float, lower: bool):
    """' (IQM [..]: the interval below/above V | contains V)' for a goal's threshold; '' without intervals."""
    if r.get(f"{metric}_ci_low") is None:
        return ""
    lo, hi = r[f"{metric}_ci_low"], r[f"{metric}_ci_high"]
    clear = hi < value if lower else lo > value
    worse = lo > value if lower else hi < value
    side = ("below", "above") if lower else ("above", "below")
    where = f"lies {side[0]}" if clear else (f"lies {side[1]}" if worse else "contains")
    return f" (IQM {_ci(r, metric)}: the interval {where} {value:.4g})"


def _finished(rows, metric):
    return [r for r in rows if r.get(f"{metric}_median") is not None and math.isfinite(r[f"{metric}_median"])]


def _mdp1_in_grid(cfg: dict) -> bool:
    """Whether the folder's grid has MDP-1 (extra blocks take the grid's MDPs: presets.EXTRA_KEYS)."""
    return 1 in cfg.get("spec", {}).get("mdps", [])


def _written_in_grid(cfg: dict) -> bool:
    """Whether the folder's grid has MDP-1 at coefficients other than (1, 1) (its own or an extra block's)."""
    spec = cfg.get("spec", {})
    blocks = [spec, *(spec.get("extra") or [])]
    return _mdp1_in_grid(cfg) and any(
        tuple(map(float, c)) != (1.0, 1.0) for b in blocks for c in b.get("coefs", []))


def written_reward_lines(rows: list[dict]) -> list[str]:
    """MDP-1 at the coefficients as written beside c = (1, 1), same algorithm and gamma."""
    out = []
    mdp1 = _finished([r for r in rows if r["mdp"] == 1 and not r.get("variant")], "l1_T")
    ref = {(r["algo"], r["gamma"]): r for r in mdp1 if (r["c1"], r["c2"]) == (1.0, 1.0)}
    for r in sorted((r for r in mdp1 if (r["c1"], r["c2"]) != (1.0, 1.0)),
                    key=lambda r: (r["algo"], r["gamma"], -r["c1"], -r["c2"])):
        base = ref.get((r["algo"], r["gamma"]))
        name = f"{algo_label(r['algo'])} γ {_fmt(r['gamma'])}, c = ({_fmt(r['c1'])}, {_fmt(r['c2'])})"
        ours = f"L1_T {r['l1_T_median']:.4g}" + (f", x_T {r['x_T_median']:.4g}" if r.get("x_T_median") else "")
        if base is None:
            out.append(f"- {name}: {ours}; c = (1, 1) at the same γ not finished yet, nothing to compare")
            continue
        ratio = r["l1_T_median"] / base["l1_T_median"]
        spread = max(r.get("l1_T_iqr") or 0.0, base.get("l1_T_iqr") or 0.0)
        apart = _apart(r, base, "l1_T")
        if apart is not None:  # IQM intervals where the rows have them, else the IQR rule
            verdict = (("lower (better)" if ratio < 1 else "higher (worse)") if apart else "no clear difference") \
                + f"; IQM {_ci(r, 'l1_T')} vs {_ci(base, 'l1_T')}, intervals {'disjoint' if apart else 'overlap'}"
        elif abs(r["l1_T_median"] - base["l1_T_median"]) < spread:  # a median shift inside the seeds' scatter
            verdict = f"no clear difference (within the seeds' IQR of {spread:.2g})"
        else:
            verdict = "lower (better)" if ratio < 1 else "higher (worse)"
        out.append(f"- {name}: {ours}; at c = (1, 1): L1_T {base['l1_T_median']:.4g}"
                   + (f", x_T {base['x_T_median']:.4g}" if base.get("x_T_median") else "")
                   + f"; the written reward's terminal L1 is {ratio:.2f}x, **{verdict}**")
    return out or ["- the reward as written: not checkable yet (no finished MDP-1 row at c != (1, 1))"]


def goal_lines(rows: list[dict], cfg: dict | None = None) -> list[str]:
    """The goals beyond the paper: SAC's L1_T on MDP-1 at gamma 0.7, and every
    algorithm's best-gamma row against the paper's best row (MDP-1: L1_T,
    lower is better; MDP-2: x_T, higher is better), at c = (1, 1), no variants."""
    out = []
    plain = [r for r in rows if (r["c1"], r["c2"]) == (1.0, 1.0) and not r.get("variant")]
    sac = [r for r in _finished(plain, "l1_T") if r["mdp"] == 1 and r["algo"] == "sac" and abs(r["gamma"] - 0.7) < 1e-9]
    if any(r["mdp"] == 1 for r in plain):
        if sac:
            v = sac[0]["l1_T_median"]
            out.append(f"- MDP-1 SAC γ 0.7 L1_T <= {SAC_L1_GOAL:g} (model L1* = {paper.X_STAR_L1}, paper "
                       f"{paper.MDP1[0.7]['sac']['l1_T'].median:.4g}): {v:.4g}, **{'met' if v <= SAC_L1_GOAL else 'not met'}** by the median"
                       + _beyond(sac[0], "l1_T", SAC_L1_GOAL, True))
        else:
            out.append(f"- MDP-1 SAC γ 0.7 L1_T <= {SAC_L1_GOAL:g}: not checkable yet (the group has not finished)")
    grid = {float(g) for g in (cfg or {}).get("spec", {}).get("gammas") or ()}  # the folder's gammas, if known
    for mdp, table in ((1, paper.MDP1), (2, paper.MDP2)):
        metric, lower = _metric(mdp)
        pick = min if lower else max
        for algo in algo_order(table_algos(table) | {r["algo"] for r in plain}):
            pub = [(g, t[algo][metric].median) for g, t in sorted(table.items()) if algo in t and metric in t[algo]]
            ours = _finished([r for r in plain if r["mdp"] == mdp and r["algo"] == algo], metric)
            if not pub or not ours:
                continue
            pg, pv = pick(pub, key=lambda v: v[1])
            best = pick(ours, key=lambda r: r[f"{metric}_median"])
            v = best[f"{metric}_median"]
            beat = v < pv if lower else v > pv
            seen = ", ".join(_fmt(g) for g in sorted(r["gamma"] for r in ours))
            of_all = {r["gamma"] for r in ours} >= (grid or {g for g, _ in pub})
            out.append(f"- MDP-{mdp} {algo_label(algo)}: our best row {metric.replace('l1', 'L1')} {v:.4g} (γ {_fmt(best['gamma'])}, of "
                       f"γ {seen}{'' if of_all else ' finished so far'}) against the paper's best {pv:.4g} "
                       f"(γ {_fmt(pg)}): **{'better' if beat else 'not better'}** by the median"
                       + _beyond(best, metric, pv, lower))
    return out or ["- goals beyond the paper: not checkable (no c = (1, 1) rows without a variant, beside a paper row)"]


def claims_markdown(rows: list[dict], cfg: dict, test_time: dict) -> list[str]:
    """The report's section on the paper's claims."""
    return ["## The paper's claims, checked", "",
            "Smaller γ does better (final medians over seeds, x_T on MDP-2 where higher is better, L1_T on "
            "MDP-1 where lower is; a lead counts where the 95 % IQM intervals are disjoint):", "", *gamma_lines(rows), "",
            # an MDP-1 claim: a folder whose grid has no MDP-1 (paper-mdp2) leaves it to that study's report
            *((["PPO's return looks fine while its terminal loss does not (MDP-1, c = (1, 1)):", "",
                *ppo_discrepancy_lines(rows), ""]) if _mdp1_in_grid(cfg) else []),
            "Quasi transform-limited within 10 interactions:", "", *quasi_tl_lines(test_time), "",
            "Compute:", "", *wall_lines(rows, cfg), "",
            *((["The reward as the paper writes it (MDP-1), beside the c = (1, 1) its runs used (terminal "
                "metrics: returns of different rewards are not on one scale):", "", *written_reward_lines(rows), ""])
              if _written_in_grid(cfg) else []),
            "Goals beyond the paper:", "", *goal_lines(rows, cfg), ""]
