"""The agents' contract in code, and the pieces every agent shares.

The contract (``temporl_jax.agents``): a ``Config`` that is a
``flax.struct.dataclass`` inheriting :class:`AgentConfig` (static fields via
:func:`static_field`, traced hyperparameters as plain fields, one
``validate``), and ``make_train(config, env, env_params, *, eval_env=None)``
returning a :class:`Trainer` built by :func:`make_trainer`, which owns the
parts that do not depend on the algorithm: typed keys, hyperparameter
resolution, the scan of iterations inside a chunk, the evaluation at its end
(with the out-of-distribution metrics) and the scan over chunks.

Evaluation (``agents.evaluate``) follows the paper: ``num_episodes``
deterministic episodes from the initial distribution, each run to
termination or the time limit, reporting the metrics of the *terminal*
state (the state after the last action). Hyperparameter rows and batches:
``agents.hparams``.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment, spaces

from temporl_jax.agents import evaluate as evaluation
from temporl_jax.agents import hparams as hparams_lib

# ---------------------------------------------------------------- the contract


def static_field(default):
    """A Config field that fixes shapes or loop lengths: part of the pytree's
    structure (changing it recompiles), never traced or vmapped."""
    return struct.field(pytree_node=False, default=default)


class AgentConfig:
    """What every agent's ``Config`` shares: chunk arithmetic and hparams.

    A mixin without fields. The Config defines ``total_timesteps``,
    ``eval_every`` (env steps between evaluations), ``eval_episodes``,
    ``eval_ood`` and :attr:`steps_per_iteration`.

    A chunk is the fewest whole iterations covering ``eval_every`` followed by
    an evaluation; training runs the fewest whole chunks covering
    ``total_timesteps``, so it never trains less than asked (as SB3's
    ``learn`` stops at the first rollout boundary at or past it).
    """

    @property
    def steps_per_iteration(self) -> int:
        """Env steps (all parallel envs together) of one iteration, the unit
        the update loop cannot split (a PPO/TRPO rollout, a SAC collection
        step of ``train_freq`` vector-env steps)."""
        raise NotImplementedError

    @property
    def iterations_per_chunk(self) -> int:
        return -(-self.eval_every // self.steps_per_iteration)  # ceil

    @property
    def steps_per_chunk(self) -> int:
        return self.iterations_per_chunk * self.steps_per_iteration

    @property
    def num_chunks(self) -> int:
        return -(-self.total_timesteps // self.steps_per_chunk)  # ceil

    def traced_fields(self) -> dict:
        """The non-static fields, name -> value as given."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.metadata.get("pytree_node", True)
        }

    def hparams(self) -> dict:
        """The traced hyperparameters as float32 scalars (bools as 1.0 / 0.0).
        ``train`` stores them in the TrainState; vmapping over a batch of them
        trains a grid of hyperparameters in one compiled program."""
        return {k: jnp.asarray(v, jnp.float32) for k, v in self.traced_fields().items()}


class Trainer(NamedTuple):
    init: Callable  # (key, hparams=None) -> TrainState
    train_chunk: Callable  # TrainState -> (TrainState, metrics)
    num_chunks: int
    train: Callable  # (key, hparams=None) -> (TrainState, metrics with a leading chunk axis)
    act: Callable  # (TrainState, obs) -> deterministic action in [-1, 1]


def typed_key(key):
    """A typed PRNG key; a raw uint32 key (``jax.random.PRNGKey``) is wrapped."""
    if not jnp.issubdtype(jnp.asarray(key).dtype, jax.dtypes.prng_key):
        key = jax.random.wrap_key_data(key)
    return key


