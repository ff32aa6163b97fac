"""The physicists' CLI: python -m temporl_jax pulse."""

import json
import subprocess
import sys

import pytest

from temporl_jax.cli import pulse_main


def test_json_output_schema_and_values(capsys, tmp_path):
    states = tmp_path / "s.json"
    states.write_text(json.dumps([[0.5, 0.5, 0.5], [0.512, 0.497, 0.529]]))
    pulse_main(["--json", "--states", str(states), "--knobs", "267.422", "-2.384", "0.0954893"])
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"tl_fwhm_ps", "results"}
    assert len(out["results"]) == 3
    for r in out["results"]:
        assert set(r) == {"control", "fwhm_ps", "peak_intensity_ratio", "l1_to_tl"}
        assert len(r["control"]) == 3
    # the centre given normalised and the same point in physical units agree
    a, _, c = out["results"]
    assert a["fwhm_ps"] == pytest.approx(c["fwhm_ps"], rel=1e-5)
    assert out["results"][1]["peak_intensity_ratio"] > a["peak_intensity_ratio"]  # near x*
    assert abs(out["tl_fwhm_ps"] / 1.418 - 1) < 0.01


def test_measured_files_and_plot(measured_paths, tmp_path, capsys):
    png = tmp_path / "p.png"
    pulse_main(["--json", "--spectrum", str(measured_paths[0]), "--gain", str(measured_paths[1]), "--plot", str(png)])
    out = json.loads(capsys.readouterr().out)
    assert out["results"][0]["fwhm_ps"] == pytest.approx(1.767, rel=1e-3)  # the reference centre
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--state", "0.5", "0.5", "1.5"], "must lie in"),
        (["--state", "0.5", "x", "0.5"], "3 numbers"),
        (["--b-integral", "-1"], "--b-integral must be"),
        (["--spectrum", "a.csv"], "give both --spectrum and --gain"),
        (["--states", "/nonexistent.json"], "does not exist"),
        (["--spectrum", "/no.csv", "--gain", "/no.txt"], "does not exist"),
    ],
)
def test_bad_arguments(argv, msg):
    with pytest.raises(SystemExit, match=msg):
        pulse_main(argv)


def test_module_entry_point_help():
    r = subprocess.run([sys.executable, "-m", "temporl_jax", "pulse", "--help"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "ps^2" in r.stdout and "--b-integral" in r.stdout


def test_negative_numbers_in_any_form_are_values(capsys):
    """#14: `--knobs 1e6 -1e6 1e3` was read as an option; far settings now warn and say the range."""
    pulse_main(["--json", "--knobs", "1e6", "-1e6", "1e3", "--knobs", "268.19", "-2.97", "0.0983",
                "--compressor", "-267.422", "2.384", "-9.54893e-2"])
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert out["results"][0]["control"] == [1e6, -1e6, 1e3]
    assert out["results"][1]["control"] == [268.19, -2.97, 0.0983]
    assert "warning: GDD 1e+06, TOD -1e+06, FOD 1000 outside the feasible region (GDD 235.22..299.624 ps^2" in captured.err
    # the far setting's pulse is also capped by the time window: a second warning; the feasible one gives none
    assert captured.err.count("warning:") == 2 and "capped by the window" in captured.err
    assert "268.19" not in captured.err


@pytest.mark.parametrize("name, msg", [("missing/p.png", "folder .*missing does not exist"),
                                       ("p.nosuchformat", "unknown image format 'nosuchformat'")])
def test_bad_plot_path_fails_before_computing(tmp_path, monkeypatch, name, msg):
    from temporl_jax.physics import pulse

    monkeypatch.setattr(pulse, "build_pulse_model", lambda *a, **k: pytest.fail("computed before checking --plot"))
    with pytest.raises(SystemExit, match=msg):
        pulse_main(["--plot", str(tmp_path / name)])


def test_plot_is_in_units_of_the_transform_limited_peak(tmp_path, monkeypatch, capsys):
    """#15.6: each curve peaks at its printed x, FWHM and x in the legend, the legend beside the axes."""
    import matplotlib.figure

    figures = []
    real_savefig = matplotlib.figure.Figure.savefig
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig",
                        lambda self, *a, **k: (figures.append(self), real_savefig(self, *a, **k))[1])
    png = tmp_path / "p.png"
    pulse_main(["--json", "--state", "0.5", "0.5", "0.5", "--knobs", "268.19", "-2.97", "0.0983", "--plot", str(png)])
    results = json.loads(capsys.readouterr().out)["results"]
    assert png.stat().st_size > 10_000
    (fig,) = figures
    ax = fig.axes[0]
    tl, *curves = ax.get_lines()
    assert max(tl.get_ydata()) == pytest.approx(1.0)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    for line, label, r in zip(curves, labels[1:], results):
        assert max(line.get_ydata()) == pytest.approx(r["peak_intensity_ratio"], rel=1e-6)
        assert f"x = {r['peak_intensity_ratio']:.3f}" in label and f"FWHM {r['fwhm_ps']:.3f} ps" in label
    assert "x = 0.868" in labels[2] and "FWHM 1.557 ps" in labels[2]
    fig.canvas.draw()
    legend_box = ax.get_legend().get_window_extent()
    assert legend_box.x0 > ax.get_window_extent().x1  # off the curves


def test_readme_numbers_are_what_the_code_prints(capsys):
    """The README's (and docs/physics-conventions.md's) quoted figures come out of the commands shown."""
    import pathlib
    import re

    readme = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    quoted = re.search(r"print\(m\.fwhm_ps, m\.x, m\.l1\)\s+# ([\d.]+) ps, ([\d.]+), ([\d.]+)", readme)
    assert quoted, "README: the pulse_metrics example and its output comment"
    pulse_main(["--json", "--knobs", "268.19", "-2.97", "0.0983", "--b-integral", "2"])
    out = json.loads(capsys.readouterr().out)
    (r,) = out["results"]
    assert f"{r['fwhm_ps']:.3f}" == quoted[1] and f"{r['peak_intensity_ratio']:.3f}" == quoted[2]
    assert f"{r['l1_to_tl']:.2f}" == quoted[3]
    conventions = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "physics-conventions.md").read_text()
    tl = re.search(r"its TL FWHM is ([\d.]+) ps", conventions)
    assert tl and f"{out['tl_fwhm_ps']:.4f}" == tl[1]
