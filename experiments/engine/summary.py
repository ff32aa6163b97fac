"""A sweep's summary.json: one row per (algo, MDP, c, gamma), medians over seeds.

Each row holds the median and IQR over seeds of the final evaluation's
episode means (``SUMMARY_METRICS`` and the ``ood_*`` ones), the budget and
wall time of its group, the published values beside it and, for MDP-2, the
first evaluation at which the median x_T reaches the paper's SAC, and the
model's optimum x* for the group's environment (``x_star``, where it came
from in ``x_star_source``) with ``x_T_over_x_star_median`` / ``_iqr``, the
final x_T as a fraction of it (``env_x_star`` below: the
committed results/optimum table where it has the laser, else computed once
and kept in ``<out>/x_star.json``). A run
whose metrics became NaN or infinite (``folder.diverged_at``) is counted in
``seeds_diverged`` (seed and chunk) and left out of the medians, which are
over the ``seeds_finite`` others; ``seeds`` counts them all.
"""

from __future__ import annotations

import os

import numpy as np

from experiments.engine import folder, paper
from experiments.engine.folder import read_csv, run_csv_name
from temporl_jax.runtime.files import fmt_number, read_json, write_json
from temporl_jax.physics.optimum import LASER_FIELDS

SUMMARY_METRICS = ("fwhm_T", "x_T", "l1_T", "return", "length", "terminated")


def median_iqr(values):
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None, None
    q25, q50, q75 = np.percentile(v, [25, 50, 75])
    return float(q50), float(q75 - q25)


# The x*(xi) table of the optimum study, read where a group's laser is on it (a data file, not a study's code).
X_STAR_TABLE = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                            "results", "optimum", "summary.json")


def env_x_star(env_id: str, env_kwargs: dict | None = None, *, table: str | None = X_STAR_TABLE,
               cache: str | None = None, log=print) -> dict:
    """x* for an environment's laser, spectrum and knob bounds, for quoting
    x_T / x* (``temporl_jax.physics.optimum.x_star_lookup``: the ``table`` file where
    it holds the laser, else ``cache``, else computed and added to it).
    ``x_star`` is None, and ``source`` says why, for environments without a
    laser (probes) or whose laser is drawn per episode (no single optimum)."""
    import temporl_jax
    from temporl_jax.physics.optimum import x_star_lookup

    _, params = temporl_jax.make(env_id, **(env_kwargs or {}))
    if getattr(params, "laser", None) is None or getattr(params, "model", None) is None:
        return {"x_star": None, "source": f"{env_id} has no laser"}
    laser = {k: float(getattr(params.laser, k)) for k in LASER_FIELDS}
    if getattr(params, "xi_low", None) is not None:
        return {"x_star": None, "source": "the laser drifts within an episode: no single x*", "laser": laser}
    rows = read_json(table) if table and os.path.exists(table) else None
    found = x_star_lookup(params.model, params.laser, bounds_low_ps=params.bounds_low_ps,
                          bounds_high_ps=params.bounds_high_ps, table=rows, cache=cache,
                          log=lambda m: log(f"{m} for {env_id} {env_kwargs or {}}"))
    source = str(found.source)
    where = {"table": "results/optimum/summary.json" if table == X_STAR_TABLE else table,
             "cache": cache}.get(source, cache or "temporl_jax.physics.optimum.find_optimum")
    return {"x_star": float(found.x_star), "source": where, "laser": laser,
            "state": [float(v) for v in found.state], "fwhm_ps": float(found.fwhm_ps)}


def group_x_star(result: dict, gdir: str, log=print) -> dict:
    """x* of a finished group's environment (``env_x_star``), cached beside
    the groups in ``<out>/x_star.json`` where it is computed; x_star None
    for a done.json without its environment, or an environment without a
    single optimum."""
    if "env_id" not in result:
        return {"x_star": None, "source": "done.json names no environment"}
    out = os.path.dirname(os.path.dirname(os.path.normpath(gdir)))  # as the sweep was given it
    return env_x_star(result["env_id"], result.get("env_kwargs") or {}, cache=os.path.join(out, folder.X_STAR),
                      log=log)


