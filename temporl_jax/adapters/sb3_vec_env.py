"""A Gymnasium vector env as a Stable-Baselines3 ``VecEnv``.

    import gymnasium as gym
    import temporl_jax.adapters.gymnasium_env                       # registers the ids
    from stable_baselines3 import PPO
    from temporl_jax.adapters.sb3_vec_env import SB3VecEnv

    venv = SB3VecEnv(gym.make_vec("TempoRL-MDP2-v0", num_envs=8))
    PPO("MlpPolicy", venv).learn(10_000)

SB3 steps its own ``VecEnv`` interface (``DummyVecEnv`` of single envs, by
default one Python call per copy per step), not Gymnasium's ``VectorEnv``;
this adapter lets it step :class:`temporl_jax.adapters.gymnasium_env.TempoRLVectorEnv`,
one jitted call for all copies. Both auto-reset in the step that ends an
episode, so the vector env must be in Gymnasium's ``SAME_STEP`` mode (the
default of ours). Per copy the infos are SB3's: the step's info entries, and
for a copy that ended the ended step's ones (``x``, ``is_success``, ...) with
``terminal_observation`` and ``TimeLimit.truncated``. Seeds set by SB3's
``seed(s)`` (``s + i`` for copy i) reach the next ``reset`` as a seed list.
Requires stable-baselines3 (the ``sb3`` extra).
"""

from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv

__all__ = ["SB3VecEnv"]

_VECTOR_KEYS = ("final_obs", "final_info")


class SB3VecEnv(VecEnv):
    """``venv``, a Gymnasium ``VectorEnv`` in ``SAME_STEP`` autoreset mode,
    behind SB3's ``VecEnv`` interface."""

    def __init__(self, venv):
        mode = venv.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(f"SB3VecEnv needs a vector env that resets in the same step (autoreset_mode "
                             f"SameStep, the default of TempoRLVectorEnv), got {mode}")
        self.venv = venv  # before VecEnv.__init__, which reads render_mode through get_attr
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions = None

    def reset(self):
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = self._options[0] if self._options and self._options[0] else None
        obs, info = self.venv.reset(seed=seeds, options=options)
        self.reset_infos = _per_copy(info, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions):
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        infos = _per_copy(info, self.num_envs)
        ended = np.logical_or(terminated, truncated)
        for i in np.flatnonzero(ended):
            final = _per_copy(info.get("final_info", {}), self.num_envs)[i]
            infos[i] = {**final, "terminal_observation": info["final_obs"][i],
                        "TimeLimit.truncated": bool(truncated[i] and not terminated[i])}
        return obs, np.asarray(reward, np.float32), ended, infos

    def close(self):
        self.venv.close()

    def get_images(self):
        frames = self.venv.render() if self.render_mode == "rgb_array" else None
        return list(frames) if frames is not None else [None] * self.num_envs

    # the copies share one env object: attributes and methods are the vector env's
    def get_attr(self, attr_name, indices=None):
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name, value, indices=None):
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._get_indices(indices)]


def _per_copy(info: dict, num_envs: int) -> list[dict]:
    """Gymnasium's vector info (arrays with ``_key`` masks) as a dict per copy."""
    out = [{} for _ in range(num_envs)]
    for key, value in info.items():
        if key.startswith("_") or key in _VECTOR_KEYS:
            continue
        mask = info.get(f"_{key}", np.ones(num_envs, bool))
        for i in np.flatnonzero(mask):
            out[i][key] = value[i]
    return out
