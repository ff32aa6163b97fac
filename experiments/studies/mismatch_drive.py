"""Every registered controller, unchanged, on a plant that is not its twin (the mismatch study's driver).

``run_on_plant(name, setup, plant, starts, key, loaded, rows)`` returns what
``controllers.batch.run_batch`` returns (the knobs of every shot and the true x there), for a
``laser.plant.Plant`` built from a plant file (``laser.plant_file``): its own model (spectrum, shape,
the fixed optics' phase), its knobs' true ends (the stretcher's calibration), its B jitter and its
sensors' faults. The controllers' twins stay ``setup``'s (the nominal model and its x* table).

- A safe baseline or an oracle on a plant whose readings are the study's own (no jitter, a linear
  detector, a camera without faults) runs through ``run_batch`` itself: the model and knob ends are
  the plant's data already. Otherwise a baseline fires at the jittered schedule and reads x through the
  detector (``_ReadProblem``); an oracle reads nothing.
- The model-based controller fires on the plant (its ``first / ask / tell`` on its twin, each shot's
  reading made by the plant): ``run_batch``'s model driver fires on the twin's own model.
- An RL policy acts in its own env with the plant's model and knob ends (its env params), on the
  fired schedule, each reading through the plant's sensors.

The true x of a shot is the setting's x on the plant's schedule without the jitter (what the setting
is worth, not that shot's luck).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import numpy as np

__all__ = ["run_on_plant", "reads_as_study"]


def reads_as_study(plant) -> bool:
    """Whether the plant's readings are the drift study's (no jitter, linear detector, camera without faults)."""
    from temporl_jax.laser.plant import has_faults

    return not plant.b_jitter_rel and not plant.x_nonlinearity and not has_faults(plant)


def _clean(plant):
    from temporl_jax.laser.plant import NO_FAULTS

    return plant.replace(faults=NO_FAULTS, x_nonlinearity=0.0, b_jitter_rel=0.0)


class _ReadProblem(NamedTuple):
    """``baselines.LaserProblem`` with the x detector's nonlinearity (a leaf)."""

    model: Any
    laser: Any
    low_ps: Any
    high_ps: Any
    nonlinearity: Any


def _read_x(problem, state):
    """x as the plant's detector reads it (before its noise)."""
    from temporl_jax.baselines import laser_x
    from temporl_jax.laser.sensors import detector_response

    return detector_response(laser_x(problem, state), problem.nonlinearity)


def _per_run(path):
    import jax

    for s in range(np.shape(path.b_integral)[0]):
        yield s, jax.tree.map(lambda a: a[s], path)


def _baseline(method, plant, starts, key):
    import jax
    import jax.numpy as jnp

    from temporl_jax import baselines as BL
    from temporl_jax.controllers.batch import plant_paths, plant_problem, true_x
    from temporl_jax.laser.plant import fired_schedule

    base = plant_problem(plant)
    truth, fired = plant_paths(plant), fired_schedule(plant, plant_paths(plant))
    problem0 = _ReadProblem(*base, jnp.asarray(plant.x_nonlinearity, jnp.float32))
    objective = _read_x if plant.x_nonlinearity else BL.laser_x
    problem0 = problem0 if plant.x_nonlinearity else base
    shots = np.shape(truth.b_integral)[1]
    points, xs = [], []
    for s, path in _per_run(fired):
        problem = BL.DriftingProblem(problem0, path, jnp.asarray(plant.noise_rel, jnp.float32))
        tr = BL.run_method(method, objective, problem, starts, jax.random.fold_in(key, s), shots, safe=True)
        points.append(np.asarray(tr.points))
        xs.append(np.asarray(true_x(base, jax.tree.map(lambda a: a[s], truth), tr.points)))
    return {"points": np.stack(points), "x": np.stack(xs)}


# ----------------------------------------------------------------------------- the model-based controller


class _Side(NamedTuple):
    """The plant as a shot sees it: its model, its knobs' true ends, its sensors' numbers."""

    model: Any
    low_ps: Any
    high_ps: Any
    rel_std: Any
    peak_counts: Any
    background_counts: Any


