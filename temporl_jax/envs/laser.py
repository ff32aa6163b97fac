"""The two TempoRL MDPs as gymnax 1.0 environments (PHYSICS.md 7-10).

State: the stretcher control psi = (GDD, TOD, FOD) min-max scaled to [0, 1]^3
(float32, also the observation). Action: a in [-1, 1]^3, at most 10% of each
knob's range per step (the machine-safety limit). Episodes end by a failure
condition (termination) or the 50-step time limit (truncation; gymnax
reports the two apart, and ``info["final_observation"]`` holds the true next
observation when the step auto-resets).

- MDP-1 (shape matching): r = c1 - c2 L1 / 500, terminated when L1 >= 500.
- MDP-2 (physics-informed): r = (0.2 c1)^2 + c2 min(0.1/(1-x) - 0.1, 7)
  - 0.1 FWHM_ps, minus 20 when it terminates (FWHM >= 20 ps).

An action with a NaN or infinite entry never reaches the stretcher: the
knobs stay where they are and the step terminates with termination_cause
INVALID_ACTION and the failure reward (MDP-2: the held state's reward minus
the termination penalty; MDP-1: at most c1 - c2, the reward at the L1
limit). An action whose shape is not (3,) raises ValueError when traced.

Laser drift (issue 13.1). The laser parameters xi = (B rad, compressor GDD
ps^2, TOD ps^3, FOD ps^4) of an episode are drawn by ``reset_env`` and kept
in ``LaserEnvState.xi`` for the whole episode. ``LaserEnvParams.xi_low`` /
``xi_high`` ((4,) arrays, data: batchable and changeable without
recompiling) make xi uniform over [low, high] per coordinate (fixed where
low == high); ``make_params(b_integral_range=(1, 3.5),
compressor_gdd_range_ps2=(-287, -247))`` sets them. Without ranges (None,
the default) xi is ``params.laser`` and the env is exactly the nominal one
of before (same s0 for the same key, the step computes with
``params.laser`` itself, bit for bit also where XLA folds it as a
constant); with ranges the step computes with ``state.xi``. The xi draw
uses ``fold_in(key, 1)`` of the reset key, so s0 is unchanged.
``privileged_xi`` scales xi to [0, 1] over its range for an asymmetric
critic (simulation-only information).

Observations (constructor ``observation=``; registered ids in brackets):
- "knobs" (default, the paper's): the normalised knobs, (3,).
- "measured" ("TempoRL-MDP*-Measured"): the knobs and the last ``history``
  (default 4) measurements, oldest first, each (log(FWHM / FWHM_TL), x)
  with x = PI / PI_TL (clipped to [-2, 8] and [0, 2]), as a laser's
  diagnostics report them: (3 + 2 history,) float32.
- "frog" ("TempoRL-MDP*-FROG"): the SHG-FROG trace of the compressed pulse
  from its complex field (``temporl_jax.physics.frog``), (64, 64) float32, max 1,
  rows frequency, columns delay.
By default the first observation of an episode holds no measurement yet:
"measured" fills its history with the sentinel pair (0, 0) (x = 0 never
occurs), "frog" gives an all-zero trace (a real one has max 1).
``measure_at_reset=True`` measures s0 instead. gymnax's auto-reset builds
a reset state on every step; the step takes the new episode's measurement
only where an episode ended (``envs.rows.cond_rows``: under vmap, on those
rows alone), so it costs a few percent per step, not a second pulse
evaluation, and every row's reading is the one a fresh reset gives.
"""

from __future__ import annotations

import copy
import functools

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces

from temporl_jax.physics import constants as K
from temporl_jax.physics import frog as F
from temporl_jax.physics.pulse import LaserParams, PulseModel, build_pulse_model, denormalise, pulse_metrics
from temporl_jax.physics.spectra import Spectrum, default_spectrum
from temporl_jax.envs.ids import OBSERVATION_SUFFIX
from temporl_jax.envs.laser_params import XI_NAMES, LaserEnvParams, _float, _is_number, _vec3, laser_vector, xi_bounds
from temporl_jax.envs.params import make_params
from temporl_jax.envs.rows import cond_rows
from temporl_jax.laser.sensors import FROG_BACKGROUND_COUNTS, FROG_PEAK_COUNTS, frog_noise, relative_errors

