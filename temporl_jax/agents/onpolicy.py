"""What PPO and TRPO share: the rollout step and GAE(lambda).

Both agents collect ``n_steps`` steps of ``num_envs`` auto-resetting envs
with a diagonal Gaussian policy pi(a|s) = N(mu(s), diag(exp(log_std))^2)
(the *unclipped* sample a is stored, its log-probability is the one the
ratio needs; the env sees clip(a, -1, 1)), then compute advantages by

    delta_t = r_t + gamma V(s_{t+1}) (1 - d_t) - V(s_t)
    A_t     = delta_t + gamma lambda (1 - e_t) A_{t+1},      R_t = A_t + V(s_t)

(Schulman et al., 2016) where e_t marks an episode end at step t
(terminated or truncated: the recursion never crosses into the next
episode) and d_t says that no value follows step t.

A time limit is not a failure: the return goes on past the cut, so with
``bootstrap_truncation`` a step that is truncated but not terminated is
bootstrapped with gamma V(s'_t), s'_t = ``info["final_observation"]`` (the
real next state that the auto-reset replaced). The two agents do it in two
ways, both kept bit for bit: the ``truncation`` mode.

- ``"reward"`` (PPO, modern SB3): the step folds gamma V(s'_t) into the
  reward r_t, and GAE reads V(s_{t+1}) from the trajectory's own values
  (V of the next step's observation, V(last obs) after the last), with
  d_t = e_t: the bootstrap is in the reward already. The value of every
  step is computed as it is collected, since the step needs V anyway.
- ``"next_value"`` (TRPO): the step stores s'_t; V(s_t) and V(s'_t) are
  computed on the whole rollout afterwards and GAE reads V(s_{t+1}) =
  V(s'_t) with d_t = terminated_t.

``bootstrap_truncation`` False (1.0 / 0.0 traced) treats the time limit as a
failure in both modes: d_t = e_t and no bootstrap (the paper's SB3 done flags).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from temporl_jax.agents import normalize as rms_lib
from temporl_jax.agents.common import gaussian_log_prob

TRUNCATION_MODES = ("reward", "next_value")


class Collector(NamedTuple):
    """The fixed pieces of one agent's rollout step (built once in ``make_train``)."""

    env_step: Callable  # common.vector_env's step: (key, env_states, actions) -> (obs, states, r, term, trunc, info)
    policy: Callable  # (params, x) -> (mean, log_std) at network input x
    value: Callable  # (params, x) -> V(x); called per step only in the "reward" mode
    obs_input: Callable  # (obs_rms, raw obs, hp) -> network input (normalised if normalize_obs)
    rms_batch: Callable  # raw obs -> the samples that feed the observation statistics
    normalize_obs: bool
    normalize_reward: bool  # VecNormalize(norm_reward): PPO only
    truncation: str  # one of TRUNCATION_MODES


class Carry(NamedTuple):
    """What a rollout step advances (num_envs leading axes)."""

    env_state: Any
    obs: jax.Array  # raw current observations
    obs_rms: rms_lib.RunningMeanStd
    ret_rms: Any = None  # std of the discounted return (normalize_reward), else None
    ret: Any = None  # (num_envs,) running discounted return feeding ret_rms, else None


class Transition(NamedTuple):
    obs: jax.Array  # network input x_t
    action: jax.Array  # the unclipped Gaussian sample
    log_prob: jax.Array
    reward: jax.Array  # what GAE reads: scaled (normalize_reward) and, in the "reward" mode, bootstrapped
    raw_reward: jax.Array  # the env's reward, float32
    terminated: jax.Array  # bool
    truncated: jax.Array  # bool
    value: Any  # V(x_t), "reward" mode; None in "next_value"
    final_obs: Any  # network input of s'_t, "next_value" mode; None in "reward"


def check_truncation(truncation: str):
    if truncation not in TRUNCATION_MODES:
        raise ValueError(f"truncation must be one of {TRUNCATION_MODES}, got {truncation!r}")


def sample_action(key, mean, log_std):
    """(a, log pi(a)) with a = mean + exp(log_std) * N(0, 1)."""
    action = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    return action, gaussian_log_prob(action, mean, log_std)


