"""The laser file wherever the project takes a laser (issue 36 item 4): the Gymnasium ids, the drift
study and the control simulator take LASER.json as make(..., laser=) does; a file that is not one is
refused in one line; a result kept for a laser is kept for its bytes (a unit of another laser is never
reused)."""

import json
import os

import numpy as np
import pytest

import temporl_jax
from temporl_jax.laser import laser_file as LF
from temporl_jax.laser import twin as T

SHAPE = (0.4, 0.2, 0.0, -0.3, -0.5, -0.2, 0.1)  # a spectrum visibly not the paper's


def _write(path, **twin):
    kw = dict(b_integral=2.0, compressor_gdd_ps2=-269.0, compressor_tod_ps3=3.0, shape=SHAPE)
    LF.save_laser(path, LF.laser_document(T.TwinParams(**{**kw, **twin}), name="test laser"))
    return str(path)


def test_digest_is_the_bytes_not_the_name(tmp_path):
    a = _write(tmp_path / "a.json")
    b = _write(tmp_path / "b.json")
    assert LF.laser_digest(a) == LF.laser_digest(b) == LF.laser_digest(LF.load_laser(a))
    _write(tmp_path / "b.json", b_integral=2.5)
    assert LF.laser_digest(b) != LF.laser_digest(a)
    with pytest.raises(LF.LaserFileError, match="cannot read the laser file"):
        LF.laser_digest(tmp_path / "missing.json")


def test_make_takes_a_laser_with_a_shifted_expansion_centre(tmp_path):
    """The centre the device expands its beta about belongs to the device's calibration, as its scales do:
    the environments' knobs are physical GDD/TOD/FOD, so the laser is the same with or without it."""
    kw = dict(spectrum=None, spectrum_path=None, gain_path=None, parity=True, params={})
    spec_a, xi_a = LF.make_arguments(_write(tmp_path / "a.json"), **kw)
    spec_b, xi_b = LF.make_arguments(_write(tmp_path / "b.json", stretcher_shift_thz=0.12), **kw)
    np.testing.assert_array_equal(np.asarray(spec_a.amplitude), np.asarray(spec_b.amplitude))
    assert xi_a == xi_b and xi_a["compressor_tod_ps3"] == 3.0
    _write(tmp_path / "c.json", compressor_ps5=0.5)
    with pytest.raises(ValueError, match="compressor_ps5 is 0.5"):
        LF.make_arguments(str(tmp_path / "c.json"), **kw)


def test_gymnasium_ids_take_a_laser_file(tmp_path):
    import gymnasium as gym

    import temporl_jax.adapters.gymnasium_env  # noqa: F401  (registers the ids)

    path = _write(tmp_path / "laser.json")
    env = gym.make("TempoRL-MDP2-v0", laser=path, x_star=0.9)
    _, params = env.unwrapped.gymnax_env
    _, direct = temporl_jax.make("TempoRL-MDP2", laser=path)
    _, paper = temporl_jax.make("TempoRL-MDP2")
    assert float(params.laser.b_integral) == 2.0 and float(params.laser.compressor_gdd_ps2) == -269.0
    np.testing.assert_array_equal(np.asarray(params.model.amplitude), np.asarray(direct.model.amplitude))
    assert not np.allclose(np.asarray(params.model.amplitude), np.asarray(paper.model.amplitude))
    obs, _ = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == env.observation_space.shape and np.isfinite(reward) and 0 < info["x"] <= 1
    _write(tmp_path / "laser.json", b_integral=3.0)  # the same name, another laser: never the cached one
    params = gym.make("TempoRL-MDP2-v0", laser=path, x_star=0.9).unwrapped.gymnax_env[1]
    assert float(params.laser.b_integral) == 3.0
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(LF.LaserFileError, match=r"bad\.json:1: column 2: not valid JSON") as e:
        gym.make("TempoRL-MDP2-v0", laser=str(tmp_path / "bad.json"))
    assert "\n" not in str(e.value)


