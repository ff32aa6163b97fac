"""RL policies on the baselines' axes: x after k shots from the same starts.

A deployed policy needs no optimisation shots: it reads the knobs (its
observation) and moves them by at most 10% of the range per step, so shot k
is the setting after its k-th action. ``rollout`` steps the MDPs' dynamics
(``envs.laser``: next = clip(s + (-f + f (a + 1)), 0, 1), f the action
fraction, a non-finite action holding the knobs) for ``budget`` steps,
ignoring the training env's 50-step limit and its FWHM termination (on a
laser, the policy just keeps acting), and records x of every setting.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from temporl_jax.envs.laser import step_knobs
from temporl_jax.laser.sensors import FROG_BACKGROUND_COUNTS, FROG_PEAK_COUNTS
from temporl_jax.baselines.core import Trace, laser_x

__all__ = ["rollout", "drift_rollout"]


@functools.partial(jax.jit, static_argnames=("act", "budget", "objective"))
def _rollout(act, budget, objective, agent_state, problem, starts, fraction):
    f = jnp.asarray(fraction, jnp.float32)

    def step(s, _):
        a = jax.vmap(act, in_axes=(None, 0))(agent_state, s.astype(jnp.float32))
        s = jax.vmap(step_knobs, in_axes=(0, 0, None))(s, a, f)[0]
        return s, (s, jax.vmap(objective, in_axes=(None, 0))(problem, s))

    _, (pts, vals) = jax.lax.scan(step, starts, None, length=budget)
    pts, vals = jnp.swapaxes(pts, 0, 1), jnp.swapaxes(vals, 0, 1)
    return Trace(points=pts, values=vals, arrived=jnp.ones(vals.shape, bool))


def rollout(policy, problem, starts, budget: int, *, objective=laser_x, action_fraction: float | None = None) -> Trace:
    """``budget`` steps of a policy from ``agents.loading.load_policy`` (its
    ``.act`` and ``.state``, a checkpoint's or a policy export's; or any
    callable with ``.trainer.act`` and ``.state``) from every row of
    ``starts``; x from ``objective(problem, s)``. ``action_fraction``: the
    step scale (default: the policy's env's, 0.1)."""
    if action_fraction is None:
        params = getattr(policy, "env_params", None)
        action_fraction = 0.1 if params is None else float(params.action_fraction)
    starts = jnp.asarray(starts, jnp.float32)
    # an export's .state holds only the leaves act reads: trainer.act needs the whole TrainState, .act rebuilds it
    act = getattr(policy, "act", None) or policy.trainer.act
    return _rollout(act, int(budget), objective, policy.state, problem, starts, action_fraction)


def drift_rollout(env, params, act, agent_state, lasers, start, key, *, noise_rel=0.0,
                  peak_counts=FROG_PEAK_COUNTS, background_counts=FROG_BACKGROUND_COUNTS, read=None):
    """One run of a policy on a laser that moves from shot to shot.

    ``env``, ``params``: the policy's (evaluation) env and params, any
    observation; ``act(agent_state, obs) -> action``; ``lasers``: LaserParams
    with leaves (shots,), the laser of each step; ``start``: (3,) knobs. The
    policy observes what it observed in training (its first observation
    holds no reading unless its env measures at reset), each reading with the
    sensor's noise; nothing terminates (on a laser a long pulse is a weak
    pulse, not the end). Returns per step (shots,): the knobs after the
    action (shots, 3), the true x there, its FWHM (ps) and whether the
    training env would have terminated. Each reading passes the sensors as the env reads them
    (``envs.laser``'s ``read_with_noise``), or ``read(state, key) -> state`` where given (another
    laser's sensors, e.g. with faults). Pure: vmap over runs or seeds."""
    from temporl_jax.envs.laser import LaserEnvState

    if read is None:
        def read(state, key):
            return env.read_with_noise(state, key, noise_rel, peak_counts, background_counts)

    base = params.replace(xi_low=None, xi_high=None)  # each step's laser comes from ``lasers``
    first = jax.tree.map(lambda a: a[0], lasers)
    state = env.complete_state(LaserEnvState(state=jnp.asarray(start, jnp.float32), time=jnp.int32(0)),
                               base.replace(laser=first))
    if getattr(env, "measure_at_reset", False) and env.observation != "knobs":
        state = env._measure(state, env._reading(state.state, None, base.replace(laser=first)))
        state = read(state, jax.random.fold_in(key, 1 << 20))

    def step(state, inputs):
        laser, k = inputs
        p = base.replace(laser=laser)
        k_step, k_noise = jax.random.split(k)
        action = act(agent_state, env.get_obs(state, p))
        _, state, _, terminated, info = env.step_env(k_step, state, action, p)
        state = read(state, k_noise)
        return state, (state.state, info["x"], info["fwhm_ps"], terminated)

    n = jax.tree.leaves(lasers)[0].shape[0]
    _, (knobs, x, fwhm, terminated) = jax.lax.scan(step, state, (lasers, jax.random.split(key, n)))
    return knobs, x, fwhm, terminated