def _mb_reading(settings, side: _Side, camera, nonlinearity, laser, state, key):
    """One shot fired on the plant and read by its sensors: (the reading the controller gets, the true x)."""
    import jax.numpy as jnp

    from temporl_jax.baselines import model_based as MB
    from temporl_jax.laser.sensors import camera_reading, detector_response, frog_noise, scalar_noise

    y, x = MB.reading(side.model, laser, state, side.low_ps, side.high_ps, settings.readings)
    if settings.readings == "frog":
        if camera is None:
            noisy = frog_noise(key, y, jnp.maximum(side.peak_counts, 1.0), side.background_counts)
        else:
            noisy = camera_reading(key, y, camera)
        return jnp.where(side.peak_counts > 0, noisy, y), x
    if nonlinearity:
        y = y.at[0].set(detector_response(y[0], nonlinearity))
    return scalar_noise(key, y, side.rel_std), x


def _mb_one(settings, camera, nonlinearity, twin, side, lasers, x0, key):
    """One run: shot 1 at the start, then the controller's ask, the plant's shot, its tell."""
    import jax
    import jax.numpy as jnp

    from temporl_jax.baselines import model_based as MB

    shoot = functools.partial(_mb_reading, settings, side, camera, nonlinearity)
    k0, k_loop = jax.random.split(key)
    raw0, v0 = shoot(jax.tree.map(lambda a: a[0], lasers), x0, k0)
    carry0 = MB.first(settings, twin, x0, raw0)

    def body(carry, inp):
        t, laser, k = inp
        k_shot, k_seed = jax.random.split(k)
        state, pending, _ = MB.ask(settings, twin, carry, t, k_seed)
        raw, x = shoot(laser, state, k_shot)
        return MB.tell(settings, twin, carry, pending, state, raw), (state, x)

    budget = lasers.b_integral.shape[0]
    steps = (jnp.arange(1, budget), jax.tree.map(lambda a: a[1:], lasers), jax.random.split(k_loop, budget - 1))
    _, (pts, xs) = jax.lax.scan(body, carry0, steps)
    return jnp.concatenate([x0[None], pts]), jnp.concatenate([v0[None], xs])


@functools.lru_cache(maxsize=16)
def _mb_program(settings, camera, nonlinearity: float):
    import jax

    options = {"xla_cpu_multi_thread_eigen": False} if jax.default_backend() == "cpu" else None
    one = functools.partial(_mb_one, settings, camera, nonlinearity)

    def batch(twin, side, lasers, starts, keys):
        return jax.vmap(one, in_axes=(None, None, None, 0, 0))(twin, side, lasers, starts, keys)

    return jax.jit(batch, compiler_options=options)


def _model(readings, setup, plant, starts, key):
    """The model-based controller (twin: ``setup``'s, assuming the plant's noise level as ``run_batch`` does)."""
    import jax
    import jax.numpy as jnp

    from temporl_jax.baselines import model_based as MB
    from temporl_jax.controllers.batch import plant_paths, plant_problem, true_x
    from temporl_jax.laser.plant import camera_of, fired_schedule

    settings = MB.Settings(readings=readings, rel_noise=max(plant.noise_rel, 0.005))
    sensor = MB.Sensor(rel_std=plant.noise_rel, peak_counts=plant.peak_counts, background_counts=plant.background_counts)
    twin = MB.make_twin(settings, setup["model"], setup["table"], sensor=sensor)
    side = _Side(plant.model, jnp.asarray(plant.low_ps, twin.base.dtype), jnp.asarray(plant.high_ps, twin.base.dtype),
                 *twin.sensor)
    starts = jnp.asarray(starts, jnp.zeros(()).dtype)
    prog = _mb_program(settings, camera_of(plant), float(plant.x_nonlinearity))
    truth = plant_paths(plant)
    fired = fired_schedule(plant, truth)
    points, xs = [], []
    for s, path in _per_run(fired):
        keys = jax.random.split(jax.random.fold_in(key, s), starts.shape[0])
        pts, x = prog(twin, side, path, starts, keys)
        points.append(np.asarray(pts))
        if plant.b_jitter_rel:  # the setting's worth on the laser without the shot's jitter
            x = true_x(plant_problem(plant), jax.tree.map(lambda a: a[s], truth), pts)
        xs.append(np.asarray(x))
    return {"points": np.stack(points), "x": np.stack(xs)}


# ----------------------------------------------------------------------------- RL policies


def _on_plant(loaded, plant):
    """The policy's run with its env params on the plant's laser (model and knobs' true ends)."""
    p = loaded.env_params.replace(model=plant.model, bounds_low_ps=plant.low_ps, bounds_high_ps=plant.high_ps)
    return loaded._replace(env_params=p)


