"""Plant files (issue 37.1): a laser that differs from the twin, each term default-off, each fault's statistics."""

import copy
import json
import math
import os
import pathlib
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax.laser import plant as PL
from temporl_jax.laser import sensors as S
from temporl_jax.laser.plant_file import PlantFileError, load_plant, plant_document

ROOT = pathlib.Path(__file__).resolve().parents[1]
PLANTS = ROOT / "results" / "mismatch" / "plants"
HEAD = {"format": "temporl-jax-plant", "version": 1}


@pytest.fixture(scope="module")
def params():
    from temporl_jax.envs.registry import make

    return make("TempoRL-MDP2")[1]


def _spec(doc, path="plant.json"):
    return plant_document(path, {**HEAD, **doc})


def _plant(spec, params, runs=2, shots=8):
    keys = jax.random.split(jax.random.key(7), runs)
    return spec.plant(params.model, keys, shots, low_ps=params.bounds_low_ps, high_ps=params.bounds_high_ps)


def test_the_matched_plant_file_is_the_drift_studys_plant_bit_for_bit(params):
    from experiments.studies import drift

    spec = load_plant(PLANTS / "matched.json")
    assert spec.model(params.model) is params.model
    cell = dict(spec.xi, grid=True)
    ref = drift.plant_of(cell, "none", 2, 8, 0, 0.02, {"params": params})
    got = spec.plant(params.model, ref.key, 8, low_ps=params.bounds_low_ps, high_ps=params.bounds_high_ps)
    for a, b in zip(jax.tree.leaves(jax.tree.map(jax.random.key_data, (ref.key, ref.noise_key))),
                    jax.tree.leaves(jax.tree.map(jax.random.key_data, (got.key, got.noise_key)))):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(jax.tree.leaves((ref.model, ref.laser0, ref.low_ps, ref.high_ps)),
                    jax.tree.leaves((got.model, got.laser0, got.low_ps, got.high_ps))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert (got.noise_rel, got.peak_counts, got.background_counts) == (ref.noise_rel, ref.peak_counts,
                                                                       ref.background_counts)
    assert not PL.has_faults(got) and got.x_nonlinearity == 0 and got.b_jitter_rel == 0
    path = PL.schedule(got)
    assert PL.fired_schedule(got, path) is path  # no jitter: the schedule itself


def test_a_knob_calibration_error_shifts_the_applied_knobs(params):
    from temporl_jax.baselines import laser_problem, laser_x
    from temporl_jax.controllers.batch import plant_problem
    from temporl_jax.physics.pulse import denormalise, normalise

    gain, offset = [1.01, 1.05, 1.0], [4.0, 8.0, 0.01]
    plant = _plant(_spec({"stretcher": {"gain": gain, "offset": offset}}), params)
    twin = laser_problem(params.model, plant.laser0, params.bounds_low_ps, params.bounds_high_ps)
    u = jnp.asarray([0.3, 0.6, 0.5], jnp.float32)
    reported = denormalise(u, params.bounds_low_ps, params.bounds_high_ps)
    applied = np.asarray(gain) * np.asarray(reported, np.float64) + np.asarray(offset)
    np.testing.assert_allclose(np.asarray(denormalise(u, plant.low_ps, plant.high_ps)), applied, rtol=1e-6)
    x_plant = float(laser_x(plant_problem(plant), u))
    x_twin_there = float(laser_x(twin, normalise(jnp.asarray(applied, jnp.float32), params.bounds_low_ps,
                                                 params.bounds_high_ps)))
    assert x_plant == pytest.approx(x_twin_there, rel=2e-4)
    assert abs(x_plant - float(laser_x(twin, u))) > 1e-3  # and it is not the twin's x at the reported knobs


def test_the_fixed_optics_phase_keeps_the_spectrum_and_its_transform_limit(params):
    """A fifth order folded into the plant's amplitude is the stretcher's own fifth order (the model's
    four-term control), the spectrum and its transform limit unchanged; a ripple moves x further."""
    from temporl_jax.baselines import laser_x
    from temporl_jax.controllers.batch import plant_problem
    from temporl_jax.physics.pulse import denormalise, pulse_metrics

    spec = _spec({"stretcher": {"beta5_ps5": -0.44}})
    model = spec.model(params.model)
    np.testing.assert_allclose(np.abs(np.asarray(model.amplitude)), np.asarray(params.model.amplitude), rtol=1e-6)
    assert float(model.tl_trapz) == float(params.model.tl_trapz)
    plant = _plant(spec, params)
    rippled = _plant(_spec({"stretcher": {"beta5_ps5": -0.44, "ripple": {"amplitude_rad": 0.3, "period_thz": 0.15}}}),
                     params)
    for i, u in enumerate(([0.51, 0.50, 0.0], [0.45, 0.55, 0.3])):
        u = jnp.asarray(u, jnp.float32)
        knobs = denormalise(u, params.bounds_low_ps, params.bounds_high_ps)
        four = pulse_metrics(params.model, plant.laser0, jnp.concatenate([knobs, jnp.asarray([-0.44])]),
                             with_l1=False).x
        three = pulse_metrics(params.model, plant.laser0, knobs, with_l1=False).x
        x = float(laser_x(plant_problem(plant), u))
        assert x == pytest.approx(float(four), rel=2e-4)
        if i == 0:  # near the optimum, where the phase's edges matter
            assert abs(x - float(three)) > 1e-3 and abs(float(laser_x(plant_problem(rippled), u)) - x) > 1e-3


def test_a_spectrum_shape_changes_the_amplitude_and_rebuilds_the_transform_limit(params):
    spec = _spec({"spectrum": {"shape": [0.5, 0.0, -0.5, 0.0, 0.0, 0.0, 0.0]}})
    model = spec.model(params.model)
    ratio = np.asarray(model.amplitude) / np.asarray(params.model.amplitude)
    assert np.nanmax(ratio) > 1.3 and np.nanmin(ratio) < 0.75
    assert float(model.tl_trapz) != float(params.model.tl_trapz)


def test_b_jitter_is_lognormal_per_shot_with_the_files_relative_std(params):
    plant = _plant(_spec({"b_jitter_rel": 0.05}), params, runs=4, shots=2000)
    path = PL.schedule(plant)
    fired = np.asarray(PL.fired_schedule(plant, path).b_integral, np.float64)
    logs = np.log(fired / np.asarray(path.b_integral, np.float64))
    assert logs.std() == pytest.approx(0.05, rel=0.05) and abs(logs.mean()) < 0.004
    assert not np.allclose(logs[0], logs[1])  # each run its own draw


def test_the_x_detectors_nonlinearity_biases_the_mean_reading(params):
    plant = _plant(_spec({"sensors": {"noise_rel": 0.02, "x_nonlinearity": 0.2}}), params, runs=1)
    keys = jax.random.split(jax.random.key(1), 4000)
    _, x, _ = jax.vmap(lambda k: PL.read(plant, k, 1.0, 0.8))(keys)
    assert float(np.mean(x)) == pytest.approx(0.8 / (1 + 0.2 * 0.8), rel=2e-3)
    assert float(np.std(x)) == pytest.approx(0.02 * 0.8 / 1.16, rel=0.05)


def _trace():
    p, k = np.meshgrid(np.arange(64), np.arange(64), indexing="ij")
    return jnp.asarray(np.exp(-0.5 * (((p - 32) / 6.0) ** 2 + ((k - 32) / 8.0) ** 2)), jnp.float32)


def test_saturation_clips_at_the_full_well_and_quantisation_puts_counts_on_the_converters_levels(params):
    cam = {"peak_counts": 1e4, "background_counts": 10.0, "full_well": 6000.0, "bits": 8}
    plant = _plant(_spec({"sensors": {"camera": cam}}), params, runs=1)
    assert PL.has_faults(plant)
    keys = jax.random.split(jax.random.key(2), 50)
    _, _, r = jax.vmap(lambda k: PL.read(plant, k, 1.0, 0.5, _trace()))(keys)
    counts = np.asarray(r, np.float64) * 1e4 + 10.0
    assert counts.max() <= 6000.0 + 1e-2 and np.isclose(counts.max(), 6000.0, atol=1e-2)  # the crest sits at the well
    levels = counts / (6000.0 / 255)
    np.testing.assert_allclose(levels, np.round(levels), atol=2e-3)
    assert len(np.unique(np.round(levels))) <= 256


def test_axis_calibration_errors_stretch_and_shift_the_trace():
    t = _trace()
    wider = np.asarray(S.camera_axes_error(t, delay_error=-0.1))  # a delay step read 10 % short: the trace widens
    k = np.arange(64) - 32

    def width(a):
        prof = a.sum(axis=0)
        return math.sqrt((prof * k**2).sum() / prof.sum())

    assert width(wider) == pytest.approx(width(np.asarray(t)) / 0.9, rel=0.02)
    shifted = np.asarray(S.camera_axes_error(t, shift_px=2.0))
    p = np.arange(64)
    centroid = lambda a: (a.sum(axis=1) * p).sum() / a.sum()
    assert centroid(shifted) == pytest.approx(centroid(np.asarray(t)) - 2.0, abs=1e-3)
    assert S.camera_axes_error(t) is not None and np.array_equal(np.asarray(S.camera_axes_error(t)), np.asarray(t))


def test_the_l1_plant_takes_the_calibrated_lasers_xi_shape_and_fifth_order():
    spec = load_plant(PLANTS / "laser-l1.json")
    laser = json.loads((PLANTS / "laser-l1" / "laser.json").read_text())
    assert spec.xi["compressor_gdd_ps2"] == laser["xi"]["compressor_gdd_ps2"]["value"]
    np.testing.assert_allclose(spec.shape, laser["extra"]["shape"])
    assert spec.beta5_ps5 == pytest.approx(-0.4371) and spec.family == "laser_l1"
    assert (ROOT / "results" / "laser-l1" / "laser.json").read_bytes() == (PLANTS / "laser-l1" / "laser.json").read_bytes()


BAD = [
    ({"format": "x"}, "format"),
    ({"version": 2}, "version"),
    ({"colour": 1}, "(top level): unknown keys ['colour']"),
    ({"stretcher": {"gain": [1.0, 1.0]}}, "stretcher.gain"),
    ({"stretcher": {"gain": [1.0, 3.0, 1.0]}}, "stretcher.gain[1]"),
    ({"stretcher": {"offset": [1.0, "a", 0.0]}}, "stretcher.offset[1]"),
    ({"stretcher": {"ripple": {"period_thz": 0.0}}}, "stretcher.ripple.period_thz"),
    ({"xi": {"b_integral": -1.0}}, "xi.b_integral"),
    ({"drift": {"kind": "spiral"}}, "drift.kind"),
    ({"b_jitter_rel": float("nan")}, "b_jitter_rel"),
    ({"sensors": {"noise_rel": 0.5}}, "sensors.noise_rel"),
    ({"sensors": {"camera": {"bits": 12}}}, "sensors.camera.bits"),
    ({"sensors": {"camera": {"full_well": 5.0}}}, "sensors.camera.full_well"),
    ({"sensors": {"camera": {"delay_error": 0.9}}}, "sensors.camera.delay_error"),
    ({"laser": {"source": "laser_file", "file": "../laser.json"}}, "laser.file"),
    ({"laser": {"source": "elsewhere"}}, "laser.source"),
    ({"spectrum": {"shape": [0.0] * 6}}, "spectrum.shape"),
]


@pytest.mark.parametrize("change, field", BAD, ids=[f for _, f in BAD])
def test_a_bad_plant_file_is_refused_in_one_line_naming_the_field(tmp_path, change, field):
    doc = {**HEAD, **copy.deepcopy(change)}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(PlantFileError) as e:
        load_plant(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{path}: ") and field in msg, msg


def test_unreadable_plant_files_and_a_link_out_of_the_folder_are_refused(tmp_path):
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(PlantFileError, match="not valid JSON"):
        load_plant(tmp_path / "broken.json")
    with pytest.raises(PlantFileError, match="cannot read the plant file"):
        load_plant(tmp_path / "missing.json")
    outside = tmp_path / "outside"
    outside.mkdir()
    shutil.copy(PLANTS / "laser-l1" / "laser.json", outside / "laser.json")
    inner = tmp_path / "plants"
    inner.mkdir()
    os.symlink(outside / "laser.json", inner / "laser.json")
    (inner / "p.json").write_text(json.dumps({**HEAD, "laser": {"source": "laser_file", "file": "laser.json"}}))
    with pytest.raises(PlantFileError, match="laser.file: 'laser.json' is a link out of the plant file's folder"):
        load_plant(inner / "p.json")
