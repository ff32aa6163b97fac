"""The Gymnasium adapter: registered ids, check_env, seeding, the vector env."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import jax

import temporl_jax
from temporl_jax.adapters import gymnasium_env as ge

IDS = ["TempoRL-MDP2-v0", "TempoRL-MDP1-v0"]


@pytest.mark.parametrize("gym_id", IDS)
def test_check_env_passes(gym_id, recwarn):
    env = gym.make(gym_id)  # with Gymnasium's passive checker, which warns on any misfit
    check_env(env.unwrapped)
    env.reset(seed=0)
    for _ in range(60):
        if any(env.step(env.action_space.sample())[2:4]):
            env.reset()
    # check_env also makes the env with render_mode="human", which warns once that Agg opens no window
    # (a ResourceWarning is the garbage collector closing some earlier test's file in this worker, not the env)
    seen = [w for w in recwarn if not issubclass(w.category, ResourceWarning)]
    assert all("opens no window" in str(w.message) for w in seen), [str(w.message) for w in seen]


def test_ids_registered_and_module_prefix():
    for gym_id in IDS:
        assert gym_id in gym.registry
    env = gym.make("temporl_jax.adapters.gymnasium_env:TempoRL-MDP2-v0")
    assert env.unwrapped.env_id == "TempoRL-MDP2"
    ge.register_envs()  # again: a no-op


def test_types_and_seeding():
    env = gym.make("TempoRL-MDP2-v0")
    obs, info = env.reset(seed=7)
    assert isinstance(obs, np.ndarray) and obs.dtype == np.float32 and obs.shape == (3,)
    assert info == {}
    obs2, _ = env.reset(seed=7)
    np.testing.assert_array_equal(obs, obs2)
    obs3, _ = env.reset()
    assert not np.array_equal(obs, obs3)  # the stream goes on without a seed
    env.reset(seed=7)
    out = env.step(np.zeros(3, np.float32))
    obs, reward, terminated, truncated, info = out
    assert isinstance(obs, np.ndarray) and obs.dtype == np.float32
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert set(info) == {"fwhm_ps", "x", "l1", "peak_intensity", "termination_cause", "is_success"}
    assert all(isinstance(v, np.generic) for v in info.values())


def test_matches_the_gymnax_env_step_for_step():
    gym_env = ge.TempoRLEnv("TempoRL-MDP2")
    env, params = temporl_jax.make("TempoRL-MDP2")
    obs, _ = gym_env.reset(seed=3)
    state = temporl_jax.envs.LaserEnvState(state=jax.numpy.asarray(obs), time=jax.numpy.zeros((), jax.numpy.int32))
    rng = np.random.default_rng(0)
    step = jax.jit(env.step_env)
    for t in range(50):
        a = rng.uniform(-1, 1, 3).astype(np.float32)
        obs, reward, terminated, truncated, info = gym_env.step(a)
        ref_obs, state, ref_r, ref_term, ref_info = step(jax.random.key(0), state, a, params)
        np.testing.assert_allclose(obs, np.asarray(ref_obs), rtol=1e-6, atol=1e-7)  # XLA may fuse differently
        state = state.replace(state=jax.numpy.asarray(obs))
        assert reward == pytest.approx(float(ref_r), rel=1e-5, abs=1e-5)  # jit vs eager
        assert terminated == bool(ref_term)
        assert info["fwhm_ps"] == pytest.approx(float(ref_info["fwhm_ps"]), rel=1e-5)
        if terminated:
            break
        assert truncated == (t == 49)  # the 50-step time limit, reported by the env itself
    assert terminated or truncated


def test_kwargs_reach_make_and_the_time_limit_follows():
    env = gym.make("TempoRL-MDP1-v0", max_steps_in_episode=3, b_integral=0.5)
    assert env.unwrapped.gymnax_env[1].laser.b_integral == 0.5
    env.reset(seed=0)
    flags = [env.step(np.zeros(3, np.float32))[3] for _ in range(3)]
    assert flags == [False, False, True]


def test_vector_env_autoresets_in_the_same_step():
    envs = gym.make_vec("TempoRL-MDP2-v0", num_envs=4, vectorization_mode="vector_entry_point",
                        max_steps_in_episode=2)
    assert isinstance(envs.unwrapped, ge.TempoRLVectorEnv)
    assert isinstance(gym.make_vec("TempoRL-MDP1-v0", num_envs=2).unwrapped, ge.TempoRLVectorEnv)  # the default
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, info = envs.reset(seed=1)
    assert obs.shape == (4, 3) and obs.dtype == np.float32 and obs in envs.observation_space
    again, _ = envs.reset(seed=1)
    np.testing.assert_array_equal(obs, again)
    a = np.zeros((4, 3), np.float32)
    obs1, r, term, trunc, info = envs.step(a)
    assert r.shape == (4,) and term.dtype == bool and trunc.dtype == bool
    assert "final_obs" not in info and info["x"].shape == (4,) and info["_x"].all()
    obs2, r, term, trunc, info = envs.step(a)
    ended = term | trunc
    assert ended.all()  # the 2-step limit (or a failure) ends every copy
    assert info["_final_obs"].all() and not info["_x"].any()
    for i in range(4):
        assert info["final_obs"][i].shape == (3,)
        assert not np.array_equal(info["final_obs"][i], obs2[i])  # obs2 is the next episode's start
    assert info["final_info"]["fwhm_ps"].shape == (4,) and info["_final_info"].all()
    obs3, _ = envs.reset(options={"reset_mask": np.array([True, False, False, False])})
    np.testing.assert_array_equal(obs3[1:], obs2[1:])
    assert not np.array_equal(obs3[0], obs2[0])
    envs.close()


def test_bad_arguments():
    with pytest.raises(ValueError, match="num_envs"):
        ge.TempoRLVectorEnv(0)
    with pytest.raises(ValueError, match="render_mode"):  # "human" and "rgb_array" exist now
        ge.TempoRLEnv(render_mode="ansi")
    with pytest.raises(RuntimeError, match="reset"):
        ge.TempoRLEnv().step(np.zeros(3))
    with pytest.raises(ValueError, match="unknown environment"):
        ge.TempoRLEnv("TempoRL-MDP3")


@pytest.mark.parametrize("kw, ended", [({"max_steps_in_episode": 2}, "truncated"),
                                       ({"fwhm_max_ps": 1e-6}, "terminated")])
def test_a_step_after_the_episode_ended_raises_until_reset(kw, ended):
    # it used to go on stepping a terminal state (and past the time limit)
    env = ge.TempoRLEnv("TempoRL-MDP2", **kw)
    env.reset(seed=0)
    while True:
        *_, terminated, truncated, _ = env.step(np.zeros(3, np.float32))
        if terminated or truncated:
            break
    assert (terminated if ended == "terminated" else truncated and not terminated)
    said = "terminated" if ended == "terminated" else r"was truncated \(time limit\)"
    with pytest.raises(gym.error.ResetNeeded, match=f"the episode {said}: call reset"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(RuntimeError):  # still the RuntimeError it was before reset()
        env.step(np.zeros(3, np.float32))
    env.reset()
    env.step(np.zeros(3, np.float32))  # a new episode steps again
