"""experiments.studies.seed_failures: the per-seed diagnosis of the paper studies (issue 39)."""

import csv
import json
import os

import numpy as np
import pytest

from experiments.studies import seed_failures as SF

COLUMNS = ["chunk", "env_steps", "l1_T", "terminated"]


def _write_run(path, l1, terminated):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for i, (v, t) in enumerate(zip(l1, terminated)):
            w.writerow([i + 1, 1000 * (i + 1), v, t])


@pytest.fixture
def study(tmp_path, monkeypatch):
    monkeypatch.setattr(SF, "optimum_reference", lambda mdp: 3.2)
    root = tmp_path / "paper-mdp1"
    g = root / "groups" / "ppo_mdp1_c1-1_gamma0.7" / "runs"
    # converged at 3.25, the final evaluation holds one terminated episode of 25
    _write_run(str(g / "gamma0.7_seed0.csv"), [50, 10, 3.3, 3.25, 3.25, 27.0], [0, 0, 0, 0, 0, 0.04])
    # settles 20 % above L1*, nothing terminates
    _write_run(str(g / "gamma0.7_seed1.csv"), [50, 10, 3.9, 3.84, 3.85, 3.84], [0] * 6)
    # succeeds
    _write_run(str(g / "gamma0.7_seed2.csv"), [50, 10, 3.3, 3.25, 3.22, 3.21], [0, 0.04, 0, 0, 0, 0])
    return str(root)


def test_each_run_is_classified_with_its_cause(study):
    d = SF.diagnose(study)
    by_run = {r["run"]: r for r in d["runs"]}
    assert by_run["gamma0.7_seed0"]["verdict"] == "fails"
    assert by_run["gamma0.7_seed0"]["cause"] == "terminated episode"
    assert by_run["gamma0.7_seed0"]["late_level_without_terminations"] == pytest.approx(3.25)
    assert by_run["gamma0.7_seed1"]["verdict"] == "fails"
    assert by_run["gamma0.7_seed1"]["cause"].startswith("settles at 1.20")
    assert by_run["gamma0.7_seed2"]["verdict"] == "succeeds" and by_run["gamma0.7_seed2"]["cause"] == ""
    g, = SF.group_table(d)
    assert (g["fails"], g["succeeds"], g["short_by_termination"]) == (2, 1, 1)
    # late evaluations (second half: 3 of 6) with a termination: seed0 1 of 3, others none
    assert g["late_evals_with_termination"] == pytest.approx(np.mean([1 / 3, 0, 0]))


def test_the_command_writes_summary_report_and_figures(study, tmp_path, capsys):
    out = tmp_path / "out"
    SF.main(["--studies", study, "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["studies"][0]["groups"][0]["fails"] == 2
    report = (out / "report.md").read_text()
    assert "gamma0.7_seed0 | 27 |" in report and "terminated episode" in report
    assert (out / "termination_vs_metric.png").stat().st_size > 0 and (out / "curves_mdp1.png").exists()
    assert "2 of 3 fail" in capsys.readouterr().out


def test_a_folder_without_groups_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        SF.main(["--studies", str(tmp_path), "--out", str(tmp_path / "o")])
    assert e.value.code == 2 and "not a study folder" in capsys.readouterr().err
