"""The batched driver: a registered controller from many starts on a plant's runs, in one program.

``run_batch(name, setup, plant, starts, key, loaded, draws=)`` runs the controller ``name``
(``temporl_jax.controllers``) on every run of the ``plant`` (``temporl_jax.laser.plant``: a plant of n keys is
n runs of one laser, each its own xi path, ``plant.schedule``) from every start (S, 3), each shot fired on
the plant (its model and knob bounds) and read through its sensors (relative noise ``plant.noise_rel`` on
the scalar readings, a FROG trace with ``plant.peak_counts`` counts at its peak, 0: noiseless), and
returns the knobs of every shot (runs, starts, shots, 3) and the true x there. Each kind's program is one
``jit(vmap(lax.scan))`` over the same pure init / ask / tell the laser loop runs one shot at a time: the
baselines' ``core.run``, the model-based ``model_based.drive``, a policy's ``policy.drift_rollout``; an
oracle steps safely toward the optimum at the xi it is given. ``setup``: ``{"model", "table"}``, the
controller's twin (its PulseModel and ``drift.OptimumTable``, used by ``model:*`` and the oracles).

Where each reading's noise comes from (``draws``):

- ``"plant"``: the laser loop's schedule: shot t of run r is read through ``plant.read`` from
  ``plant.reading_key(plant_r, t)`` = ``fold_in(noise_key_r, t)``, exactly as the simulated laser reads
  it (``control.simlaser``), so a laser-loop run with the controller seeded by ``fold_in(key, r)`` and
  this run's plant gives this run's shots bit for bit. The starts of one run share the run's
  readings' noise (one laser, one sensor: the starts differ only in where the stretcher begins).
- ``"unit"`` (the default): the studies' committed draw, each driver's own from ``key`` (the
  baselines' ``DriftingProblem`` noise, the model-based driver's shot keys, the rollout's keys), kept
  so that the committed drift units stay bit-identical; moving the drift study to ``"plant"`` changes
  every noisy unit by construction (a new draw of the same noise).

A policy runs on ``"plant"`` draws only on a noiseless plant (``drift_rollout`` draws its own noise); a
camera with faults (``plant.faults``) is not read here yet: both refused by name.
"""

from __future__ import annotations

import functools

import numpy as np


__all__ = ["run_batch", "DRAWS", "true_x", "plant_paths", "plant_problem", "policy_paths"]


@functools.lru_cache(maxsize=None)
def _true_x_program():
    import jax

    from temporl_jax.baselines import laser_x

    def one_run(problem, lasers, points):  # points (starts, shots, 3); lasers leaves (shots,)
        per_shot = jax.vmap(lambda laser, s: laser_x(problem._replace(laser=laser), s), in_axes=(0, 0))
        return jax.vmap(per_shot, in_axes=(None, 0))(lasers, points)

    return jax.jit(one_run)


def true_x(problem, path, points):
    """x of every shot (starts, shots) at its knobs ``points`` (starts, shots, 3) on the laser path (leaves (shots,))."""
    return _true_x_program()(problem, path, points)


def _per_seed(lasers):
    import jax

    for s in range(np.shape(lasers.b_integral)[0]):
        yield s, jax.tree.map(lambda a: a[s], lasers)


def plant_problem(plant):
    """The plant as the baselines' objective (``baselines.LaserProblem``: its model and knob bounds)."""
    from temporl_jax.baselines import laser_problem

    return laser_problem(plant.model, plant.laser0, plant.low_ps, plant.high_ps)


def plant_paths(plant):
    """xi of every shot of every run (leaves (runs, shots)): a plant of one key is one run."""
    import jax

    from temporl_jax.laser.plant import schedule

    path = schedule(plant)
    return jax.tree.map(lambda a: a[None], path) if np.ndim(plant.key) == 0 else path


def _run_plant(plant, r: int):
    """Run ``r`` of the plant as a plant of one run (its schedule's and its readings' key)."""
    if np.ndim(plant.key) == 0:
        return plant
    noise_key = plant.noise_key[r] if np.ndim(plant.noise_key) else plant.noise_key
    return plant.replace(key=plant.key[r], noise_key=noise_key)