# termination_cause codes in ``info``
NOT_TERMINATED, L1_LIMIT, FWHM_LIMIT, INVALID_ACTION = 0, 1, 2, 3


OBSERVATIONS = tuple(OBSERVATION_SUFFIX)  # ("knobs", "measured", "frog")
MEASURED_LOG_FWHM = (-2.0, 8.0)  # clip of log(FWHM / FWHM_TL)
MEASURED_X = (0.0, 2.0)  # clip of x = PI / PI_TL
XI_KEY_TAG = 1  # xi is drawn from fold_in(reset key, XI_KEY_TAG): the s0 draw stays as it was


@struct.dataclass
class LaserEnvState(environment.EnvState):
    """``xi``, ``history`` and ``trace`` are set by ``reset_env``. The step
    computes with ``xi`` when the params set xi ranges; without ranges (the
    nominal env) it computes with ``params.laser``, which ``xi`` then equals
    (editing ``xi`` by hand has no effect there: choose a laser through the
    params, e.g. ranges with low == high). A state built by hand without
    ``xi`` runs at ``params.laser`` (and ``step_env`` keeps it without);
    ``env.step`` completes such a state first."""

    state: jax.Array  # (3,) float32 in [0, 1]: normalised (GDD, TOD, FOD)
    time: jax.Array  # () int32
    xi: jax.Array | None = None  # (4,) the episode's (B, compressor GDD, TOD, FOD), float32 (float64 with x64)
    history: jax.Array | None = None  # "measured": (history, 2) float32, oldest first
    trace: jax.Array | None = None  # "frog": (64, 64) float32, the last FROG trace


def ood_params(params: LaserEnvParams, factor: float = 50.0) -> LaserEnvParams:
    """The paper's out-of-distribution test: Sigma_test = 50 Sigma."""
    import numpy as np

    if not _is_number(factor) or not np.isfinite(factor) or factor <= 0:
        raise ValueError(f"ood_params: factor must be a finite number > 0 (variance scale), got {factor!r}")
    variance = params.init_variance * factor
    if not np.all(np.asarray(variance, np.float64) <= K.FLOAT32_MAX):
        raise ValueError(f"ood_params: factor {factor!r} makes the start variance {variance!r}, over float32's "
                         f"largest number {K.FLOAT32_MAX:.4g} (the env computes in float32)")
    return params.replace(init_variance=variance)


def sample_xi(key, params: LaserEnvParams):
    """The episode's xi drawn from the reset key (``fold_in(key, XI_KEY_TAG)``):
    uniform over [xi_low, xi_high], exactly ``low`` where low == high;
    ``params.laser`` when no range is set (no draw)."""
    if params.xi_low is None and params.xi_high is None:
        return laser_vector(params.laser)
    low, high = xi_bounds(params)
    u = jax.random.uniform(jax.random.fold_in(key, XI_KEY_TAG), low.shape, low.dtype)
    return jnp.clip(low + u * (high - low), low, high)


def episode_laser(state: LaserEnvState, params: LaserEnvParams) -> LaserParams:
    """The LaserParams a step computes with: ``params.laser`` itself when the
    params set no range (the nominal env, unchanged) or the state has no xi;
    else the episode's ``state.xi``."""
    return _laser_at(state.xi, params)


def _laser_at(xi, params: LaserEnvParams) -> LaserParams:
    if xi is None or (params.xi_low is None and params.xi_high is None):
        return params.laser
    return LaserParams(b_integral=xi[..., 0], compressor_gdd_ps2=xi[..., 1], compressor_tod_ps3=xi[..., 2],
                       compressor_fod_ps4=xi[..., 3])


