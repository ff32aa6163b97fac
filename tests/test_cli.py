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
