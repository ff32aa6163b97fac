"""temporl_jax.agents.evaluate: deterministic episodes that stop at termination.

The scans are checked against plain Python loops that step the env one jitted
step at a time and stop at the end of the episode; the grid evaluation's vmap
over cells against one evaluation per cell. PointProbe with a small
``terminate_distance`` gives episodes that end both ways: with steps of half
the cube, the policy drives starts with x > 0.75 into the (1, 1, 1) corner,
0.52 from the target (past the 0.45 limit: terminated), and takes the others
to within 0.35 of the target at once, then onto it (time limit).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from temporl_jax.agents import evaluate as ev
from temporl_jax.envs.probe import PointProbe, ProbeParams



@struct.dataclass
class Params(ProbeParams):
    # static, as the laser MDPs' (a traced episode length cannot size the scans under jit)
    max_steps_in_episode: int = struct.field(pytree_node=False, default=12)


ENV = PointProbe()
PARAMS = Params(target=jnp.full((3,), 0.7, jnp.float32), step_fraction=0.5, terminate_distance=0.45)
EPISODES = 16


def policy(obs, target=0.7):
    corner = jnp.ones_like(obs)
    home = jnp.clip((target - obs) / 0.5, -1.0, 1.0)
    return jnp.where(obs[0] > 0.75, corner, home)


def creep(obs):  # 0.05 a step towards the corner: from 0.75 past the limit on the 5th step
    return jnp.full_like(obs, 0.1)


_step = jax.jit(ENV.step_env)


def python_episode(obs, state, keys, max_steps=None, params=PARAMS, policy=policy):
    """One episode stepped from Python until it terminates (or, with max_steps,
    reaches the time limit): (return, length, terminated, truncated, last info, states after each step)."""
    ret, length, states, info, term, trunc = 0.0, 0, [], None, False, False
    for k in keys:
        obs, state, reward, term, info = _step(k, state, policy(obs), params)
        ret += float(reward)
        length += 1
        states.append(state)
        trunc = max_steps is not None and int(state.time) >= max_steps and not bool(term)
        if bool(term) or trunc:
            break
    return ret, length, bool(term), trunc, info, states


def test_evaluate_matches_a_python_loop():
    key = jax.random.key(3)
    m = jax.jit(lambda k: ev.evaluate(ENV, PARAMS, policy, k, EPISODES))(key)
    assert set(m) == set(ev.EVAL_KEYS)  # the probe reports the laser metrics too
    rows = []
    for k in jax.random.split(key, EPISODES):
        k_reset, k_steps = jax.random.split(k)
        obs, state = ENV.reset_env(k_reset, PARAMS)
        keys = jax.random.split(k_steps, PARAMS.max_steps_in_episode)
        rows.append(python_episode(obs, state, keys, PARAMS.max_steps_in_episode))
    terminated = np.array([r[2] for r in rows])
    assert 0 < terminated.sum() < EPISODES, terminated  # both endings are exercised
    np.testing.assert_allclose(m["return"], np.mean([r[0] for r in rows]), rtol=1e-5)
    np.testing.assert_allclose(m["length"], np.mean([r[1] for r in rows]))
    np.testing.assert_allclose(m["terminated"], terminated.mean())
    np.testing.assert_allclose(m["truncated"], np.mean([r[3] for r in rows]))
    np.testing.assert_allclose(m["terminated"] + m["truncated"], 1.0)
    for name, info_key in (("x_T", "x"), ("fwhm_T", "fwhm_ps"), ("l1_T", "l1")):
        np.testing.assert_allclose(m[name], np.mean([float(r[4][info_key]) for r in rows]), rtol=1e-5)


def test_terminal_info_metrics_are_what_the_env_reports():
    assert ev.terminal_info_metrics(ENV, PARAMS) == ev.LASER_INFO_METRICS

    class Named(PointProbe):
        eval_info_metrics = {"x": "x_T", "missing": "never"}

    assert ev.terminal_info_metrics(Named(), PARAMS) == {"x": "x_T"}


def test_rollout_freezes_at_the_terminal_state():
    obs, state = ENV.reset_env(jax.random.key(0), PARAMS)
    obs, state = jnp.full((3,), 0.75), state.replace(position=jnp.full((3,), 0.75))
    keys = jax.random.split(jax.random.key(1), 10)
    (obs_T, state_T, alive), steps = jax.jit(lambda o, s: ev.rollout(ENV, PARAMS, creep, o, s, keys))(obs, state)
    _, length, term, _, _, states = python_episode(obs, state, keys, policy=creep)
    assert term and not bool(alive) and length == 5
    np.testing.assert_array_equal(np.asarray(steps.alive), np.arange(10) < length)
    np.testing.assert_array_equal(np.asarray(steps.terminated)[:length], np.arange(length) == length - 1)
    for t in range(10):  # the state after each step, the terminal one from the last step on
        np.testing.assert_allclose(steps.state.position[t], states[min(t, length - 1)].position, rtol=1e-6)
    np.testing.assert_allclose(state_T.position, states[-1].position, rtol=1e-6)
    np.testing.assert_allclose(obs_T, states[-1].position, rtol=1e-6)
    assert not np.any(np.asarray(steps.truncated))  # no time limit without max_steps


def test_episode_states_from_reset():
    key = jax.random.key(5)
    steps = 10
    s = jax.jit(lambda k: ev.episode_states(ENV, PARAMS, policy, k, EPISODES, steps))(key)
    assert s.position.shape == (EPISODES, steps + 1, 3)
    for i, k in enumerate(jax.random.split(key, EPISODES)):
        obs, state = ENV.reset_env(k, PARAMS)  # the episode's key resets, its splits step
        np.testing.assert_array_equal(s.position[i, 0], state.position)
        _, length, _, _, _, states = python_episode(obs, state, jax.random.split(k, steps))
        for t in range(steps):
            np.testing.assert_allclose(s.position[i, t + 1], states[min(t, length - 1)].position, rtol=1e-6)


def test_survives_is_no_termination_in_the_episode():
    # the corner (terminates), home (survives), home (survives), the corner (terminates)
    starts = jnp.asarray([[0.9, 0.1, 0.2], [0.4, 0.6, 0.7], [0.1, 0.1, 0.1], [0.8, 0.6, 0.6]], jnp.float32)
    states = jax.vmap(lambda p: ENV.reset_env(jax.random.key(0), PARAMS)[1].replace(position=p))(starts)
    key = jax.random.key(2)
    alive = np.asarray(jax.jit(lambda o, s: ev.survives(ENV, PARAMS, policy, o, s, key))(starts, states))
    keys = jax.random.split(key, PARAMS.max_steps_in_episode)
    expected = [not python_episode(p, jax.tree.map(lambda x: x[i], states), keys)[2] for i, p in enumerate(starts)]
    np.testing.assert_array_equal(alive, expected)
    assert alive.any() and not alive.all()


def test_grid_vmap_over_cells_equals_one_evaluation_per_cell():
    targets = (0.7, 0.5, 0.3)
    cells_list = [PARAMS.replace(target=jnp.full((3,), t, jnp.float32)) for t in targets]
    cells, axes = ev.stack_params(cells_list)
    assert axes.target == 0 and axes.step_fraction is None  # only the leaves that differ are batched
    assert cells.target.shape == (3, 3) and np.ndim(cells.step_fraction) == 0
    act = lambda state, obs: policy(obs) * state  # "seeds": a scale of the action
    states = jnp.asarray([1.0, 0.5])
    key = jax.random.key(7)
    m = ev.evaluate_grid(ENV, act, states, cells, axes, key, episodes=4, metrics=("x_T", "return", "absent"))
    assert sorted(m) == ["return", "x_T"] and m["x_T"].shape == (2, 3)
    one = jax.jit(lambda s, p: ev.evaluate(ENV, p, lambda o: act(s, o), key, 4))
    for i, s in enumerate(states):
        for c, p in enumerate(cells_list):
            r = one(s, p)
            for k in ("x_T", "return"):
                np.testing.assert_allclose(m[k][i, c], float(r[k]), rtol=2e-5, atol=1e-6)
    assert not np.allclose(m["x_T"][:, 0], m["x_T"][:, 1])  # the cells differ


def test_cell_params_batch_only_the_laser():
    import temporl_jax

    _, params = temporl_jax.make("TempoRL-MDP2")
    cells, axes = ev.cell_params(params, (1.0, 2.0), (-267.422, -247.0))
    np.testing.assert_allclose(np.asarray(cells.laser.b_integral), [1, 1, 2, 2])
    np.testing.assert_allclose(np.asarray(cells.laser.compressor_gdd_ps2), [-267.422, -247, -267.422, -247],
                               rtol=1e-6)
    assert axes.laser.b_integral == 0 and axes.laser.compressor_tod_ps3 is None
    assert np.ndim(cells.model.time_ps) == 1  # the pulse model is shared, not copied per cell


def test_ood_params_need_a_laser_env():
    with pytest.raises(ValueError, match="init_variance"):
        ev.ood_env_params(PARAMS)
