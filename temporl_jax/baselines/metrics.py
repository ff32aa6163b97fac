"""The study's numbers from shot traces (host side, numpy).

Per batch of runs (starts x shots): best-so-far x and current x after k shots,
shots to reach a fraction of x*, and the one-step changes of the knobs
between successive laser settings, as the paper's Figure 1 (% of the
previous value, in ps^n) and Figure 2 (% of the knob's range) show them,
with the fraction of steps over 10% of the range. Every statistic is the
median and interquartile range over starts (or over steps).
"""

from __future__ import annotations

import math

import numpy as np

from temporl_jax.baselines.core import SAFE_STEP

KNOBS = ("gdd", "tod", "fod")
THRESHOLDS = (0.98, 0.995)
# Fixed histogram bins, so that runs can be pooled and drawn later: % of the
# range in 2.5% bins (edges at +-10 exactly); % of the previous value in 5%
# bins over [-200, 200] (values beyond land in the end bins).
RANGE_EDGES = np.linspace(-100.0, 100.0, 81)
PREV_EDGES = np.linspace(-200.0, 200.0, 81)
OVER_TOL = 1e-6  # a step counts as over 10% of the range when |d| > 0.1 + this


def clean(x):
    """JSON-safe: numpy to Python, NaN and infinities to None."""
    if isinstance(x, dict):
        return {k: clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return clean(x.tolist())
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def quartiles(a, axis=None) -> dict:
    """{"median", "q25", "q75"} of ``a`` (infinities count as values: a median
    of shots-to-target is infinite when most starts never get there)."""
    a = np.asarray(a, np.float64)
    with np.errstate(invalid="ignore"):  # inf - inf between two never-reached starts: NaN, stored as None
        q = np.percentile(a, [50, 25, 75], axis=axis)
    return {"median": q[0], "q25": q[1], "q75": q[2]}


def report_ks(budget: int) -> list[int]:
    """The shot counts k at which the summary quotes x: 1, 5, 10, 20, 50, 100,
    200, 500, 1000 up to the budget, and the budget itself."""
    ks = [k for k in (1, 5, 10, 20, 50, 100, 200, 500, 1000) if k <= budget]
    return ks if ks[-1] == budget else ks + [budget]


def curve_ks(budget: int, n: int = 48) -> np.ndarray:
    """About ``n`` log-spaced shot counts in [1, budget] for x-vs-shots curves."""
    return np.unique(np.round(np.geomspace(1, budget, n)).astype(int))


def best_so_far(values) -> np.ndarray:
    return np.maximum.accumulate(np.asarray(values, np.float64), axis=-1)


def shots_to(values, target) -> np.ndarray:
    """Per start, the first shot (1-based) whose x reaches ``target``; inf if none."""
    hit = np.asarray(values) >= target
    first = np.argmax(hit, axis=-1) + 1.0
    return np.where(hit.any(axis=-1), first, np.inf)


def steps(points, low_ps, high_ps):
    """One-step changes between successive settings of each run: (% of the
    knob's range, % of its previous value), each shaped (S, B - 1, 3)."""
    p = np.asarray(points, np.float64)
    d = np.diff(p, axis=1)
    low, high = np.asarray(low_ps, np.float64), np.asarray(high_ps, np.float64)
    knobs = low + p * (high - low)
    with np.errstate(divide="ignore", invalid="ignore"):
        prev = 100.0 * np.diff(knobs, axis=1) / np.abs(knobs[:, :-1])
    return 100.0 * d, prev


def step_stats(range_pct, prev_pct) -> dict:
    """Fractions of steps over 10% of the range (per knob and on any knob) and
    quartiles of the absolute changes, over all steps of all starts."""
    r = np.abs(range_pct).reshape(-1, 3)
    p = np.abs(prev_pct).reshape(-1, 3)
    over = r > 100.0 * (SAFE_STEP + OVER_TOL)
    out = {"n": int(r.shape[0]), "over_10pct": {k: float(over[:, i].mean()) if r.size else math.nan
                                                 for i, k in enumerate(KNOBS)}}
    out["over_10pct"]["any"] = float(over.any(axis=1).mean()) if r.size else math.nan
    out["max_range_pct"] = float(r.max()) if r.size else math.nan
    out["abs_range_pct"] = {k: quartiles(r[:, i]) for i, k in enumerate(KNOBS)} if r.size else {}
    out["abs_prev_pct"] = {k: quartiles(p[:, i][np.isfinite(p[:, i])]) for i, k in enumerate(KNOBS)} if r.size else {}
    return out


def histograms(range_pct, prev_pct) -> dict:
    """Counts on the fixed bins, per knob (figures pool and draw these)."""
    r = np.asarray(range_pct).reshape(-1, 3)
    p = np.asarray(prev_pct).reshape(-1, 3)
    out = {"range_edges": RANGE_EDGES, "prev_edges": PREV_EDGES, "range": {}, "prev": {}}
    for i, k in enumerate(KNOBS):
        out["range"][k] = np.histogram(np.clip(r[:, i], -99.99, 99.99), RANGE_EDGES)[0]
        pk = p[:, i][np.isfinite(p[:, i])]
        out["prev"][k] = np.histogram(np.clip(pk, -199.99, 199.99), PREV_EDGES)[0]
    return out


def summarise(values, points, x_star: float, low_ps, high_ps, *, start_points=None, arrived=None) -> dict:
    """Everything the summary and the figures need from one batch of runs.

    ``values`` (S, B) and ``points`` (S, B, 3) of every shot; ``start_points``
    (S, 3): a setting before the first shot that counts for the step
    statistics (the RL policies' start; the optimisers shoot their start
    first); ``arrived`` (S, B) bool: False marks ramp shots."""
    values = np.asarray(values, np.float64)
    points = np.asarray(points, np.float64)
    S, B = values.shape
    best = best_so_far(values)
    ks = report_ks(B)
    out = {
        "n_starts": S, "budget": B,
        "best_x": {str(k): quartiles(best[:, k - 1]) for k in ks},
        "current_x": {str(k): quartiles(values[:, k - 1]) for k in ks},
        "best_x_final": quartiles(best[:, -1]),
        "best_over_x_star": quartiles(best[:, -1] / x_star),
        "per_start_best_x": best[:, -1],
        "shots_to": {},
    }
    for t in THRESHOLDS:
        n = shots_to(values, t * x_star)
        out["shots_to"][str(t)] = dict(quartiles(n), reached=float(np.isfinite(n).mean()))
    path = points if start_points is None else np.concatenate([np.asarray(start_points)[:, None], points], 1)
    r, p = steps(path, low_ps, high_ps)
    out["steps"] = step_stats(r, p)
    out["ramp_fraction"] = 0.0 if arrived is None else float(1.0 - np.asarray(arrived).mean())
    ck = curve_ks(B)
    out["curve"] = {"k": ck, "best": quartiles(best[:, ck - 1], axis=0), "current": quartiles(values[:, ck - 1], axis=0)}
    out["histograms"] = histograms(r, p)
    return out