def run_baseline(method: str, plant, starts, key, draws: str = "unit") -> dict:
    """A safe baseline on each run of the plant: knobs (runs, starts, shots, 3) and true x."""
    import jax
    import jax.numpy as jnp

    from temporl_jax import baselines as BL

    lasers, base = plant_paths(plant), plant_problem(plant)
    shots = np.shape(lasers.b_integral)[1]
    points, xs = [], []
    for s, path in _per_seed(lasers):
        sensor = _run_plant(plant, s) if draws == "plant" else None
        problem = BL.DriftingProblem(base, path, jnp.asarray(plant.noise_rel, jnp.float32), sensor)
        tr = BL.run_method(method, BL.laser_x, problem, starts, jax.random.fold_in(key, s), shots, safe=True)
        points.append(np.asarray(tr.points))
        xs.append(np.asarray(true_x(base, path, tr.points)))
    return {"points": np.stack(points), "x": np.stack(xs)}


def _study_shot(settings, side, laser, state, key, t):
    """A model-based shot fired on the plant (``side``: the twin with the plant's model and knob bounds), read
    with the driver's own draw from ``key`` (``draws="unit"``)."""
    from temporl_jax.baselines import model_based as MB

    return MB.shoot_twin(settings, side, laser, state, key)


def _plant_shot(settings, plant, laser, state, key, t):
    """A model-based shot fired on the plant and read through its sensors from ``reading_key(plant, t)``, as
    the simulated laser reads it (``draws="plant"``): (x, FWHM) or the trace, and the true x."""
    import jax.numpy as jnp

    from temporl_jax.baselines import model_based as MB
    from temporl_jax.laser.plant import read, reading_key

    y, x = MB.reading(plant.model, laser, state, plant.low_ps, plant.high_ps, settings.readings)
    if settings.readings == "frog":
        return read(plant, reading_key(plant, t), x, x, y)[2], x  # the trace's draw is the camera's alone
    fwhm, x_read, _ = read(plant, reading_key(plant, t), y[1], y[0])
    return jnp.stack([x_read, fwhm]), x


def run_model(readings: str, setup, plant, starts, key, draws: str = "unit") -> dict:
    """The model-based controller (twin: ``setup``'s) on each run of the plant (``readings``: "scalar" or
    "frog"), every shot fired on the plant; its twin assumes the plant's scalar noise (at least 0.5 %)."""
    import jax
    import jax.numpy as jnp

    from temporl_jax.baselines import model_based as MB

    settings = MB.Settings(readings=readings, rel_noise=max(plant.noise_rel, 0.005))
    sensor = MB.Sensor(rel_std=plant.noise_rel, peak_counts=plant.peak_counts,
                       background_counts=plant.background_counts)
    twin = MB.make_twin(settings, setup["model"], setup["table"], sensor=sensor)
    starts = jnp.asarray(starts, jnp.zeros(()).dtype)
    points, xs = [], []
    for s, path in _per_seed(plant_paths(plant)):
        keys = jax.random.split(jax.random.fold_in(key, s), starts.shape[0])
        if draws == "plant":
            tr = MB.drive(settings, twin, path, starts, keys, shoot=_plant_shot, side=_run_plant(plant, s))
        else:
            bounds = twin.table._replace(low_ps=plant.low_ps, high_ps=plant.high_ps)
            tr = MB.drive(settings, twin, path, starts, keys, shoot=_study_shot,
                          side=twin._replace(model=plant.model, table=bounds))
        points.append(np.asarray(tr.points))
        xs.append(np.asarray(tr.values))
    return {"points": np.stack(points), "x": np.stack(xs)}


@functools.lru_cache(maxsize=4)
def _oracle_program(lag: int):
    import jax
    import jax.numpy as jnp

    from temporl_jax.baselines.core import SAFE_STEP
    from temporl_jax.laser.drift import table_state

    def one_path(table, path, starts):  # path leaves (shots,), starts (n, 3) -> points (n, shots, 3)
        aims = table_state(table, path)[jnp.maximum(jnp.arange(path.b_integral.shape[0]) - lag, 0)]

        def shot(p, aim):  # each knob by at most SAFE_STEP toward its aim (within safe_step's bound, 1e-5 looser)
            q = p + jnp.clip(aim - p, -SAFE_STEP, SAFE_STEP)
            return q, q

        def per_start(s0):
            return jnp.concatenate([s0[None], jax.lax.scan(shot, s0, aims[1:])[1]], axis=0)

        return jax.vmap(per_start)(starts)

    return jax.jit(one_path)


