"""The guided-tour notebooks: committed with their outputs, and each runs top to bottom.

The committed notebooks are what ``make notebooks`` saves (the real
settings, figures as PNG): every code cell ran, none failed, none in small
mode, each notebook shows figures, and all of them together stay a few MB.

The execution tests run every notebook in small-budget mode (TEMPORL_SMALL=1)
in a fresh kernel, with experiments/tools/run_notebooks.py's figure check (axis
labels and titles). They take minutes, not seconds (a kernel start, the jax
import and the compilations of a training run per notebook), so they are
marked ``slow``; with ``-n 2`` they spread over both workers.
"""

import json
import re
from pathlib import Path

import nbformat
import pytest

from experiments.tools import run_notebooks as rn

NOTEBOOKS = ["01_pulse_physics", "02_environments", "03_train_and_evaluate", "04_paper_results", "05_baselines",
             "06_robust_control", "07_your_laser"]


@pytest.fixture
def kernel_env(monkeypatch):
    for name, value in rn.kernel_environment(small=True).items():
        monkeypatch.setenv(name, value)


def test_the_four_notebooks_are_committed_with_their_outputs():
    found = [p.stem for p in rn.find_notebooks()]
    assert found == NOTEBOOKS
    total = 0
    for path in rn.find_notebooks():
        total += path.stat().st_size
        nb = nbformat.read(path, as_version=4)
        nbformat.validate(nb)
        assert nb.metadata["kernelspec"]["name"] == "python3", path.name
        assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# "), path.name
        code = [c for c in nb.cells if c.cell_type == "code"]
        # the first code cell sets the CPU speed settings before jax is imported
        first = code[0].source
        assert first.index("temporl_jax.configure_cpu()") < first.index("import jax"), path.name
        assert "SMALL" in "".join(c.source for c in code), path.name
        params = [c for c in code if "parameters" in c.metadata.get("tags", [])]
        assert len(params) == 1 and "import" not in params[0].source, f"{path.name}: one parameters cell"
        first_out = "".join(o.get("text", "") for o in code[0].outputs)
        assert "mode: False" in first_out, f"{path.name}: saved in small mode ({first_out.strip()!r}): make notebooks"
        counts = [c.execution_count for c in code]
        assert counts == list(range(1, len(code) + 1)), f"{path.name}: not executed top to bottom ({counts})"
        errors = [o for c in code for o in c.outputs if o.output_type == "error"]
        assert not errors, f"{path.name}: saved with an error: {errors[0].get('ename')}"
        images = [o for c in code for o in c.outputs if "image/png" in o.get("data", {})]
        assert images, f"{path.name}: no figure saved"
        assert all("execution" not in c.metadata for c in code), f"{path.name}: timing metadata"
    assert total < 4_000_000, f"notebooks total {total / 1e6:.1f} MB"


def _saved_text(name):
    nb = nbformat.read(rn.NOTEBOOK_DIR / f"{name}.ipynb", as_version=4)
    return "".join(o.get("text", "") + o.get("data", {}).get("text/markdown", "")
                   for c in nb.cells if c.cell_type == "code" for o in c.outputs)


def test_the_committed_notebooks_show_the_trained_agents():
    """Issue 29: notebook 03 tests the paper-mdp2 study's SAC export (700k steps) at the study's x_T
    (~0.865, x* 0.8706), 05 rolls it out beside the baselines, 06 runs the drift study's FROG SAC export."""
    nb03 = _saved_text("03_train_and_evaluate")
    assert re.search(r"from results/paper-mdp2/policies/sac_mdp2_c1-1_gamma0.7: \d+ seed\(s\) x 700,\d{3} env steps",
                     nb03)
    # the mean over 100 episodes moves with the few starts that terminate early (0-4 %); the median hardly
    x_t = re.search(r"Sigma \(training distribution\): median over \d+ seed\(s\) of the mean x_T over 100 "
                    r"episodes: ([0-9.]+) \(IQR [0-9.]+\); median over all episodes ([0-9.]+)", nb03)
    assert x_t and float(x_t.group(1)) >= 0.8 and 0.85 <= float(x_t.group(2)) <= 0.871, x_t
    nb05 = _saved_text("05_baselines")
    x_50 = re.search(r"live: SAC export, \d+ seed\(s\) x 64 starts from rho0: x after 50 steps median ([0-9.]+)",
                     nb05)
    assert x_50 and float(x_50.group(1)) >= 0.85, x_50
    nb06 = _saved_text("06_robust_control")
    assert "loaded SAC on TempoRL-MDP2-FROG from results/drift/policies/sac_mdp2_c1-1_adaptive-frog" in nb06