def summarize_group(result: dict, gdir: str) -> list[dict]:
    """One summary row per gamma of a finished group (its done.json)."""
    rows = result["rows"]
    diverged = list(result["diverged_at"])
    optimum = group_x_star(result, gdir)
    out = []
    for gamma in sorted({g for g, _ in rows}):
        idx = [i for i, (g, _) in enumerate(rows) if g == gamma]
        finite = [i for i in idx if diverged[i] is None]
        seeds = [rows[i][1] for i in idx]
        row = {
            "algo": result["algo"], "mdp": result["mdp"], "gamma": gamma, "c1": result["c1"], "c2": result["c2"],
            "seeds": len(seeds), "seed_list": seeds, "seeds_finite": len(finite),
            "seeds_diverged": [{"seed": rows[i][1], "chunk": diverged[i]} for i in idx if diverged[i] is not None],
            **{k: result[k] for k in ("variant", "obs", "env_id") if "variant" in result},
            "steps": result["env_steps"], "wall_s": result["wall_s"],
            "group": result["name"], "group_runs": len(rows),
            # the group's figures: all its gammas and seeds train together in one jit
            "env_steps_per_s": len(rows) * result["env_steps"] / max(result["wall_s"], 1e-9),
            "machine": result["machine"],
        }
        for m in sorted(result["final"]):
            if m in SUMMARY_METRICS or m.startswith("ood_"):
                med, iqr = median_iqr([result["final"][m][i] for i in finite])
                row[f"{m}_median"], row[f"{m}_iqr"] = med, iqr
        if result["mdp"] == 2:
            series = [read_csv(os.path.join(gdir, "runs", run_csv_name(gamma, rows[i][1]))) for i in finite]
            hit = np.zeros(0, int)
            if series:
                x = np.median(np.stack([r["x_T"] for r in series]), axis=0)
                hit = np.nonzero(x >= paper.X_TARGET)[0]
            row["first_step_x_T_0856"] = int(series[0]["env_steps"][hit[0]]) if hit.size else None
        xs = optimum["x_star"]
        row["x_star"], row["x_star_source"] = xs, optimum["source"]
        ok = xs is not None and row.get("x_T_median") is not None
        row["x_T_over_x_star_median"] = row["x_T_median"] / xs if ok else None
        row["x_T_over_x_star_iqr"] = row["x_T_iqr"] / xs if ok else None
        row["paper"] = {k: v._asdict() for k, v in
                        paper.published(result["mdp"], result["c1"], result["c2"], gamma, result["algo"]).items()}
        out.append(row)
    return out


def write_summary(out: str, groups: list, results: dict) -> list[dict]:
    """summary.json of the finished ``groups`` (objects with a ``name``) in ``results``."""
    rows = []
    for g in groups:
        if g.name in results:
            rows.extend(summarize_group(results[g.name], folder.group_dir(out, g.name)))
    write_json(os.path.join(out, folder.SUMMARY), rows)
    return rows


def diverged_runs(rows: list[dict]) -> list[str]:
    """'group gamma G seed S (chunk C)' for every diverged run of the summary rows."""
    return [f"{r['group']} gamma {fmt_number(r['gamma'])} seed {d['seed']} (non-finite from chunk {d['chunk']})"
            for r in rows for d in r.get("seeds_diverged", [])]


def print_rows(rows: list[dict], out: str, seconds: float):
    print(f"[sweep] {len(rows)} rows in {os.path.join(out, 'summary.json')} ({seconds:.0f} s)")
    for r in rows:
        line = f"  {r['algo']:>4} mdp{r['mdp']} c=({fmt_number(r['c1'])},{fmt_number(r['c2'])}) " \
               f"gamma {fmt_number(r['gamma'])}" + (f" {r['variant']}" if r.get("variant") else "") + ":"
        for m in ("return", "fwhm_T", "x_T", "l1_T"):
            if r.get(f"{m}_median") is not None:
                line += f" {m} {r[f'{m}_median']:.4g} ({r[f'{m}_iqr']:.2g})"
        if r.get("seeds_diverged"):
            line += f"; {len(r['seeds_diverged'])} of {r['seeds']} seeds diverged"
        print(line)