def _faulty_reading(env, state, key, plant, camera):
    """The env's reading through the plant's faulty sensors: the detector's x, then the env's own noise;
    the FROG trace through the faulty camera."""
    from temporl_jax.laser.sensors import camera_reading, detector_response

    if env.observation == "measured" and plant.x_nonlinearity:
        h = state.history
        state = state.replace(history=h.at[-1, 1].set(detector_response(h[-1, 1], plant.x_nonlinearity)))
    if env.observation == "frog" and camera is not None and plant.peak_counts > 0:
        return state.replace(trace=camera_reading(key, state.trace, camera).astype(state.trace.dtype))
    return env.read_with_noise(state, key, plant.noise_rel, plant.peak_counts, plant.background_counts)


def _faulty_rollout(env, params, act, agent_state, lasers, start, key, *, plant, camera):
    """``baselines.policy.drift_rollout`` with each reading through ``_faulty_reading`` (same keys)."""
    from temporl_jax.baselines.policy import drift_rollout

    return drift_rollout(env, params, act, agent_state, lasers, start, key,
                         read=lambda state, k: _faulty_reading(env, state, k, plant, camera))


class _Readout(NamedTuple):
    """The plant's sensor numbers a policy's reading needs (static)."""

    noise_rel: float
    peak_counts: float
    background_counts: float
    x_nonlinearity: float


@functools.lru_cache(maxsize=8)
def _policy_program(env, act, readout: _Readout, camera):
    import jax

    one = functools.partial(_faulty_rollout, env, act=act, plant=readout, camera=camera)

    def runs(params, states, lasers, starts, keys):  # seeds x starts
        per = jax.vmap(lambda st, la, s0, k: one(params, agent_state=st, lasers=la, start=s0, key=k),
                       in_axes=(None, None, 0, 0))
        return jax.vmap(per, in_axes=(0, 0, None, 0))(states, lasers, starts, keys)

    return jax.jit(runs)


def _policy(loaded, rows, plant, starts, key):
    import jax

    from temporl_jax.controllers.batch import plant_problem, policy_paths, run_policy, true_x
    from temporl_jax.laser.plant import camera_of, fired_schedule

    run = _on_plant(loaded, plant)
    if reads_as_study(plant):
        return run_policy(run, rows, plant, starts, key)
    truth = policy_paths(plant, rows)
    fired = fired_schedule(plant, truth)
    n = len(rows)
    states = jax.tree.map(lambda x: x[np.asarray(rows)], run.states)
    keys = jax.vmap(lambda k: jax.random.split(k, starts.shape[0]))(jax.random.split(key, n))
    readout = _Readout(float(plant.noise_rel), float(plant.peak_counts), float(plant.background_counts),
                       float(plant.x_nonlinearity))
    prog = _policy_program(run.env, run.trainer.act, readout, camera_of(plant))
    knobs, x, _, term = jax.device_get(prog(run.env_params, states, fired, starts, keys))
    if plant.b_jitter_rel:
        base = plant_problem(plant)
        x = np.stack([np.asarray(true_x(base, jax.tree.map(lambda a: a[i], truth), knobs[i])) for i in range(n)])
    pts = np.concatenate([np.broadcast_to(np.asarray(starts)[None, :, None], knobs.shape[:2] + (1, 3)), knobs], axis=2)
    return {"points": pts, "x": x, "terminated": term, "starts_in_points": True}


def run_on_plant(name: str, setup, plant, starts, key, loaded=None, rows=None) -> dict:
    """The registered controller ``name`` on the ``plant``'s runs (module docstring)."""
    from temporl_jax.controllers import resolve
    from temporl_jax.controllers.batch import run_batch

    entry = resolve(name)
    if entry.kind == "oracle":
        return run_batch(name, setup, _clean(plant), starts, key)
    if entry.kind == "baseline":
        if reads_as_study(plant):
            return run_batch(name, setup, plant, starts, key)
        return _baseline(entry.id, plant, starts, key)
    if entry.kind == "model":
        return _model(entry.id, setup, plant, starts, key)
    if loaded is None or rows is None:
        raise ValueError(f"{name}: an RL policy runs from its loaded run and training seeds (loaded=, rows=)")
    return _policy(loaded, rows, plant, starts, key)
