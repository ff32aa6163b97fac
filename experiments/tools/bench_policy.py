"""Time to a trained policy (issue 38): wall time, CPU time and env steps until a stated quality.

    python -m experiments.bench --no-env --time-to-policy mdp2 --json results/bench.json
    python -m experiments.bench --no-env --time-to-policy frog --encoder results/encoders/frog-v1 \
        --json results/bench.json

Each case trains 5 seeds at once (``jit(vmap(train_chunk))``, as the sweep) and the cases of one
run are interleaved chunk by chunk, so the machine's load (shared, noisy) falls on all of them
alike; every chunk's wall time (compilation included: what a researcher waits for), this process's
CPU time during it, the env steps and the load average are recorded. After each chunk the case's
quality is checked and a case stops at its first chunk that meets it, or at ``--tp-max-steps``.

- ``mdp2``: SAC on TempoRL-MDP2 (gamma 0.7, c = (1, 1)), quality the paper's: median over seeds of
  the chunk's evaluation x_T (25 episodes from rho_0) >= 0.856. Cases: ``paper`` (the paper-mdp2
  preset's SAC: one gradient step of batch 128 per env step), ``utd0.5`` (gradient_steps 3: one
  per two env steps) and ``envs12`` (12 envs a seed, gradient_steps 6: the same ratio, larger
  collection batches).
- ``frog``: SAC on the drift study's FROG env (the drift preset's adaptive-frog: randomised laser,
  no termination, a reading at reset, asymmetric critic, gamma 0.9), quality the drift study's RL
  verdicts at a reduced size (:func:`drift_verdicts`): the worst still grid cell's median x / x* at
  shot 20 >= 0.95 and the B = 5 rad cell's >= 0.9, noise 0.02 (a FROG trace's counting noise),
  with the study's own lasers, starts, x* table and rollout (``baselines.policy.drift_rollout``),
  checked once the chunk's evaluation x_T (median over seeds) passes ``--tp-gate``. Cases:
  ``conv`` (today's design: the conv encoder learnt by the critic loss) and ``pretrained``
  (``agents.encoder``: the encoder pretrained on the twin's traces, frozen, the MLP SAC on its
  features), ``pretrained-utd0.5`` (the same at gradient_steps 3).
"""

from __future__ import annotations

import os
import time

import jax
import jax.numpy as jnp
import numpy as np

PAPER_X_T = 0.856  # the paper's SAC on MDP-2: median x_T 0.8559
DRIFT_STILL_GOAL, DRIFT_B_OUT_GOAL, DRIFT_B_OUT = 0.95, 0.9, 5.0
DRIFT_NOISE, DRIFT_SHOTS = 0.02, 20


def _load() -> float:
    return float(os.getloadavg()[0])


def add_options(ap):
    ap.add_argument("--time-to-policy", nargs="+", choices=["mdp2", "frog"], default=None, metavar="TASK",
                    help="issue 38: train until a stated quality (mdp2: median x_T >= 0.856; frog: the drift "
                    "study's RL verdicts at a reduced size), the current design and each candidate interleaved")
    ap.add_argument("--tp-cases", nargs="+", default=None, metavar="CASE",
                    help="with --time-to-policy: only these cases (mdp2: paper utd0.5 envs12; frog: conv "
                    "pretrained pretrained-utd0.5)")
    ap.add_argument("--tp-seeds", type=int, default=5, metavar="N", help="seeds per case (default 5)")
    ap.add_argument("--tp-max-steps", type=int, nargs="+", default=None, metavar="N",
                    help="env steps per seed a case may train (one value, or one per case; default mdp2 150000, "
                    "frog 200040)")
    ap.add_argument("--tp-gate", type=float, default=0.8, metavar="X",
                    help="frog: the median evaluation x_T at which the drift verdicts are checked (default 0.8)")
    ap.add_argument("--tp-starts", type=int, default=4, metavar="N",
                    help="frog: starts per seed and cell of the reduced drift evaluation (default 4)")
    ap.add_argument("--tp-chunk", type=int, default=None, metavar="N",
                    help="env steps per seed between quality checks (default 10002, the presets' eval_every; "
                    "rounded down to a multiple of a case's num_envs)")
    ap.add_argument("--tp-episodes", type=int, default=25, metavar="N",
                    help="evaluation episodes per chunk (default 25, the presets')")
    ap.add_argument("--encoder", metavar="DIR", default=None,
                    help="frog: the pretrained encoder's folder (python -m temporl_jax.agents.encoder)")


