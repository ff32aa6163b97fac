"""experiments.engine.stats: IQM, stratified bootstrap intervals, performance profiles."""

import numpy as np
import pytest

from experiments.engine import stats


def test_iqm_is_the_mean_of_the_middle_half():
    assert stats.iqm([5.0, 1.0, 3.0, 100.0, 2.0]) == pytest.approx((2 + 3 + 5) / 3)  # one failing run cut
    x = np.arange(10.0)
    assert stats.iqm(x) == pytest.approx(np.mean(x[2:8]))
    # tasks pool their runs
    assert stats.iqm([[1.0, 2.0], [3.0, 4.0, 5.0, 6.0]]) == pytest.approx(stats.iqm(np.arange(1.0, 7.0)))


def test_bootstrap_is_deterministic_brackets_the_iqm_and_stratifies():
    rng = np.random.default_rng(1)
    tasks = [rng.normal(0.0, 1.0, 5), rng.normal(10.0, 1.0, 5)]
    a = stats.stratified_bootstrap_ci(tasks, reps=300, seed=3)
    assert a == stats.stratified_bootstrap_ci(tasks, reps=300, seed=3)
    assert a[0] <= stats.iqm(tasks) <= a[1]
    # stratified: every resample keeps five runs per task, so the pooled mean never leaves the
    # mean of the task means' range as an unstratified resample could (all ten from one task)
    lo, hi = stats.stratified_bootstrap_ci(tasks, statistic=lambda ts: np.mean(np.concatenate(ts)), reps=500)
    assert 3.5 < lo < hi < 6.5


def test_interval_covers_a_known_mean_most_of_the_time():
    rng = np.random.default_rng(0)
    covered = 0
    for i in range(60):
        x = rng.normal(1.0, 1.0, 20)
        lo, hi = stats.stratified_bootstrap_ci(x, statistic=lambda ts: float(np.mean(ts[0])), reps=200, seed=i)
        covered += lo <= 1.0 <= hi
    assert covered >= 48  # nominal 95 %: 57 of 60 expected; percentile intervals undercover a little at n = 20


def test_performance_profile_falls_from_one_to_zero():
    frac, low, high = stats.performance_profile([0.1, 0.5, 0.9, 0.95], [0.0, 0.5, 0.92, 1.0], reps=200)
    np.testing.assert_allclose(frac, [1.0, 0.5, 0.25, 0.0])
    assert np.all(low <= frac) and np.all(frac <= high)


def test_bad_scores_are_refused_by_name():
    with pytest.raises(ValueError, match="not finite"):
        stats.iqm([1.0, np.nan])
    with pytest.raises(ValueError, match="at least one run"):
        stats.iqm([[1.0], []])
    with pytest.raises(ValueError, match="confidence"):
        stats.stratified_bootstrap_ci([1.0, 2.0], confidence=1.5)
    d = stats.iqm_ci([1.0, 2.0, 3.0, 4.0, 5.0], reps=100)
    assert d["runs"] == 5 and d["ci_low"] <= d["iqm"] == 3.0 <= d["ci_high"]
