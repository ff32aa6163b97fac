"""One table of the lasers supported (temporl_jax.physics.ranges), and the drift study that runs only what it can honour
(issue 35 item 4, issue 34 item 5: units at B 6.5, --tod 50 or --fod -1 ran another laser under their name)."""

import json
import pathlib

import jax
import numpy as np
import pytest

from temporl_jax.physics import constants as K
from temporl_jax.physics import ranges as R

RESULTS = pathlib.Path(__file__).resolve().parents[1] / "results"


def test_every_reader_reads_the_one_table():
    from experiments.engine import limits, presets
    from experiments.studies import drift as study
    from experiments.studies import optimum_table
    from experiments.tools import bench_physics
    from temporl_jax.laser import drift

    assert (limits.B_RANGE_RAD, limits.COMPRESSOR_GDD_RANGE_PS2) == (R.B_RANGE_RAD, R.COMPRESSOR_GDD_RANGE_PS2)
    assert (drift.XI_LOW, drift.XI_HIGH) == (R.DRIFT_XI_LOW, R.DRIFT_XI_HIGH) == (drift.Drift().low, drift.Drift().high)
    assert presets.RANDOMISED_LASER == bench_physics.RANDOMISED == R.TRAINING_RANGES
    assert presets.resolve("robust").variants[1]["env"] == {"b_integral_range": (1.0, 3.5),
                                                            "compressor_gdd_range_ps2": (-287.0, -247.0)}
    assert study.X_STAR_B_GRID == R.DRIFT_X_STAR_B_GRID_RAD
    assert (optimum_table.B_GRID, optimum_table.COMPRESSOR_GDD_GRID) == (R.OPTIMUM_B_GRID_RAD,
                                                                        R.OPTIMUM_COMPRESSOR_GDD_GRID_PS2)
    # the x* table spans the training range, the nominal compressor inside it
    assert (R.OPTIMUM_B_GRID_RAD[0], R.OPTIMUM_B_GRID_RAD[-1]) == R.TRAINING_B_RANGE_RAD
    ends = (R.OPTIMUM_COMPRESSOR_GDD_GRID_PS2[0], R.OPTIMUM_COMPRESSOR_GDD_GRID_PS2[-1])
    assert ends == R.TRAINING_COMPRESSOR_GDD_RANGE_PS2 and K.COMPRESSOR_PS[0] in R.OPTIMUM_COMPRESSOR_GDD_GRID_PS2
    # the narrower ranges sit inside the wider ones
    for narrow, wide in ((R.TRAINING_B_RANGE_RAD, R.B_RANGE_RAD),
                         (R.TRAINING_COMPRESSOR_GDD_RANGE_PS2, R.COMPRESSOR_GDD_RANGE_PS2),
                         ((R.DRIFT_X_STAR_B_GRID_RAD[0], R.DRIFT_X_STAR_B_GRID_RAD[-1]), R.B_RANGE_RAD)):
        assert R.inside(narrow[0], wide) and R.inside(narrow[1], wide)
    assert not R.inside(float("nan"), R.B_RANGE_RAD)


def test_the_committed_x_star_tables_are_the_tables_of_the_ranges():
    """The grids committed in results/ are the ones the table names (the same floats: the caches' keys)."""
    optimum = json.loads((RESULTS / "optimum" / "summary.json").read_text())
    assert tuple(optimum["b_grid"]) == R.OPTIMUM_B_GRID_RAD
    assert tuple(optimum["compressor_gdd_grid_ps2"]) == R.OPTIMUM_COMPRESSOR_GDD_GRID_PS2
    cache = json.loads((RESULTS / "drift" / "x_star_cache.json").read_text())["entries"]
    assert tuple(sorted(e["key"]["laser"]["b_integral"] for e in cache)) == R.DRIFT_X_STAR_B_GRID_RAD