def privileged_xi(state: LaserEnvState, params: LaserEnvParams):
    """The episode's xi scaled to [0, 1] over its range, (4,) float32:
    (xi - low) / (high - low), 0.5 on a fixed coordinate (and everywhere in
    the nominal env). Simulation-only information, e.g. for an asymmetric
    critic; a state without xi counts as ``params.laser`` (clipped)."""
    low, high = xi_bounds(params)
    xi = laser_vector(params.laser) if state.xi is None else jnp.asarray(state.xi, low.dtype)
    span = high - low
    fixed = span <= 0
    scaled = jnp.clip((xi - low) / jnp.where(fixed, 1, span), 0, 1)
    return jnp.where(fixed, 0.5, scaled).astype(jnp.float32)


def measurement(m, model: PulseModel):
    """A diagnostic's reading of a shot, (2,) float32: (log(FWHM / FWHM_TL),
    x = PI / PI_TL), clipped to MEASURED_LOG_FWHM and MEASURED_X."""
    ratio = jnp.maximum(m.fwhm_ps / model.tl_fwhm_ps, 1e-6)
    u = jnp.clip(jnp.log(ratio), *MEASURED_LOG_FWHM)
    v = jnp.clip(m.x, *MEASURED_X)
    return jnp.stack([u, v]).astype(jnp.float32)


OBSERVATION_OPTIONS = ("observation", "history", "measure_at_reset")  # constructor keywords, not params


def step_knobs(s, action, fraction):
    """The env's move of the knobs ``s`` (normalised, float32) by ``action`` in [-1, 1]^3: the reference's
    affine map [-1, 1] -> [-f, f] (f = ``fraction`` of each range), clipped into the cube, in float32 like its
    obs; a non-finite action leaves them alone. Returns (knobs, the action was finite); the env's step, the
    policy rollouts and the laser loop's policy adapter all move this way."""
    a = jnp.asarray(action, jnp.float32)
    valid = jnp.all(jnp.isfinite(a))
    a = jnp.clip(a, -1.0, 1.0)
    f = jnp.asarray(fraction, jnp.float32)
    moved = jnp.clip(s + (-f + f * (a + 1.0)), 0.0, 1.0).astype(jnp.float32)
    return jnp.where(valid, moved, s), valid


def check_observation_options(observation: str = "knobs", history: int = 4, measure_at_reset: bool = False):
    """Raise ValueError naming a bad observation option of the laser envs."""
    if observation not in OBSERVATIONS:
        raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
    if isinstance(history, bool) or not isinstance(history, int) or history < 1:
        raise ValueError(f"history must be a positive integer (measurements kept), got {history!r}")
    if not isinstance(measure_at_reset, bool):
        raise ValueError(f"measure_at_reset must be true or false (a bool), got {measure_at_reset!r}")


MODEL_OPTIONS = ("fast_trig",)  # constructor keywords of the pulse model, not params


def check_model_options(fast_trig: bool = False):
    """Raise ValueError naming a bad pulse-model option of the laser envs."""
    if not isinstance(fast_trig, bool):
        raise ValueError(f"fast_trig must be true or false (a bool), got {fast_trig!r}")


