"""Pieces every agent shares: MLPs, deterministic evaluation, config checks.

Evaluation follows the paper: ``num_episodes`` deterministic episodes from the
initial distribution, each run to termination or the time limit, reporting
the metrics of the *terminal* state (the state after the last action).
"""

from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np


class MLP(nn.Module):
    """Plain tanh/relu MLP; SB3's default policies are two hidden layers."""

    hidden: Sequence[int] = (64, 64)
    out: int = 1
    activation: str = "tanh"
    out_scale: float = 1.0  # orthogonal init gain of the last layer

    @nn.compact
    def __call__(self, x):
        act = {"tanh": nn.tanh, "relu": nn.relu}[self.activation]
        for h in self.hidden:
            x = act(nn.Dense(h, kernel_init=nn.initializers.orthogonal(np.sqrt(2)))(x))
        return nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(self.out_scale))(x)


# bounds of a state-dependent log-std (PPO, TRPO; std 0.0067 .. 7.4): keeps exp() finite
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0

EVAL_KEYS = ("return", "length", "l1_T", "fwhm_T", "x_T", "terminated", "truncated")


def evaluate(env, env_params, policy: Callable, key, num_episodes: int = 25):
    """Roll out ``num_episodes`` episodes with a deterministic ``policy(obs)``.

    Pure and jittable (a fixed-length ``lax.scan`` of ``max_steps_in_episode``
    steps with a per-episode ``alive`` mask, no auto-reset), so it runs inside
    the training loop. Returns means over episodes of: return, length,
    terminal L1 (``l1_T``), FWHM (``fwhm_T``, ps), peak-intensity ratio
    (``x_T``), and the fractions ended by termination / truncation.
    """
    max_steps = env_params.max_steps_in_episode
    keys = jax.random.split(key, num_episodes)

    def one_episode(k):
        k_reset, k_steps = jax.random.split(k)
        obs, state = env.reset_env(k_reset, env_params)

        def body(carry, k_step):
            obs, state, alive, ret, length, last = carry
            action = policy(obs)
            obs2, state2, reward, terminated, info = env.step_env(k_step, state, action, env_params)
            truncated = state2.time >= max_steps
            ret = ret + jnp.where(alive, reward, 0.0)
            length = length + alive.astype(jnp.int32)
            cur = (info["l1"], info["fwhm_ps"], info["x"], terminated, truncated & ~terminated)
            last = jax.tree.map(lambda new, old: jnp.where(alive, new, old), cur, last)
            alive = alive & ~(terminated | truncated)
            keep = lambda new, old: jnp.where(alive, new, old)
            obs = jax.tree.map(keep, obs2, obs)
            state = jax.tree.map(keep, state2, state)
            return (obs, state, alive, ret, length, last), None

        f = jnp.zeros((), jnp.float32)
        b = jnp.zeros((), bool)
        init = (obs, state, jnp.ones((), bool), f, jnp.zeros((), jnp.int32), (f, f, f, b, b))
        (_, _, _, ret, length, last), _ = jax.lax.scan(body, init, jax.random.split(k_steps, max_steps))
        l1, fwhm, x, term, trunc = last
        return ret, length, l1, fwhm, x, term, trunc

    out = jax.vmap(one_episode)(keys)
    return {
        name: jnp.mean(v.astype(jnp.float32)) for name, v in zip(EVAL_KEYS, out)
    }


def check_positive(name: str, value, *, allow_zero: bool = False, integer: bool = False):
    """Raise a ValueError naming ``name`` unless ``value`` is a positive number."""
    if integer and not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    if not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    if not np.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value!r}")


def check_gamma(gamma):
    check_positive("gamma", gamma)
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")


def ood_env_params(env_params):
    """env_params with Sigma_test = 50 Sigma (the paper's out-of-distribution test)."""
    if not hasattr(env_params, "init_variance"):
        raise ValueError(
            "eval_ood=True needs laser env params with an init_variance field; "
            f"{type(env_params).__name__} has none"
        )
    from temporl_jax.envs import ood_params

    return ood_params(env_params)
