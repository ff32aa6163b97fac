"""Gymnasium's whole contract (issue 29): every observation variant registered with
its time limit, render modes, writable observations, is_success, the vector env's
NEXT_STEP autoreset (what gymnasium's vector wrappers need) and seed lists."""

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers.vector import NormalizeObservation

import temporl_jax
from temporl_jax.adapters import gymnasium_env as ge
from temporl_jax.physics import optimum

from conftest import ROOT

HUMAN_WARNING = "opens no window"


def test_every_observation_variant_is_registered_with_its_time_limit():
    expected = {f"{temporl_jax.env_id(m, o)}-v0" for m in temporl_jax.MDP_IDS for o in temporl_jax.OBSERVATION_SUFFIX}
    assert set(ge.ENV_IDS) == expected and len(expected) == 6
    assert {"TempoRL-MDP1-Measured-v0", "TempoRL-MDP2-FROG-v0"} <= expected
    for gym_id in expected:
        assert gym.spec(gym_id).max_episode_steps == 50
    env = gym.make("TempoRL-MDP1-Measured-v0")
    assert env.spec.max_episode_steps == 50
    assert env.unwrapped.env_id == "TempoRL-MDP1-Measured"
    assert env.observation_space.shape == (11,)


def _check(gym_id, recwarn):
    env = gym.make(gym_id, render_mode="rgb_array")
    check_env(env.unwrapped)  # also makes the env in each declared render mode, "human" included
    # the only warning: "human" under the tests' Agg backend has no window
    # (a ResourceWarning is the garbage collector closing some earlier test's file in this worker, not the env)
    said = [str(w.message) for w in recwarn if not issubclass(w.category, ResourceWarning)]
    assert all(HUMAN_WARNING in m for m in said), said
    assert len(said) == 1, said


# Both MDPs and a measured observation in the default tier; the other variants
# (each ~10 s of compiling here) in the slow one.
FAST_IDS = ["TempoRL-MDP2-v0", "TempoRL-MDP1-Measured-v0"]


@pytest.mark.parametrize("gym_id", FAST_IDS)
def test_check_env_with_render_mode(gym_id, recwarn):
    _check(gym_id, recwarn)


@pytest.mark.slow
@pytest.mark.parametrize("gym_id", [i for i in ge.ENV_IDS if i not in FAST_IDS])
def test_check_env_with_render_mode_other_variants(gym_id, recwarn):
    _check(gym_id, recwarn)


SB3_SKIP = ("stable-baselines3 not installed: install a CPU torch first (`pip install torch --index-url "
            "https://download.pytorch.org/whl/cpu`), then `pip install -e .[sb3]`")


SB3_2D_ADVICE = "unconventional shape (neither an image, nor a 1D vector)"


def _sb3_check(gym_id):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker", reason=SB3_SKIP)
    envs = [gym.make(gym_id, render_mode="rgb_array").unwrapped,
            gym.make(gym_id, render_mode="rgb_array")]  # as gym.make wraps it (order, checker, time limit)
    if gym_id.endswith("-FROG-v0"):
        # A 64 x 64 float trace is neither SB3's image (uint8 H x W x C) nor a vector:
        # its checker advises flattening (or a policy of one's own), and with
        # FlattenObservation (what MlpPolicy reads) it has nothing to say.
        for env in envs:
            with warnings.catch_warnings(record=True) as said:
                warnings.simplefilter("always")
                sb3_checker.check_env(env)
            messages = [str(w.message) for w in said if not issubclass(w.category, ResourceWarning)]
            assert messages and all(SB3_2D_ADVICE in m for m in messages), messages
        envs = [gym.wrappers.FlattenObservation(gym.make(gym_id, render_mode="rgb_array"))]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3 warns where a space or a return misfits
        for env in envs:
            sb3_checker.check_env(env)


@pytest.mark.parametrize("gym_id", FAST_IDS)
def test_sb3_check_env(gym_id):
    _sb3_check(gym_id)


@pytest.mark.slow
@pytest.mark.parametrize("gym_id", [i for i in ge.ENV_IDS if i not in FAST_IDS])
def test_sb3_check_env_other_variants(gym_id):
    _sb3_check(gym_id)


