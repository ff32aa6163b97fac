"""The surfaces this turn added, tried as a careless operator and a hostile file would (issue 34, follow-up 4).

calibrate / predict (a dataset folder or a laser file whose links lead out of the folder, an --out that is a
folder, a seed past its range, a covariance naming no parameter, a stretcher setting whose pulse the model's time
window cannot hold), ``temporl_jax.make(..., laser=FILE)`` and ``sensors.Camera``'s settings: each is one line on
stderr naming the value and what was expected, exit 2, no traceback, nothing of an outside file shown, no file
left behind. In process through ``temporl_jax.cli.main`` (which runs ``exits.run_command``, as ``python -m``).
"""

from __future__ import annotations

import json
import math
import os

import pytest

from temporl_jax.laser import laser_file as LF
from temporl_jax.laser import twin as T
from temporl_jax.cli import main

SECRET = "TOP-SECRET-LINE 1 2 3"


def _tree(folder):
    return sorted(os.path.relpath(os.path.join(r, n), folder) for r, dirs, names in os.walk(folder)
                  for n in dirs + names)


def _one_line(argv, words, capsys, folder):
    before = _tree(folder)
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, (code, err)
    assert words in err and SECRET not in err + out, err
    assert _tree(folder) == before
    return err


@pytest.fixture
def outside(tmp_path):
    """A file outside every folder the cases name, that no case may open or show."""
    path = tmp_path / "secret.csv"
    path.write_text(SECRET + "\n")
    return path


def _dataset(folder, **cfg):
    folder.mkdir()
    config = {"beta": {"beta2_ps2": 271.3, "beta3_ps3": -6.1, "beta4_ps4": 0.23}, **cfg}
    (folder / "configs.json").write_text(json.dumps({"configs": {"1": config}}))
    return folder


def test_calibrate_refuses_a_link_out_of_the_dataset_folder(tmp_path, outside, capsys):
    data = _dataset(tmp_path / "data", spectral_file="s.csv", temporal_file="t.csv")
    os.symlink(outside, data / "s.csv")
    (data / "t.csv").write_text("x\n")
    _one_line(["calibrate", "--data", str(data), "--out", str(tmp_path / "l.json")],
              "s.csv: a link out of the dataset folder", capsys, tmp_path)
    linked = tmp_path / "linked"
    linked.mkdir()
    (tmp_path / "c.json").write_text(json.dumps({"configs": {}}))
    os.symlink(tmp_path / "c.json", linked / "configs.json")  # the index itself planted
    _one_line(["calibrate", "--data", str(linked), "--out", str(tmp_path / "l.json")],
              "configs.json: a link out of the dataset folder", capsys, tmp_path)


def test_calibrate_refuses_its_output_and_seed_before_fitting(tmp_path, capsys):
    data = _dataset(tmp_path / "data")  # no exports: a check that ran after reading them would say so instead
    _one_line(["calibrate", "--data", str(data), "--out", str(tmp_path)],
              f"--out {tmp_path}: is a folder; give the laser file's name", capsys, tmp_path)
    _one_line(["calibrate", "--data", str(data), "--out", str(tmp_path / "l.json"), "--seed", str(2**70)],
              "--seed must be an integer in [0, 2^32), got 1180591620717411303424", capsys, tmp_path)


def _laser(folder, **doc):
    folder.mkdir(exist_ok=True)
    path = folder / "laser.json"
    LF.save_laser(path, {**LF.laser_document(T.TwinParams(b_integral=2.0)), **doc})
    return path


