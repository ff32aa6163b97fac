"""Why some seeds of the paper's study end far from the optimum (issue 39's diagnosis).

Reads the committed study folders (``results/paper-mdp1``, ``results/paper-mdp2``:
every run's evaluation CSV), nothing is trained, and writes a summary, a report
and figures:

- per run, the final evaluation against the issue's thresholds (a run *fails*
  when its final L1_T > 1.1 L1* on MDP-1 or x_T < 0.95 x* on MDP-2; it
  *succeeds* at L1_T <= 1.05 L1* or x_T >= 0.98 x*), with the fraction of the
  evaluation's 25 episodes that terminated early;
- the split of the final metric into "episodes that ran 50 steps" and "episodes
  that terminated": an evaluation's mean is m = (1 - f) m_ok + f m_term, and
  m_term (the terminal L1 or x of a terminated episode) is estimated once per
  MDP by least squares over the late evaluations of every run, so that each
  failing run can be told apart as *a terminated episode* (m_ok at the optimum)
  or *not converged* (m_ok itself far from it);
- per group, the share of late evaluations (the second half of training) with
  at least one terminated episode: how often a user who stops at a random late
  chunk would see a failure.

    python -m experiments.studies.seed_failures --out results/seed-failures
"""

from __future__ import annotations

import csv
import glob
import os
import sys

import numpy as np

from temporl_jax.runtime.arguments import ArgumentParser
from temporl_jax.runtime.files import write_atomic, write_json

STUDIES = ("results/paper-mdp1", "results/paper-mdp2")
METRIC = {1: "l1_T", 2: "x_T"}
FAIL = {1: 1.10, 2: 0.95}  # L1_T > 1.1 L1*, x_T < 0.95 x*
SUCCEED = {1: 1.05, 2: 0.98}  # L1_T <= 1.05 L1*, x_T >= 0.98 x*


def read_run(path: str) -> dict[str, np.ndarray]:
    """One run's evaluation CSV as columns of floats (blank cells NaN)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no evaluation rows")
    return {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows]) for k in rows[0]}


def optimum_reference(mdp: int) -> float:
    """L1* (MDP-1) or x* (MDP-2) of the paper's nominal laser on the embedded spectrum."""
    from temporl_jax.physics import pulse as P
    from temporl_jax.physics.optimum import x_star_lookup
    from temporl_jax.physics.spectra import default_spectrum

    found = x_star_lookup(P.build_pulse_model(default_spectrum()), P.LaserParams(b_integral=2.0))
    return float(np.ravel(found.l1_min if mdp == 1 else found.x_star)[0])


