"""Issue 27's env figures, each measured in one interleaved run.

``--floor``: the jitted, vmapped, auto-resetting step (params closed over, as
the trainers do; fixed inputs, a step from the reset states) of TempoRL-MDP2
and -MDP1, float32, at one batch size, full info (the default env), lean
(``full_info=False``, what training steps) and with ``fast_trig=True`` (the
opt-in polynomial sin / cos), against the FFT floor: the three FFTs a step
cannot avoid (a 5000-point ifft and fft and a 35000-point ifft) on prepared
inputs of the same batch and dtype. Goal: within 1.4x of the floor.

``--reset``: the cost of ``measure_at_reset=True`` (the first observation of
an episode holds a reading) per step against the same env without it, for the
"measured" and "frog" observations: a ``lax.scan`` of ``steps`` auto-resetting
steps with uniform random actions (episodes end and reset as in training; the
share of row-steps that end an episode is reported), MDP-2 lean on the
randomised laser of the robust study. Goal: <= +15 %.

Every case's repeats are interleaved with the others' (order alternating), so
that the ratios are taken under the same load on this shared machine: steps/s
from the best repeat's wall time; ratios: the median over repeats of the
CPU-time (``process_time``, all threads of this process) ratio to that
repeat's reference case (also given with wall time and best-of wall time).
Compile time excluded (one call before timing).
"""

from __future__ import annotations

import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import temporl_jax
from temporl_jax.physics.ranges import TRAINING_RANGES

RANDOMISED = dict(TRAINING_RANGES)  # the robust study's randomised laser
FLOOR_GOAL, RESET_GOAL = 1.4, 0.15


def _doc(i: int) -> str:
    """Paragraph ``i`` of this docstring and the one on timing, as one line each."""
    paras = __doc__.split("\n\n")
    return " ".join(p.replace("\n", " ").strip() for p in (paras[i], paras[3]))


def _timed(fn, args, n):
    c, t = time.process_time(), time.perf_counter()
    for _ in range(n):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t) / n, (time.process_time() - c) / n


def interleave(cases: dict, ref: str, repeats: int, min_time: float = 0.25):
    """{name: (fn, args, items per call)} -> ({name: figures}, calls per repeat)."""
    for fn, args, _ in cases.values():
        jax.block_until_ready(fn(*args))  # compile
    t1 = _timed(*cases[ref][:2], 2)[0]
    n = max(2, int(min_time / max(t1, 1e-6)))
    wall, cpu = {k: [] for k in cases}, {k: [] for k in cases}
    order = list(cases)
    for i in range(repeats):
        for k in order if i % 2 == 0 else order[::-1]:
            w, c = _timed(*cases[k][:2], n)
            wall[k].append(w)
            cpu[k].append(c)
    out = {}
    for k, (_, _, items) in cases.items():
        out[k] = {"steps_per_s": items / min(wall[k]), "ms_per_call": 1e3 * min(wall[k]),
                  "ratio_cpu": float(np.median(np.asarray(cpu[k]) / np.asarray(cpu[ref]))),
                  "ratio_wall": float(np.median(np.asarray(wall[k]) / np.asarray(wall[ref]))),
                  "ratio_best_of_wall": min(wall[k]) / min(wall[ref])}
    return out, n


def vmapped_step(env, params, batch):
    keys = jax.random.split(jax.random.key(0), batch)
    _, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    actions = jax.random.uniform(jax.random.key(1), (batch, 3), minval=-1, maxval=1)

    @jax.jit
    def step(keys, state, actions):
        out = jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, state, actions, params)
        return out[0], out[1], out[2]

    return step, (keys, state, actions)


def fft_floor(batch):
    rng = np.random.default_rng(0)
    x5 = jnp.asarray(rng.normal(size=(batch, 5000)) + 1j * rng.normal(size=(batch, 5000)), jnp.complex64)
    x35 = jnp.asarray(rng.normal(size=(batch, 35000)) + 1j * rng.normal(size=(batch, 35000)), jnp.complex64)
    return jax.jit(lambda a, b: (jnp.fft.ifft(a), jnp.fft.fft(a), jnp.fft.ifft(b))), (x5, x35)


def scanned_steps(env, params, batch, steps):
    """A jitted scan of ``steps`` vmapped steps with random actions: (run, args);
    run returns (final state, (rewards, ended)) with ended (steps, batch)."""
    keys = jax.random.split(jax.random.key(0), batch)
    _, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)

    def body(state, k):
        ka, ks = jax.random.split(k)
        a = jax.random.uniform(ka, (batch, 3), minval=-1, maxval=1)
        _, state, r, term, trunc, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(ks, batch), state, a, params)
        return state, (r, term | trunc)

    @jax.jit
    def run(state, key):
        return jax.lax.scan(body, state, jax.random.split(key, steps))

    return run, (state, jax.random.key(3))