def make_trainer(config, env_params, eval_env, *, init: Callable, iteration: Callable,
                 summarize: Callable, act: Callable) -> Trainer:
    """The Trainer of an algorithm given its pieces:

    - ``init(key, hp) -> state`` with a typed ``key`` and the resolved
      hyperparameters ``hp`` (``hparams.resolve_hparams``); the state has fields
      ``key`` and ``env_steps``.
    - ``iteration(state, None) -> (state, diag)``: ``steps_per_iteration``
      env steps and their update, one step of a ``lax.scan``.
    - ``summarize(state, diag) -> dict``: the chunk's training diagnostics
      from ``diag`` with a leading iteration axis.
    - ``act(state, obs)``: the deterministic policy.

    A chunk is ``iterations_per_chunk`` iterations, then ``eval_episodes``
    evaluation episodes (``evaluate.evaluate``) on ``eval_env`` (and the same from Sigma_test =
    50 Sigma as ``ood_<key>`` when ``eval_ood``); its metrics are those,
    ``env_steps`` and the diagnostics.
    """
    ood_params = evaluation.ood_env_params(env_params) if config.eval_ood else None
    num_chunks = config.num_chunks

    def init_state(key, hparams=None):
        return init(typed_key(key), hparams_lib.resolve_hparams(config, hparams))

    def train_chunk(state):
        state, diag = jax.lax.scan(iteration, state, None, length=config.iterations_per_chunk)
        diag = summarize(state, diag)
        key, k_eval, k_ood = jax.random.split(state.key, 3)
        state = state.replace(key=key)
        policy = lambda obs: act(state, obs)
        metrics = evaluation.evaluate(eval_env, env_params, policy, k_eval, config.eval_episodes)
        if ood_params is not None:
            ood = evaluation.evaluate(eval_env, ood_params, policy, k_ood, config.eval_episodes)
            metrics.update({f"ood_{k}": v for k, v in ood.items()})
        metrics["env_steps"] = state.env_steps
        metrics.update(diag)
        return state, metrics

    def train(key, hparams=None):
        state = init_state(key, hparams)
        return jax.lax.scan(lambda s, _: train_chunk(s), state, None, length=num_chunks)

    return Trainer(init=init_state, train_chunk=train_chunk, num_chunks=num_chunks, train=train,
                   act=act)


def vector_env(env, env_params, num_envs: int):
    """(reset, step) of ``num_envs`` auto-resetting copies of ``env``, each
    taking one key that is split per env: ``reset(key) -> (obs, states)``,
    ``step(key, states, actions) -> (obs, states, reward, terminated,
    truncated, info)``, every output with a leading ``num_envs`` axis."""
    v_reset = jax.vmap(env.reset, in_axes=(0, None))
    v_step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def reset(key):
        return v_reset(jax.random.split(key, num_envs), env_params)

    def step(key, states, actions):
        return v_step(jax.random.split(key, num_envs), states, actions, env_params)

    return reset, step


def env_dims(env, env_params) -> tuple[int, int]:
    """(observation size, action size) of flat Box spaces."""
    return (int(np.prod(env.observation_space(env_params).shape)),
            int(np.prod(env.action_space(env_params).shape)))


def box_bounds(space) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of a gymnax Box as float arrays of its shape (host side:
    the bounds must be concrete, not traced)."""
    try:
        low = np.broadcast_to(np.asarray(space.low, np.float64), space.shape)
        high = np.broadcast_to(np.asarray(space.high, np.float64), space.shape)
    except (TypeError, jax.errors.TracerArrayConversionError):
        raise ValueError(
            "the action space's bounds must be concrete numbers, not traced values "
            "(build the trainer outside jit/vmap over env params)"
        ) from None
    return low, high


def unit_action_env(env, env_params):
    """``env`` if its actions are the Box [-1, 1]^n the agents emit, else a
    wrapper (:class:`UnitActionEnv`) whose actions in [-1, 1]^n are mapped
    affinely onto the env's Box [low, high] (gymnax Pendulum-v1: [-2, 2]).
    The laser MDPs' actions are [-1, 1]^3 already: they are returned as
    they are, so their training is unchanged."""
    space = env.action_space(env_params)
    if not hasattr(space, "low") or not hasattr(space, "high"):
        raise ValueError(
            f"the agents need a continuous (Box) action space; {env.name} has "
            f"{type(space).__name__}"
        )
    low, high = box_bounds(space)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low < high)):
        raise ValueError(f"the action Box of {env.name} must have finite bounds low < high, "
                         f"got low={low}, high={high}")
    if np.all(low == -1.0) and np.all(high == 1.0):
        return env
    return UnitActionEnv(env, low, high)


class EnvWrapper(environment.Environment):
    """A gymnax env that is ``env`` in everything it does not override
    (reset, steps, observations, info, truncation, spaces, attributes)."""

    def __init__(self, env):
        super().__init__()
        self._env = env

    def __getattr__(self, name):  # everything not defined here is the wrapped env's
        if name == "_env":
            raise AttributeError(name)
        return getattr(self._env, name)

    @property
    def default_params(self):
        return self._env.default_params

    def step_env(self, key, state, action, params):
        return self._env.step_env(key, state, action, params)

    def reset_env(self, key, params):
        return self._env.reset_env(key, params)

    def is_truncated(self, state, params):
        return self._env.is_truncated(state, params)

    def is_terminated(self, state, params):
        return self._env.is_terminated(state, params)

    def get_obs(self, state, params=None, key=None):
        return self._env.get_obs(state, params=params, key=key)

    def action_space(self, params=None):
        return self._env.action_space(params)

    def observation_space(self, params):
        return self._env.observation_space(params)

    def state_space(self, params):
        return self._env.state_space(params)

    @property
    def name(self) -> str:
        return self._env.name

    @property
    def num_actions(self) -> int:
        return self._env.num_actions


class UnitActionEnv(EnvWrapper):
    """A gymnax env with actions a in [-1, 1]^n, stepping ``env`` with
    low + (a + 1) (high - low) / 2. Everything else (reset, observations,
    info, truncation, the other spaces and attributes) is ``env``'s."""

    def __init__(self, env, low, high):
        super().__init__(env)
        self._low = np.asarray(low, np.float32)
        self._half = np.asarray((np.asarray(high) - np.asarray(low)) / 2.0, np.float32)

    def scale(self, action):
        """[-1, 1]^n -> the wrapped env's Box."""
        return self._low + (jnp.asarray(action, jnp.float32) + 1.0) * self._half

    def step_env(self, key, state, action, params):
        return self._env.step_env(key, state, self.scale(action), params)

    def action_space(self, params=None):
        space = self._env.action_space(params)
        return spaces.Box(-1.0, 1.0, space.shape, jnp.float32)