def level_without_terminations(metric: np.ndarray, terminated: np.ndarray) -> tuple[float, int]:
    """The run's late level when no evaluation episode ended early: the median
    of its metric over the evaluations of the second half of training whose 25
    episodes all ran 50 steps (NaN, 0 when there is none), and their count."""
    n = len(metric)
    keep = terminated[n // 2:] == 0
    return (float(np.median(metric[n // 2:][keep])) if keep.any() else float("nan")), int(keep.sum())


def classify(mdp: int, value: float, ref: float) -> str:
    ratio = value / ref
    if mdp == 1:
        return "succeeds" if ratio <= SUCCEED[1] else ("fails" if ratio > FAIL[1] else "between")
    return "succeeds" if ratio >= SUCCEED[2] else ("fails" if ratio < FAIL[2] else "between")


def diagnose(study: str) -> dict:
    """Every run of one study folder, classified and split as the module says."""
    mdp = 1 if study.rstrip("/").endswith("mdp1") else 2
    runs = []
    for gdir in sorted(glob.glob(os.path.join(study, "groups", "*"))):
        for path in sorted(glob.glob(os.path.join(gdir, "runs", "*.csv"))):
            d = read_run(path)
            runs.append({"group": os.path.basename(gdir), "run": os.path.basename(path)[:-4],
                         "metric": d[METRIC[mdp]], "terminated": d["terminated"],
                         "env_steps": d["env_steps"]})
    if not runs:
        raise ValueError(f"{study}: no runs under groups/*/runs/")
    ref = optimum_reference(mdp)
    rows = []
    for d in runs:
        value, f = float(d["metric"][-1]), float(d["terminated"][-1])
        level, clean = level_without_terminations(d["metric"], d["terminated"])
        n = len(d["metric"])
        verdict = classify(mdp, value, ref)
        cause = ""
        if verdict != "succeeds":
            # a terminated episode when the run's late level without one does not itself fail;
            # otherwise the policy settles short of the optimum
            cause = ("terminated episode" if f > 0 and clean and classify(mdp, level, ref) != "fails"
                     else f"settles at {level / ref:.3f} of the optimum")
        rows.append({"group": d["group"], "run": d["run"], "final": value, "ratio": value / ref,
                     "terminated_final": f, "late_level_without_terminations": level,
                     "late_evals_without_terminations": clean, "verdict": verdict, "cause": cause,
                     "late_evals_with_termination": float(np.mean(d["terminated"][n // 2:] > 0))})
    return {"study": study, "mdp": mdp, "metric": METRIC[mdp], "reference": ref, "runs": rows,
            "_curves": runs}


def group_table(diag: dict) -> list[dict]:
    from experiments.engine.stats import iqm_ci

    out = []
    for g in sorted({r["group"] for r in diag["runs"]}):
        rs = [r for r in diag["runs"] if r["group"] == g]
        # higher is better for the interval: x / x*, or L1* / L1 on MDP-1
        score = [r["ratio"] if diag["mdp"] == 2 else 1.0 / r["ratio"] for r in rs]
        out.append({"group": g, "runs": len(rs), "score_iqm": iqm_ci(score),
                    "fails": sum(r["verdict"] == "fails" for r in rs),
                    "succeeds": sum(r["verdict"] == "succeeds" for r in rs),
                    "short_by_termination": sum(r["cause"] == "terminated episode" for r in rs),
                    "late_evals_with_termination": float(np.mean([r["late_evals_with_termination"] for r in rs]))})
    return out


def plot(diags: list[dict], out: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    fig, axes = plt.subplots(1, len(diags), figsize=(5.5 * len(diags), 4))
    for ax, d in zip(np.atleast_1d(axes), diags):
        f = np.concatenate([c["terminated"][len(c["terminated"]) // 2:] for c in d["_curves"]])
        m = np.concatenate([c["metric"][len(c["metric"]) // 2:] for c in d["_curves"]])
        ax.scatter(f + np.random.default_rng(0).uniform(-0.006, 0.006, f.size), m, s=5, alpha=0.4)
        ax.axhline(d["reference"] * (FAIL[d["mdp"]]), color="r", ls="--", lw=0.8, label="fails beyond")
        ax.axhline(d["reference"] * (SUCCEED[d["mdp"]]), color="g", ls="--", lw=0.8, label="succeeds within")
        ax.set_xlabel("fraction of the 25 evaluation episodes that terminated")
        ax.set_ylabel(d["metric"] + (" (log)" if d["mdp"] == 1 else ""))
        if d["mdp"] == 1:
            ax.set_yscale("log")
        ax.set_title(f"MDP-{d['mdp']}: late evaluations of every run")
        ax.legend(fontsize=8)
    fig.tight_layout()
    names.append("termination_vs_metric.png")
    fig.savefig(os.path.join(out, names[-1]), dpi=90)
    plt.close(fig)

    for d in diags:
        groups = [g["group"] for g in d["groups"]]
        ncols = min(4, len(groups))
        nrows = -(-len(groups) // ncols)
        fig, axes = plt.subplots(nrows, ncols, figsize=(3.0 * ncols, 2.6 * nrows), sharey=True, squeeze=False)
        for ax in axes.flat[len(groups):]:
            ax.axis("off")
        for ax, g in zip(axes.flat, groups):
            for c, r in zip(d["_curves"], d["runs"]):
                if c["group"] != g:
                    continue
                style = "r-" if r["verdict"] == "fails" else ("-" if r["verdict"] == "succeeds" else "y-")
                ax.plot(c["env_steps"] / 1e3, c["metric"] / d["reference"], style, lw=0.8)
            ax.set_title(g.replace("_c1-1", ""), fontsize=8)
            ax.set_xlabel("env steps (k)")
            if d["mdp"] == 1:
                ax.set_yscale("log")
        for ax in axes[:, 0]:
            ax.set_ylabel(f"{d['metric']} / {'L1*' if d['mdp'] == 1 else 'x*'} (red: fails)", fontsize=8)
        fig.tight_layout()
        names.append(f"curves_mdp{d['mdp']}.png")
        fig.savefig(os.path.join(out, names[-1]), dpi=72)
        plt.close(fig)
    return names


def report(diags: list[dict], figures: list[str]) -> str:
    lines = ["# Why some seeds fail (issue 39's diagnosis)", "",
             "Made by `python -m experiments.studies.seed_failures` from the committed run CSVs; nothing trained.",
             "A run fails when its final L1_T > 1.1 L1* (MDP-1) or x_T < 0.95 x* (MDP-2), succeeds at <= 1.05 L1* /",
             ">= 0.98 x*. `terminated`: the fraction of the final evaluation's 25 episodes that ended early;",
             "`late level`: the run's median metric over its late evaluations (second half of training) in which no",
             "episode ended early (their count in brackets). A failure is put down to a terminated episode when that",
             "level does not fail by itself. IQM: the interquartile mean over seeds with a 95 % bootstrap interval",
             "(experiments.engine.stats; 2,000 resamples).", ""]
    for d in diags:
        ref = "L1*" if d["mdp"] == 1 else "x*"
        lines += [f"## MDP-{d['mdp']} ({d['study']}, {ref} = {d['reference']:.4g})", "",
                  "| group | fails | succeeds | short of success by a terminated episode | late evaluations with a termination "
                  f"| IQM of {'L1* / L1_T' if d['mdp'] == 1 else 'x_T / x*'} [95 % CI] |",
                  "|---|---|---|---|---|---|"]
        for g in d["groups"]:
            lines.append(f"| {g['group']} | {g['fails']} of {g['runs']} | {g['succeeds']} | {g['short_by_termination']} "
                         f"| {g['late_evals_with_termination']:.0%} | {g['score_iqm']['iqm']:.3f} "
                         f"[{g['score_iqm']['ci_low']:.3f}, {g['score_iqm']['ci_high']:.3f}] |")
        lines += ["", "| run | final | / " + ref + " | terminated | late level | verdict | cause |",
                  "|---|---|---|---|---|---|---|"]
        for r in d["runs"]:
            if r["verdict"] != "succeeds":
                lines.append(f"| {r['group']}/{r['run']} | {r['final']:.4g} | {r['ratio']:.3f} | "
                             f"{r['terminated_final']:.2f} | {r['late_level_without_terminations']:.4g} "
                             f"({r['late_evals_without_terminations']}) | {r['verdict']} | {r['cause']} |")
        lines.append("")
    lines += [f"![{f}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    p = ArgumentParser(prog="python -m experiments.studies.seed_failures",
                       description="Classify every run of the committed paper studies by its final "
                       "evaluation and tell a terminated evaluation episode from a policy that did not "
                       "converge. Reads run CSVs only; trains nothing.")
    p.add_argument("--studies", nargs="+", default=list(STUDIES), metavar="DIR",
                   help="study folders (default: results/paper-mdp1 results/paper-mdp2)")
    p.add_argument("--out", default="results/seed-failures", metavar="DIR",
                   help="where summary.json, report.md and the figures go (default results/seed-failures)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    for s in args.studies:
        if not os.path.isdir(os.path.join(s, "groups")):
            p.error(f"--studies: {s!r} is not a study folder (no groups/ inside)")
    try:
        os.makedirs(args.out, exist_ok=True)
        diags = [diagnose(s) for s in args.studies]
        for d in diags:  # the per-group table (its bootstrap intervals) once, for the figures, report and summary
            d["groups"] = group_table(d)
    except (OSError, ValueError, KeyError) as e:
        print(f"seed_failures: {e}", file=sys.stderr)
        raise SystemExit(2)
    figures = [] if args.no_plots else plot(diags, args.out)
    summary = {"studies": [{k: v for k, v in d.items() if k != "_curves"} for d in diags]}
    write_json(os.path.join(args.out, "summary.json"), summary)
    write_atomic(os.path.join(args.out, "report.md"), report(diags, figures))
    for d in diags:
        for g in d["groups"]:
            print(f"MDP-{d['mdp']} {g['group']}: {g['fails']} of {g['runs']} fail, {g['succeeds']} succeed "
                  f"({g['short_by_termination']} short of success by a terminated episode)")
    return summary


if __name__ == "__main__":
    main()
