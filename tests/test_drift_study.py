"""The drift benchmark (issue #26): safe controllers on lasers that move and readings with noise."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import temporl_jax
from temporl_jax import baselines as BL
from temporl_jax.baselines.policy import drift_rollout
from temporl_jax.physics.pulse import LaserParams


@pytest.fixture(scope="module")
def mdp2():
    return temporl_jax.make("TempoRL-MDP2")


def _path(laser: LaserParams, shots: int) -> LaserParams:
    return jax.tree.map(lambda v: jnp.full((shots,), v, jnp.float32), laser)


def test_a_still_noiseless_drifting_problem_is_the_fixed_one(mdp2):
    _, params = mdp2
    fixed = BL.laser_problem(params.model, params.laser, params.bounds_low_ps, params.bounds_high_ps)
    still = BL.DriftingProblem(fixed, _path(params.laser, 8), jnp.float32(0.0))
    starts = jnp.asarray([[0.4, 0.5, 0.6], [0.55, 0.45, 0.5]], jnp.float32)
    a = BL.run_method("nelder_mead", BL.laser_x, fixed, starts, jax.random.key(0), 8, safe=True)
    b = BL.run_method("nelder_mead", BL.laser_x, still, starts, jax.random.key(0), 8, safe=True)
    np.testing.assert_array_equal(np.asarray(a.points), np.asarray(b.points))
    np.testing.assert_array_equal(np.asarray(a.values), np.asarray(b.values))
    with pytest.raises(ValueError, match="one laser per shot"):
        BL.run_method("nelder_mead", BL.laser_x, still, starts, jax.random.key(0), 9, safe=True)


def test_the_laser_moves_per_shot_and_the_reading_is_noisy(mdp2):
    _, params = mdp2
    base = BL.laser_problem(params.model, params.laser, params.bounds_low_ps, params.bounds_high_ps)
    path = _path(params.laser, 6).replace(compressor_gdd_ps2=jnp.linspace(-267.422, -257.0, 6))
    starts = jnp.full((3, 3), 0.5, jnp.float32)
    tr = BL.run_method("random", BL.laser_x, BL.DriftingProblem(base, path, jnp.float32(0.03)), starts,
                       jax.random.key(1), 6, safe=True)
    true = np.asarray([[BL.laser_x(base._replace(laser=jax.tree.map(lambda a: a[t], path)), tr.points[i, t])
                        for t in range(6)] for i in range(3)])
    rel = np.asarray(tr.values) / true - 1
    assert 0 < np.abs(rel).max() < 6 * 0.03  # noisy, about 3 % (a 6-sigma bound)
    assert np.all(np.isfinite(true)) and np.all(true > 0)
    x_last_fixed = float(BL.laser_x(base, tr.points[0, -1]))
    assert abs(true[0, -1] - x_last_fixed) > 1e-4  # the last shot's laser is not the first one's


def test_drift_rollout_on_a_still_laser_equals_the_env_steps(mdp2):
    env, params = mdp2
    act = lambda st, obs: jnp.tanh(obs - 0.45 + st)  # any deterministic function of the observation
    start = jnp.asarray([0.3, 0.6, 0.5], jnp.float32)
    knobs, x, fwhm, term = drift_rollout(env, params, act, jnp.float32(0.0), _path(params.laser, 5), start,
                                         jax.random.key(2))
    from temporl_jax.envs.laser import LaserEnvState

    state = env.complete_state(LaserEnvState(state=start, time=jnp.int32(0)), params)
    for t in range(5):
        obs, state, _, _, info = env.step_env(jax.random.key(9), state, act(0.0, env.get_obs(state, params)), params)
        np.testing.assert_allclose(np.asarray(knobs[t]), np.asarray(state.state), rtol=0, atol=1e-6)
        # one jitted scan against eager steps: float32 rounding apart (XLA fuses differently)
        np.testing.assert_allclose([float(x[t]), float(fwhm[t])], [float(info["x"]), float(info["fwhm_ps"])],
                                   rtol=1e-5)
    assert np.all(np.abs(np.diff(np.concatenate([start[None], knobs]), axis=0)) <= 0.1 + 1e-6)


def test_the_study_end_to_end_resumes_and_refuses_bad_input(tmp_path, monkeypatch, capsys):
    from experiments.studies import drift

    monkeypatch.setattr(drift, "X_STAR_B_GRID", (1.5, 2.0, 2.5))  # a small x* table: seconds, not a minute
    out = tmp_path / "drift"
    argv = ["--b-grid", "2", "--gdd-grid", "-267.422", "--b-out", "--drift", "none", "ramp", "--noise", "0.02",
            "--shots", "6", "--seeds", "2", "--starts", "2", "--controllers", "baseline:random", "baseline:gradient",
            "--out", str(out), "--no-progress"]
    assert drift.main(argv) == 0
    rows = json.loads((out / "summary.json").read_text())
    need = {"controller", "kind", "obs", "b_integral", "compressor_gdd_ps2", "compressor_tod_ps3",
            "compressor_fod_ps4", "drift", "noise", "shots", "x_star", "x_over_x_star_median",
            "x_over_x_star_iqr", "seeds", "starts"}
    assert rows and all(need <= set(r) for r in rows)
    assert {(r["controller"], r["drift"]) for r in rows} == {(c, d) for c in ("baseline:random", "baseline:gradient")
                                                            for d in ("none", "ramp")}
    assert all(r["max_step"] <= 0.1 + 1e-5 and r["seeds"] == 2 and r["starts"] == 2 for r in rows)
    assert {r["shots"] for r in rows} == {1, 5}
    units = sorted(out.glob("units/*/*.json"))
    stamps = {p: os.stat(p).st_mtime_ns for p in units}
    assert drift.main(argv) == 0  # everything done: every unit skipped, the summary the same
    assert {p: os.stat(p).st_mtime_ns for p in units} == stamps
    assert json.loads((out / "summary.json").read_text()) == rows
    assert "## Noise 0.02" in (out / "report.md").read_text()
    for bad, match in ((["--b-grid", "nan"], "outside what the study supports"), (["--noise", "-1"], "outside"),
                       (["--b-grid", "2", "2"], "duplicates"), (["--controllers", "baseline:sgd"], "unknown controller 'baseline:sgd'"),
                       (["--shots", "1"], "shots must be in")):
        with pytest.raises(SystemExit) as e:
            drift.main(bad + ["--out", str(tmp_path / "bad")])
        assert e.value.code == 2 and match in capsys.readouterr().err


def test_schedules_are_deterministic_per_key_and_differ_between_seeds():
    from experiments.studies import drift

    cell = drift.laser_cells([2.0], [-267.422], [0.0], [0.0], [])[0]
    a = drift.schedules(cell, "random_walk", 3, 10, seed=0)
    b = drift.schedules(cell, "random_walk", 3, 10, seed=0)
    np.testing.assert_array_equal(np.asarray(a.b_integral), np.asarray(b.b_integral))
    assert not np.allclose(np.asarray(a.b_integral[0]), np.asarray(a.b_integral[1]))
    still = drift.schedules(cell, "none", 2, 10, seed=0)
    assert np.all(np.asarray(still.compressor_gdd_ps2) == np.float32(-267.422))


def test_a_committed_policy_export_runs_in_the_study(tmp_path):
    """--policies takes a policy export (kilobytes, committed) as it takes a
    checkpoint folder: the FROG policy of results/drift on one drifting cell,
    every move within 10 %, x / x* well above where it started."""
    import glob
    import json
    import pathlib
    import shutil

    from experiments.studies import drift

    results = pathlib.Path(__file__).resolve().parents[1] / "results" / "drift"
    (export,) = glob.glob(str(results / "policies" / "*"))
    out = tmp_path / "drift"
    out.mkdir()
    shutil.copy(results / "x_star_cache.json", out)  # x*(xi_t) from the committed cache: no search
    assert drift.main(["--b-grid", "2", "--gdd-grid", "-267.422", "--drift", "ramp", "--b-out", "--shots", "12",
                       "--seeds", "2", "--starts", "2", "--controllers", "--policies", export, "--out", str(out),
                       "--no-progress"]) == 0
    (unit,) = glob.glob(str(out / "units" / "rl-*" / "*.json"))
    data = json.loads(pathlib.Path(unit).read_text())
    assert data["max_step"] <= 0.1 + 1e-6
    assert data["training"]["env_id"] == "TempoRL-MDP2-FROG" and data["training"]["seeds"] == 5
    assert "## Trainings" in (out / "report.md").read_text()
    assert data["median"][-1] >= 0.7 and data["median"][-1] > data["median"][0] + 0.2, data["median"]


def test_the_oracles_reach_x_star_and_bound_what_a_random_walk_allows(tmp_path):
    """oracle:now (it knows xi of this shot) holds x*(xi_t) once there, so the table's x* that every
    score divides by is reachable, not an overestimate; oracle:lag1 (one shot behind) is the same on a
    still laser and loses on a random walk, whose next step no causal controller can know."""
    import glob
    import pathlib
    import shutil

    from experiments.studies import drift

    results = pathlib.Path(__file__).resolve().parents[1] / "results" / "drift"
    out = tmp_path / "drift"
    out.mkdir()
    shutil.copy(results / "x_star_cache.json", out)  # x*(xi_t) from the committed cache: no search
    assert drift.main(["--b-grid", "2", "--gdd-grid", "-267.422", "--drift", "none", "random_walk", "--b-out",
                       "--noise", "0", "--shots", "30", "--seeds", "2", "--starts", "3", "--controllers",
                       "oracle:now", "oracle:lag1", "--out", str(out), "--no-progress"]) == 0
    unit = {(pathlib.Path(p).parent.name, "walk" if "random_walk" in p else "still"): json.loads(pathlib.Path(p).read_text())
            for p in glob.glob(str(out / "units" / "*" / "*.json"))}
    now, lag = unit[("oracle-now", "still")], unit[("oracle-lag1", "still")]
    assert now["median"] == lag["median"] and min(now["median"][10:]) >= 0.995
    assert unit[("oracle-now", "walk")]["late_mean"]["median"] >= 0.99
    assert unit[("oracle-lag1", "walk")]["late_mean"]["median"] < unit[("oracle-now", "walk")]["late_mean"]["median"] - 0.05
    assert all(u["max_step"] <= 0.1 + 1e-5 for u in unit.values())
    rows = json.loads((out / "summary.json").read_text())
    assert {r["kind"] for r in rows} == {"reference"}
