"""report.md cites only documents in the repository (issue 29): the shared
spec's PHYSICS.md is not one, so its two facts are stated in the text."""

import re
import shutil

from conftest import ROOT
from experiments.reports import report

# a document named like a file: NAME.md / NAME.py / ... with an optional section sign
_CITED = re.compile(r"\b([\w./-]+\.(?:md|py|json|txt|csv))\b")


def _cited_files(text: str) -> set:
    return {m for m in _CITED.findall(text) if not m.startswith(("http", "figures/"))}


def test_a_generated_report_cites_only_repository_files(tmp_path):
    out = tmp_path / "paper-mdp2"
    shutil.copytree(ROOT / "results" / "paper-mdp2", out)
    text = open(report.write_report(str(out), figures=False, test_time=False, log=lambda m: None)).read()
    assert "PHYSICS.md" not in text
    assert "a key its environment never read" in text and "python -m temporl_jax optimum" in text
    for name in _cited_files(text):
        # what the report names is in the repository, or a file of the sweep folder itself
        assert (ROOT / name).exists() or (out / name).exists(), name


def test_committed_reports_cite_no_outside_document():
    reports = sorted((ROOT / "results").rglob("report.md"))
    assert len(reports) >= 6
    for path in reports + [ROOT / "README.md", ROOT / "results" / "README.md", *(ROOT / "docs").glob("*.md")]:
        assert "PHYSICS.md" not in path.read_text(encoding="utf-8"), path
