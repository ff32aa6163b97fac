"""The mismatch benchmark (issue 37.3): a matched plant is the drift study's laser, every move is safe."""

import argparse
import glob
import json
import pathlib
import shutil

import jax
import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PLANTS = ROOT / "results" / "mismatch" / "plants"
CELL = {"b_integral": 2.0, "compressor_gdd_ps2": -267.422, "compressor_tod_ps3": 2.384,
        "compressor_fod_ps4": -0.0954893, "grid": True}


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from experiments.studies import drift

    out = tmp_path_factory.mktemp("mismatch")
    shutil.copy(ROOT / "results" / "drift" / "x_star_cache.json", out)  # the twin's x* table: no search
    return drift.build_setup(str(out), log=lambda m: None)


def _both(controller, setup, shots=4, loaded=None):
    """The drift study's unit of ``controller`` on the still B 2 laser, and the same unit run through the
    mismatch driver on the matched plant file (the drift unit's keys)."""
    from experiments.engine import units
    from experiments.studies import drift
    from experiments.studies.mismatch_drive import run_on_plant
    from temporl_jax.controllers.batch import plant_paths, policy_paths
    from temporl_jax.laser.drift import table_x_star
    from temporl_jax.laser.plant_file import load_plant

    args = argparse.Namespace(seeds=1, shots=shots, starts=2, seed=0)
    starts = drift.draw_starts(2, 0)
    ref = drift.run_unit(controller, CELL, "none", 0.02, setup, starts, args, loaded)
    params = setup["params"]
    keys = drift.plant_of(CELL, "none", 1, shots, 0, 0.02, setup).key
    plant = load_plant(PLANTS / "matched.json").plant(params.model, keys, shots, low_ps=params.bounds_low_ps,
                                                      high_ps=params.bounds_high_ps)
    key = units.unit_key(0, f"{controller}/{drift.cell_name(CELL)}/none/0.02")
    run, rows = (None, None) if loaded is None else (loaded[1], list(range(int(loaded[1].meta["num_seeds"]))))
    res = run_on_plant(controller, setup, plant, starts, key, loaded=run, rows=rows)
    lasers = plant_paths(plant) if rows is None else policy_paths(plant, rows)
    mine = drift.summarise(res, np.asarray(table_x_star(setup["table"], lasers)))
    return {k: v for k, v in ref.items() if k != "wall_s"}, mine


@pytest.mark.parametrize("controller", ["baseline:nelder_mead", "oracle:now"])
def test_a_matched_plant_reproduces_the_drift_studys_unit(setup, controller):
    ref, mine = _both(controller, setup)
    assert mine == ref


@pytest.mark.slow  # the model-based controller's fit compiles for a minute or more per reading kind on 2 cores
@pytest.mark.parametrize("controller", ["model:scalar", "model:frog"])
def test_a_matched_plant_reproduces_the_drift_studys_model_based_unit(setup, controller):
    ref, mine = _both(controller, setup)
    assert mine == ref


@pytest.mark.slow  # a policy export's rollout compiles for about a minute here
def test_a_matched_plant_reproduces_the_drift_studys_policy_unit(setup):
    from experiments.engine import units

    (export,) = glob.glob(str(ROOT / "results" / "drift" / "policies" / "*"))
    (policy,) = units.policies_in([export])
    ref, mine = _both(f"rl:{policy.label}", setup, loaded=(policy, units.load_run(policy)))
    assert mine == ref


def test_the_drivers_own_baseline_loop_is_run_batchs_where_nothing_differs_and_safe_where_it_does(setup):
    """The loop that fires jittered lasers and reads through the detector, run on the matched plant, is
    run_batch's unit; on a plant with jitter and a nonlinear detector every move stays within the safe step."""
    from experiments.studies import mismatch_drive as M
    from temporl_jax.baselines.core import SAFE_STEP
    from temporl_jax.controllers.batch import run_batch
    from temporl_jax.laser.plant_file import plant_document

    params = setup["params"]
    keys = jax.random.split(jax.random.key(3), 2)
    starts = np.asarray([[0.4, 0.5, 0.6], [0.55, 0.45, 0.5]], np.float32)
    make = lambda doc: plant_document("p.json", {"format": "temporl-jax-plant", "version": 1, **doc}).plant(
        params.model, keys, 24, low_ps=params.bounds_low_ps, high_ps=params.bounds_high_ps)
    plant = make({})
    a = run_batch("baseline:nelder_mead", setup, plant, starts, jax.random.key(5))
    b = M._baseline("nelder_mead", plant, starts, jax.random.key(5))
    np.testing.assert_array_equal(a["points"], b["points"])
    np.testing.assert_array_equal(a["x"], b["x"])
    faulty = make({"b_jitter_rel": 0.1, "sensors": {"x_nonlinearity": 0.3}})
    assert not M.reads_as_study(faulty)
    c = M.run_on_plant("baseline:nelder_mead", setup, faulty, starts, jax.random.key(5))
    assert np.max(np.abs(np.diff(c["points"], axis=2))) <= SAFE_STEP + 1e-5
    assert not np.array_equal(c["points"], a["points"])  # the readings differ, so the moves do
    np.testing.assert_array_equal(c["points"][:, :, 0], a["points"][:, :, 0])  # from the same starts