# ----------------------------------------------------------------------------- the cases


def mdp2_cases() -> dict:
    from experiments.engine.presets import PAPER_AGENTS
    from temporl_jax.agents import sac
    from temporl_jax.envs.registry import make

    env, params = make("TempoRL-MDP2")
    base = sac.Config(**PAPER_AGENTS["sac"]).replace(gamma=0.7, eval_episodes=25)
    cfgs = {"paper": base.replace(eval_every=10_002),
            "utd0.5": base.replace(eval_every=10_002, gradient_steps=3),
            "envs12": base.replace(eval_every=10_008, num_envs=12)}
    return {name: (cfg, env, params, None) for name, cfg in cfgs.items()}


def frog_cases(encoder_dir: str | None) -> dict:
    from experiments.engine.presets import PAPER_AGENTS
    from temporl_jax.agents import encoder as E
    from temporl_jax.agents import sac

    env, params = E.training_env()
    base = sac.Config(**PAPER_AGENTS["sac"]).replace(gamma=0.9, eval_episodes=25, eval_every=10_002,
                                                     asymmetric_critic=True, buffer_size=30_000)
    cases = {"conv": (base, env, params, None)}
    if encoder_dir is not None:
        enc, spec, _ = E.load_encoder(encoder_dir)
        wrapped = E.EncodedObservation(env, enc, spec)
        cases["pretrained"] = (base, wrapped, params, wrapped.encode)
        cases["pretrained-utd0.5"] = (base.replace(gradient_steps=3), wrapped, params, wrapped.encode)
    return cases


# ----------------------------------------------------------------------------- the drift verdicts


def drift_setup(cache_dir: str):
    """The drift study's twin and x* table (``experiments.studies.drift.build_setup``), cached in ``cache_dir``."""
    from experiments.studies import drift

    os.makedirs(cache_dir, exist_ok=True)
    return drift.build_setup(cache_dir, log=lambda *a, **k: None)


def drift_verdicts(trainer, state, env, params, encode, setup, seeds: int, starts: int, seed: int = 0) -> dict:
    """The drift study's RL goals at a reduced size: every still cell of its B x GDD grid and the
    B = 5 rad cell, ``starts`` starts (``draw_starts``) per trained seed, ``DRIFT_SHOTS`` shots,
    readings with ``DRIFT_NOISE``; the median over seeds x starts of x / x*(xi_t) at the last shot."""
    from experiments.engine.units import unit_key
    from experiments.studies import drift
    from temporl_jax.baselines.policy import drift_rollout
    from temporl_jax.laser.drift import table_x_star

    act = trainer.act if encode is None else (lambda ts, obs: trainer.act(ts, encode(obs)))
    start_knobs = drift.draw_starts(starts, seed)
    cells = drift.laser_cells(drift.B_GRID, drift.GDD_GRID, (0.0,), (0.0,), (DRIFT_B_OUT,))

    def run_cell(lasers, key):  # lasers: leaves (seeds, shots)
        def one_seed(ts, las, k):
            keys = jax.random.split(k, starts)
            return jax.vmap(lambda s, kk: drift_rollout(env, params, act, ts, las, s, kk, noise_rel=DRIFT_NOISE)[1])(
                start_knobs, keys)

        return jax.vmap(one_seed)(state, lasers, jax.random.split(key, seeds))

    run_cell = jax.jit(run_cell)
    out = {}
    for cell in cells:
        lasers = drift.schedules(cell, "none", seeds, DRIFT_SHOTS, seed)
        x = np.asarray(run_cell(lasers, unit_key(seed, f"bench/{drift.cell_name(cell)}")), np.float64)
        x_star = np.asarray(table_x_star(setup["table"], lasers), np.float64)  # (seeds, shots)
        ratio = x / x_star[:, None, :]
        out[drift.cell_name(cell)] = {"grid": bool(cell["grid"]), "median_20": float(np.median(ratio[..., -1]))}
    still = [v["median_20"] for v in out.values() if v["grid"]]
    b_out = [v["median_20"] for v in out.values() if not v["grid"]]
    worst, b5 = float(min(still)), float(b_out[0])
    return {"worst_still_20": worst, "b5_20": b5, "met": bool(worst >= DRIFT_STILL_GOAL and b5 >= DRIFT_B_OUT_GOAL),
            "cells": out}


