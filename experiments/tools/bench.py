"""Benchmarks: environment steps/s against the FFT floor, and agent throughput.

    python -m experiments.bench                      # env steps vs FFT floor
    python -m experiments.bench --agents             # training env steps/s, 1 and 5 seeds
    python -m experiments.bench --json results/bench.json
    python -m experiments.bench --no-env --sb3 --json results/bench.json   # SB3 beside our agents
    python -m experiments.bench --no-env --pendulum --json results/bench.json
    python -m experiments.bench --no-env --robust --json results/bench.json  # issue 13's env costs

The FFT floor of one MDP step is the three FFTs it cannot avoid (a 5000-point
ifft and fft around the self-phase modulation and a 35000-point ifft to the
temporal profile) on inputs prepared beforehand, at the same batch size and
dtype. Each figure is the best of several repeats, and env and floor repeats
are interleaved so that the ratio is measured under the same machine load
(this machine is shared and noisy: compare ratios, not absolute times).

``--sb3`` trains Stable-Baselines3's SAC and PPO (the optional extra
``.[sb3]``: stable-baselines3 and a CPU torch) on TempoRL-MDP2 through the
Gymnasium adapter (``temporl_jax.adapters.gymnasium_env``, 6 envs in SB3's
DummyVecEnv) and our on-device SAC and PPO on the same env, in the same run,
with the same settings (SB3's defaults, gamma 0.7, 6 envs, 1 seed each; both
on the lean env, which skips the L1 the reward does not need), and reports
the env steps/s of each and their ratio; without stable-baselines3 it says
so and skips. ``--pendulum`` trains our PPO and SAC on gymnax's Pendulum-v1
(5 seeds) and puts the final returns beside the published ones.

``--robust`` (issue 13) times, at batch 64 (float32, MDP-2's lean env, the
one training steps), the nominal env against the randomised one (B in
[1, 3.5] rad, compressor GDD in [-287, -247] ps^2) and the "measured" and
"frog" observations (also with ``measure_at_reset``, which evaluates the
pulse in every auto-reset as well), all interleaved in one run; it reports
each one's steps/s and its cost relative to the nominal env (the
randomised env's acceptance: <= 10 %).

Issue 27 (experiments/tools/bench_agents.py and bench_physics.py, whose
docstrings say exactly how each figure is measured):

    python -m experiments.bench --no-env --agents --obs knobs measured frog --json results/bench.json
    python -m experiments.bench --no-env --floor --reset --json results/bench.json

``--agents --obs ...`` trains SAC and PPO (``--algos``) on those observations
with the robust preset's agent settings (``--preset`` another) for 1 and 5
seeds, with the knob MLP SAC always in the same run as the reference, and the
conv design of issue 13 as the "before" of FROG SAC (``--no-legacy`` skips
it): env steps/s (compile and the first chunk excluded; ``--agent-steps``
env steps per seed per timed chunk, two timed chunks) and the time per env
step split (in CPU time, which other processes move least, and in wall
time) into the env alone (a scanned rollout of the same batch, random
actions), the encoder (SAC's jitted gradient step on the trained replay buffer
minus the same step on the encoder's feature vectors) and the rest of the
update (total minus those two; PPO: env and the rest). ``--floor``: MDP-2 and
MDP-1 float32 batch 64 against the FFT floor, default, lean and
``fast_trig=True``, interleaved. ``--reset``: ``measure_at_reset`` per step
against the same env without it (measured, FROG), a scanned run at batch 64.

``--time-to-policy mdp2 frog`` (issue 38, experiments/tools/bench_policy.py): wall time,
CPU time and env steps until a stated quality, the current design and each candidate
interleaved in one run.

``--json FILE`` merges into FILE when it exists: the entries measured in
this run replace theirs, the others stay.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import temporl_jax
from temporl_jax.runtime.arguments import ArgumentParser
from temporl_jax.runtime.files import write_json
from temporl_jax.physics.ranges import TRAINING_RANGES

REFERENCE_STEPS_PER_S = {"mdp1": 62.2, "mdp2": 27.6}  # shared/reference/README.md, this machine
SB3_STEPS_PER_S = {"sac": 15.6, "ppo": 26.3}


def _time_calls(fn, args, n_calls):
    out = fn(*args)
    jax.block_until_ready(out)
    t = time.perf_counter()
    for _ in range(n_calls):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t) / n_calls


def bench_env(mdp: int, batch: int, x64: bool, repeats: int = 5, min_time: float = 0.3):
    with jax.enable_x64(x64):
        env, params = temporl_jax.make(f"TempoRL-MDP{mdp}")
        step, (keys, state, actions) = _vmapped_step(env, params, batch)
        cdt = jnp.result_type(jnp.zeros(()).dtype, jnp.complex64)
        rng = np.random.default_rng(0)
        x5 = jnp.asarray(rng.normal(size=(batch, 5000)) + 1j * rng.normal(size=(batch, 5000)), cdt)
        x35 = jnp.asarray(rng.normal(size=(batch, 35000)) + 1j * rng.normal(size=(batch, 35000)), cdt)

        @jax.jit
        def floor(a, b):
            return jnp.fft.ifft(a), jnp.fft.fft(a), jnp.fft.ifft(b)

        # calibrate the number of calls per repeat on the env step
        t1 = _time_calls(step, (keys, state, actions), 2)
        n_calls = max(2, int(min_time / max(t1, 1e-6)))
        t_env, t_floor = [], []
        for _ in range(repeats):
            t_env.append(_time_calls(step, (keys, state, actions), n_calls))
            t_floor.append(_time_calls(floor, (x5, x35), n_calls))
    env_sps = batch / min(t_env)
    floor_sps = batch / min(t_floor)
    return {
        "steps_per_s": env_sps,
        "fft_floor_per_s": floor_sps,
        "ratio_floor_over_env": floor_sps / env_sps,  # how many times slower than the floor
        "speedup_vs_reference": env_sps / REFERENCE_STEPS_PER_S[f"mdp{mdp}"],
        "batch": batch,
        "dtype": "float64" if x64 else "float32",
    }


def _vmapped_step(env, params, batch):
    """A jitted auto-resetting batched step of ``env`` (params closed over, as
    the trainers do) and its inputs: (step, (keys, states, actions))."""
    from experiments.tools.bench_physics import vmapped_step  # the one copy (issue 27's floor uses it too)

    return vmapped_step(env, params, batch)


ROBUST_RANGES = dict(TRAINING_RANGES)  # the robust study's randomised laser


def bench_robust(batch: int = 64, repeats: int = 31, min_time: float = 0.2, quiet: bool = False):
    """Issue 13's environment costs at one batch size, interleaved in one run:
    nominal MDP-2 (lean) vs randomised xi, and the measured / FROG observations."""
    cases = {
        "nominal": {},
        "randomised": dict(ROBUST_RANGES),
        "measured": dict(ROBUST_RANGES, observation="measured"),
        "frog": dict(ROBUST_RANGES, observation="frog"),
        "measured_at_reset": dict(ROBUST_RANGES, observation="measured", measure_at_reset=True),
        "frog_at_reset": dict(ROBUST_RANGES, observation="frog", measure_at_reset=True),
    }
    fns = {}
    load_before = os.getloadavg()[0]
    for name, kw in cases.items():
        env, params = temporl_jax.make("TempoRL-MDP2", full_info=False, **kw)
        fns[name] = _vmapped_step(env, params, batch)
    t1 = _time_calls(*fns["nominal"], 2)
    n_calls = max(2, int(min_time / max(t1, 1e-6)))
    times = {name: [] for name in cases}
    cpu = {name: [] for name in cases}
    order = list(fns)
    for i in range(repeats):
        for name in order if i % 2 == 0 else order[::-1]:  # alternate the order: no case always runs first
            c0 = time.process_time()
            times[name].append(_time_calls(*fns[name], n_calls))
            cpu[name].append(time.process_time() - c0)
    best = {name: min(t) for name, t in times.items()}

    def paired(t):  # median over repeats of each case's time over that repeat's nominal
        return {name: float(np.median(np.asarray(t[name]) / np.asarray(t["nominal"]))) for name in cases}

    # Paired ratios cancel the shared machine's load drifting between repeats
    # better than best-of; CPU time (all this process's threads) is the least
    # sensitive to other processes taking the cores.
    wall_ratio, cpu_ratio = paired(times), paired(cpu)
    load_after = os.getloadavg()[0]
    out = {
        "batch": batch, "dtype": "float32", "env": "TempoRL-MDP2, lean (full_info=False), env.step with auto-reset",
        "ranges": {k: list(v) for k, v in ROBUST_RANGES.items()},
        "timing": (f"{repeats} interleaved repeats of {n_calls} calls each (order alternating); steps/s from the "
                   "best repeat's wall time; cost_vs_nominal: the median over repeats of the CPU-time ratio to that "
                   "repeat's nominal, minus 1 (cost_vs_nominal_wall: the same with wall time)"),
        "load_average_1min_before_after": [load_before, load_after],  # a shared machine: compare within a run
    }
    for name in cases:
        out[name] = {
            "steps_per_s": batch / best[name],
            "ms_per_batch_step": best[name] * 1e3,
            "cost_vs_nominal": cpu_ratio[name] - 1.0,  # extra CPU time per step, fraction of nominal's
            "cost_vs_nominal_wall": wall_ratio[name] - 1.0,
            "cost_vs_nominal_wall_best_of": best[name] / best["nominal"] - 1.0,
        }
    out["randomised_cost_ok"] = bool(out["randomised"]["cost_vs_nominal"] <= 0.10)
    if not quiet:
        for name in cases:
            r = out[name]
            print(f"robust b{batch} {name:18s} {r['steps_per_s']:8.0f} steps/s  {r['ms_per_batch_step']:7.2f} ms/step "
                  f"{100 * r['cost_vs_nominal']:+6.1f} % CPU vs nominal (wall {100 * r['cost_vs_nominal_wall']:+.1f} %)",
                  flush=True)
    return {f"robust_env_b{batch}": out}


def bench_agents(algos, seeds_list=(1, 5), steps=None, quiet=False, preset=None):
    """Training env steps/s for each algorithm (jit(vmap(train_chunk)) over seeds)."""
    from temporl_jax.agents import get_algorithm, runner

    env, params = temporl_jax.make("TempoRL-MDP2")
    agent_overrides = {}
    if preset is not None:
        from experiments.engine.presets import PRESETS

        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; expected one of {list(PRESETS)}")
        agent_overrides = PRESETS[preset]["agent"]
    out = {}
    for name in algos:
        algo = get_algorithm(name)
        cfg = algo.Config(**agent_overrides.get(name, {}))
        chunk = {"sac": 3000, "ppo": 12288, "trpo": 12288}.get(name, 10_000) if steps is None else steps
        cfg = cfg.replace(eval_every=chunk, total_timesteps=chunk * 3, eval_episodes=1, gamma=0.7)
        trainer = runner.build_trainer(algo, cfg, env, params)  # what the sweep trains
        for n_seeds in seeds_list:
            keys = jax.random.split(jax.random.key(0), n_seeds)
            state = jax.jit(jax.vmap(trainer.init))(keys)
            chunk_fn = jax.jit(jax.vmap(trainer.train_chunk))
            state, m = chunk_fn(state)  # compile + first chunk (includes warm-up)
            jax.block_until_ready(m)
            steps0 = int(np.asarray(m["env_steps"])[0])
            t = time.perf_counter()
            state, m = chunk_fn(state)
            state, m = chunk_fn(state)
            jax.block_until_ready(m)
            dt = time.perf_counter() - t
            done = int(np.asarray(m["env_steps"])[0]) - steps0
            sps = done * n_seeds / dt
            key = f"{name}_{n_seeds}seed" + ("s" if n_seeds > 1 else "")
            out[key] = {"env_steps_per_s": sps, "seeds": n_seeds, "steps_timed_per_seed": done, "wall_s": dt,
                        "config": "defaults (SB3)" if preset is None else f"preset {preset}",
                        "config_overrides": {k: list(v) if isinstance(v, tuple) else v
                                             for k, v in agent_overrides.get(name, {}).items()}}
            if name in SB3_STEPS_PER_S:
                out[key]["speedup_vs_sb3"] = sps / SB3_STEPS_PER_S[name]
            if not quiet:
                print(f"{key:14s} {sps:10.0f} env steps/s  ({done} steps/seed in {dt:.1f} s)", flush=True)
    return out


def _our_steps_per_s(algo, cfg, env, params, seeds=1, timed_chunks=2):
    """Steady-state training env steps/s, all ``seeds`` together (vmapped;
    compile and first chunk excluded): (steps/s, steps per seed, seconds)."""
    from temporl_jax.agents import runner

    trainer = runner.build_trainer(algo, cfg, env, params)  # what the sweep trains (lean env)
    state = jax.jit(jax.vmap(trainer.init))(jax.random.split(jax.random.key(0), seeds))
    chunk_fn = jax.jit(jax.vmap(trainer.train_chunk))
    state, m = chunk_fn(state)
    jax.block_until_ready(m)
    steps0 = int(np.asarray(m["env_steps"])[0])
    t = time.perf_counter()
    for _ in range(timed_chunks):
        state, m = chunk_fn(state)
    jax.block_until_ready(m)
    dt = time.perf_counter() - t
    done = int(np.asarray(m["env_steps"])[0]) - steps0
    return done * seeds / dt, done, dt


SB3_MISSING = ("skipped the SB3 side-by-side: stable-baselines3 is not installed "
               "(pip install -e '.[sb3]' with a CPU torch; see the README)")


def _sb3_threads(sb3, torch, vec, gamma, quiet):
    """(best thread count, {threads: SAC env steps/s}): torch's OpenMP threads
    spin-wait, and on a loaded machine one thread beat two by 50x here, so a
    short SAC probe at each thread count picks SB3's best."""
    default_threads = torch.get_num_threads()
    probe = {}
    for threads in sorted({1, default_threads}):
        torch.set_num_threads(threads)
        model = sb3.SAC("MlpPolicy", vec, gamma=gamma, seed=0, device="cpu", verbose=0)
        model.learn(150)
        t = time.perf_counter()
        model.learn(120, reset_num_timesteps=False)
        probe[threads] = 120 / (time.perf_counter() - t)
        if not quiet:
            print(f"SB3 SAC probe, {threads} torch thread(s): {probe[threads]:8.1f} env steps/s", flush=True)
    best = max(probe, key=probe.get)
    torch.set_num_threads(best)
    return best, probe