def test_rgb_array_frames_show_the_current_pulse():
    env = gym.make("TempoRL-MDP2-v0", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    assert first.shape[:2] == (360, 640)
    assert first.std() > 10  # a figure, not a blank canvas
    env.step(np.ones(3, np.float32))  # every knob moves: another pulse, another frame
    assert not np.array_equal(env.render(), first)
    assert env.render().flags.writeable


def test_render_before_reset_and_without_a_mode():
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        ge.TempoRLEnv(render_mode="rgb_array").render()
    env = ge.TempoRLEnv()
    env.reset(seed=0)
    assert env.render() is None  # Gymnasium's rule: no mode, no frame (a logger warning says why)
    with pytest.raises(ValueError, match=r"render_mode must be None or one of \['human', 'rgb_array'\], got 'rgb'"):
        ge.TempoRLEnv(render_mode="rgb")


def test_human_mode_without_a_display_warns_once():
    env = ge.TempoRLEnv(render_mode="human")
    with pytest.warns(UserWarning, match=HUMAN_WARNING) as caught:
        env.reset(seed=0)
        for _ in range(3):
            env.step(np.zeros(3, np.float32))  # human mode renders at every step itself
    assert len([w for w in caught if HUMAN_WARNING in str(w.message)]) == 1
    env.close()


def test_observations_and_info_are_writable():
    env = gym.make("TempoRL-MDP2-Measured-v0")
    obs, _ = env.reset(seed=0)
    obs += 1  # read-only views of jax arrays refused this
    obs, *_ = env.step(np.zeros(3, np.float32))
    assert obs.flags.writeable
    envs = ge.TempoRLVectorEnv(2, "TempoRL-MDP2", max_steps_in_episode=3)  # the programs of the NEXT_STEP test
    obs, _ = envs.reset(seed=0)
    obs[0] = 0
    for _ in range(3):
        obs, reward, term, trunc, info = envs.step(np.zeros((2, 3), np.float32))
    for a in (obs, reward, info["x"], info["final_obs"][0], info["final_info"]["fwhm_ps"]):
        assert a.flags.writeable


def _table_x_star():
    rows = json.loads((ROOT / "results" / "optimum" / "summary.json").read_text())["rows"]
    (row,) = [r for r in rows if r["b_integral"] == 2.0 and r["compressor_gdd_ps2"] == -267.422]
    return row


def test_the_packaged_x_star_table_is_the_committed_one():
    # the wheel's copy must not drift from results/optimum (regenerate both together)
    committed = json.loads((ROOT / "results" / "optimum" / "summary.json").read_text())
    packaged = json.loads(open(ge.X_STAR_TABLE, encoding="utf-8").read())
    assert packaged == committed


def test_is_success_is_x_within_2_percent_of_x_star():
    row = _table_x_star()
    env = ge.TempoRLEnv("TempoRL-MDP2")
    assert env.x_star == pytest.approx(row["x_star"], rel=1e-6)  # the nominal laser: from the table
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(3, np.float32))
    assert info["is_success"] == (info["x"] >= 0.98 * row["x_star"]) and not info["is_success"]
    assert isinstance(info["is_success"], np.bool_)
    # at x*'s knobs (a zero action keeps them): success
    env.reset(seed=0)
    env._state = env._state.replace(state=np.asarray(row["state"], np.float32))
    _, _, _, _, info = env.step(np.zeros(3, np.float32))
    assert info["x"] >= 0.98 * row["x_star"] and info["is_success"]
    # a threshold given: is_success follows it
    env = ge.TempoRLEnv("TempoRL-MDP2", x_star=0.1)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(3, np.float32))
    assert info["is_success"] == (info["x"] >= 0.098)


def test_x_star_is_found_once_per_laser_and_not_at_all_for_a_drifting_one(monkeypatch):
    calls = []

    def fake_lookup(model, lasers, **kw):
        calls.append(float(lasers.b_integral))
        return optimum.XStar(*(np.asarray(v) for v in (0.5, [0.5] * 3, [0.0] * 3, 1.0, 0.0, 0.0, "computed")))

    monkeypatch.setattr(optimum, "x_star_lookup", fake_lookup)
    monkeypatch.setattr(ge._Programs, "_cache", {})
    a, b = ge.TempoRLEnv("TempoRL-MDP2", b_integral=0.5), ge.TempoRLEnv("TempoRL-MDP2", b_integral=0.5)
    assert calls == []  # lazily: not at construction
    for env in (a, b):
        env.reset(seed=0)
        assert "is_success" in env.step(np.zeros(3, np.float32))[4]
    assert calls == [0.5] and a.x_star == b.x_star == 0.5  # one lookup shared by both
    drifting = ge.TempoRLEnv("TempoRL-MDP2", b_integral_range=(1.0, 3.0))
    drifting.reset(seed=0)
    assert "is_success" not in drifting.step(np.zeros(3, np.float32))[4] and drifting.x_star is None
    probe = ge.TempoRLEnv("PointProbe")  # not a laser: no optimum, no is_success (it used to step fine)
    probe.reset(seed=0)
    assert "is_success" not in probe.step(np.zeros(probe.action_space.shape, np.float32))[4]
    given = ge.TempoRLEnv("TempoRL-MDP2", b_integral_range=(1.0, 3.0), x_star=0.8)
    given.reset(seed=0)
    assert "is_success" in given.step(np.zeros(3, np.float32))[4]
    assert calls == [0.5]


@pytest.mark.parametrize("bad", [0, 1.5, float("nan"), "0.8", True])
def test_bad_x_star(bad):
    with pytest.raises(ValueError, match=r"x_star must be a number in \(0, 1\]"):
        ge.TempoRLEnv(x_star=bad)


def test_a_longer_episode_through_make_needs_both_limits():
    env = gym.make("TempoRL-MDP2-v0", max_steps_in_episode=60, max_episode_steps=60, fwhm_max_ps=1e9)
    env.reset(seed=0)
    steps = 0
    while True:
        steps += 1
        *_, terminated, truncated, _ = env.step(np.zeros(3, np.float32))
        if terminated or truncated:
            break
    assert steps == 60 and truncated