FLOOR_VARIANTS = {"": {}, "_lean": {"full_info": False}, "_fast_trig": {"fast_trig": True},
                  "_fast_trig_lean": {"fast_trig": True, "full_info": False}}


def bench_floor(batch: int = 64, repeats: int = 21, mdps=(2, 1), variants=tuple(FLOOR_VARIANTS),
                quiet: bool = False) -> dict:
    """MDP-2 and MDP-1 float32 steps/s against the FFT floor, default, lean and fast_trig, in one run."""
    cases = {"fft_floor": (*fft_floor(batch), batch)}
    for mdp in mdps:
        for suffix in variants:
            kw = FLOOR_VARIANTS[suffix]
            env, p = temporl_jax.make(f"TempoRL-MDP{mdp}", **kw)
            cases[f"mdp{mdp}{suffix}"] = (*vmapped_step(env, p, batch), batch)
    load = os.getloadavg()
    res, n = interleave(cases, "fft_floor", repeats)
    out = {"batch": batch, "dtype": "float32", "repeats": repeats, "calls_per_repeat": n,
           "load_average_before": list(load), "load_average_after": list(os.getloadavg()),
           "timing": _doc(1), "goal_ratio_to_floor": FLOOR_GOAL}
    for k, r in res.items():
        if k != "fft_floor":
            r["within_goal"] = bool(r["ratio_cpu"] <= FLOOR_GOAL)
        out[k] = r
        if not quiet:
            print(f"floor b{batch} {k:18s} {r['steps_per_s']:8.0f} steps/s  x floor: {r['ratio_cpu']:.3f} (cpu) "
                  f"{r['ratio_wall']:.3f} (wall) {r['ratio_best_of_wall']:.3f} (best of)", flush=True)
    return {f"floor_b{batch}": out}


def bench_reset(batch: int = 64, steps: int = 100, repeats: int = 9, observations=("measured", "frog"),
                quiet: bool = False) -> dict:
    """measure_at_reset's cost per step against the same env without it (measured, frog), one run."""
    cases, ended = {}, {}
    for obs in observations:
        for at_reset in (False, True):
            env, p = temporl_jax.make("TempoRL-MDP2", full_info=False, observation=obs,
                                      measure_at_reset=at_reset, **RANDOMISED)
            run, args = scanned_steps(env, p, batch, steps)
            name = f"{obs}{'_at_reset' if at_reset else ''}"
            ended[name] = float(np.mean(np.asarray(run(*args)[1][1])))
            cases[name] = (run, args, batch * steps)
    load = os.getloadavg()
    res, n = interleave(cases, observations[0], repeats, min_time=0.5)
    out = {"batch": batch, "scanned_steps": steps, "repeats": repeats, "calls_per_repeat": n,
           "env": "TempoRL-MDP2 lean on the randomised laser, float32, uniform random actions",
           "load_average_before": list(load), "load_average_after": list(os.getloadavg()),
           "timing": _doc(2), "goal_cost": RESET_GOAL}
    for obs in observations:
        base, at = res[obs], res[f"{obs}_at_reset"]
        cost = at["ratio_cpu"] / base["ratio_cpu"] - 1.0
        out[obs] = {"steps_per_s": base["steps_per_s"], "steps_per_s_at_reset": at["steps_per_s"],
                    "episode_end_fraction": ended[obs], "cost_at_reset_cpu": cost,
                    "cost_at_reset_wall": at["ratio_wall"] / base["ratio_wall"] - 1.0,
                    "cost_at_reset_best_of_wall": base["steps_per_s"] / at["steps_per_s"] - 1.0,
                    "within_goal": bool(cost <= RESET_GOAL)}
        if not quiet:
            r = out[obs]
            print(f"reset b{batch} {obs:9s} {r['steps_per_s']:8.0f} steps/s; measure_at_reset "
                  f"{r['steps_per_s_at_reset']:8.0f}: {100 * cost:+6.1f} % CPU per step "
                  f"({100 * r['cost_at_reset_wall']:+.1f} % wall, {100 * r['cost_at_reset_best_of_wall']:+.1f} % "
                  f"best of; episodes ended on {100 * ended[obs]:.1f} % of row-steps)", flush=True)
    return {f"reset_cost_b{batch}": out}
