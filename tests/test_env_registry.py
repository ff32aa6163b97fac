"""The registry (issue 25): env ids from (mdp, observation) and back, and
make()'s argument check, run without building the pulse model."""

import pytest

import temporl_jax
from temporl_jax import check_make_args, env_id, env_spec

LASER_IDS = [i for i in temporl_jax.ENV_IDS if i.startswith("TempoRL")]


def test_env_id_and_env_spec_are_inverse_over_every_laser_id():
    assert env_id(2) == "TempoRL-MDP2" and env_id(1, "frog") == "TempoRL-MDP1-FROG"
    assert env_id(2, "measured") == "TempoRL-MDP2-Measured"
    assert sorted(env_id(m, o) for m in (1, 2) for o in temporl_jax.OBSERVATION_SUFFIX) == sorted(LASER_IDS)
    for i in LASER_IDS:
        assert env_id(*env_spec(i)) == i
    assert env_spec("TempoRL-MDP1") == (1, "knobs")


@pytest.mark.parametrize("mdp, obs, msg", [(3, "knobs", "unknown MDP 3"), (True, "knobs", "unknown MDP True"),
                                           ("2", "knobs", "unknown MDP '2'"), (2, "pixels", "unknown observation")])
def test_env_id_rejects_unknown_mdp_or_observation(mdp, obs, msg):
    with pytest.raises(ValueError, match=msg):
        env_id(mdp, obs)


@pytest.mark.parametrize("name", ["PointProbe", "TempoRL-MDP3", "TempoRL-MDP2-v0", "tempoRL-MDP2", ""])
def test_env_spec_rejects_what_is_not_a_laser_id(name):
    with pytest.raises(ValueError, match="not a laser environment id"):
        env_spec(name)


def test_env_names_follow_the_table():
    from temporl_jax.envs import PhysicsInformedEnv, ShapeMatchingEnv

    for cls, mdp in ((ShapeMatchingEnv, 1), (PhysicsInformedEnv, 2)):
        for obs in temporl_jax.OBSERVATION_SUFFIX:
            assert cls(observation=obs).name == env_id(mdp, obs)  # the constructor builds no pulse model


BAD = [
    ("TempoRL-MDP3", {}, "unknown environment 'TempoRL-MDP3'"),
    (2, {}, "unknown environment 2"),
    ("TempoRL-MDP2-FROG", {"observation": "measured"}, "TempoRL-MDP2-FROG has observation='frog'"),
    ("TempoRL-MDP2", {"parity": "yes"}, "parity must be true or false"),
    ("TempoRL-MDP2", {"full_info": 1}, "full_info must be true or false"),
    ("TempoRL-MDP2", {"spectrum_path": "a.csv"}, "give both spectrum_path and gain_path"),
    ("TempoRL-MDP2", {"spectrum": "default"}, "spectrum must be a temporl_jax.physics.spectra.Spectrum"),
    ("TempoRL-MDP2", {"observation": "pixels"}, "observation must be one of"),
    ("TempoRL-MDP2-Measured", {"history": 0}, "history must be a positive integer"),
    ("TempoRL-MDP2", {"measure_at_reset": 1}, "measure_at_reset must be true or false"),
    ("TempoRL-MDP1", {"b_integral": -1.0}, "b_integral must be"),
    ("TempoRL-MDP1", {"gamma": 0.7}, "unknown environment parameter 'gamma'"),
    ("PointProbe", {"b_integral": 1.0}, "PointProbe takes no parameter overrides"),
    ("PointProbe", {"spectrum_path": "a.csv", "gain_path": "b.txt"}, "PointProbe takes no parameter overrides"),
]


@pytest.fixture
def no_pulse_model(monkeypatch):
    """Building a pulse model fails the test: the checks must come first."""
    import temporl_jax.envs.laser as laser

    def refuse(*a, **k):
        raise AssertionError("the pulse model was built")

    monkeypatch.setattr(laser, "build_pulse_model", refuse)


@pytest.mark.parametrize("env, kw, msg", BAD)
def test_check_make_args_and_make_raise_the_same_error_before_building(env, kw, msg, no_pulse_model):
    with pytest.raises(ValueError, match=msg) as checked:
        check_make_args(env, **kw)
    with pytest.raises(ValueError, match=msg) as made:
        temporl_jax.make(env, **kw)
    assert str(checked.value) == str(made.value)


@pytest.mark.parametrize("env, kw", [
    ("TempoRL-MDP2", {}),
    ("TempoRL-MDP1-Measured", {"history": 2, "measure_at_reset": True, "reward_coefficients": (1, 1)}),
    ("TempoRL-MDP2-FROG", {"observation": "frog", "b_integral_range": (1.0, 3.5), "full_info": False}),
    ("TempoRL-MDP2", {"parity": False, "max_steps_in_episode": 10}),
    ("PointProbe", {}),
])
def test_check_make_args_accepts_what_make_accepts(env, kw, no_pulse_model):
    assert check_make_args(env, **kw) is None


def test_check_make_args_reads_measured_files(measured_paths, tmp_path):
    from temporl_jax.physics.spectra import SpectrumError

    spec, gain = measured_paths
    check_make_args("TempoRL-MDP2", spectrum_path=str(spec), gain_path=str(gain))
    bad = tmp_path / "gain.txt"
    bad.write_text("1030 nan\n")
    with pytest.raises(SpectrumError):
        check_make_args("TempoRL-MDP2", spectrum_path=str(spec), gain_path=str(bad))