def test_seed_lists_start_each_copy_as_the_single_env_does():
    envs = ge.TempoRLVectorEnv(3, "TempoRL-MDP2")
    obs, _ = envs.reset(seed=[5, 11, 5])
    single = ge.TempoRLEnv("TempoRL-MDP2")
    for i, s in enumerate([5, 11, 5]):
        np.testing.assert_array_equal(obs[i], single.reset(seed=s)[0])
    again, _ = envs.reset(seed=[5, 11, 5])
    np.testing.assert_array_equal(obs, again)
    other, _ = envs.reset(seed=[5, 11, None])  # None: that copy unseeded
    np.testing.assert_array_equal(other[:2], obs[:2])
    assert not np.array_equal(other[2], obs[2])


@pytest.mark.parametrize("bad", [[1, 2], [1, 2, -3], [1, True, 2], ["a", 1, 2], 1.5])
def test_bad_seed_lists(bad):
    envs = ge.TempoRLVectorEnv(3, "TempoRL-MDP2")
    with pytest.raises(ValueError, match="list of 3 ints >= 0 or None"):
        envs.reset(seed=bad)


def test_next_step_autoreset_follows_the_single_env_then_restarts():
    envs = gym.make_vec("TempoRL-MDP2-v0", num_envs=2, vectorization_mode="vector_entry_point",
                        autoreset_mode="NextStep", max_steps_in_episode=3)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert ge.TempoRLVectorEnv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP  # the class default kept
    singles = [ge.TempoRLEnv("TempoRL-MDP2", max_steps_in_episode=3) for _ in range(2)]
    obs, _ = envs.reset(seed=[3, 4])
    for env, s, o in zip(singles, (3, 4), obs):
        np.testing.assert_array_equal(env.reset(seed=s)[0], o)
    rng = np.random.default_rng(0)
    for t in range(3):  # the transitions are deterministic: the same as the single envs'
        a = rng.uniform(-1, 1, (2, 3)).astype(np.float32)
        obs, reward, term, trunc, info = envs.step(a)
        for i, env in enumerate(singles):
            o, r, te, tr, inf = env.step(a[i])
            np.testing.assert_allclose(obs[i], o, rtol=1e-6, atol=1e-7)
            assert reward[i] == pytest.approx(r, rel=1e-5, abs=1e-5)
            assert (term[i], trunc[i]) == (te, tr)
            assert info["is_success"][i] == inf["is_success"] and info["_x"][i]
    assert (term | trunc).all() and "final_obs" not in info  # the last observation itself, not the next start
    last = obs.copy()
    obs, reward, term, trunc, info = envs.step(np.ones((2, 3), np.float32))  # the restart: action ignored
    assert (reward == 0).all() and not term.any() and not trunc.any()
    assert not info["_x"].any()  # a restarted copy's info is its reset's
    assert not np.array_equal(obs, last) and obs in envs.observation_space
    obs2, reward, term, trunc, info = envs.step(np.zeros((2, 3), np.float32))
    assert info["_x"].all() and (reward != 0).all()


def test_normalize_observation_accepts_the_next_step_vector_env():
    envs = gym.make_vec("TempoRL-MDP2-v0", num_envs=2, vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.NEXT_STEP, max_steps_in_episode=2)
    wrapped = NormalizeObservation(envs)
    wrapped.reset(seed=0)
    for _ in range(5):  # across two episode ends
        obs, *_ = wrapped.step(wrapped.action_space.sample())
    assert wrapped.obs_rms.count > 5 and np.all(np.isfinite(obs))
    with pytest.raises(AssertionError):  # why the option exists: SAME_STEP is refused by the wrapper
        NormalizeObservation(ge.TempoRLVectorEnv(2))


@pytest.mark.parametrize("bad", ["next", AutoresetMode.DISABLED, 1])
def test_bad_autoreset_mode(bad):
    with pytest.raises(ValueError, match="autoreset_mode must be 'SameStep' or 'NextStep'"):
        ge.TempoRLVectorEnv(2, autoreset_mode=bad)


def test_the_vector_env_renders_a_frame_per_copy():
    envs = gym.make_vec("TempoRL-MDP2-v0", num_envs=2, vectorization_mode="vector_entry_point",
                        render_mode="rgb_array", max_steps_in_episode=3)
    envs.reset(seed=[1, 2])
    frames = envs.render()
    assert isinstance(frames, tuple) and len(frames) == 2
    assert all(f.dtype == np.uint8 and f.shape == (360, 640, 3) for f in frames)
    assert not np.array_equal(frames[0], frames[1])  # two starts, two pulses
    single = ge.TempoRLEnv("TempoRL-MDP2", render_mode="rgb_array", max_steps_in_episode=3)
    single.reset(seed=1)
    # copy 0 draws the single env's pulse (the titles differ: "copy 0")
    assert np.mean(np.any(frames[0] != single.render(), axis=2)) < 0.02
    with pytest.raises(ValueError, match="render_mode must be None or 'rgb_array'"):
        ge.TempoRLVectorEnv(2, render_mode="human")