def test_drift_study_takes_a_laser_file_and_keys_its_units_by_it(tmp_path, monkeypatch, capsys):
    from experiments.studies import drift

    monkeypatch.setattr(drift, "X_STAR_B_GRID", (1.5, 2.5))  # a small x* table: seconds
    path = _write(tmp_path / "laser.json")
    out = tmp_path / "drift"
    argv = ["--laser", path, "--drift", "none", "--noise", "0", "--shots", "3", "--seeds", "1", "--starts", "2",
            "--controllers", "baseline:random", "--out", str(out), "--no-progress"]
    assert drift.main(argv) == 0
    (unit,) = out.glob("units/*/*.json")
    data = json.loads(unit.read_text())
    spec = data["spec"]
    assert spec["laser_sha256"] == LF.laser_digest(path)
    assert spec["cell"]["b_integral"] == 2.0 and spec["cell"]["compressor_gdd_ps2"] == -269.0
    assert spec["cell"]["compressor_tod_ps3"] == 3.0  # --tod 0: the laser's own TOD
    stamp = os.stat(unit).st_mtime_ns
    assert drift.main(argv) == 0 and os.stat(unit).st_mtime_ns == stamp  # this laser's unit: kept
    # a unit left there by another laser file (or by the paper's laser: no digest) is computed again
    for planted in ({**spec, "laser_sha256": "0" * 64}, {k: v for k, v in spec.items() if k != "laser_sha256"}):
        unit.write_text(json.dumps({**data, "spec": planted, "median": [0.0] * len(data["median"])}))
        assert drift.main(argv) == 0
        again = json.loads(unit.read_text())
        assert again["spec"] == spec and again["median"] == data["median"]
    (tmp_path / "bad.json").write_text(json.dumps({"format": "temporl-jax-laser", "version": 9}))
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        drift.main(["--laser", str(tmp_path / "bad.json"), "--out", str(tmp_path / "bad")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "--laser: " in err and "version" in err and err.count("\n") == 1, err
    assert not (tmp_path / "bad").exists()


def test_control_simulator_takes_a_laser_file(tmp_path, capsys):
    from temporl_jax.control import sim
    from temporl_jax.physics import pulse

    path = _write(tmp_path / "laser.json", b_integral=1.2)
    laser, _ = sim._sim_laser(sim._parser().parse_args(["--laser", path, "--port", "5090"]))
    _, params = temporl_jax.make("TempoRL-MDP2", laser=path)
    assert laser.settings.b_integral == 1.2 and laser.settings.compressor_ps == (-269.0, 3.0, -0.0954893)
    knobs = laser.knobs()
    reading = laser.measure()
    want = float(pulse.pulse_metrics(params.model, params.laser, np.asarray(knobs, np.float32), with_l1=False).x)
    _, paper = temporl_jax.make("TempoRL-MDP2")
    other = float(pulse.pulse_metrics(paper.model, paper.laser, np.asarray(knobs, np.float32), with_l1=False).x)
    np.testing.assert_allclose(reading.x, want, rtol=1e-5)  # noiseless: the laser file's pulse
    assert abs(want - other) > 1e-3
    laser = sim._sim_laser(sim._parser().parse_args(["--laser", path, "--b-integral", "0.5"]))[0]
    assert laser.settings.b_integral == 0.5  # an explicit --b-integral wins over the file's
    (tmp_path / "bad.json").write_text("[]")
    assert sim.main(["--laser", str(tmp_path / "bad.json"), "--port", "0", "--lifetime", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --laser ") and "format" in err and err.count("\n") == 1, err


def test_the_laser_notebook_saves_figures_and_scalars_only():
    """notebooks/07 reads a FROG dataset; measured data never go into the repository, so its saved outputs
    hold figures and derived numbers (a table of FWHM and x per setting), never an array of samples."""
    import re

    import nbformat

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    nb = nbformat.read(os.path.join(root, "notebooks", "07_your_laser.ipynb"), as_version=4)
    kinds, longest = set(), 0
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            data = out.get("data", {})
            kinds |= set(data) | ({"stream"} if out.get("output_type") == "stream" else set())
            for text in [out.get("text", ""), data.get("text/markdown", ""), data.get("text/plain", "")]:
                for line in text.splitlines():
                    longest = max(longest, len(re.findall(r"-?\d+\.\d+(?:e[-+]?\d+)?", line)))
    assert "image/png" in kinds and kinds <= {"image/png", "text/plain", "text/markdown", "stream"}, kinds
    assert longest <= 12, f"an output line holds {longest} numbers: an array, not a derived scalar"
