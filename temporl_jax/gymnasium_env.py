"""The TempoRL MDPs as Gymnasium environments, for Stable-Baselines3 and other
host-side RL libraries.

    import gymnasium as gym
    import temporl_jax.gymnasium_env                      # registers the ids below
    env = gym.make("TempoRL-MDP2-v0")                     # or "TempoRL-MDP1-v0"
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

    envs = gym.make_vec("TempoRL-MDP2-v0", num_envs=64)   # TempoRLVectorEnv: one jitted call a step

``gym.make("temporl_jax.gymnasium_env:TempoRL-MDP2-v0")`` imports this module
itself. Keyword arguments go to ``temporl_jax.make`` (``b_integral=1.5``,
``reward_coefficients=(1, 1)``, ``spectrum_path=...``, ``parity=False``, ...).

:class:`TempoRLEnv` is one episode at a time, as Gymnasium's contract has it:
numpy float32 observations, Python float rewards, Python bool flags and an
info dict of numpy scalars (``fwhm_ps``, ``x``, ``l1``, ``peak_intensity``,
``termination_cause``); no auto-reset (a ``step()`` after the episode ended
raises ``ResetNeeded``, as Gymnasium's ``OrderEnforcing`` does for a step
before ``reset()``); the 50-step time limit is reported as
``truncated`` by the env itself (so it is registered without a TimeLimit
wrapper and ``max_steps_in_episode=...`` works). Seeding is Gymnasium's:
``reset(seed=...)`` seeds ``np_random``, which draws the JAX key of the
episode (the start state is random; the transitions are deterministic).

:class:`TempoRLVectorEnv` steps ``num_envs`` copies in one jitted, vmapped
call and auto-resets in the same step (``metadata["autoreset_mode"]`` is
``SAME_STEP``, what gymnax does): the observation of an ended copy is the new
episode's first one, its last one is ``info["final_obs"][i]`` and its info
``info["final_info"]``, with the ``_final_obs`` / ``_final_info`` masks, as in
Gymnasium's own SyncVectorEnv in that mode.

Both run the JAX physics per call, so they are as fast as a host loop over
JAX can be (a dispatch per step); the on-device agents in
``temporl_jax.agents`` avoid that overhead altogether (``experiments.bench
--sb3`` measures the difference). Call ``temporl_jax.configure_cpu()`` first
in a program of your own for the project's CPU speed settings.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

import temporl_jax

ENV_IDS = {"TempoRL-MDP1-v0": "TempoRL-MDP1", "TempoRL-MDP2-v0": "TempoRL-MDP2"}


class ResetNeeded(gym.error.ResetNeeded, RuntimeError):
    """``step()`` before ``reset()``, or after an episode ended: Gymnasium's
    own error for the first (``OrderEnforcing``), also a RuntimeError."""


def _box(space) -> gym.spaces.Box:
    """A gymnax Box as a Gymnasium Box (float32)."""
    shape = tuple(space.shape)
    low = np.broadcast_to(np.asarray(space.low, np.float32), shape)
    high = np.broadcast_to(np.asarray(space.high, np.float32), shape)
    return gym.spaces.Box(low=low, high=high, shape=shape, dtype=np.float32)


def _seed_key(rng: np.random.Generator):
    """A JAX key drawn from a Gymnasium ``np_random`` generator."""
    return jax.random.key(int(rng.integers(0, 2**31 - 1)))


def _numpy_info(info: dict) -> dict:
    """jax arrays -> numpy: 0-d arrays become numpy scalars."""
    out = {}
    for k, v in jax.device_get(info).items():
        v = np.asarray(v)
        out[k] = v[()] if v.ndim == 0 else v
    return out


class _Programs:
    """The env, its params and its jitted single and batched programs, shared
    by every adapter built with the same arguments (so that SB3's 6 copies
    compile once)."""

    _cache: dict = {}

    def __init__(self, env_id: str, make_kwargs: dict):
        env, params = temporl_jax.make(env_id, **make_kwargs)
        self.env, self.params = env, params
        max_steps = params.max_steps_in_episode

        def reset(key):
            obs, state = env.reset_env(key, params)
            return obs, state

        def step(key, state, action):
            key, k_step = jax.random.split(key)
            obs, state, reward, terminated, info = env.step_env(k_step, state, action, params)
            truncated = env.is_truncated(state, params)
            return key, obs, state, reward, terminated, truncated & ~terminated, info

        def v_reset(key, num_envs):
            return jax.vmap(reset)(jax.random.split(key, num_envs))

        def v_step(key, states, actions):
            # gymnax's auto-resetting step, batched: obs of an ended copy is the
            # new episode's, the last one is info["final_observation"]
            key, k_step = jax.random.split(key)
            keys = jax.random.split(k_step, actions.shape[0])
            obs, states, reward, terminated, truncated, info = jax.vmap(
                env.step, in_axes=(0, 0, 0, None)
            )(keys, states, actions, params)
            return key, obs, states, reward, terminated, truncated & ~terminated, info

        def v_reset_some(key, states, obs, mask):
            key, k_reset = jax.random.split(key)
            new_obs, new_states = jax.vmap(reset)(jax.random.split(k_reset, mask.shape[0]))
            pick = lambda new, old: jnp.where(mask.reshape(mask.shape + (1,) * (new.ndim - 1)), new, old)
            return key, jax.tree.map(pick, new_obs, obs), jax.tree.map(pick, new_states, states)

        self.max_steps = max_steps
        self.reset = jax.jit(reset)
        self.step = jax.jit(step)
        self.v_reset = jax.jit(v_reset, static_argnums=1)
        self.v_step = jax.jit(v_step)
        self.v_reset_some = jax.jit(v_reset_some)

    @classmethod
    def get(cls, env_id: str, make_kwargs: dict) -> "_Programs":
        try:
            cache_key = (env_id, tuple(sorted(make_kwargs.items())))
            hash(cache_key)
        except TypeError:  # e.g. a Spectrum object or a list: no sharing
            return cls(env_id, make_kwargs)
        if cache_key not in cls._cache:
            cls._cache[cache_key] = cls(env_id, make_kwargs)
        return cls._cache[cache_key]


class TempoRLEnv(gym.Env):
    """One TempoRL MDP as a ``gymnasium.Env`` (see the module docstring).

    ``env_id`` is ``"TempoRL-MDP1"`` or ``"TempoRL-MDP2"`` (the gymnax ids;
    the Gymnasium ids carry ``-v0``); other keyword arguments go to
    ``temporl_jax.make``.
    """

    metadata = {"render_modes": []}

    def __init__(self, env_id: str = "TempoRL-MDP2", render_mode: str | None = None, **make_kwargs):
        env_id = ENV_IDS.get(env_id, env_id)
        if render_mode is not None:
            # TypeError, as for an unknown keyword: SB3's make_vec_env asks for
            # "rgb_array" and retries without render_mode on a TypeError
            raise TypeError(f"TempoRLEnv has no render modes, got render_mode={render_mode!r}")
        self.env_id = env_id
        self._programs = _Programs.get(env_id, make_kwargs)
        gymnax_env, params = self._programs.env, self._programs.params
        self.observation_space = _box(gymnax_env.observation_space(params))
        self.action_space = _box(gymnax_env.action_space(params))
        self.render_mode = None
        self._key = None
        self._state = None
        self._ended = None

    @property
    def gymnax_env(self):
        """The underlying gymnax env and its params: ``(env, env_params)``."""
        return self._programs.env, self._programs.params

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        obs, self._state = self._programs.reset(_seed_key(self.np_random))
        self._key = _seed_key(self.np_random)
        self._ended = None
        return np.asarray(obs, np.float32), {}

    def step(self, action):
        # An error, not a warning: past its end an episode has no transitions
        # (a terminal state's reward and the step counter past the time limit
        # would be made up), and Gymnasium's vector envs and SB3 reset first.
        if self._state is None:
            raise ResetNeeded("call reset() before step()")
        if self._ended is not None:
            raise ResetNeeded(f"the episode {self._ended}: call reset() before step()")
        action = np.asarray(action, np.float32).reshape(self.action_space.shape)
        self._key, obs, self._state, reward, terminated, truncated, info = self._programs.step(
            self._key, self._state, action
        )
        obs, reward, terminated, truncated, info = jax.device_get((obs, reward, terminated, truncated, info))
        terminated, truncated = bool(terminated), bool(truncated)
        if terminated or truncated:
            self._ended = "terminated" if terminated else "was truncated (time limit)"
        return np.asarray(obs, np.float32), float(reward), terminated, truncated, _numpy_info(info)


class TempoRLVectorEnv(VectorEnv):
    """``num_envs`` copies of a TempoRL MDP stepped in one jitted, vmapped
    call, auto-resetting in the same step (see the module docstring)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, env_id: str = "TempoRL-MDP2", render_mode: str | None = None,
                 **make_kwargs):
        env_id = ENV_IDS.get(env_id, env_id)
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise TypeError(f"TempoRLVectorEnv has no render modes, got render_mode={render_mode!r}")
        self.env_id = env_id
        self.num_envs = int(num_envs)
        self._programs = _Programs.get(env_id, make_kwargs)
        gymnax_env, params = self._programs.env, self._programs.params
        self.single_observation_space = _box(gymnax_env.observation_space(params))
        self.single_action_space = _box(gymnax_env.action_space(params))
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._key = None
        self._states = None
        self._obs = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset every copy (``seed``: an int; a list of ints is not taken,
        the copies' keys are split from one); ``options={"reset_mask": mask}``
        resets only the copies where ``mask`` is True."""
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise ValueError(f"seed must be an int or None (one key is split over the copies), got {seed!r}")
        if seed is not None or self._key is None:
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(seed)
        mask = (options or {}).get("reset_mask")
        if mask is not None and self._states is not None:
            mask = np.asarray(mask, bool).reshape(self.num_envs)
            self._key, self._obs, self._states = self._programs.v_reset_some(
                _seed_key(self._np_random), self._states, self._obs, mask
            )
        else:
            self._obs, self._states = self._programs.v_reset(_seed_key(self._np_random), self.num_envs)
            self._key = _seed_key(self._np_random)
        return np.asarray(self._obs, np.float32), {}

    def step(self, actions):
        if self._states is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions, np.float32).reshape(self.action_space.shape)
        self._key, self._obs, self._states, reward, terminated, truncated, info = self._programs.v_step(
            self._key, self._states, actions
        )
        obs, reward, terminated, truncated, info = jax.device_get(
            (self._obs, reward, terminated, truncated, info)
        )
        final_obs = info.pop("final_observation")
        info.pop("terminated", None), info.pop("truncated", None)  # the flags are returned already
        ended = np.logical_or(terminated, truncated)
        infos = {}
        for k, v in info.items():  # the step's info of copies that go on; the others' is final_info
            infos[k] = np.asarray(v)
            infos[f"_{k}"] = ~ended
        if ended.any():
            infos["final_obs"] = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                infos["final_obs"][i] = np.asarray(final_obs[i], np.float32)
            infos["_final_obs"] = ended.copy()
            infos["final_info"] = {}
            for k, v in info.items():
                infos["final_info"][k] = np.asarray(v)
                infos["final_info"][f"_{k}"] = ended.copy()
            infos["_final_info"] = ended.copy()
        return (np.asarray(obs, np.float32), np.asarray(reward, np.float64), np.asarray(terminated, bool),
                np.asarray(truncated, bool), infos)


def register_envs() -> None:
    """Register ``TempoRL-MDP1-v0`` and ``TempoRL-MDP2-v0`` with Gymnasium
    (single and vector entry points); done on import, repeat calls are no-ops."""
    for gym_id, env_id in ENV_IDS.items():
        if gym_id in gym.registry:
            continue
        gym.register(
            id=gym_id,
            entry_point=f"{__name__}:TempoRLEnv",
            vector_entry_point=f"{__name__}:TempoRLVectorEnv",
            kwargs={"env_id": env_id},
            nondeterministic=False,
        )


register_envs()
