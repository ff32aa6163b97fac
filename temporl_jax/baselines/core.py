"""The shot loop every baseline shares: ask, (ramp,) shoot, tell.

A *shot* is one evaluation of the model, ``objective(problem, state)``, at a
point of the normalised control cube [0, 1]^3 (what firing the laser once
and measuring its pulse costs on hardware). A method is a pure ask/tell state
machine (``Method``); ``run`` drives it for a fixed number of shots from a
batch of starts, one ``jit(vmap(scan))`` for all starts, and records every
shot (``Trace``). Shot 1 is the start itself: every method first measures
where the laser is.

Unconstrained, the shot lands where the method asks (clipped into the cube,
the feasible region). Safe (``safe=True``), no knob ever moves by more than
``SAFE_STEP`` = 10% of its range (0.1 in normalised units) between two
successive shots, the agents' constraint: a method's safe variant proposes
reachable points by design (BO maximises its acquisition over the box of
half-width 0.1 around the last shot, random search samples near its
incumbent, gradient steps are clipped), and whatever still lies farther
away (a Nelder-Mead reflection, a CMA-ES candidate) is reached by *ramping*:
the laser moves 0.1 at most per knob and shot towards the target, each ramp
shot is a real shot (measured, counted, in the trace with ``arrived`` False)
and the method is told the value only once its own point is reached (BO and
random search learn from every shot they see).
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from temporl_jax.physics import constants as K
from temporl_jax.physics.pulse import LaserParams, PulseModel, denormalise, pulse_metrics
from temporl_jax.laser.sensors import scalar_noise

__all__ = ["SAFE_STEP", "SAFE_LIMIT", "Method", "Trace", "LaserProblem", "DriftingProblem", "laser_x",
           "laser_problem", "run", "tree_select", "safe_step"]

SAFE_STEP = 0.1  # the machine-safety limit: 10% of each knob's range per shot
# What the ramp and the safe proposals use: a hair under 0.1, so that float32
# rounding of prev + step - prev never lands above 0.1.
SAFE_LIMIT = SAFE_STEP * (1.0 - 1e-5)


class Method(NamedTuple):
    """An optimiser as a pure ask/tell state machine over [0, 1]^3 (maximising).

    - ``init(key, x0, v0, g0) -> state``: after the first shot, at the start
      x0 (value v0; gradient g0, zeros unless ``needs_grad``);
    - ``ask(state, prev, key) -> target``: the point it wants shot next
      (``prev``: the last shot's point);
    - ``tell(state, point, value, grad, arrived) -> state``: a shot's result;
      ``arrived`` is False for a ramp shot on the way to ``target`` (safe
      variants only), after which ``ask`` must return the same target again
      unless the method uses every observation (``ask`` draws with a fresh
      key each shot, so stochastic methods must propose reachable points).
    """

    name: str
    init: Callable
    ask: Callable
    tell: Callable
    needs_grad: bool = False


class Trace(NamedTuple):
    """Every shot of a batch of runs: leading axes (starts, shots)."""

    points: Any  # (S, B, 3) normalised knobs of each shot
    values: Any  # (S, B) objective at each shot
    arrived: Any  # (S, B) bool: the shot was the method's own point (False: a ramp shot)


class LaserProblem(NamedTuple):
    """The laser as an objective: ``laser_x(problem, state)`` = x = PI / PI_TL."""

    model: PulseModel
    laser: LaserParams
    low_ps: jax.Array
    high_ps: jax.Array


class DriftingProblem(NamedTuple):
    """A laser that moves from shot to shot, read with noise: shot t (0-based)
    fires at ``lasers`` row t (LaserParams with leaves (shots,)), and the method
    is told ``objective * (1 + noise_rel * eps)``, eps standard normal, drawn
    afresh per shot and per run (from the run's key); or, given ``sensor`` (a
    ``laser.plant.Plant`` of one run), the x its sensors read of the objective
    from ``reading_key(sensor, t)``, as the simulated laser reads shot t (every
    start of the run the same draw). The trace records the values the method
    saw; score the shots against the truth from their points (``laser_x`` at
    each shot's laser)."""

    base: LaserProblem  # the model and the knob bounds (its laser is not used)
    lasers: LaserParams  # leaves (shots,)
    noise_rel: jax.Array  # () relative standard deviation of a reading
    sensor: Any = None  # a Plant of one run whose sensors read every shot (None: the run's own draw)

    def at(self, t) -> LaserProblem:
        return self.base._replace(laser=jax.tree.map(lambda a: a[t], self.lasers))


def laser_problem(model: PulseModel, laser: LaserParams | None = None, low_ps=K.BOUNDS_LOW_PS,
                  high_ps=K.BOUNDS_HIGH_PS) -> LaserProblem:
    return LaserProblem(model, LaserParams() if laser is None else laser, jnp.asarray(low_ps),
                        jnp.asarray(high_ps))


def laser_x(problem: LaserProblem, state):
    """One laser shot at the normalised ``state``: its peak-intensity ratio x."""
    control = denormalise(state, problem.low_ps, problem.high_ps)
    return pulse_metrics(problem.model, problem.laser, control, with_l1=False, with_fwhm=False).x


def tree_select(pred, on_true, on_false):
    """``where(pred, a, b)`` leaf by leaf (a scalar ``pred``): lax.cond without branches."""
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


def safe_step(target, prev):
    """The one safe-step rule: the knobs of the next shot towards ``target`` from the last shot's ``prev``.

    ``target`` is clipped into the cube; where every knob is within ``SAFE_LIMIT`` of ``prev`` the shot lands
    there (``arrived``), otherwise each knob ramps by at most ``SAFE_LIMIT`` towards it (a ramp shot).
    Returns (point, arrived, the clipped target); the batched shot loop and the laser loop both call it."""
    target = jnp.clip(target, 0.0, 1.0).astype(prev.dtype)
    d = target - prev
    arrived = jnp.all(jnp.abs(d) <= SAFE_LIMIT)
    ramp = jnp.clip(prev + jnp.clip(d, -SAFE_LIMIT, SAFE_LIMIT), 0.0, 1.0)
    return jnp.where(arrived, target, ramp), arrived, target


def _run_one(method: Method, objective, budget: int, safe: bool, problem, x0, key):
    drifting = isinstance(problem, DriftingProblem)  # static: the fixed laser's program is unchanged
    k_noise = jax.random.fold_in(key, 0x6E6F) if drifting else None

    def evaluate(s, t):
        p = problem.at(t) if drifting else problem
        if method.needs_grad:
            v, g = jax.value_and_grad(objective, argnums=1)(p, s)
        else:
            v, g = objective(p, s), jnp.zeros_like(s)
        if drifting and problem.sensor is not None:
            from temporl_jax.laser.plant import read, reading_key

            v = read(problem.sensor, reading_key(problem.sensor, t), jnp.zeros_like(v), v)[1]  # x alone is read
        elif drifting:
            v = scalar_noise(jax.random.fold_in(k_noise, t), v, problem.noise_rel)
        return v, g

    x0 = jnp.clip(x0, 0.0, 1.0)
    v0, g0 = evaluate(x0, 0)
    k_init, k_loop = jax.random.split(key)
    state = method.init(k_init, x0, v0, g0)

    def body(carry, inputs):
        (state, prev), (k, t) = carry, inputs
        target = method.ask(state, prev, k)
        if safe:
            point, arrived, _ = safe_step(target, prev)
        else:
            point, arrived = jnp.clip(target, 0.0, 1.0).astype(x0.dtype), jnp.asarray(True)
        v, g = evaluate(point, t)
        state = method.tell(state, point, v, g, arrived)
        return (state, point), (point, v, arrived)

    shots = jnp.arange(1, budget)
    _, (pts, vals, arr) = jax.lax.scan(body, (state, x0), (jax.random.split(k_loop, budget - 1), shots))
    return Trace(points=jnp.concatenate([x0[None], pts]), values=jnp.concatenate([v0[None], vals]),
                 arrived=jnp.concatenate([jnp.ones((1,), bool), arr]))


@functools.partial(jax.jit, static_argnames=("method", "objective", "budget", "safe"))
def _run_batch(method, objective, budget, safe, problem, starts, key):
    keys = jax.random.split(key, starts.shape[0])
    return jax.vmap(_run_one, in_axes=(None, None, None, None, None, 0, 0))(
        method, objective, budget, safe, problem, starts, keys)


def run(method: Method, objective: Callable, problem, starts, key, budget: int, *, safe: bool = False) -> Trace:
    """``budget`` shots of ``method`` from every row of ``starts`` (S, 3).

    ``objective(problem, state) -> scalar`` (maximised; a module-level function,
    since it is a static argument of the jit), ``problem`` its data (a
    pytree: ``LaserProblem`` for the laser). ``key``: one typed or raw PRNG key
    for the whole batch (start i gets the i-th of ``split(key, S)``), so a
    run is a deterministic function of its key. Returns a Trace of device
    arrays."""
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 2:
        raise ValueError(f"budget must be an integer >= 2 shots, got {budget!r}")
    starts = jnp.asarray(starts, jnp.zeros(()).dtype)
    if starts.ndim != 2 or starts.shape[1] != 3:
        raise ValueError(f"starts must be shaped (S, 3), got {starts.shape}")
    if isinstance(problem, DriftingProblem):
        shots = {np.shape(v)[0] if np.ndim(v) else None for v in jax.tree.leaves(problem.lasers)}
        if shots != {budget}:
            raise ValueError(f"a DriftingProblem needs one laser per shot: leaves ({budget},), got lengths {shots}")
    return _run_batch(method, objective, int(budget), bool(safe), problem, starts, key)