class _LaserEnv(environment.Environment[LaserEnvState, LaserEnvParams]):
    needs_l1 = True
    needs_fwhm = True

    def __init__(self, spectrum: Spectrum | None = None, *, full_info: bool = True, observation: str = "knobs",
                 history: int = 4, measure_at_reset: bool = False, fast_trig: bool = False, **param_overrides):
        super().__init__()
        check_observation_options(observation=observation, history=history, measure_at_reset=measure_at_reset)
        check_model_options(fast_trig=fast_trig)
        self.fast_trig = fast_trig  # physics.build_pulse_model's fast_trig
        self.spectrum = default_spectrum() if spectrum is None else spectrum
        self.full_info = bool(full_info)  # False: compute only what the reward needs
        self.observation = observation
        self.history = int(history)
        self.measure_at_reset = measure_at_reset
        self._param_overrides = param_overrides
        self._model = None

    def lean(self) -> "_LaserEnv":
        """The same environment computing only what its reward needs (MDP-2
        skips the L1 loss, MDP-1 the FWHM): same dynamics, rewards and
        params, fewer ``info`` entries filled (the others are NaN). Training
        loops step this one and evaluate on the full-info env."""
        if not self.full_info:
            return self
        twin = copy.copy(self)
        twin.full_info = False
        return twin

    @property
    def default_params(self) -> LaserEnvParams:
        if self._model is None:  # host-side precomputation, once per env object
            self._model = build_pulse_model(self.spectrum, fast_trig=self.fast_trig)
        params = LaserEnvParams(model=self._model)
        if self._param_overrides:
            params = make_params(params, **self._param_overrides)
        return params

    # --- gymnax API ---------------------------------------------------------
    def reset_env(self, key, params):
        # No physics here (unless measure_at_reset): gymnax evaluates reset_env on every step.
        state = self._reset_state(key, params)
        if self._measures_resets:
            state = self._measure(state, self._reading(state.state, state.xi, params))
        return self.get_obs(state, params), state

    def _reset_state(self, key, params):
        """The new episode's state, measurements blank."""
        std = jnp.sqrt(jnp.asarray(params.init_variance, jnp.float32))
        s0 = params.init_mean + std * jax.random.normal(key, (3,), jnp.float32)
        s0 = jnp.clip(s0, 0.0, 1.0).astype(jnp.float32)
        state = LaserEnvState(state=s0, time=jnp.zeros((), jnp.int32), xi=sample_xi(key, params))
        return self._blank_measurements(state)

    @property
    def _measures_resets(self) -> bool:
        return self.measure_at_reset and self.observation != "knobs"

    def _reading(self, s, xi, params):
        """What the observation measures of knobs ``s`` at laser ``xi``."""
        return self._evaluate(s, _laser_at(xi, params), params)[1]

    def step(self, key, state, action, params=None):
        """gymnax's auto-resetting step, on a state completed first (a state
        built by hand may lack xi and the measurements)."""
        if params is None:
            params = self.default_params
        state = self.complete_state(state, params)
        if not self._measures_resets:
            return super().step(key, state, action, params)
        return self._step_measuring_resets(key, state, action, params)

    @functools.partial(jax.jit, static_argnames=("self",))
    def _step_measuring_resets(self, key, state, action, params):
        # The gymnax auto-reset protocol (same keys, outputs and info), with the
        # new episode's first measurement taken only where an episode ended:
        # under vmap, cond_rows evaluates that pulse on those rows alone (a few
        # percent of them; envs.rows), not on every row as gymnax's select
        # would. Its rows depend on `done`, so the reset's FFTs run after the
        # step's (two independent FFT chains in one program can deadlock
        # jaxlib 0.11's CPU FFTs: seen as a hang at 0 % CPU).
        key_step, key_reset = jax.random.split(key)
        obs_st, state_st, reward, terminated, info = self.step_env(key_step, state, action, params)
        truncated = self.is_truncated(state_st, params)
        done = jnp.logical_or(terminated, truncated)
        state_re = self._reset_state(key_reset, params)
        state_re = self._measure(state_re, cond_rows(done, self._reading, state_re.state, state_re.xi, params))
        obs_re = self.get_obs(state_re, params)
        pick = lambda new, old: jax.lax.select(done, new, old)
        info = {**info, "terminated": terminated, "truncated": truncated, "final_observation": obs_st}
        return (jax.tree.map(pick, obs_re, obs_st), jax.tree.map(pick, state_re, state_st), reward, terminated,
                truncated, info)

    def complete_state(self, state: LaserEnvState, params) -> LaserEnvState:
        """``state`` with what ``reset_env`` would have set and it lacks: xi
        (``params.laser``, which is what such a state runs at) and the blank
        measurements of "measured" / "frog"."""
        if state.xi is None:
            state = state.replace(xi=jnp.broadcast_to(laser_vector(params.laser), state.state.shape[:-1] + (4,)))
        return self._blank_measurements(state)

    def _blank_measurements(self, state):
        batch = state.state.shape[:-1]
        if self.observation == "measured" and state.history is None:
            state = state.replace(history=jnp.zeros(batch + (self.history, 2), jnp.float32))
        if self.observation == "frog" and state.trace is None:
            n_f, n_d = F.FROG_DEFAULTS["n_freq"], F.FROG_DEFAULTS["n_delay"]
            state = state.replace(trace=jnp.zeros(batch + (n_f, n_d), jnp.float32))
        return state

    def step_env(self, key, state, action, params):
        a = jnp.asarray(action, jnp.float32)
        if a.shape != (3,):  # at trace time; broadcasting would move all knobs alike
            raise ValueError(f"{self.name}: an action has shape (3,), one step per knob (GDD, TOD, FOD) in "
                             f"[-1, 1]; got shape {a.shape} (vmap the env for a batch of actions)")
        s, valid = step_knobs(state.state, a, params.action_fraction)
        metrics, measured = self._evaluate(s, episode_laser(state, params), params)
        reward, terminated, cause = self.reward_and_termination(metrics, params)
        reward = jnp.where(valid, reward, self.failure_reward(reward, terminated, params))
        cause = jnp.where(valid, cause, INVALID_ACTION).astype(jnp.int32)
        terminated = terminated | ~valid
        new_state = self._measure(
            self._blank_measurements(state.replace(state=s, time=(state.time + 1).astype(jnp.int32))), measured)
        info = {
            "fwhm_ps": metrics.fwhm_ps,
            "x": metrics.x,
            "l1": metrics.l1,
            "peak_intensity": metrics.peak_intensity,
            "termination_cause": cause,
        }
        return self.get_obs(new_state, params), new_state, reward, terminated, info

    def observe(self, key, state, action, params):
        return self.get_obs(state, params)

    def get_obs(self, state, params=None, key=None):
        if self.observation == "knobs":
            return state.state
        if self.observation == "measured":
            hist = state.history.reshape(state.history.shape[:-2] + (-1,))
            return jnp.concatenate([state.state, hist], axis=-1)
        return state.trace

    def is_terminated(self, state, params):
        m = self.metrics(state.state, params, state.xi)
        return self.reward_and_termination(m, params)[1]

    # --- physics ------------------------------------------------------------
    def control_ps(self, s, params):
        return denormalise(s, params.bounds_low_ps, params.bounds_high_ps)

    def metrics(self, s, params, xi=None):
        """Pulse metrics of knobs ``s`` at the laser xi (an episode's
        ``state.xi``; default ``params.laser``; ignored when the params set
        no range, like the step: the nominal env runs at ``params.laser``)."""
        return self._evaluate(s, _laser_at(xi, params), params, measure=False)[0]

    def _evaluate(self, s, laser, params, measure=True):
        """(metrics, what the observation measures: None, (2,) or the FROG trace)."""
        ctrl = self.control_ps(s, params)
        with_l1 = self.full_info or self.needs_l1
        with_fwhm = self.full_info or self.needs_fwhm or (measure and self.observation == "measured")
        if measure and self.observation == "frog":
            m, trace = F.pulse_frog_trace(params.model, laser, ctrl, with_l1=with_l1, with_fwhm=with_fwhm)
            return m, trace.astype(jnp.float32)
        m = pulse_metrics(params.model, laser, ctrl, with_l1=with_l1, with_fwhm=with_fwhm)
        if measure and self.observation == "measured":
            return m, measurement(m, params.model)
        return m, None

    def _measure(self, state, measured):
        if self.observation == "measured":
            return state.replace(history=jnp.concatenate([state.history[1:], measured[None]], axis=0))
        if self.observation == "frog":
            return state.replace(trace=measured)
        return state

    def read_with_noise(self, state, key, noise_rel, peak_counts=FROG_PEAK_COUNTS,
                        background_counts=FROG_BACKGROUND_COUNTS):
        """The state with its newest measurement read through a laser's sensors (``laser.sensors``):
        (log FWHM ratio, x) times (1 + noise_rel eps) each, clipped as ``measurement`` clips them, or the
        FROG trace with counting noise (``frog_noise``; ``peak_counts`` 0: a noiseless camera); the knobs
        observation reads nothing."""
        if self.observation == "measured":
            u, x = state.history[-1, 0], state.history[-1, 1]
            e = relative_errors(key, (2,), noise_rel)
            u = jnp.clip(u + jnp.log1p(jnp.maximum(e[0], -0.99)), *MEASURED_LOG_FWHM)  # FWHM (1 + e)
            x = jnp.clip(x * (1 + e[1]), *MEASURED_X)
            return state.replace(history=state.history.at[-1].set(jnp.stack([u, x]).astype(jnp.float32)))
        if self.observation == "frog" and peak_counts > 0:
            trace = frog_noise(key, state.trace, peak_counts, background_counts)
            return state.replace(trace=trace.astype(jnp.float32))
        return state

    # --- spaces -------------------------------------------------------------
    def action_space(self, params=None):
        return spaces.Box(-1.0, 1.0, (3,), jnp.float32)

    def observation_space(self, params=None):
        if self.observation == "knobs":
            return spaces.Box(0.0, 1.0, (3,), jnp.float32)
        if self.observation == "measured":
            k = self.history
            low = jnp.concatenate([jnp.zeros(3), jnp.tile(jnp.asarray([MEASURED_LOG_FWHM[0], MEASURED_X[0]]), k)])
            high = jnp.concatenate([jnp.ones(3), jnp.tile(jnp.asarray([MEASURED_LOG_FWHM[1], MEASURED_X[1]]), k)])
            return spaces.Box(low.astype(jnp.float32), high.astype(jnp.float32), (3 + 2 * k,), jnp.float32)
        return spaces.Box(0.0, 1.0, (F.FROG_DEFAULTS["n_freq"], F.FROG_DEFAULTS["n_delay"]), jnp.float32)

    def state_space(self, params=None):
        d = {
            "state": spaces.Box(0.0, 1.0, (3,), jnp.float32),
            "time": spaces.Discrete(self.default_params.max_steps_in_episode + 1),
            "xi": spaces.Box(-jnp.inf, jnp.inf, (4,), _float()),
        }
        if self.observation == "measured":
            d["history"] = spaces.Box(-jnp.inf, jnp.inf, (self.history, 2), jnp.float32)
        if self.observation == "frog":
            d["trace"] = spaces.Box(0.0, 1.0, (F.FROG_DEFAULTS["n_freq"], F.FROG_DEFAULTS["n_delay"]), jnp.float32)
        return spaces.Dict(d)

    def _id(self, base: str) -> str:
        return base + OBSERVATION_SUFFIX[self.observation]

    @property
    def num_actions(self) -> int:
        return 3