def _sb3_side(name, sb3, vec, gamma, n_envs, sac_steps, env, params, quiet) -> dict:
    """One algorithm, SB3 and ours on the same settings: env steps/s and their ratio."""
    from temporl_jax.agents import get_algorithm

    if name == "sac":
        model = sb3.SAC("MlpPolicy", vec, gamma=gamma, seed=0, device="cpu", verbose=0)
        warm, timed = 300, sac_steps
    elif name == "ppo":
        model = sb3.PPO("MlpPolicy", vec, gamma=gamma, seed=0, device="cpu", verbose=0)
        warm, timed = 1, 2048 * n_envs  # learn() always completes a rollout and its update
    else:
        raise ValueError(f"no SB3 side for {name!r}")
    model.learn(warm)  # SB3's own setup and the first steps (SAC: past learning_starts)
    steps0 = model.num_timesteps
    t = time.perf_counter()
    model.learn(timed, reset_num_timesteps=False)
    dt = time.perf_counter() - t
    sb3_steps = model.num_timesteps - steps0
    sb3_sps = sb3_steps / dt
    algo = get_algorithm(name)
    chunk = {"sac": max(6, sac_steps // 6 * 6), "ppo": 2048 * n_envs}[name]
    cfg = algo.Config(gamma=gamma, num_envs=n_envs, eval_every=chunk, total_timesteps=3 * chunk,
                      eval_episodes=1)
    ours_sps, ours_steps, ours_dt = _our_steps_per_s(algo, cfg, env, params)
    ours5_sps = _our_steps_per_s(algo, cfg, env, params, seeds=5, timed_chunks=1)[0]
    side = {
        "sb3_env_steps_per_s": sb3_sps, "sb3_steps_timed": sb3_steps, "sb3_wall_s": dt,
        "ours_env_steps_per_s": ours_sps, "ours_steps_timed": ours_steps, "ours_wall_s": ours_dt,
        "ratio_ours_over_sb3": ours_sps / sb3_sps,
        "ours_5seeds_env_steps_per_s": ours5_sps,  # 5 seeds vmapped, all together
        "ratio_ours_5seeds_over_sb3_1seed": ours5_sps / sb3_sps,
    }
    if not quiet:
        print(f"{name}: SB3 {sb3_sps:8.1f} env steps/s ({sb3_steps} steps in {dt:.1f} s), "
              f"ours {ours_sps:8.1f} ({ours_steps} steps in {ours_dt:.1f} s): "
              f"{ours_sps / sb3_sps:.1f}x; ours with 5 seeds vmapped {ours5_sps:8.1f} "
              f"({ours5_sps / sb3_sps:.1f}x)", flush=True)
    return side


def bench_sb3(algos=("sac", "ppo"), sac_steps=3000, quiet=False):
    """SB3 and our agents on TempoRL-MDP2, same settings, one run: env steps/s
    and the ratio ours / SB3. ``sac_steps``: env steps timed per SAC side
    (PPO times one SB3 rollout, 2048 x 6 = 12288 steps, the least PPO.learn
    does). Returns {} (and prints why) when stable-baselines3 is missing."""
    try:
        import stable_baselines3 as sb3
        import torch
    except ImportError:
        print(SB3_MISSING, flush=True)
        return {}
    from stable_baselines3.common.env_util import make_vec_env

    import temporl_jax.adapters.gymnasium_env  # noqa: F401  (registers the Gymnasium ids)

    n_envs, gamma = 6, 0.7
    env_kwargs = {"full_info": False}
    import gymnasium as gym

    # a callable, as an SB3 user with a registered id would pass one (make_vec_env
    # with the id string first tries render_mode="rgb_array", which we lack)
    vec = make_vec_env(lambda: gym.make("TempoRL-MDP2-v0", **env_kwargs), n_envs=n_envs, seed=0)

    # the adapter alone: DummyVecEnv steps with random actions, no learning
    vec.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, (n_envs, 3)).astype(np.float32)
    for _ in range(20):
        vec.step(actions)
    n, t = 200, time.perf_counter()
    for _ in range(n):
        vec.step(actions)
    adapter_sps = n * n_envs / (time.perf_counter() - t)

    env, params = temporl_jax.make("TempoRL-MDP2")
    out = {"adapter_env_steps_per_s": adapter_sps}
    if not quiet:
        print(f"adapter alone (SB3 DummyVecEnv, {n_envs} envs, random actions): {adapter_sps:8.0f} env steps/s",
              flush=True)
    best, probe = _sb3_threads(sb3, torch, vec, gamma, quiet)
    out["sb3_torch_threads"] = best
    out["sb3_sac_probe_env_steps_per_s_by_threads"] = {str(k): v for k, v in probe.items()}
    out["settings"] = (f"SB3 defaults, gamma {gamma}, {n_envs} envs (SB3: DummyVecEnv of the Gymnasium adapter), "
                       "1 seed each side, lean env (full_info=False), steady state (setup and compile excluded)")
    for name in algos:
        out[name] = _sb3_side(name, sb3, vec, gamma, n_envs, sac_steps, env, params, quiet)
    vec.close()
    out["machine"] = {
        "python": platform.python_version(), "jax": jax.__version__, "stable_baselines3": sb3.__version__,
        "torch": torch.__version__, "cpu_count": os.cpu_count(),
    }
    return {"sb3_side_by_side": out}


# Published returns on Pendulum-v1 of solved policies (see tests/test_pendulum.py)
PENDULUM_PUBLISHED = {
    "gymnax README, gymnax-blines PPO checkpoint": -130.0,
    "SB3 RL Zoo sb3/sac-Pendulum-v1 (20k steps)": -176.33,
    "SB3 RL Zoo sb3/ppo-Pendulum-v1 (1e5 steps, gSDE)": -272.21,
}


# Our settings on Pendulum-v1 (tests/test_pendulum.py trains them with shorter budgets).
# PPO: 16 envs x 256 steps, lr 1e-3, gamma 0.95, observation and reward normalisation
# (the rl-zoo / rejax choices: short horizon, normalised inputs); SAC: SB3's
# defaults with the zoo's lr 1e-3, one env, (64, 64) networks (4x fewer flops than
# (256, 256) and as good here).
PPO_PENDULUM = dict(num_envs=16, n_steps=256, batch_size=256, n_epochs=10, learning_rate=1e-3,
                    gamma=0.95, normalize_obs=True, normalize_reward=True)
SAC_PENDULUM = dict(num_envs=1, learning_rate=1e-3, hidden=(64, 64))


def train_pendulum(name, total_timesteps, eval_every, seeds=2, eval_episodes=10):
    """(first evaluation's return, final return = mean of the last three
    evaluations) per seed, and the metrics, of our ``name`` on Pendulum-v1."""
    import gymnax

    from temporl_jax.agents import get_algorithm

    env, params = gymnax.make("Pendulum-v1")
    algo = get_algorithm(name)
    settings = {"ppo": PPO_PENDULUM, "sac": SAC_PENDULUM}[name]
    cfg = algo.Config(total_timesteps=total_timesteps, eval_every=eval_every, eval_episodes=eval_episodes,
                      **settings)
    trainer = algo.make_train(cfg, env, params)
    _, m = jax.jit(jax.vmap(trainer.train))(jax.random.split(jax.random.key(0), seeds))
    returns = np.asarray(m["return"])  # (seeds, chunks)
    return returns[:, 0], returns[:, -3:].mean(axis=1), m


def bench_pendulum(seeds=5, ppo_steps=200_000, sac_steps=20_000, quiet=False):
    """Our PPO and SAC on gymnax's Pendulum-v1 beside the published returns."""
    out = {}
    for name, steps, every in (("ppo", ppo_steps, 20_000), ("sac", sac_steps, 2_000)):
        t = time.perf_counter()
        first, final, _ = train_pendulum(name, steps, every, seeds=seeds)
        wall = time.perf_counter() - t
        out[f"pendulum_{name}"] = {
            "env": "gymnax Pendulum-v1", "total_timesteps": steps, "seeds": seeds,
            "final_return_per_seed": [round(float(r), 1) for r in final],
            "final_return_median": float(np.median(final)),
            "first_eval_return_median": float(np.median(first)),
            "final_is": "mean of the last 3 evaluations of 10 deterministic episodes",
            "wall_s_incl_compile": wall,
            "published": PENDULUM_PUBLISHED,
        }
        if not quiet:
            print(f"Pendulum-v1 {name}: median final return {np.median(final):7.1f} over {seeds} seeds "
                  f"({', '.join(f'{r:.0f}' for r in final)}) after {steps} steps, from "
                  f"{np.median(first):.0f}; {wall:.0f} s", flush=True)
    return out


def read_entries(path) -> dict:
    """The entries of the --json file at ``path``: none where it is missing or
    empty (``mktemp`` makes an empty one: that raised JSONDecodeError after
    the whole benchmark); ValueError naming the file where it holds anything
    but a JSON object."""
    path = Path(path)
    if not path.exists():
        return {}
    try:
        text = path.read_text()
        old = json.loads(text) if text.strip() else {}
    except (OSError, ValueError) as e:
        raise ValueError(f"--json {path}: not a readable JSON file ({type(e).__name__}: {e}); give a new file "
                         "or one this benchmark wrote") from None
    if not isinstance(old, dict):
        raise ValueError(f"--json {path}: holds a JSON {type(old).__name__}, not the object of figures this "
                         "benchmark writes")
    return old


def merge_json(path, results: dict) -> dict:
    """``results`` over the entries of the JSON file at ``path`` (if any)."""
    return {**read_entries(path), **results}


def add_issue27_options(ap):
    """Issue 27's options: the image agents (--obs with --agents) and the env figures."""
    ap.add_argument("--obs", nargs="+", choices=["knobs", "measured", "frog"], default=None,
                    help="with --agents: issue 27's image-agent benchmark on these observations (robust preset "
                    "unless --preset; the knob MLP SAC is always timed as the reference)")
    ap.add_argument("--agent-steps", type=int, default=None, metavar="N",
                    help="with --obs: env steps per seed per timed chunk (default SAC 1200, PPO 1536)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 5], metavar="N",
                    help="with --obs: seed counts (default 1 5)")
    ap.add_argument("--no-legacy", action="store_true",
                    help="with --obs: skip the issue-13 conv design (the 'before' of FROG SAC)")
    ap.add_argument("--floor", action="store_true",
                    help="issue 27: MDP-2 / MDP-1 float32 batch 64 vs the FFT floor, default and fast_trig, one run")
    ap.add_argument("--reset", action="store_true",
                    help="issue 27: measure_at_reset's cost per step (measured, frog), a scanned run at batch 64")


def run_issue27(args) -> dict:
    """The figures of issue 27's options that ``args`` asks for."""
    results = {}
    if args.agents and args.obs:
        from experiments.tools.bench_agents import bench_image_agents

        algos = [a for a in args.algos if a in ("sac", "ppo")] or ["sac"]
        steps = None if args.agent_steps is None else {a: args.agent_steps for a in algos + ["sac"]}
        results.update(bench_image_agents(algos, args.obs, tuple(args.seeds), preset=args.preset or "robust",
                                          steps=steps, legacy=not args.no_legacy))
    if args.floor or args.reset:
        from experiments.tools import bench_physics

        if args.floor:
            results.update(bench_physics.bench_floor(repeats=max(args.repeats, 21)))
        if args.reset:
            results.update(bench_physics.bench_reset())
    return results


def main(argv=None):
    temporl_jax.configure_cpu()  # before jax starts its backend (allocator tuning, XLA flags)
    ap = ArgumentParser(prog="python -m experiments.bench", description=__doc__,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", metavar="FILE", help="write all figures to FILE (JSON)")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 4, 16, 64, 256, 1024], help="env batch sizes")
    ap.add_argument("--mdps", type=int, nargs="+", default=[1, 2], choices=[1, 2])
    ap.add_argument("--dtypes", nargs="+", default=["f32", "f64"], choices=["f32", "f64"])
    ap.add_argument("--repeats", type=int, default=5, help="repeats per figure (best is kept)")
    ap.add_argument("--agents", action="store_true", help="benchmark training throughput of ppo, sac, trpo")
    ap.add_argument("--algos", nargs="+", default=["sac", "ppo", "trpo"])
    ap.add_argument("--preset", metavar="NAME", default=None,
                    help="with --agents: the agent settings of this sweep preset (e.g. paper-mdp2) "
                    "instead of the SB3 defaults")
    ap.add_argument("--no-env", action="store_true", help="skip the environment benchmark")
    ap.add_argument("--sb3", action="store_true",
                    help="SB3's SAC and PPO through the Gymnasium adapter beside ours (needs the sb3 extra)")
    ap.add_argument("--sb3-steps", type=int, default=3000, metavar="N",
                    help="with --sb3: SAC env steps timed per side (default 3000; PPO times one rollout)")
    ap.add_argument("--robust", action="store_true",
                    help="issue 13: randomised-laser env vs nominal at batch 64, and the measured / FROG observations")
    ap.add_argument("--robust-repeats", type=int, default=31, metavar="N",
                    help="with --robust: interleaved repeats (default 31; the cost is their median paired ratio)")
    add_issue27_options(ap)
    from experiments.tools import bench_policy

    bench_policy.add_options(ap)
    ap.add_argument("--pendulum", action="store_true",
                    help="train our PPO and SAC on gymnax Pendulum-v1 (5 seeds), beside published returns")
    args = ap.parse_args(argv)
    if args.json:
        try:  # before the benchmark runs (minutes), not after it
            read_entries(args.json)
        except ValueError as e:
            ap.error(str(e))

    results = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
        },
        "reference_steps_per_s": REFERENCE_STEPS_PER_S,
    }
    if not args.no_env:
        print(f"{'case':16s} {'steps/s':>10s} {'floor/s':>10s} {'floor/env':>9s} {'vs ref':>8s}")
        for mdp in args.mdps:
            for dt in args.dtypes:
                for b in args.batches:
                    r = bench_env(mdp, b, dt == "f64", repeats=args.repeats)
                    key = f"mdp{mdp}_{dt}_b{b}"
                    results[key] = r
                    print(
                        f"{key:16s} {r['steps_per_s']:10.0f} {r['fft_floor_per_s']:10.0f} "
                        f"{r['ratio_floor_over_env']:9.2f} {r['speedup_vs_reference']:7.0f}x",
                        flush=True,
                    )
    if args.agents and not args.obs:
        results.update(bench_agents(args.algos, preset=args.preset))
        results["agents_config"] = args.preset or "defaults (SB3)"
    results.update(run_issue27(args))
    for task in args.time_to_policy or ():
        write = None if not args.json else (lambda e: write_json(args.json, merge_json(args.json, e)))
        results.update(bench_policy.run_task(task, args, progress=write))
    if args.sb3:
        results.update(bench_sb3([a for a in args.algos if a in ("sac", "ppo")], sac_steps=args.sb3_steps))
    if args.robust:
        results.update(bench_robust(repeats=args.robust_repeats))
    if args.pendulum:
        results.update(bench_pendulum())
    if args.json:
        if args.no_env and read_entries(args.json):
            del results["machine"]  # the file's machine entry describes its env figures
        write_json(args.json, merge_json(args.json, results))
        print(f"wrote {args.json}")
    return results


if __name__ == "__main__":
    main()
