"""temporl_jax.adapters.sb3_vec_env: the Gymnasium vector env behind SB3's VecEnv interface."""

import gymnasium as gym
import numpy as np
import pytest

from temporl_jax.adapters import gymnasium_env as ge

SKIP = ("stable-baselines3 not installed: install a CPU torch first (`pip install torch --index-url "
        "https://download.pytorch.org/whl/cpu`), then `pip install -e .[sb3]`")
pytest.importorskip("stable_baselines3", reason=SKIP)

from temporl_jax.adapters.sb3_vec_env import SB3VecEnv  # noqa: E402


def _venv(num_envs=3, **kw):
    return SB3VecEnv(gym.make_vec("TempoRL-MDP2-v0", num_envs=num_envs, **kw))


def test_steps_and_ends_episodes_as_sb3_expects():
    venv = _venv(max_steps_in_episode=2)
    assert venv.num_envs == 3 and venv.observation_space.shape == (3,) and venv.action_space.shape == (3,)
    venv.seed(7)
    obs = venv.reset()
    assert obs.shape == (3, 3) and obs.dtype == np.float32
    # copy i seeded 7 + i starts as the single env reset with that seed
    for i in range(3):
        single, _ = ge.TempoRLEnv("TempoRL-MDP2", max_steps_in_episode=2).reset(seed=7 + i)
        np.testing.assert_array_equal(obs[i], single)
    a = np.zeros((3, 3), np.float32)
    obs1, reward, done, infos = venv.step(a)
    assert reward.dtype == np.float32 and reward.shape == (3,) and done.dtype == bool and not done.any()
    assert all("x" in i and "terminal_observation" not in i for i in infos)
    obs2, reward, done, infos = venv.step(a)
    assert done.all()  # the 2-step limit (or a failure) ends every copy
    for i, info in enumerate(infos):
        assert info["terminal_observation"].shape == (3,)
        assert not np.array_equal(info["terminal_observation"], obs2[i])  # obs2 starts the next episode
        assert isinstance(info["TimeLimit.truncated"], bool) and np.isfinite(info["x"]) and "is_success" in info
    venv.close()


def test_refuses_a_next_step_vector_env():
    with pytest.raises(ValueError, match="resets in the same step"):
        _venv(autoreset_mode="NextStep")


def test_renders_a_tiled_frame():
    venv = _venv(num_envs=2, render_mode="rgb_array")
    venv.reset()
    frame = venv.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert venv.get_attr("render_mode") == ["rgb_array", "rgb_array"]


def test_sb3_ppo_learns_a_rollout_on_it():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    venv = VecMonitor(_venv(num_envs=2))
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(128)
    assert model.num_timesteps == 128
    assert len(model.ep_info_buffer) >= 2  # episodes of <= 50 steps ended and VecMonitor saw them
    assert all(np.isfinite(e["r"]) and 1 <= e["l"] <= 50 for e in model.ep_info_buffer)