# ----------------------------------------------------------------------------- the interleaved run


class Case:
    """One design in training: its jitted programs, its state and what it has cost so far."""

    def __init__(self, name, cfg, env, params, encode, seeds, max_steps, chunk=None, episodes=25):
        from temporl_jax.agents import runner, sac

        if chunk is not None:
            cfg = cfg.replace(eval_every=max(chunk // cfg.num_envs, 1) * cfg.num_envs)
        cfg = cfg.replace(eval_episodes=episodes)
        cfg = cfg.replace(total_timesteps=max(max_steps, cfg.eval_every))
        self.name, self.cfg, self.env, self.params, self.encode = name, cfg, env, params, encode
        self.trainer = runner.build_trainer(sac, cfg, env, params)
        self.chunk_fn = jax.jit(jax.vmap(self.trainer.train_chunk))
        self.keys = jax.random.split(jax.random.key(0), seeds)
        self.state, self.seeds, self.max_steps = None, seeds, max_steps
        self.wall = self.cpu = self.eval_wall = 0.0
        self.steps, self.chunks, self.done, self.reached, self.history = 0, 0, False, None, []

    def step(self) -> dict:
        t, c, load = time.perf_counter(), time.process_time(), _load()
        if self.state is None:
            self.state = jax.jit(jax.vmap(self.trainer.init))(self.keys)
        self.state, m = self.chunk_fn(self.state)
        jax.block_until_ready(m)
        dt, dc = time.perf_counter() - t, time.process_time() - c
        self.wall, self.cpu, self.chunks = self.wall + dt, self.cpu + dc, self.chunks + 1
        self.steps = int(np.asarray(m["env_steps"])[0])
        x_t = np.asarray(m["x_T"], np.float64)
        row = {"chunk": self.chunks, "env_steps_per_seed": self.steps, "wall_s": dt, "cpu_s": dc,
               "load_before": load, "load_after": _load(), "x_T_median": float(np.median(x_t)),
               "x_T": x_t.round(4).tolist()}
        self.history.append(row)
        return row

    def finish(self, quality: dict | None):
        self.done = True
        self.reached = quality

    def summary(self) -> dict:
        return {"reached": self.reached is not None and bool(self.reached.get("met", True)),
                "quality": self.reached, "wall_s": self.wall, "cpu_s": self.cpu, "eval_wall_s": self.eval_wall,
                "env_steps_per_seed": self.steps, "seeds": self.seeds, "chunks": self.chunks,
                "max_steps_per_seed": self.max_steps, "config": _config_dict(self.cfg),
                "observation": "encoder features" if self.encode is not None else "as the env gives it",
                "chunks_log": self.history}


def _config_dict(cfg) -> dict:
    from temporl_jax.agents.checkpoint import config_to_dict

    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in config_to_dict(cfg).items()}


def _check(task, case: Case, row, setup, args) -> dict | None:
    """The stated quality once met (a dict), else None."""
    if task == "mdp2":
        return {"met": True, "x_T_median": row["x_T_median"]} if row["x_T_median"] >= PAPER_X_T else None
    if row["x_T_median"] < args.tp_gate:
        return None
    t = time.perf_counter()
    v = drift_verdicts(case.trainer, case.state, case.env._env if case.encode else case.env, case.params,
                       case.encode, setup, case.seeds, args.tp_starts)
    case.eval_wall += time.perf_counter() - t
    row["drift"] = {k: v[k] for k in ("worst_still_20", "b5_20", "met")}
    return v if v["met"] else None


def run_task(task: str, args, log=print, progress=None) -> dict:
    """The time-to-policy entry of ``task``; ``progress(entry)`` after every chunk (e.g. to write it)."""
    cases = mdp2_cases() if task == "mdp2" else frog_cases(args.encoder)
    names = args.tp_cases or list(cases)
    unknown = [n for n in names if n not in cases]
    if unknown:
        raise ValueError(f"--tp-cases: unknown case(s) {unknown} for {task}; expected some of {list(cases)}"
                         + ("" if task == "mdp2" or args.encoder else " (the pretrained cases need --encoder DIR)"))
    default = 150_000 if task == "mdp2" else 200_040
    limits = args.tp_max_steps or [default]
    if len(limits) not in (1, len(names)):
        raise ValueError(f"--tp-max-steps: give one value or one per case ({len(names)}), got {len(limits)}")
    limits = limits * len(names) if len(limits) == 1 else limits
    setup = drift_setup(os.path.join("runs", "bench-policy")) if task == "frog" else None
    running = [Case(n, *cases[n], args.tp_seeds, lim, args.tp_chunk, args.tp_episodes) for n, lim in zip(names, limits)]
    t0 = time.perf_counter()
    while not all(c.done for c in running):
        for c in running:
            if c.done:
                continue
            row = c.step()
            q = _check(task, c, row, setup, args)
            log(f"{task}/{c.name:18s} {c.steps:7d} steps/seed  {row['wall_s']:6.1f} s  x_T {row['x_T_median']:.3f}"
                f"  load {row['load_before']:.1f}" + (f"  drift {row['drift']}" if "drift" in row else ""), flush=True)
            if q is not None or c.steps >= c.max_steps:
                c.finish(q)
            if progress is not None:  # a run cut short still leaves every chunk it finished
                progress(_entry(task, args, running, names, t0, complete=False))
    return _entry(task, args, running, names, t0, complete=True)


def _entry(task, args, running, names, t0, complete: bool) -> dict:
    out = {c.name: c.summary() for c in running}
    ref = out[names[0]]
    for s in out.values():  # ratios against the first case (the current design), taken in this run
        s["wall_ratio_vs_" + names[0]] = s["wall_s"] / ref["wall_s"] if ref["wall_s"] else None
    return {f"time_to_policy_{task}": {
        "quality": ("median over seeds of the chunk's evaluation x_T >= 0.856 (25 episodes from rho_0)"
                    if task == "mdp2" else
                    "drift verdicts, reduced: worst still B x GDD cell median x/x* at shot 20 >= 0.95 and "
                    f"B = 5 rad >= 0.9, noise {DRIFT_NOISE}, {args.tp_starts} starts per seed and cell"),
        "interleaved": "chunk by chunk, one process", "total_wall_s": time.perf_counter() - t0, "complete": complete,
        "load_average_1min": [c.history[0]["load_before"] for c in running if c.history],
        "nice": os.nice(0), "machine": machine(), "cases": out, **_encoder_entry(task, args)}}


def machine() -> dict:
    import platform

    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "jax": jax.__version__, "devices": [str(d) for d in jax.devices()]}


def _encoder_entry(task, args) -> dict:
    """The pretrained encoder's own cost and accuracy (paid once, reused by every training)."""
    if task != "frog" or not args.encoder:
        return {}
    from temporl_jax.agents.encoder import load_encoder

    meta = load_encoder(args.encoder)[2]
    keep = ("command", "wall_s", "cpu_s", "samples", "held_out", "held_out_noisy", "held_out_noiseless")
    return {"encoder": {"folder": args.encoder, **{k: meta[k] for k in keep if k in meta}}}