@pytest.mark.parametrize("argv, names", [
    (["--b-grid", "0"], ["--b-grid 0", "[0.25, 7] rad"]),  # x* used to come from the B 0.25 entry
    (["--b-out", "0.1"], ["--b-out 0.1", "[0.25, 7] rad"]),
    (["--b-grid", "0.5", "--drift", "ramp"], ["--b-grid 0.5 --drift ramp", "[0.1, 1] rad", "[0.75, 7] rad"]),
    (["--tod", "50"], ["--tod", "50 ps^3", "[-52.384, 47.616]"]),  # the TOD was clipped to 50 ps^3
    (["--fod", "-1"], ["--fod", "-1 ps^4", "[-0.904511, 1.09549]"]),
])
def test_the_drift_study_refuses_a_cell_it_cannot_honour(argv, names, capsys, tmp_path):
    from experiments.studies import drift

    with pytest.raises(SystemExit) as e:
        drift.main(argv + ["--out", str(tmp_path / "d"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert e.value.code == 2 and all(n in err for n in names), err
    assert not (tmp_path / "d").exists()  # refused before anything ran


@pytest.mark.parametrize("b, drift_kind", [(6.5, "ramp"), (7.0, "ramp"), (0.75, "ramp"), (7.0, "random_walk"),
                                           (0.25, "random_walk"), (6.0, "none"), (0.25, "none")])
def test_every_cell_accepted_runs_the_laser_of_its_name(b, drift_kind):
    """At the accepted corners (B, GDD and the TOD / FOD offsets at their ends) shot 0 is the cell's laser
    (B 6.5 ramped from B 6.0 before), and every shot's B lies inside the x* table it is scored against."""
    from experiments.studies import drift
    from temporl_jax.laser.drift import laser_vector

    lo_tod, hi_tod = (R.COMPRESSOR_TOD_RANGE_PS3[i] - K.COMPRESSOR_PS[1] for i in (0, 1))
    lo_fod, hi_fod = (R.COMPRESSOR_FOD_RANGE_PS4[i] - K.COMPRESSOR_PS[2] for i in (0, 1))
    args = drift.parse_args(["--b-grid", f"{b}", "--gdd-grid", *map(str, R.COMPRESSOR_GDD_RANGE_PS2),
                             "--tod", f"{lo_tod}", f"{hi_tod}", "--fod", f"{lo_fod}", f"{hi_fod}", "--b-out",
                             "--drift", drift_kind])
    assert len(drift.units_of(args)) == 2 * 2 * 2  # one B x two GDD x two TOD x two FOD
    table = (drift.X_STAR_B_GRID[0], drift.X_STAR_B_GRID[-1])
    for cell, d, _ in drift.units_of(args):
        xi = np.asarray(laser_vector(drift.schedules(cell, d, 4, 50, seed=3)))  # (seeds, shots, 4)
        want = np.asarray([cell[k] for k in ("b_integral", "compressor_gdd_ps2", "compressor_tod_ps3",
                                             "compressor_fod_ps4")], np.float32)
        np.testing.assert_array_equal(xi[:, 0], np.broadcast_to(want, xi[:, 0].shape))
        if d != "random_walk":  # (a walk may go below the table's 0.25 rad, to the schedule's 0.1)
            assert table[0] <= xi[..., 0].min() and xi[..., 0].max() <= table[1]


def test_a_drift_schedule_keeps_its_laser_inside_the_table_of_ranges():
    """Walks and ramps from the ranges' edges stay inside DRIFT_XI_LOW/HIGH (the clip), and a ramp
    from inside them is the straight line it names, unclipped."""
    from temporl_jax.laser.drift import Drift, drift_schedule, laser_vector, vector_laser

    lo, hi = np.asarray(R.DRIFT_XI_LOW, np.float32), np.asarray(R.DRIFT_XI_HIGH, np.float32)
    walk = Drift(scale=(0.5, 5.0, 5.0, 0.1), kind="random_walk")
    keys = jax.random.split(jax.random.key(0), 8)
    for start in (lo, hi):
        path = np.asarray(laser_vector(jax.vmap(lambda k: drift_schedule(k, walk, vector_laser(start), 60))(keys)))
        assert np.all(path >= lo) and np.all(path <= hi) and np.any(path != start)
    ramp = Drift(scale=(0.5, 10.0, 0.0, 0.0), kind="ramp")
    start = np.asarray([6.5, -267.422, K.COMPRESSOR_PS[1], K.COMPRESSOR_PS[2]], np.float32)
    path = np.asarray(laser_vector(drift_schedule(jax.random.key(1), ramp, vector_laser(start), 11)))
    np.testing.assert_allclose(np.diff(path, axis=0), np.broadcast_to((path[-1] - path[0]) / 10, (10, 4)), atol=2e-5)
    assert path[0, 0] == np.float32(6.5)