class ShapeMatchingEnv(_LaserEnv):
    """MDP-1: match the target profile (default TL) in peak-on-peak L1."""

    needs_fwhm = False

    def reward_and_termination(self, m, params):
        reward = params.c1 - params.c2 * m.l1 / params.l1_max
        terminated = m.l1 >= params.l1_max
        return reward, terminated, jnp.where(terminated, L1_LIMIT, NOT_TERMINATED).astype(jnp.int32)

    def failure_reward(self, reward, terminated, params):
        """Reward of a step ended by an invalid action: no more than at the L1 limit."""
        return jnp.minimum(reward, params.c1 - params.c2)

    @property
    def name(self):
        return self._id("TempoRL-MDP1")


def peak_intensity_bonus(x):
    """min(0.1/(1-x) - 0.1, 7), clamped where the reference divides by zero
    (x = 1) or turns negative (x > 1)."""
    x_cap = 1.0 - 0.1 / 7.1
    safe = jnp.where(x < x_cap, x, 0.0)
    return jnp.where(x < x_cap, jnp.minimum(0.1 / (1.0 - safe) - 0.1, 7.0), 7.0)


class PhysicsInformedEnv(_LaserEnv):
    """MDP-2: short, intense pulses: reward x, penalise FWHM."""

    needs_l1 = False

    def reward_and_termination(self, m, params):
        terminated = m.fwhm_ps >= params.fwhm_max_ps
        reward = (0.2 * params.c1) ** 2 + params.c2 * peak_intensity_bonus(m.x) - 0.1 * m.fwhm_ps
        reward = reward - params.termination_penalty * terminated
        return reward, terminated, jnp.where(terminated, FWHM_LIMIT, NOT_TERMINATED).astype(jnp.int32)

    def failure_reward(self, reward, terminated, params):
        """Reward of a step ended by an invalid action: the termination penalty, once."""
        return jnp.where(terminated, reward, reward - params.termination_penalty)

    @property
    def name(self):
        return self._id("TempoRL-MDP2")
