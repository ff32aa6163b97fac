"""The TempoRL MDPs as Gymnasium environments, for Stable-Baselines3 and other
host-side RL libraries.

    import gymnasium as gym
    import temporl_jax.adapters.gymnasium_env                      # registers the ids below
    env = gym.make("TempoRL-MDP2-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    frame = env.render()                                  # (H, W, 3) uint8: the pulse figure

    envs = gym.make_vec("TempoRL-MDP2-v0", num_envs=64)   # TempoRLVectorEnv: one jitted call a step

Registered ids (``ENV_IDS``): ``TempoRL-MDP{1,2}-v0`` (the paper's knobs),
``TempoRL-MDP{1,2}-Measured-v0`` (knobs + the last measured readings) and
``TempoRL-MDP{1,2}-FROG-v0`` (a 64 x 64 SHG-FROG trace), each with
``max_episode_steps`` 50 in its spec. ``gym.make("temporl_jax.adapters.gymnasium_env:TempoRL-MDP2-v0")``
imports this module itself. Keyword arguments go to ``temporl_jax.make``
(``b_integral=1.5``, ``reward_coefficients=(1, 1)``, ``spectrum_path=...``,
``parity=False``, ``laser="LASER.json"`` a calibrated laser file, ...), except
``render_mode`` and ``x_star`` (below).

:class:`TempoRLEnv` is one episode at a time, as Gymnasium's contract has it:
writable numpy float32 observations, Python float rewards, Python bool flags
and an info dict of numpy scalars (``fwhm_ps``, ``x``, ``l1``,
``peak_intensity``, ``termination_cause``, ``is_success``); no auto-reset (a
``step()`` after the episode ended raises ``ResetNeeded``, as Gymnasium's
``OrderEnforcing`` does for a step before ``reset()``). The 50-step time
limit is reported as ``truncated`` by the env itself, and ``gym.make`` adds
Gymnasium's ``TimeLimit`` at the spec's ``max_episode_steps`` (the two agree
at 50). A longer episode through ``gym.make`` needs both:
``gym.make(id, max_steps_in_episode=N, max_episode_steps=N)`` (a shorter one
needs only ``max_steps_in_episode``). Seeding is Gymnasium's:
``reset(seed=...)`` seeds ``np_random``, which draws the JAX key of the
episode (the start state is random; the transitions are deterministic).

``info["is_success"]`` is ``x >= 0.98 x*``, x* the best x over the knob cube
for the env's laser (``temporl_jax.physics.optimum.x_star_lookup``): read from the
x* table shipped with the package (``temporl_jax/data/x_star_table.json``, a
copy of ``results/optimum/summary.json``) where it holds the laser, else
computed once (seconds) at the first step and shared by every env built with
the same arguments; ``x_star=0.87`` gives it instead. A laser drawn per
episode (``b_integral_range=...``) has no single x*: there ``is_success`` is
left out unless ``x_star`` is given.

``render_mode="rgb_array"``: ``render()`` returns the current pulse against
the transform-limited one (the figure of ``python -m temporl_jax pulse
--plot``) as an (H, W, 3) uint8 array; ``"human"`` shows the same frame in a
matplotlib window, redrawn at every ``reset`` and ``step`` (with no display,
matplotlib's non-interactive backend, nothing is shown and a warning says
so once). matplotlib is imported at the first frame only, and never switches
the program's backend.

:class:`TempoRLVectorEnv` steps ``num_envs`` copies in one jitted, vmapped
call. ``autoreset_mode`` (``metadata["autoreset_mode"]``) is ``SAME_STEP`` by
default, what gymnax does: the observation of an ended copy is the new
episode's first one, its last one is ``info["final_obs"][i]`` and its info
``info["final_info"]``, with the ``_final_obs`` / ``_final_info`` masks, as in
Gymnasium's own SyncVectorEnv in that mode. ``autoreset_mode="NextStep"``
(or ``gym.vector.AutoresetMode.NEXT_STEP``) is Gymnasium's default mode,
which its vector wrappers (``NormalizeObservation``, ...) require: a step
returns an ended copy's last observation, and the copy's next step ignores
its action and returns the new episode's first observation with reward 0,
both flags False, and its info keys masked out. ``reset(seed=...)`` takes an
int (one key split over the copies) or a list of ``num_envs`` ints or None
(copy i then starts as ``TempoRLEnv.reset(seed=seeds[i])`` does).
``render_mode="rgb_array"``: ``render()`` is a tuple of one frame per copy.

Both run the JAX physics per call, so they are as fast as a host loop over
JAX can be (a dispatch per step); the on-device agents in
``temporl_jax.agents`` avoid that overhead altogether (``experiments.bench
--sb3`` measures the difference). Call ``temporl_jax.configure_cpu()`` first
in a program of your own for the project's CPU speed settings.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import warnings
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from temporl_jax.envs import episode_laser
from temporl_jax.envs.ids import MDP_IDS, OBSERVATION_SUFFIX, env_id
from temporl_jax.envs.laser import LaserEnvParams
from temporl_jax.envs.registry import make
from temporl_jax.physics import pulse

from temporl_jax.adapters.gymnasium_window import HumanWindow  # render_mode="human"

# The Gymnasium id of every laser env: "-v0" after each gymnax id (the MDP and
# observation tables of temporl_jax, so a new variant is registered here too).
ENV_IDS = {
    f"{env_id(mdp, obs)}-v0": env_id(mdp, obs)
    for mdp in MDP_IDS
    for obs in OBSERVATION_SUFFIX
}
# The params' default episode length, which the spec's TimeLimit repeats.
MAX_EPISODE_STEPS = next(f.default for f in dataclasses.fields(LaserEnvParams) if f.name == "max_steps_in_episode")
SUCCESS_FRACTION = 0.98  # is_success: x >= 0.98 x*
X_STAR_TABLE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data", "x_star_table.json")
RENDER_FPS = 4
_RENDER_FIGSIZE = (6.4, 3.6)  # inches at 100 dpi: 640 x 360 frames
_RENDER_DPI = 100


class ResetNeeded(gym.error.ResetNeeded, RuntimeError):
    """``step()`` before ``reset()``, or after an episode ended: Gymnasium's
    own error for the first (``OrderEnforcing``), also a RuntimeError."""


def _box(space) -> gym.spaces.Box:
    """A gymnax Box as a Gymnasium Box (float32)."""
    shape = tuple(space.shape)
    low = np.broadcast_to(np.asarray(space.low, np.float32), shape)
    high = np.broadcast_to(np.asarray(space.high, np.float32), shape)
    return gym.spaces.Box(low=low, high=high, shape=shape, dtype=np.float32)


def _seed_int(rng: np.random.Generator) -> int:
    return int(rng.integers(0, 2**31 - 1))


def _seed_key(rng: np.random.Generator):
    """A JAX key drawn from a Gymnasium ``np_random`` generator."""
    return jax.random.key(_seed_int(rng))


def _writable(a) -> np.ndarray:
    """A numpy copy: ``np.asarray`` of a jax array is a read-only view (torch
    warns on it, ``obs += 1`` fails)."""
    return np.array(a, np.float32)


def _numpy_info(info: dict) -> dict:
    """jax arrays -> numpy: 0-d arrays become numpy scalars, others writable copies."""
    out = {}
    for k, v in jax.device_get(info).items():
        v = np.asarray(v)
        out[k] = v[()] if v.ndim == 0 else v.copy()
    return out


def _check_x_star(x_star):
    if x_star is None:
        return None
    if isinstance(x_star, bool) or not isinstance(x_star, (int, float, np.number)) \
            or not math.isfinite(float(x_star)) or not 0 < float(x_star) <= 1:
        raise ValueError(f"x_star must be a number in (0, 1] (the best peak-intensity ratio x of the laser), "
                         f"got {x_star!r}")
    return float(x_star)


def _check_seeds(seed, num_envs: int):
    """``reset(seed=...)`` of the vector env: None, an int, or one int/None per copy."""
    if seed is None or (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool)):
        return seed
    if isinstance(seed, (list, tuple, np.ndarray)):
        seeds = list(seed)
        ok = all(s is None or (isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s >= 0)
                 for s in seeds)
        if len(seeds) == num_envs and ok:
            return seeds
    raise ValueError(f"seed must be None, an int (one key split over the copies) or a list of {num_envs} "
                     f"ints >= 0 or None (one per copy), got {seed!r}")


def _autoreset_mode(mode) -> AutoresetMode:
    if isinstance(mode, AutoresetMode):
        choice = mode
    else:
        choice = next((m for m in AutoresetMode if mode in (m.value, m.name)), None)
    if choice not in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
        raise ValueError(f"autoreset_mode must be 'SameStep' or 'NextStep' (gymnasium.vector.AutoresetMode), "
                         f"got {mode!r}")
    return choice


class _Programs:
    """The env, its params and its jitted single and batched programs, shared
    by every adapter built with the same arguments (so that SB3's 6 copies
    compile once, and find x* once)."""

    _cache: dict = {}

    def __init__(self, env_id: str, make_kwargs: dict):
        env, params = make(env_id, **make_kwargs)
        self.env, self.params = env, params
        max_steps = params.max_steps_in_episode

        def reset(key):
            obs, state = env.reset_env(key, params)
            return obs, state

        def step_plain(key, state, action):
            # one transition, no auto-reset; truncation is the time limit of an episode not terminated
            obs, state, reward, terminated, info = env.step_env(key, state, action, params)
            truncated = env.is_truncated(state, params)
            return obs, state, reward, terminated, truncated & ~terminated, info

        def step(key, state, action):
            key, k_step = jax.random.split(key)
            return (key, *step_plain(k_step, state, action))

        def v_reset(key, num_envs):
            return jax.vmap(reset)(jax.random.split(key, num_envs))

        def v_reset_seeds(seeds):
            # copy i from jax.random.key(seeds[i]), as TempoRLEnv.reset draws its key
            return jax.vmap(lambda s: reset(jax.random.key(s)))(seeds)

        def v_step(key, states, actions):
            # gymnax's auto-resetting step, batched: obs of an ended copy is the
            # new episode's, the last one is info["final_observation"]
            key, k_step = jax.random.split(key)
            keys = jax.random.split(k_step, actions.shape[0])
            obs, states, reward, terminated, truncated, info = jax.vmap(
                env.step, in_axes=(0, 0, 0, None)
            )(keys, states, actions, params)
            return key, obs, states, reward, terminated, truncated & ~terminated, info

        def pick(mask, new, old):
            return jax.tree.map(lambda n, o: jnp.where(mask.reshape(mask.shape + (1,) * (n.ndim - 1)), n, o),
                                new, old)

        def v_step_next(key, states, actions, mask):
            # Gymnasium's NEXT_STEP: the copies in ``mask`` ended last step and
            # are reset now (their action ignored, reward 0, flags False); the
            # others take a plain step. The reset runs only in a step where some
            # copy restarts (lax.cond on one scalar: not under vmap, so it skips).
            key, k_step, k_reset = jax.random.split(key, 3)
            keys = jax.random.split(k_step, actions.shape[0])
            obs, new_states, reward, terminated, truncated, info = jax.vmap(step_plain)(keys, states, actions)
            reset_obs, reset_states = jax.lax.cond(
                mask.any(), lambda: jax.vmap(reset)(jax.random.split(k_reset, mask.shape[0])),
                lambda: (obs, new_states))
            obs, new_states = pick(mask, (reset_obs, reset_states), (obs, new_states))
            reward = jnp.where(mask, 0.0, reward)
            return key, obs, new_states, reward, terminated & ~mask, truncated & ~mask, info

        def v_reset_some(key, states, obs, mask):
            key, k_reset = jax.random.split(key)
            new_obs, new_states = jax.vmap(reset)(jax.random.split(k_reset, mask.shape[0]))
            return (key, *pick(mask, (new_obs, new_states), (obs, states)))

        def frame_data(state):
            # what render() draws: the current pulse at the episode's laser
            laser = episode_laser(state, params)
            ctrl = env.control_ps(state.state, params)
            m = pulse.pulse_metrics(params.model, laser, ctrl, with_l1=False)
            return (pulse.temporal_profile(params.model, laser, ctrl), ctrl, m.fwhm_ps, m.x,
                    laser.b_integral)

        self.max_steps = max_steps
        self.reset = jax.jit(reset)
        self.step = jax.jit(step)
        self.v_reset = jax.jit(v_reset, static_argnums=1)
        self.v_reset_seeds = jax.jit(v_reset_seeds)
        self.v_step = jax.jit(v_step)
        self.v_step_next = jax.jit(v_step_next)
        self.v_reset_some = jax.jit(v_reset_some)
        self.frame_data = jax.jit(frame_data)
        self._x_star = None
        self._x_star_found = False

    @property
    def x_star(self) -> float | None:
        """x* of the env's laser, found once (see the module docstring); None
        for a laser drawn per episode."""
        if not self._x_star_found:
            self._x_star = self._find_x_star()
            self._x_star_found = True
        return self._x_star

    def _find_x_star(self):
        from temporl_jax.physics.optimum import x_star_lookup

        params = self.params
        if getattr(params, "laser", None) is None or getattr(params, "model", None) is None:
            return None  # not a laser env (a probe): no optimum to compare with
        if getattr(params, "xi_low", None) is not None or getattr(params, "xi_high", None) is not None:
            return None
        try:
            with open(X_STAR_TABLE, encoding="utf-8") as f:
                table = json.load(f)
        except (OSError, ValueError):  # a damaged install: computing still gives the answer
            table = None
        found = x_star_lookup(params.model, params.laser, bounds_low_ps=params.bounds_low_ps,
                              bounds_high_ps=params.bounds_high_ps, table=table)
        return float(found.x_star)

    def frame(self, state, title: str) -> np.ndarray:
        """The pulse figure of ``state`` as an (H, W, 3) uint8 array."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        from temporl_jax.physics.figures import pulse_figure

        profile, ctrl, fwhm, x, b = jax.device_get(self.frame_data(state))
        model = self.params.model
        out = {"tl_fwhm_ps": float(model.tl_fwhm_ps),
               "results": [{"control": [float(v) for v in ctrl], "fwhm_ps": float(fwhm),
                            "peak_intensity_ratio": float(x)}]}
        fig = pulse_figure(np.asarray(model.time_ps), np.asarray(model.target), [np.asarray(profile)], out,
                           float(b), title=title, figsize=_RENDER_FIGSIZE, dpi=_RENDER_DPI, legend_outside=False,
                           fontsize=7)
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        return np.array(canvas.buffer_rgba())[..., :3]  # a copy: the canvas goes with the figure

    @classmethod
    def get(cls, env_id: str, make_kwargs: dict) -> "_Programs":
        try:
            cache_key = (env_id, tuple(sorted(make_kwargs.items())))
            if isinstance(make_kwargs.get("laser"), (str, os.PathLike)):
                # a laser file is its bytes, not its name: one rewritten in place is another laser
                from temporl_jax.laser.laser_file import laser_digest

                cache_key += (laser_digest(make_kwargs["laser"]),)
            hash(cache_key)
        except TypeError:  # e.g. a Spectrum object or a list: no sharing
            return cls(env_id, make_kwargs)
        if cache_key not in cls._cache:
            cls._cache[cache_key] = cls(env_id, make_kwargs)
        return cls._cache[cache_key]