def test_parameters_cells_name_the_inputs():
    sources = {p.stem: [c for c in nbformat.read(p, as_version=4).cells if c.cell_type == "code"]
               for p in rn.find_notebooks()}
    for name in NOTEBOOKS[:3]:
        (params,) = [c.source for c in sources[name] if "parameters" in c.metadata.get("tags", [])]
        assert "SPECTRUM_CSV = None" in params and "GAIN_TXT = None" in params, name
    (params,) = [c.source for c in sources[NOTEBOOKS[3]] if "parameters" in c.metadata.get("tags", [])]
    assert "RESULTS_DIR = None" in params


def test_saved_streams_keep_the_final_state_of_progress_bars():
    out = [nbformat.v4.new_output("stream", name="stderr", text="\rsac:   0%"),
           nbformat.v4.new_output("stream", name="stderr", text="\rsac: 100%\n"),
           nbformat.v4.new_output("stream", name="stdout", text="done\n"),
           nbformat.v4.new_output("stream", name="stderr", text="a\rb\nc\n")]
    assert [(o["name"], o["text"]) for o in rn._coalesce_streams(out)] == [
        ("stderr", "sac: 100%\n"), ("stdout", "done\n"), ("stderr", "b\nc\n")]


def _panel_cells():
    nb = nbformat.read(rn.NOTEBOOK_DIR / "01_pulse_physics.ipynb", as_version=4)
    code = [c.source for c in nb.cells if c.cell_type == "code"]
    i = next(i for i, src in enumerate(code) if "def show_pulse" in src)
    return code[0], code[i:i + 2]


@pytest.mark.slow
def test_panel_degrades_without_ipywidgets(tmp_path, kernel_env):
    """Notebook 01's interactive panel where ipywidgets cannot be imported:
    a note and the static figure, no error."""
    imports, panel = _panel_cells()
    setup = (
        "import sys\n"
        "sys.modules['ipywidgets'] = None  # import ipywidgets now raises ImportError\n"
        "from temporl_jax.physics import constants as K, pulse, spectra\n"
        "model = pulse.build_pulse_model(spectra.default_spectrum())\n"
        "t, tl = np.asarray(model.time_ps), np.asarray(model.target)\n"
        "LOW, HIGH = np.array(K.BOUNDS_LOW_PS), np.array(K.BOUNDS_HIGH_PS)\n"
        "c_best = (LOW + HIGH) / 2\n"
    )
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [nbformat.v4.new_code_cell(src) for src in (imports, setup, *panel)]
    path = tmp_path / "panel.ipynb"
    nbformat.write(nb, path)
    ok, seconds, error = rn.run_notebook(path, timeout=300, save_dir=tmp_path / "out")
    assert ok, error
    saved = nbformat.read(tmp_path / "out" / "panel.ipynb", as_version=4)
    text = "".join(o.get("text", "") for c in saved.cells for o in c.outputs)
    assert "ipywidgets is not installed" in text
    assert any("image/png" in o.get("data", {}) for o in saved.cells[-1].outputs)


def test_inplace_saves_only_the_real_settings(capsys):
    """The committed notebooks show the real settings: --inplace with --small is refused before any kernel starts."""
    with pytest.raises(SystemExit):
        rn.main(["--small", "--inplace", "03"])
    assert "--inplace saves the committed notebooks" in capsys.readouterr().err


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
