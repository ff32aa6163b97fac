"""temporl_jax.controllers: one registry, one naming scheme; the facility's incumbent as a new baseline."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax import baselines as BL
from temporl_jax import controllers as C


def test_every_name_resolves_to_its_kind_and_an_unknown_one_is_an_error():
    for m in BL.METHODS:
        e = C.resolve(f"baseline:{m}")
        assert (e.kind, e.id, e.reference) == ("baseline", m, False)
        assert e.on_laser == (m != "gradient")  # the exact gradient needs the model: no laser gives it
    assert [C.kind_of(n) for n in ("model:scalar", "model:frog", "oracle:now", "oracle:lag1", "rl:sac")] == \
        ["model", "model", "reference", "reference", "rl"]
    for bad in ("baseline:sgd", "sac_policy", "model:fft", "oracle:lag2", "rl:", "", "nelder_mead"):
        with pytest.raises(ValueError, match=f"unknown controller {bad!r}: expected one of baseline:bo"):
            C.resolve(bad)
    from experiments.reports.drift import _kind

    with pytest.raises(ValueError, match="unknown controller 'ppo-thing'"):  # no longer counted as RL
        _kind("ppo-thing")


def test_the_laser_loops_spellings_are_the_registrys_names():
    assert C.canonical("nelder-mead") == "baseline:nelder_mead" and C.canonical("fd-gradient") == "baseline:fd_gradient"
    assert C.canonical("model") == "model:scalar" and C.canonical("model-frog") == "model:frog"
    assert C.canonical("policy:runs/x/ckpt:2") == "rl:runs/x/ckpt:2"
    assert C.canonical("baseline:facility_nm") == "baseline:facility_nm"
    with pytest.raises(ValueError, match="unknown controller 'foo'"):
        C.canonical("foo")
    with pytest.raises(ValueError, match="oracle:now cannot run on a laser: it knows the laser's xi"):
        C.shot_controller("oracle:now", 5, 0)
    with pytest.raises(ValueError, match="baseline:gradient cannot run on a laser: it needs the model's gradient"):
        C.shot_controller("baseline:gradient", 5, 0)
    with pytest.raises(FileNotFoundError, match="no checkpoint folder '/no/such'"):
        C.shot_controller("rl:/no/such:1", 5, 0)


@pytest.fixture(scope="module")
def problem():
    from temporl_jax.physics.pulse import build_pulse_model
    from temporl_jax.physics.spectra import default_spectrum

    return BL.laser_problem(build_pulse_model(default_spectrum()))


def test_facility_nelder_mead_averages_its_readings_over_gdd_and_tod_only(problem):
    """The start is read N times before the simplex moves; its first vertices are 5 setpoint units
    (0.025 of the range) along GDD, then TOD; FOD never moves; every move is a safe step."""
    from temporl_jax.baselines import facility

    starts = jnp.asarray([[0.5, 0.5, 0.5], [0.3, 0.7, 0.2]], jnp.float32)
    n = 4
    tr = BL.run_method("facility_nm", BL.laser_x, problem, starts, jax.random.key(0), 40, safe=True, readings=n)
    pts = np.asarray(tr.points)
    assert np.all(pts[:, :, 2] == pts[:, :1, 2])  # FOD held exactly
    assert np.all(pts[:, :n] == pts[:, :1])  # the start's evaluation: n readings at the start
    offset = facility.UNIT * facility.SIMPLEX_UNITS
    np.testing.assert_allclose(pts[:, n] - pts[:, 0], [[offset, 0, 0]] * 2, atol=1e-6)
    np.testing.assert_allclose(pts[:, 2 * n] - pts[:, 0], [[0, offset, 0]] * 2, atol=1e-6)
    assert np.all(pts[:, n:2 * n] == pts[:, n:n + 1]) and np.max(np.abs(np.diff(pts, axis=1))) <= BL.SAFE_STEP
    assert np.all(np.max(np.asarray(tr.values), axis=1) >= np.asarray(tr.values)[:, 0])
    with pytest.raises(ValueError, match="readings must be an integer >= 1 per evaluation, got 0"):
        BL.make_method("facility_nm", 10, True, readings=0)


def test_facility_nelder_mead_told_the_mean_of_noisy_readings(problem):
    """On a noisy laser the simplex is told the mean of its N readings: the start's vertex value is their mean."""
    from temporl_jax.baselines import facility
    from temporl_jax.laser.drift import linear_ramp
    from temporl_jax.physics.pulse import LaserParams

    n, shots = 5, 12
    method = BL.make_method("facility_nm", shots, True, readings=n)
    drifting = BL.DriftingProblem(problem, linear_ramp(LaserParams(), jnp.zeros(4), shots), jnp.float32(0.05))
    start = jnp.asarray([[0.5, 0.5, 0.5]], jnp.float32)
    tr = BL.run(method, BL.laser_x, drifting, start, jax.random.key(1), shots, safe=True)
    seen = np.asarray(tr.values[0])
    assert np.std(seen[:n]) > 0  # noisy readings at one setting
    # replay the method's own state machine on the trace: after n readings its simplex holds -mean at the start
    state = method.init(jax.random.key(2), start[0], jnp.float32(seen[0]), jnp.zeros(3))
    for t in range(1, n):
        state = method.tell(state, start[0], jnp.float32(seen[t]), jnp.zeros(3), jnp.asarray(True))
    assert bool(state.started) and int(state.n) == 0
    np.testing.assert_allclose(-float(state.inner.f[0]), np.mean(seen[:n]), rtol=1e-6)
    assert isinstance(state, facility.State)


