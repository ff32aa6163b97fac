"""experiments/reports/intervals.py: IQM and bootstrap intervals beside the reports' medians."""

import json
import os

import numpy as np
import pytest

from experiments.engine import folder, stats
from experiments.reports import claims, intervals


def test_summary_is_reproducible_and_brackets_the_iqm():
    v = [3.21, 3.33, 3.20, 30.4, 72.7]
    a, b = intervals.summary(v), intervals.summary(list(v))
    assert a == b  # the fixed seed: a regenerated report has the same bytes
    assert a["ci_low"] <= a["iqm"] <= a["ci_high"]
    assert a["iqm"] == pytest.approx(np.mean(sorted(v)[1:4]))
    assert intervals.summary([np.nan, np.inf]) is None
    assert intervals.summary([1.0, np.nan, 2.0, 3.0])["runs"] == 3  # non-finite runs left out


def _folder(tmp_path, finals, diverged):
    gdir = tmp_path / "groups" / "g"
    gdir.mkdir(parents=True)
    rows = [[0.7, s] for s in range(len(finals))] + [[0.9, 0]]
    done = {"rows": rows, "diverged_at": diverged + [None], "final": {"l1_T": finals + [99.0]},
            "format_version": folder.FORMAT_VERSION}
    (gdir / "done.json").write_text(json.dumps(done))
    return str(tmp_path)


def test_attach_reads_the_rows_gamma_and_leaves_diverged_seeds_out(tmp_path):
    out = _folder(tmp_path, [3.0, 3.5, 4.0, 50.0, 5.0], [None, None, None, 7, None])
    (r,) = intervals.attach(out, [{"group": "g", "gamma": 0.7, "mdp": 1, "algo": "sac"}])
    assert r["l1_T_runs"] == [3.0, 3.5, 4.0, 5.0]  # the diverged seed and the other gamma's run are not in it
    want = stats.iqm_ci([3.0, 3.5, 4.0, 5.0], seed=intervals.SEED)
    assert (r["l1_T_iqm"], r["l1_T_ci_low"], r["l1_T_ci_high"]) == (want["iqm"], want["ci_low"], want["ci_high"])


def _row(gamma, med, lo, hi):
    return {"algo": "sac", "mdp": 1, "c1": 1.0, "c2": 1.0, "gamma": gamma, "l1_T_median": med, "l1_T_iqr": 0.01,
            "l1_T_iqm": med, "l1_T_ci_low": lo, "l1_T_ci_high": hi}


def test_gamma_claim_reads_intervals_not_the_iqr():
    # medians 1.0 apart and IQRs of 0.01: the IQR rule says a clear lead; overlapping intervals say not
    (line,) = claims.gamma_lines([_row(0.7, 3.0, 2.5, 4.5), _row(0.9, 4.0, 3.5, 6.0)])
    assert "intervals overlap, **no clear difference**" in line
    (line,) = claims.gamma_lines([_row(0.7, 3.0, 2.5, 3.2), _row(0.9, 4.0, 3.5, 6.0)])
    assert "intervals disjoint" in line and "no clear difference" not in line


def test_performance_profile_figure(tmp_path):
    path = intervals.profile_figure(str(tmp_path / "p.png"), {"A": [[1.0, 2.0, 3.0]], "B": [[2.0, 2.5], [4.0]]},
                                    label="L1", lower=True, title="t")
    assert os.path.getsize(path) > 1000