# ---------------------------------------------------------------- start mix
# Issue 39: on the laser MDPs about 6 % (MDP-1) to 14 % (MDP-2) of rho_0's
# starts already past the termination limit end the episode on their first
# step unless that step saves them; rare in training, one such evaluation
# episode costs a converged run its success. Training can start a chosen
# fraction of its episodes from that part of rho_0; evaluation never does.

BAD_START_DRAWS = 8192  # rho_0 draws the bank of bad starts is chosen from
BAD_START_KEY = 39  # their PRNG seed: the bank is a function of the env alone


def bad_start_bank(env, env_params, draws: int = BAD_START_DRAWS, seed: int = BAD_START_KEY) -> np.ndarray:
    """The knobs (rows of ``state.state``) of the starts among ``draws`` of
    ``env.reset_env`` that ``env.is_terminated`` already: rho_0's bad part,
    drawn once on the host (at ``env_params``' laser)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), draws)
    states = jax.vmap(env.reset_env, in_axes=(0, None))(keys, env_params)[1]
    if not hasattr(states, "state"):
        raise ValueError(f"bad_start_fraction needs an env whose state carries its knobs (.state, the laser "
                         f"MDPs); {env.name} has {type(states).__name__}")
    bad = jax.jit(lambda st: jax.lax.map(lambda s: env.is_terminated(s, env_params), st, batch_size=256))(states)
    bank = np.asarray(states.state)[np.asarray(bad)]
    if len(bank) == 0:
        raise ValueError(f"bad_start_fraction > 0 but none of {draws} starts of {env.name} terminates at once: "
                         "there is no bad part of rho_0 to oversample")
    return bank


class StartMixEnv(EnvWrapper):
    """``env`` whose resets draw, with probability ``fraction``, the knobs of
    a start uniformly from ``bank`` (:func:`bad_start_bank`) instead of
    rho_0's; the rest of the state (xi, time) is the reset's own. Actions,
    steps and everything else are ``env``'s."""

    def __init__(self, env, bank, fraction: float):
        if getattr(env, "_measures_resets", False):
            raise ValueError("bad_start_fraction is not supported with measure_at_reset (the first "
                             "measurement would be of the replaced start)")
        super().__init__(env)
        self._bank = jnp.asarray(bank, jnp.float32)
        self.fraction = float(fraction)

    def reset_env(self, key, params):
        k_env, k_pick, k_bank = jax.random.split(key, 3)
        _, state = self._env.reset_env(k_env, params)
        bad = self._bank[jax.random.randint(k_bank, (), 0, self._bank.shape[0])]
        state = state.replace(state=jnp.where(jax.random.uniform(k_pick) < self.fraction, bad, state.state))
        return self._env.get_obs(state, params), state


def training_env(config, env, env_params):
    """The env an agent trains on: ``env`` with ``config.bad_start_fraction``
    of its resets from rho_0's bad part (:class:`StartMixEnv`; 0, the
    default: ``env`` itself), actions in [-1, 1]^n (:func:`unit_action_env`)."""
    fraction = getattr(config, "bad_start_fraction", 0.0)
    if fraction:
        env = StartMixEnv(env, bad_start_bank(env, env_params), fraction)
    return unit_action_env(env, env_params)