def run_oracle(lag: int, setup, plant, starts) -> dict:
    """A reference, not a controller a laser has: it knows xi of shot t - ``lag`` exactly and moves
    safely toward that laser's optimum (``drift.table_state``). ``lag`` 0 is the ceiling of every safe
    controller (x*(xi_t) reached as fast as 10 % steps allow); ``lag`` 1 knows all the past and nothing
    of the next step: on a random walk that step is unknown until its shot is read, so no causal
    controller is expected to beat it by more than what a setting robust to the step gains."""
    points, xs, base = [], [], plant_problem(plant)
    for _, path in _per_seed(plant_paths(plant)):
        pts = _oracle_program(lag)(setup["table"], path, starts)
        points.append(np.asarray(pts))
        xs.append(np.asarray(true_x(base, path, pts)))
    return {"points": np.stack(points), "x": np.stack(xs)}


@functools.lru_cache(maxsize=8)
def _policy_program(env, act, noise: float, peak_counts: float, background_counts: float):
    import jax

    from temporl_jax.baselines.policy import drift_rollout

    one = functools.partial(drift_rollout, env, act=act, noise_rel=noise, peak_counts=peak_counts,
                            background_counts=background_counts)

    def runs(params, states, lasers, starts, keys):  # seeds x starts
        per_start = jax.vmap(lambda st, la, s0, k: one(params, agent_state=st, lasers=la, start=s0, key=k),
                             in_axes=(None, None, 0, 0))
        return jax.vmap(per_start, in_axes=(0, 0, None, 0))(states, lasers, starts, keys)

    return jax.jit(runs)


def policy_paths(plant, rows):
    """The plant's run i % runs for the policy's training seed ``rows[i]`` (leaves (len(rows), shots))."""
    import jax

    return jax.tree.map(lambda a: a[np.arange(len(rows)) % a.shape[0]], plant_paths(plant))


def run_policy(loaded, rows, plant, starts, key) -> dict:
    """An RL policy (a ``runner.LoadedRun``): its training seed i (``rows``) on the plant's run i (``policy_paths``)."""
    import jax

    states = jax.tree.map(lambda x: x[np.asarray(rows)], loaded.states)
    n = len(rows)
    lasers = policy_paths(plant, rows)
    keys = jax.vmap(lambda k: jax.random.split(k, starts.shape[0]))(jax.random.split(key, n))
    prog = _policy_program(loaded.env, loaded.trainer.act, float(plant.noise_rel), float(plant.peak_counts),
                           float(plant.background_counts))
    knobs, x, fwhm, term = jax.device_get(prog(loaded.env_params, states, lasers, starts, keys))
    return {"points": np.concatenate([np.broadcast_to(np.asarray(starts)[None, :, None], knobs.shape[:2] + (1, 3)),
                                      knobs], axis=2), "x": x, "terminated": term, "starts_in_points": True}


DRAWS = ("unit", "plant")


def run_batch(name: str, setup, plant, starts, key, loaded=None, rows=None, *, draws: str = "unit") -> dict:
    """The registered controller ``name`` (module docstring) on the ``plant``'s runs; an ``rl:`` one needs
    ``loaded`` (its LoadedRun) and ``rows`` (its training seeds, one per run); ``draws``: where the readings'
    noise comes from (module docstring). ValueError for an unknown name or draws, a camera with faults, or a
    policy on ``"plant"`` draws of a noisy plant."""
    from temporl_jax.laser.plant import has_faults
    from temporl_jax.controllers import ORACLES, resolve

    entry = resolve(name)
    if draws not in DRAWS:
        raise ValueError(f"draws must be one of {DRAWS}, got {draws!r}")
    if has_faults(plant):
        raise ValueError(f"{name}: the batched driver reads through a fault-free camera; the plant's faults "
                         f"{plant.faults} are for the laser loop")
    if entry.kind == "baseline":
        return run_baseline(entry.id, plant, starts, key, draws)
    if entry.kind == "model":
        return run_model(entry.id, setup, plant, starts, key, draws)
    if entry.kind == "oracle":
        return run_oracle(ORACLES[entry.name], setup, plant, starts)
    if loaded is None or rows is None:
        raise ValueError(f"{name}: an RL policy runs from its loaded run and training seeds (loaded=, rows=)")
    if draws == "plant" and (plant.noise_rel > 0 or plant.peak_counts > 0):
        raise ValueError(f"{name}: a policy's rollout draws its own reading noise; draws='plant' needs a "
                         f"noiseless plant (noise_rel 0, peak_counts 0), got {plant.noise_rel}, {plant.peak_counts}")
    return run_policy(loaded, rows, plant, starts, key)