def test_facility_on_the_laser_loop_equals_the_batched_driver(problem, tmp_path):
    """The new baseline runs through the control loop (the registry's name, or with its options), shot for shot
    as core.run drives it: the same ask / tell, the same safe step."""
    from temporl_jax.control import run_control
    from temporl_jax.controllers.shot import MethodController
    from temporl_jax.controllers.protocol import from_unit
    from temporl_jax.control.simlaser import SimLaser, SimPhysics, SimSettings

    shots, physics = 14, SimPhysics(problem.model)
    assert C.shot_controller("baseline:facility_nm", shots, 3).method is BL.make_method("facility_nm", shots, True)
    log = tmp_path / "f.jsonl"
    out = run_control(MethodController("facility_nm", shots, 3, readings=2), SimLaser(SimSettings(), physics),
                      str(log), shots)
    start = jnp.asarray([[0.5, 0.5, 0.5]], jnp.float32)
    tr = BL.run(BL.make_method("facility_nm", shots, True, readings=2), BL.laser_x, problem, start,
                jax.random.key(3), shots, safe=True)
    np.testing.assert_allclose(out.xs, np.asarray(tr.values[0]), rtol=1e-5)
    import json

    sets = [json.loads(line)["set"] for line in log.read_text().splitlines() if '"intent"' in line]
    np.testing.assert_allclose(sets, from_unit(np.asarray(tr.points[0], np.float64)), rtol=1e-6)
    assert len({tuple(np.round(s, 6)) for s in sets}) > 3  # it moved through its simplex


@pytest.mark.slow  # a FROG policy export and the FROG physics compile: ~1 min on 2 busy cores
def test_a_policy_on_the_laser_loop_sets_exactly_the_batched_rollouts_knobs(tmp_path):
    """The committed FROG SAC export through run_control on the noiseless simulator (FROG traces) sets, shot for
    shot, the knobs drift_rollout moves to: the same env observation and float32 step (its traces are computed
    from the knobs in ps on the laser, in the cube by the rollout: equal to float32 rounding, not bit for bit)."""
    import os

    from temporl_jax.agents.loading import load_policy
    from temporl_jax.baselines.policy import drift_rollout
    from temporl_jax.control import run_control
    from temporl_jax.controllers.protocol import from_unit, to_unit
    from temporl_jax.control.simlaser import SimLaser, SimPhysics, SimSettings
    from temporl_jax.laser.drift import linear_ramp
    from temporl_jax.physics.pulse import LaserParams

    path = os.path.join(os.path.dirname(__file__), "..", "results", "drift", "policies", "sac_mdp2_c1-1_adaptive-frog")
    pol = load_policy(path, 0)
    start, shots = np.array([0.4, 0.6, 0.5], np.float32), 6
    sim = SimLaser(SimSettings(start_ps=tuple(from_unit(start.astype(np.float64))), frog=True),
                   SimPhysics(pol.env_params.model))
    log = tmp_path / "p.jsonl"
    out = run_control(C.shot_controller(f"rl:{path}:0", shots, 0), sim, str(log), shots)
    knobs, x, _, _ = drift_rollout(pol.env, pol.env_params, pol.act, pol.state,
                                   linear_ramp(LaserParams(), jnp.zeros(4), shots), jnp.asarray(start),
                                   jax.random.key(0), peak_counts=0.0)
    import json

    sets = [json.loads(line)["reading"]["knobs_ps"] for line in log.read_text().splitlines() if '"result"' in line]
    assert pol.env.measure_at_reset and np.all(np.asarray(to_unit(sets[0]), np.float32) == start)  # shot 1 reads
    np.testing.assert_allclose(np.asarray([to_unit(s) for s in sets[1:]]), np.asarray(knobs)[:-1], atol=2e-6)
    np.testing.assert_allclose(out.xs[1:], np.asarray(x)[:-1], rtol=2e-5)


def test_a_controller_registered_in_one_line_is_in_every_front_end(monkeypatch, tmp_path):
    """One line in baselines' table (a throwaway: Nelder-Mead's module under another name) and the registry,
    the drift study, the baselines study and the laser loop's command line all take it; gone, all refuse it."""
    from experiments.studies import baselines as study_baselines
    from experiments.studies import drift as study_drift
    from temporl_jax.control.cli import make_controller
    from temporl_jax.runtime.arguments import UsageError

    drift_argv = ["--b-grid", "2", "--gdd-grid", "-267.422", "--b-out", "--drift", "none", "--seeds", "1",
                  "--starts", "1", "--shots", "3", "--out", str(tmp_path / "d"), "--controllers"]
    monkeypatch.setitem(BL._TABLE, "throwaway_nm", ("a throwaway", "nelder_mead", "make", False))
    assert "throwaway_nm" in BL.METHODS and BL.LABELS["throwaway_nm"] == "a throwaway"
    assert "throwaway_nm" not in BL.DEFAULT_METHODS
    assert "baseline:throwaway_nm" in C.names() and C.resolve("baseline:throwaway_nm").on_laser
    assert study_drift.parse_args(drift_argv + ["baseline:throwaway_nm"]).controllers == ["baseline:throwaway_nm"]
    assert study_baselines.parse_args(["--methods", "baseline:throwaway_nm"]).methods == ["throwaway_nm"]
    ctl = make_controller("baseline:throwaway_nm", 5, 0)
    assert ctl.name == "throwaway_nm" and ctl.method is BL.make_method("throwaway_nm", 5, True)
    monkeypatch.delitem(BL._TABLE, "throwaway_nm")
    for parse in (lambda: study_drift.parse_args(drift_argv + ["baseline:throwaway_nm"]),
                  lambda: study_baselines.parse_args(["--methods", "baseline:throwaway_nm"])):
        with pytest.raises(SystemExit):
            parse()
    with pytest.raises(UsageError, match="--controller 'baseline:throwaway_nm': expected one of"):
        make_controller("baseline:throwaway_nm", 5, 0)