def _success(x, x_star):
    return np.asarray(x) >= SUCCESS_FRACTION * x_star


class TempoRLEnv(gym.Env):
    """One TempoRL MDP as a ``gymnasium.Env`` (see the module docstring).

    ``env_id`` is a gymnax id (``"TempoRL-MDP2"``, ``"TempoRL-MDP1-FROG"``,
    ...; the Gymnasium ids carry ``-v0``), ``render_mode`` None, "rgb_array"
    or "human", ``x_star`` the laser's best x for ``is_success`` (default:
    looked up); other keyword arguments go to ``temporl_jax.make``.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": RENDER_FPS}

    def __init__(self, env_id: str = "TempoRL-MDP2", render_mode: str | None = None, x_star: float | None = None,
                 **make_kwargs):
        env_id = ENV_IDS.get(env_id, env_id)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        self.env_id = env_id
        self._x_star = _check_x_star(x_star)
        self._programs = _Programs.get(env_id, make_kwargs)
        gymnax_env, params = self._programs.env, self._programs.params
        self.observation_space = _box(gymnax_env.observation_space(params))
        self.action_space = _box(gymnax_env.action_space(params))
        self.render_mode = render_mode
        self._window = HumanWindow(RENDER_FPS, _RENDER_DPI) if render_mode == "human" else None
        self._key = None
        self._state = None
        self._ended = None

    @property
    def gymnax_env(self):
        """The underlying gymnax env and its params: ``(env, env_params)``."""
        return self._programs.env, self._programs.params

    @property
    def x_star(self) -> float | None:
        """The x* that ``is_success`` compares with (None: a laser drawn per episode)."""
        return self._x_star if self._x_star is not None else self._programs.x_star

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        obs, self._state = self._programs.reset(_seed_key(self.np_random))
        self._key = _seed_key(self.np_random)
        self._ended = None
        if self.render_mode == "human":
            self.render()
        return _writable(obs), {}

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
        info = _numpy_info(info)
        x_star = self.x_star
        if x_star is not None:
            info["is_success"] = np.bool_(_success(info["x"], x_star))
        if self.render_mode == "human":
            self.render()
        return _writable(obs), float(reward), terminated, truncated, info

    def render(self):
        """The current pulse as an (H, W, 3) uint8 frame ("rgb_array"), or
        shown in a window ("human", returns None); None without a render mode."""
        if self.render_mode is None:
            gym.logger.warn("render() without a render mode: make the env with render_mode='rgb_array' or 'human'")
            return None
        if self._state is None:
            raise ResetNeeded("call reset() before render()")
        t = int(self._state.time)
        frame = self._programs.frame(self._state, f"{self.env_id}, step {t}")
        if self.render_mode == "rgb_array":
            return frame
        self._window.show(frame)
        return None

    def close(self):
        if self._window is not None:
            self._window.close()
        super().close()


class TempoRLVectorEnv(VectorEnv):
    """``num_envs`` copies of a TempoRL MDP stepped in one jitted, vmapped
    call, auto-resetting in the same step by default or, with
    ``autoreset_mode="NextStep"``, in the next one (see the module docstring).
    ``max_episode_steps`` (what ``gym.make_vec`` passes from the spec) sets
    ``max_steps_in_episode`` where that is not given itself."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS, "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, env_id: str = "TempoRL-MDP2", render_mode: str | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.SAME_STEP, x_star: float | None = None,
                 max_episode_steps: int | None = None, **make_kwargs):
        env_id = ENV_IDS.get(env_id, env_id)
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array' (a frame per copy), got {render_mode!r}")
        if max_episode_steps is not None and "max_steps_in_episode" not in make_kwargs:
            make_kwargs["max_steps_in_episode"] = max_episode_steps
        self.metadata = {**type(self).metadata, "autoreset_mode": _autoreset_mode(autoreset_mode)}
        self.env_id = env_id
        self.num_envs = int(num_envs)
        self._x_star = _check_x_star(x_star)
        self._programs = _Programs.get(env_id, make_kwargs)
        gymnax_env, params = self._programs.env, self._programs.params
        self.single_observation_space = _box(gymnax_env.observation_space(params))
        self.single_action_space = _box(gymnax_env.action_space(params))
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.render_mode = render_mode
        self._key = None
        self._states = None
        self._obs = None
        self._restart = np.zeros(self.num_envs, bool)  # NEXT_STEP: copies that reset at the next step

    @property
    def x_star(self) -> float | None:
        return self._x_star if self._x_star is not None else self._programs.x_star

    def reset(self, *, seed: int | list | None = None, options: dict[str, Any] | None = None):
        """Reset every copy (``seed``: an int, one key split over the copies;
        or a list of ``num_envs`` ints or None, copy i seeded as
        ``TempoRLEnv.reset(seed=seed[i])``); ``options={"reset_mask": mask}``
        resets only the copies where ``mask`` is True."""
        seed = _check_seeds(seed, self.num_envs)
        mask = (options or {}).get("reset_mask")
        if isinstance(seed, list):
            # each copy's start key as the single env draws it from np_random(seed[i])
            rngs = [gym.utils.seeding.np_random(s)[0] if s is not None else None for s in seed]
            if self._key is None:
                self._np_random, self._np_random_seed = gym.utils.seeding.np_random(None)
            ints = [_seed_int(r if r is not None else self._np_random) for r in rngs]
            self._obs, self._states = self._programs.v_reset_seeds(jnp.asarray(ints, jnp.int32))
            # the step stream from all the seeds (None: fresh entropy)
            entropy = [s if s is not None else _seed_int(np.random.default_rng()) for s in seed]
            self._np_random = np.random.default_rng(entropy)
            self._key = _seed_key(self._np_random)
            self._restart[:] = False
            return _writable(self._obs), {}
        if seed is not None or self._key is None:
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(seed)
        if mask is not None and self._states is not None:
            mask = np.asarray(mask, bool).reshape(self.num_envs)
            self._key, self._obs, self._states = self._programs.v_reset_some(
                _seed_key(self._np_random), self._states, self._obs, mask
            )
            self._restart &= ~mask
        else:
            self._obs, self._states = self._programs.v_reset(_seed_key(self._np_random), self.num_envs)
            self._key = _seed_key(self._np_random)
            self._restart[:] = False
        return _writable(self._obs), {}

    def step(self, actions):
        if self._states is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions, np.float32).reshape(self.action_space.shape)
        next_step = self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        if next_step:
            restart = self._restart.copy()
            self._key, self._obs, self._states, reward, terminated, truncated, info = self._programs.v_step_next(
                self._key, self._states, actions, jnp.asarray(restart)
            )
        else:
            self._key, self._obs, self._states, reward, terminated, truncated, info = self._programs.v_step(
                self._key, self._states, actions
            )
        obs, reward, terminated, truncated, info = jax.device_get(
            (self._obs, reward, terminated, truncated, info)
        )
        terminated, truncated = np.array(terminated, bool), np.array(truncated, bool)
        ended = np.logical_or(terminated, truncated)
        final_obs = info.pop("final_observation", None)
        info.pop("terminated", None), info.pop("truncated", None)  # the flags are returned already
        info = {k: np.array(v) for k, v in info.items()}
        x_star = self.x_star
        if x_star is not None:
            info["is_success"] = _success(info["x"], x_star)
        infos = {}
        if next_step:
            # a restarted copy's info is its reset's ({}): masked out
            self._restart = ended.copy()
            for k, v in info.items():
                infos[k] = v
                infos[f"_{k}"] = ~restart
        else:
            for k, v in info.items():  # the step's info of copies that go on; the others' is final_info
                infos[k] = v
                infos[f"_{k}"] = ~ended
            if ended.any():
                infos["final_obs"] = np.full(self.num_envs, None, dtype=object)
                for i in np.flatnonzero(ended):
                    infos["final_obs"][i] = _writable(final_obs[i])
                infos["_final_obs"] = ended.copy()
                infos["final_info"] = {}
                for k, v in info.items():
                    infos["final_info"][k] = v.copy()
                    infos["final_info"][f"_{k}"] = ended.copy()
                infos["_final_info"] = ended.copy()
        return (_writable(obs), np.array(reward, np.float64), terminated, truncated, infos)


    def render(self):
        """One (H, W, 3) uint8 frame per copy (``render_mode="rgb_array"``; a
        figure each, ~0.1-0.3 s: for looking, not for every step of 64
        copies); None without a render mode."""
        if self.render_mode is None:
            gym.logger.warn("render() without a render mode: make the vector env with render_mode='rgb_array'")
            return None
        if self._states is None:
            raise ResetNeeded("call reset() before render()")
        states = jax.device_get(self._states)
        frames = []
        for i in range(self.num_envs):
            state = jax.tree.map(lambda x: x[i], states)
            frames.append(self._programs.frame(state, f"{self.env_id} copy {i}, step {int(state.time)}"))
        return tuple(frames)


def register_envs() -> None:
    """Register every id of ``ENV_IDS`` with Gymnasium (single and vector
    entry points, ``max_episode_steps`` the params' default episode length);
    done on import, repeat calls are no-ops."""
    for gym_id, env_id in ENV_IDS.items():
        if gym_id in gym.registry:
            continue
        gym.register(
            id=gym_id,
            entry_point=f"{__name__}:TempoRLEnv",
            vector_entry_point=f"{__name__}:TempoRLVectorEnv",
            kwargs={"env_id": env_id},
            max_episode_steps=MAX_EPISODE_STEPS,
            nondeterministic=False,
        )


register_envs()