def test_a_laser_file_opens_no_spectrum_through_a_link_out(tmp_path, outside, capsys):
    import temporl_jax

    path = _laser(tmp_path / "l", spectrum={"source": "files", "spectrum": "s.csv", "gain": "g.txt"})
    for name in ("s.csv", "g.txt"):
        os.symlink(outside, tmp_path / "l" / name)
    _one_line(["predict", "--laser", str(path), "--beta", "271", "-6", "0.2", "--json"],
              "spectrum.spectrum: 's.csv' is a link out of the laser file's folder", capsys, tmp_path)
    with pytest.raises(LF.LaserFileError, match="is a link out of the laser file's folder") as e:
        temporl_jax.make("TempoRL-MDP2", laser=str(path))
    assert SECRET not in str(e.value)


@pytest.mark.parametrize("names, words", [(["frobnicate"], "unknown or repeated ['frobnicate']"),
                                          (["scale9"], "unknown or repeated ['scale9']"),
                                          (["b_integral", "b_integral"], "unknown or repeated ['b_integral']")])
def test_a_covariance_naming_no_parameter_is_refused(names, words, tmp_path, capsys):
    n = len(names)
    path = _laser(tmp_path / "l", covariance={"names": names, "matrix": [[float(i == j) for j in range(n)]
                                                                          for i in range(n)]})
    _one_line(["predict", "--laser", str(path), "--beta", "271", "-6", "0.2"], f"covariance.names: {words}",
              capsys, tmp_path)


def test_predict_refuses_a_setting_whose_pulse_the_window_cannot_hold(tmp_path, capsys):
    path = _laser(tmp_path / "l")
    err = _one_line(["predict", "--laser", str(path), "--beta", "1e300", "0", "0", "--json"],
                    "--beta 1e+300 0 0: the twin's pulse", capsys, tmp_path)  # it printed FWHM 2405 ps, exit 0
    assert "does not fit the model's time window" in err


@pytest.mark.parametrize("setting, words", [
    ({"peak_counts": math.inf}, "peak_counts must be a finite number > 0, got inf"),
    ({"peak_counts": True}, "peak_counts must be a finite number > 0, got True"),
    ({"background_counts": -5.0}, "background_counts must be a finite number >= 0, got -5.0"),
    ({"background_counts": math.nan}, "background_counts must be a finite number >= 0, got nan"),
    ({"gain_error": math.inf}, "gain_error must be a number > -1 (finite), got inf"),
    ({"background_error": math.nan}, "background_error must be a finite number (counts), got nan"),
    ({"full_well": "x"}, "full_well must be a number > 0 (inf: never saturates), got 'x'")])
def test_camera_settings_that_gave_nan_or_zero_readings_are_refused(setting, words):
    import jax
    import jax.numpy as jnp

    from temporl_jax.laser import sensors

    with pytest.raises(ValueError, match="camera " + words.replace("(", r"\(").replace(")", r"\)")):
        sensors.camera_reading(jax.random.key(0), jnp.linspace(0.0, 1.0, 8), sensors.Camera(**setting))


SHARED_DATA = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..", "shared", "data",
                           "L1PumpData")


@pytest.mark.skipif(not os.path.isdir(SHARED_DATA), reason="the L1 FROG dataset (../shared/data) is not here")
def test_calibrate_refuses_a_setting_the_window_cannot_hold_before_fitting(tmp_path, capsys):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(SHARED_DATA, data, ignore=shutil.ignore_patterns("*.png"))
    meta = json.loads((data / "configs.json").read_text())
    meta["configs"]["1"]["beta"]["beta2_ps2"] = 1e300  # it calibrated on it, wrote a laser file, exit 0
    (data / "configs.json").write_text(json.dumps(meta))
    _one_line(["calibrate", "--data", str(data), "--out", str(tmp_path / "l.json"), "--quick"],
              "configs.json: configs.1.beta 1e+300 -6.1122 0.233 0.3634: the twin's pulse", capsys, tmp_path)


def test_a_laser_file_written_onto_a_folder_leaves_no_partial_file(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(IsADirectoryError):
        LF.save_laser(tmp_path / "d", LF.laser_document(T.TwinParams()))
    assert _tree(tmp_path) == ["d"]  # its temporary file was left beside it
