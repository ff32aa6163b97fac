"""The guided-tour notebooks: committed stripped, and each runs top to bottom.

The execution tests run every notebook in small-budget mode (TEMPORL_SMALL=1)
in a fresh kernel, with experiments/run_notebooks.py's figure check (axis
labels and titles). They take minutes, not seconds (a kernel start, the jax
import and the compilations of a training run per notebook), so they are
marked ``slow``; with ``-n 2`` they spread over both workers.
"""

import json
from pathlib import Path

import nbformat
import pytest

from experiments import run_notebooks as rn

NOTEBOOKS = ["01_pulse_physics", "02_environments", "03_train_and_evaluate", "04_paper_results"]


@pytest.fixture
def kernel_env(monkeypatch):
    for name, value in rn.kernel_environment(small=True).items():
        monkeypatch.setenv(name, value)


def test_the_four_notebooks_exist_and_are_stripped():
    found = [p.stem for p in rn.find_notebooks()]
    assert found == NOTEBOOKS
    for path in rn.find_notebooks():
        nb = nbformat.read(path, as_version=4)
        nbformat.validate(nb)
        assert nb.metadata["kernelspec"]["name"] == "python3", path.name
        assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# "), path.name
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None, f"{path.name}: outputs not stripped"
        assert "SMALL" in "".join(c.source for c in nb.cells if c.cell_type == "code"), path.name


def test_find_notebooks_by_prefix():
    assert [p.stem for p in rn.find_notebooks(["02", "04_paper_results"])] == [NOTEBOOKS[1], NOTEBOOKS[3]]
    with pytest.raises(SystemExit, match="no notebook matches"):
        rn.find_notebooks(["99"])


def _tiny_notebook(tmp_path, code):
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [nbformat.v4.new_code_cell(code)]
    path = tmp_path / "tiny.ipynb"
    nbformat.write(nb, path)
    return path


def test_figure_check_rejects_unlabelled_figures(tmp_path, kernel_env):
    code = (
        "import os, matplotlib.pyplot as plt\n"
        "assert os.environ['TEMPORL_SMALL'] == '1'\n"
        "fig, (a, b) = plt.subplots(1, 2, sharey=True)\n"
        "a.plot([0, 1], [0, 1]); a.set(xlabel='time (ps)', ylabel='intensity', title='labelled')\n"
        "b.plot([0, 1], [1, 0]); b.set(title='no x label, y label shared')\n"
        "plt.show()\n"
        "fig, ax = plt.subplots(); im = ax.imshow([[0, 1]]); fig.colorbar(im)\n"
    )
    ok, seconds, error = rn.run_notebook(_tiny_notebook(tmp_path, code), timeout=120, save_dir=tmp_path / "out")
    assert not ok
    assert "no x label, y label shared: no x label" in error
    assert "y label shared: no y label" not in error  # a shared y axis may carry the label
    assert "figure 2" in error and "no title" in error and "colorbar 1 has no label" in error
    saved = json.loads((tmp_path / "out" / "tiny.ipynb").read_text())
    assert len(saved["cells"]) == 1  # the injected check cells are not saved


@pytest.mark.slow
@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs_in_small_mode(name, kernel_env):
    (path,) = rn.find_notebooks([name])
    ok, seconds, error = rn.run_notebook(path, timeout=600)
    assert ok, f"{name} failed after {seconds:.0f} s:\n{error}"