def check_start_mix(config):
    """``bad_start_fraction`` is a number in [0, 1)."""
    check_interval("bad_start_fraction", config.bad_start_fraction, "[0, 1)")


# ---------------------------------------------------------------- densities


LOG_2PI = float(np.log(2.0 * np.pi))


def gaussian_log_prob(action, mean, log_std):
    """log N(action; mean, diag(exp(log_std))^2), summed over action dimensions."""
    z = (action - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * LOG_2PI, axis=-1)


# ---------------------------------------------------------------- validation
# Every error names the field, the bad value and what was expected. A traced
# field given as an array (e.g. a tracer) is not checked: its value is the
# caller's business.


def _got(value) -> str:
    return f"got {value!r} ({type(value).__name__})"


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def _is_array(value) -> bool:
    return isinstance(value, (jax.Array, np.ndarray))


def check_positive(name: str, value, *, allow_zero: bool = False, integer: bool = False,
                   allow_inf: bool = False):
    """Raise a ValueError naming ``name`` unless ``value`` is a positive
    (``allow_zero``: non-negative) finite (``allow_inf``: or +inf) number
    (``integer``: an int)."""
    if integer and (isinstance(value, bool) or not isinstance(value, (int, np.integer))):
        raise ValueError(f"{name} must be an integer, {_got(value)}")
    if not _is_number(value):
        raise ValueError(f"{name} must be a number, {_got(value)}")
    finite = np.isfinite(value) or (allow_inf and value == np.inf)
    if not finite or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        what = "> 0 (inf allowed)" if allow_inf else f"finite and {bound}"
        raise ValueError(f"{name} must be {what}, got {value!r}")


def check_interval(name: str, value, interval: str):
    """Raise a ValueError unless ``value`` is a number in ``interval``,
    written like "(0, 1]" (a parenthesis excludes the bound)."""
    lo, hi = (float(x) for x in interval[1:-1].split(","))
    if not _is_number(value):
        raise ValueError(f"{name} must be a number in {interval}, {_got(value)}")
    above = value > lo if interval[0] == "(" else value >= lo
    below = value < hi if interval[-1] == ")" else value <= hi
    if not (above and below):
        raise ValueError(f"{name} must be in {interval}, got {value!r}")


def check_bool(name: str, value):
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be a bool (True or False), {_got(value)}")


def check_finite(name: str, value):
    if not _is_number(value) or not np.isfinite(value):
        raise ValueError(f"{name} must be a finite number, {_got(value)}")


def check_hidden(hidden):
    if (not isinstance(hidden, (tuple, list)) or len(hidden) == 0
            or not all(isinstance(h, (int, np.integer)) and not isinstance(h, bool) and h > 0
                       for h in hidden)):
        raise ValueError(f"hidden must be a non-empty tuple of positive ints like (64, 64), {_got(hidden)}")


def check_fields(config, *, ints=(), bools=(), positive=(), non_negative=(), finite=(),
                 positive_or_inf=(), intervals=None):
    """Type and range checks of the named fields of ``config``: ``ints`` are
    integers >= 1; ``bools`` bools; ``positive`` / ``non_negative`` finite
    numbers > 0 / >= 0; ``finite`` finite numbers; ``positive_or_inf``
    numbers > 0, inf included; ``intervals`` maps a field to its interval
    ("(0, 1]"). Traced fields given as arrays are skipped."""
    checks = [(name, lambda n, v: check_positive(n, v, integer=True)) for name in ints]
    checks += [(name, check_bool) for name in bools]
    checks += [(name, check_positive) for name in positive]
    checks += [(name, lambda n, v: check_positive(n, v, allow_zero=True)) for name in non_negative]
    checks += [(name, check_finite) for name in finite]
    checks += [(name, lambda n, v: check_positive(n, v, allow_inf=True)) for name in positive_or_inf]
    checks += [(name, lambda n, v, i=i: check_interval(n, v, i)) for name, i in (intervals or {}).items()]
    for name, check in checks:
        if is_checkable(config, name):
            check(name, getattr(config, name))


def is_checkable(config, name: str) -> bool:
    """False for a traced field given as an array (left unchecked)."""
    return not (name in config.traced_fields() and _is_array(getattr(config, name)))