def rollout_step(pieces: Collector, params, hp, carry: Carry, key_act, key_env) -> tuple[Carry, Transition]:
    """One step of every env: sample, step the envs on the clipped action,
    update the observation statistics (the new ones normalise s'_t) and the
    reward scaling, and bootstrap or store s'_t by ``pieces.truncation``.
    The caller chooses the keys (PPO splits its state's key at every step,
    TRPO pre-splits the rollout's)."""
    check_truncation(pieces.truncation)
    x = pieces.obs_input(carry.obs_rms, carry.obs, hp)
    mean, log_std = pieces.policy(params, x)
    per_step_value = pieces.truncation == "reward"
    value = pieces.value(params, x) if per_step_value else None
    action, log_prob = sample_action(key_act, mean, log_std)
    next_obs, env_state, reward, terminated, truncated, info = pieces.env_step(
        key_env, carry.env_state, jnp.clip(action, -1.0, 1.0))
    reward = reward.astype(jnp.float32)
    obs_rms, ret_rms, ret = carry.obs_rms, carry.ret_rms, carry.ret
    if pieces.normalize_obs:
        obs_rms = rms_lib.update(obs_rms, pieces.rms_batch(next_obs))
    scaled = reward
    if pieces.normalize_reward:
        # VecNormalize: scale by the std of the running discounted return.
        ret = ret * hp["gamma"] + reward
        ret_rms = rms_lib.update(ret_rms, ret)
        scaled = rms_lib.scale(ret_rms, reward, hp["clip_reward"])
        ret = jnp.where(terminated | truncated, 0.0, ret)
    final_x = pieces.obs_input(obs_rms, info["final_observation"], hp)
    final_obs = None
    if per_step_value:
        # r_t + gamma V(s'_t) at a time limit; GAE then cuts there (d_t = e_t).
        time_limit = (truncated & ~terminated).astype(jnp.float32) * hp["bootstrap_truncation"]
        scaled = scaled + hp["gamma"] * pieces.value(params, final_x) * time_limit
    else:
        final_obs = final_x
    transition = Transition(obs=x, action=action, log_prob=log_prob, reward=scaled, raw_reward=reward,
                            terminated=terminated.astype(bool), truncated=truncated.astype(bool),
                            value=value, final_obs=final_obs)
    return Carry(env_state, next_obs, obs_rms, ret_rms, ret), transition


def trajectory_next_values(values, last_value):
    """V(s_{t+1}) along a (T, ...) trajectory: the next step's value, and
    ``last_value`` = V(observation after the last step) for t = T - 1."""
    return jnp.concatenate([values[1:], last_value[None]], axis=0)


def value_cut(terminated, truncated, bootstrap_truncation, truncation: str):
    """d_t: no value follows step t. In the "reward" mode every episode end
    (a time limit's bootstrap is in its reward); in "next_value" the
    terminations only, or every end when ``bootstrap_truncation`` is off."""
    check_truncation(truncation)
    done = jnp.logical_or(terminated, truncated)
    if truncation == "reward":
        return done
    bootstrap = jnp.asarray(bootstrap_truncation, jnp.float32) > 0.5  # Python bool or traced 1.0/0.0
    return jnp.where(bootstrap, terminated, done)


def gae(rewards, values, next_values, terminated, truncated, gamma, gae_lambda, bootstrap_truncation=True,
        *, truncation: str = "next_value"):
    """GAE(lambda) over a (time, env) rollout by a reverse ``lax.scan``;
    returns (advantages A_t, returns R_t = A_t + V(s_t)), like SB3's
    RolloutBuffer. ``next_values[t]`` is V(s_{t+1}) as ``truncation`` reads
    it (see the module docstring); d_t = :func:`value_cut`, e_t =
    terminated or truncated."""
    no_value_after = value_cut(terminated, truncated, bootstrap_truncation, truncation)
    # The same number written two ways: XLA fuses r + gamma * V into one
    # multiply-add but r + (gamma * V) * (1 - d) rounds gamma * V first, so
    # in float32 they differ in the last bit. Each mode keeps the spelling its
    # agent has always had, so PPO and TRPO train bit for bit as before.
    if truncation == "reward":
        deltas = rewards + gamma * next_values * (1.0 - no_value_after.astype(jnp.float32)) - values
    else:
        deltas = rewards + gamma * jnp.where(no_value_after, 0.0, next_values) - values
    decay = jnp.where(jnp.logical_or(terminated, truncated), 0.0, gamma * gae_lambda)

    def backward(next_adv, x):
        delta, d = x
        adv = delta + d * next_adv
        return adv, adv

    _, adv = jax.lax.scan(backward, jnp.zeros_like(deltas[0]), (deltas, decay), reverse=True)
    return adv, adv + values


def flatten_rollout(x, rollout_size: int):
    """(n_steps, num_envs, ...) -> (n_steps * num_envs, ...), step-major."""
    return x.reshape((rollout_size,) + x.shape[2:])
