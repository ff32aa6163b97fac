"""Deterministic episodes of a policy, as pure jittable library functions.

Evaluation follows the paper: ``num_episodes`` deterministic episodes from
the initial distribution, each run to termination or the time limit,
reporting the metrics of the *terminal* state (the state after the last
action). Every function here is one fixed-length ``lax.scan`` of
:func:`episode_step` with an ``alive`` mask and no auto-reset: once an
episode has ended its state stays the terminal one and later steps count
for nothing, so episodes of any length vmap together.

- :func:`rollout`: one episode from a given (obs, state), every step's record.
- :func:`evaluate`: the training loop's evaluation (means over episodes).
- :func:`episode_states`: the env states after each action (test-time profiles).
- :func:`survives`: whether episodes from given start states reach the end
  without terminating (the MDP-2 bad starts).
- :func:`cell_params` / :func:`evaluate_grid`: every seed of a policy over a
  grid of laser parameters in one jit (the robust-control study).

A policy here is ``policy(obs) -> action`` (close over a TrainState:
``lambda obs: trainer.act(state, obs)``); :func:`evaluate_grid` takes
``act(state, obs)`` and a batch of states.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

# The laser MDPs' info entries whose terminal values evaluation reports, and
# their metric names. An env of another kind may name its own with an
# ``eval_info_metrics`` attribute ({info key: metric name}); entries its
# ``step_env`` info lacks are skipped (gymnax's Pendulum-v1 reports none).
LASER_INFO_METRICS = {"l1": "l1_T", "fwhm_ps": "fwhm_T", "x": "x_T"}
BASE_EVAL_KEYS = ("return", "length", "terminated", "truncated")
EVAL_KEYS = ("return", "length", "l1_T", "fwhm_T", "x_T", "terminated", "truncated")  # the laser MDPs'
EPISODES = 25  # the paper's evaluation episodes


def terminal_info_metrics(env, env_params) -> dict:
    """{info key: metric name} of the terminal-state metrics :func:`evaluate`
    reports for ``env``: those of ``env.eval_info_metrics`` (default: the
    laser MDPs' ``LASER_INFO_METRICS``) that ``env.step_env``'s info has.
    Found by shape evaluation only (nothing runs)."""
    info = _step_info_shapes(env, env_params)
    wanted = getattr(env, "eval_info_metrics", LASER_INFO_METRICS)
    return {k: name for k, name in wanted.items() if k in info and info[k].shape == ()}


def _step_info_shapes(env, env_params) -> dict:
    """The shapes and dtypes of ``env.step_env``'s info (nothing runs)."""
    key = jax.random.key(0)
    _, state = jax.eval_shape(env.reset_env, key, env_params)
    action = jax.ShapeDtypeStruct(tuple(env.action_space(env_params).shape), jnp.float32)
    return jax.eval_shape(env.step_env, key, state, action, env_params)[4]


# ---------------------------------------------------------------- one step, one episode


class Step(NamedTuple):
    """What one :func:`episode_step` records."""

    state: Any  # the env state after the step (the terminal one once ended)
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array  # the time limit reached without termination
    info: dict
    alive: jax.Array  # the episode was running before this step: the step counts


def episode_step(env, env_params, policy: Callable, carry, key, max_steps=None):
    """``carry`` = (obs, state, alive) -> (carry, :class:`Step`): one
    ``env.step_env`` on ``policy(obs)``; obs and state advance while the
    episode is alive and then stay the terminal ones. The episode ends at
    termination and, with ``max_steps``, at the time limit
    (``state.time >= max_steps``)."""
    obs, state, alive = carry
    obs2, state2, reward, terminated, info = env.step_env(key, state, policy(obs), env_params)
    if max_steps is None:
        truncated = jnp.zeros((), bool)
    else:
        truncated = state2.time >= max_steps
    keep = lambda new, old: jnp.where(alive, new, old)
    obs = jax.tree.map(keep, obs2, obs)
    state = jax.tree.map(keep, state2, state)
    step = Step(state, reward, terminated, truncated & ~terminated, info, alive)
    return (obs, state, alive & ~(terminated | truncated)), step


def rollout(env, env_params, policy: Callable, obs, state, keys, *, max_steps=None):
    """One episode from (``obs``, ``state``), one step per key of ``keys``
    (len(keys) steps; with ``max_steps`` it also ends at the time limit).
    Returns ((obs, state, alive) at the end, :class:`Step` records with a
    leading step axis)."""
    body = lambda carry, k: episode_step(env, env_params, policy, carry, k, max_steps)
    return jax.lax.scan(body, (obs, state, jnp.ones((), bool)), keys)


# ---------------------------------------------------------------- evaluation


def evaluate(env, env_params, policy: Callable, key, num_episodes: int = EPISODES):
    """Roll out ``num_episodes`` episodes with a deterministic ``policy(obs)``.

    Pure and jittable (a fixed-length ``lax.scan`` of ``max_steps_in_episode``
    steps with a per-episode ``alive`` mask, no auto-reset), so it runs inside
    the training loop. Works on any gymnax env (its state has ``time``, its
    params ``max_steps_in_episode``). Episode i resets with the first half
    of ``split(split(key, num_episodes)[i])`` and steps with splits of the
    second. Returns means over episodes of: return, length, the fractions
    ended by termination / truncation and, where the env's info has them
    (:func:`terminal_info_metrics`), the terminal-state metrics: for the
    laser MDPs the L1 (``l1_T``), FWHM (``fwhm_T``, ps) and peak-intensity
    ratio (``x_T``) of the state after the last action.
    """
    max_steps = env_params.max_steps_in_episode
    keys = jax.random.split(key, num_episodes)
    info_metrics = terminal_info_metrics(env, env_params)
    info_keys = tuple(info_metrics)
    info_shapes = _step_info_shapes(env, env_params)

    def one_episode(k):
        k_reset, k_steps = jax.random.split(k)
        obs, state = env.reset_env(k_reset, env_params)

        def body(carry, k_step):
            episode, ret, length, last = carry
            episode, step = episode_step(env, env_params, policy, episode, k_step, max_steps)
            alive = step.alive
            ret = ret + jnp.where(alive, step.reward, 0.0)
            length = length + alive.astype(jnp.int32)
            cur = tuple(step.info[k] for k in info_keys) + (step.terminated, step.truncated)
            last = jax.tree.map(lambda new, old: jnp.where(alive, new, old), cur, last)
            return (episode, ret, length, last), None

        f = jnp.zeros((), jnp.float32)
        b = jnp.zeros((), bool)
        last = tuple(jnp.zeros((), info_shapes[k].dtype) for k in info_keys) + (b, b)
        init = ((obs, state, jnp.ones((), bool)), f, jnp.zeros((), jnp.int32), last)
        (_, ret, length, last), _ = jax.lax.scan(body, init, jax.random.split(k_steps, max_steps))
        return (ret, length) + tuple(last)

    out = jax.vmap(one_episode)(keys)
    names = BASE_EVAL_KEYS[:2] + tuple(info_metrics.values()) + BASE_EVAL_KEYS[2:]
    return {name: jnp.mean(v.astype(jnp.float32)) for name, v in zip(names, out)}


def episode_states(env, env_params, policy: Callable, key, num_episodes: int, num_steps: int):
    """The env states of ``num_episodes`` deterministic episodes from rho_0
    after 0, 1, ..., ``num_steps`` actions (frozen at the terminal state once
    terminated; the time limit does not stop them, so keep ``num_steps <=
    max_steps_in_episode``): the env-state pytree with leading axes
    (num_episodes, num_steps + 1). Episode i resets with ``k =
    split(key, num_episodes)[i]`` itself and steps with ``split(k,
    num_steps)``."""

    def episode(k):
        obs, state = env.reset_env(k, env_params)
        _, steps = rollout(env, env_params, policy, obs, state, jax.random.split(k, num_steps))
        return jax.tree.map(lambda s0, traj: jnp.concatenate([s0[None], traj]), state, steps.state)

    return jax.vmap(episode)(jax.random.split(key, num_episodes))


def survives(env, env_params, policy: Callable, obs, states, key, num_steps: int | None = None):
    """Whether episodes started from (``obs``, ``states``) (observations and
    env states with a leading batch axis; for the laser MDPs' knob
    observation ``obs = states.state``) are still running after
    ``num_steps`` steps (default ``max_steps_in_episode``) of
    ``policy(obs)``: a bool per start. Every start steps with the same
    ``split(key, num_steps)`` (the laser steps are deterministic); only
    termination ends an episode."""
    num_steps = int(env_params.max_steps_in_episode) if num_steps is None else num_steps
    keys = jax.random.split(key, num_steps)

    def one(obs, state):
        (_, _, alive), _ = rollout(env, env_params, policy, obs, state, keys)
        return alive

    return jax.vmap(one)(obs, states)


def ood_env_params(env_params):
    """env_params with Sigma_test = 50 Sigma (the paper's out-of-distribution test)."""
    if not hasattr(env_params, "init_variance"):
        raise ValueError(
            "eval_ood=True needs laser env params with an init_variance field; "
            f"{type(env_params).__name__} has none"
        )
    from temporl_jax.envs import ood_params

    return ood_params(env_params)


# ---------------------------------------------------------------- grids of env params


def stack_params(params_list: Sequence) -> tuple[Any, Any]:
    """Env params (of one structure) -> (one params with a leading axis on
    the leaves that differ between them, the ``vmap`` in_axes: 0 there, None
    on the leaves shared by all, such as the pulse model, kept once)."""
    leaves = [jax.tree.leaves(p) for p in params_list]
    treedef = jax.tree.structure(params_list[0])
    stacked, axes = [], []
    for i, first in enumerate(leaves[0]):
        column = [np.asarray(lv[i]) for lv in leaves]
        if all(c.shape == column[0].shape and np.array_equal(c, column[0]) for c in column[1:]):
            stacked.append(first)
            axes.append(None)
        else:
            stacked.append(jnp.stack([jnp.asarray(c) for c in column]))
            axes.append(0)
    return jax.tree.unflatten(treedef, stacked), jax.tree.unflatten(treedef, axes)


def cell_params(params, b_grid, gdd_grid) -> tuple[Any, Any]:
    """The laser env params of every cell of a (B-integral x compressor GDD)
    grid, len(b_grid) * len(gdd_grid) cells B-major (the other laser
    parameters as in ``params``), as :func:`stack_params` gives them."""
    from temporl_jax.envs import make_params

    return stack_params([make_params(params, b_integral=float(b), compressor_gdd_ps2=float(g))
                         for b in b_grid for g in gdd_grid])


def evaluate_grid(env, act: Callable, states, cells, cell_axes, key, episodes: int = EPISODES,
                  metrics: Sequence[str] | None = None) -> dict:
    """Means over ``episodes`` deterministic episodes of ``act(state, obs)``
    for every seed (leading axis of ``states``) and cell (``cells``,
    ``cell_axes`` from :func:`cell_params`): {metric: (seeds, cells) numpy
    array}, the metrics of :func:`evaluate` (those of ``metrics`` only, where
    given and the env reports them). One jit: ``lax.map`` over seeds, ``vmap``
    over cells and episodes; the same ``key`` for every seed and cell, so the
    same episode starts everywhere. The cells are arguments of that jit, so
    their ``max_steps_in_episode`` must be a static field (as the laser
    MDPs')."""

    def one_cell(state, params):
        m = evaluate(env, params, lambda obs: act(state, obs), key, episodes)
        return m if metrics is None else {k: m[k] for k in metrics if k in m}

    @jax.jit
    def run(states, cells):
        return jax.lax.map(lambda s: jax.vmap(one_cell, in_axes=(None, cell_axes))(s, cells), states)

    return {k: np.asarray(v) for k, v in jax.device_get(run(states, cells)).items()}
