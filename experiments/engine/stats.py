"""Aggregate statistics over seeds as RL reviewers ask for them (Agarwal et al., NeurIPS 2021).

With five seeds a median hides a failing run and an IQR of five values is
coarse. These are the field's standard summaries:

- the interquartile mean (IQM): the mean of the middle half of the scores,
  pooled over tasks (here a task is one study cell: a group, a laser cell);
  it moves when one run fails but is not dragged by it as the mean is;
- a 95 % *stratified* bootstrap interval for any aggregate: runs are
  resampled with replacement within each task, the aggregate recomputed, and
  the interval read off the percentiles (tasks keep their run counts);
- the performance profile: the fraction of runs whose score exceeds tau, for
  every tau of a grid, with its bootstrap band.

Pure NumPy, deterministic for a given ``seed``. Scores are "higher is better";
pass ``-L1`` or ``L1* / L1`` for a lower-is-better metric.
"""

from __future__ import annotations

import numpy as np

__all__ = ["iqm", "stratified_bootstrap_ci", "performance_profile", "iqm_ci"]

REPS = 2000  # bootstrap resamples: the interval's ends move by < 1 % of its width beyond this


def _tasks(scores) -> list[np.ndarray]:
    """``scores`` as a list of 1-D float arrays, one per task (a 1-D input is one task)."""
    if isinstance(scores, np.ndarray) and scores.ndim == 1 or (
            not isinstance(scores, np.ndarray) and scores and np.ndim(scores[0]) == 0):
        scores = [scores]
    tasks = [np.asarray(t, np.float64).ravel() for t in scores]
    if not tasks or any(t.size == 0 for t in tasks):
        raise ValueError("scores: every task needs at least one run")
    if any(not np.all(np.isfinite(t)) for t in tasks):
        raise ValueError("scores: not finite (drop diverged runs and say so, or score them explicitly)")
    return tasks


def iqm(scores) -> float:
    """Interquartile mean of the runs of every task pooled: the mean after
    cutting the lowest and highest floor(n / 4) of the n scores (scipy's
    ``trim_mean(x, 0.25)``, as rliable defines it: the middle 3 of 5 runs,
    the middle 5 of 10)."""
    from scipy.stats import trim_mean

    return float(trim_mean(np.concatenate(_tasks(scores)), 0.25))


def stratified_bootstrap_ci(scores, statistic=iqm, *, reps: int = REPS, confidence: float = 0.95,
                            seed: int = 0) -> tuple[float, float]:
    """The ``confidence`` percentile interval of ``statistic`` (a function of a
    list of per-task score arrays) under resampling runs within each task."""
    tasks = _tasks(scores)
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    if reps < 1:
        raise ValueError(f"reps must be >= 1, got {reps!r}")
    rng = np.random.default_rng(seed)
    draws = np.empty(reps)
    for r in range(reps):
        draws[r] = statistic([t[rng.integers(0, t.size, t.size)] for t in tasks])
    a = (1 - confidence) / 2
    low, high = np.quantile(draws, [a, 1 - a])
    return float(low), float(high)


def iqm_ci(scores, **kw) -> dict:
    """``{"iqm", "ci_low", "ci_high", "runs"}`` for a report cell."""
    tasks = _tasks(scores)
    low, high = stratified_bootstrap_ci(tasks, iqm, **kw)
    return {"iqm": iqm(tasks), "ci_low": low, "ci_high": high, "runs": int(sum(t.size for t in tasks))}


def performance_profile(scores, taus, *, reps: int = REPS, confidence: float = 0.95, seed: int = 0):
    """(fraction of runs with score > tau per tau, band low, band high): the
    run-score distribution of Agarwal et al., pooled over tasks, its band from
    the stratified bootstrap."""
    tasks = _tasks(scores)
    taus = np.asarray(taus, np.float64)

    def frac(ts):
        x = np.concatenate(ts)
        return (x[None, :] > taus[:, None]).mean(axis=1)

    rng = np.random.default_rng(seed)
    draws = np.stack([frac([t[rng.integers(0, t.size, t.size)] for t in tasks]) for _ in range(reps)])
    a = (1 - confidence) / 2
    return frac(tasks), np.quantile(draws, a, axis=0), np.quantile(draws, 1 - a, axis=0)