def test_laser_time_counts_settling_per_change_and_reading_per_shot():
    from experiments.studies.mismatch import laser_time

    pts = np.zeros((1, 2, 4, 3))
    pts[0, 0, 1:] = 0.1  # run 0 moves once (shot 2) and stays
    pts[0, 1, 1], pts[0, 1, 2], pts[0, 1, 3] = 0.1, 0.2, 0.3  # run 1 moves every shot
    ratio = np.asarray([[[0.5, 0.96, 0.97, 0.99], [0.5, 0.6, 0.7, 0.8]]])
    t = laser_time(pts, ratio, settle_s=5.0, reading_s=0.05)
    assert t["reached"] == 0.5 and t["q25_s"] == pytest.approx(5.0 + 2 * 0.05) and t["median_s"] == pytest.approx(5.1)
    assert t["q75_s"] is None  # the run that never got there counts as infinite


def test_a_bad_plant_file_or_controller_is_one_line_and_exit_2(tmp_path, capsys):
    from experiments.studies import mismatch

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "temporl-jax-plant", "version": 1, "stretcher": {"gain": [1, 1, 9]}}))
    for argv, expect in ((["--plants", str(bad)], "stretcher.gain[2]"),
                         (["--plants", str(tmp_path / "none")], "cannot read the plant file"),
                         (["--controllers", "baseline:nope"], "unknown controller 'baseline:nope'")):
        with pytest.raises(SystemExit) as e:
            mismatch.main(argv + ["--out", str(tmp_path / "out"), "--no-progress"])
        err = capsys.readouterr().err.strip().splitlines()
        assert e.value.code == 2 and len(err) == 1 and expect in err[0], err  # one line (runtime.arguments)
    assert not (tmp_path / "out").exists()


@pytest.mark.slow  # the optimum search on a plant and the units' compilations: minutes on 2 shared cores
def test_the_study_writes_its_summary_report_and_figures(tmp_path):
    from experiments.studies import mismatch

    out = tmp_path / "mm"
    assert mismatch.main(["--plants", str(PLANTS / "matched.json"), str(PLANTS / "jitter-1.json"), "--controllers",
                          "oracle:now", "baseline:facility_nm", "--shots", "6", "--seeds", "1", "--starts", "2",
                          "--out", str(out), "--no-progress"]) == 0
    rows = json.loads((out / "summary.json").read_text())
    keys = {"controller", "kind", "plant", "family", "severity", "shots", "x_star", "x_over_x_star_median",
            "x_over_x_star_iqr", "seeds", "starts"}
    assert rows and all(keys <= set(r) for r in rows) and all(r["max_step"] <= 0.1 + 1e-5 for r in rows)
    assert {r["plant"] for r in rows} == {"matched", "jitter-1"} and {r["shots"] for r in rows} == {1, 5}
    assert (out / "figures" / "heatmap.png").exists() and (out / "figures" / "curves_b_jitter.png").exists()
    assert "baseline:facility_nm" in (out / "report.md").read_text()


@pytest.mark.slow  # a policy export's rollout compiles twice here: about two minutes on 2 shared cores
def test_the_drivers_own_policy_loop_is_drift_rollouts_where_the_sensors_are_the_studys(setup):
    """The rollout that reads through a faulty camera, run with a fault-free one, is run_batch's policy unit
    (the loop is a copy of drift_rollout's with the reading swapped: this keeps the copy true)."""
    from experiments.engine import units
    from experiments.studies import mismatch_drive as M
    from temporl_jax.controllers.batch import policy_paths, run_policy
    from temporl_jax.laser.plant_file import load_plant

    (export,) = glob.glob(str(ROOT / "results" / "drift" / "policies" / "*"))
    (policy,) = units.policies_in([export])
    run = units.load_run(policy)
    params = setup["params"]
    keys = jax.random.split(jax.random.key(3), 2)
    plant = load_plant(PLANTS / "matched.json").plant(params.model, keys, 6, low_ps=params.bounds_low_ps,
                                                      high_ps=params.bounds_high_ps)
    rows = [0, 1]
    starts = np.asarray([[0.4, 0.5, 0.6], [0.55, 0.45, 0.5]], np.float32)
    ref = run_policy(run, rows, plant, starts, jax.random.key(9))
    readout = M._Readout(plant.noise_rel, plant.peak_counts, plant.background_counts, 0.0)
    states = jax.tree.map(lambda x: x[np.asarray(rows)], run.states)
    k = jax.vmap(lambda k: jax.random.split(k, 2))(jax.random.split(jax.random.key(9), 2))
    lasers = policy_paths(plant, rows)
    knobs, x, _, _ = M._policy_program(run.env, run.trainer.act, readout, None)(run.env_params, states, lasers,
                                                                               starts, k)
    np.testing.assert_array_equal(np.asarray(x), np.asarray(ref["x"]))
    np.testing.assert_array_equal(np.asarray(knobs), np.asarray(ref["points"])[:, :, 1:])
