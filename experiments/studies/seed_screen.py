"""Issue 39's fix candidates screened on development seeds (100+), by method.

Each *unit* is one agent group of the paper's study (the paper presets' agent
settings, ``experiments.engine.presets.PAPER_AGENTS``) with one candidate's
settings on top, trained on the development seeds in one vmapped program. The
units advance in lockstep, one evaluation chunk at a time (``runner.run`` with
``max_chunks``; each unit's checkpoint in ``--runs``), so that whenever the
screen is stopped every unit has had the same budget. After every chunk a
unit's figures are written atomically to ``<out>/units/<unit>.json`` and the
table (``report.md``, ``summary.json``) is rebuilt from those files; the same
command resumes where it stopped.

What a unit reports, per seed: the final 25-episode evaluation (L1_T or x_T
against L1* / x*, with the issue's fail / succeed lines), the share of its
evaluations holding a terminated episode, and, for the final policy, how many
of a held-out set of rho_0's bad starts (``common.bad_start_bank`` drawn with
another seed than training's) its first step saves and how many survive the
whole episode: the rate behind failure mode 1 (results/README.md, "Why some
seeds fail"), measured on 200 starts instead of the ~1 in 17 an evaluation holds.

    nice -n 15 python -m experiments.studies.seed_screen --units ppo-g0.9-paper ppo-g0.9-mix0.2 --steps 36864
"""

from __future__ import annotations

import glob
import os
import sys

import numpy as np

from temporl_jax.runtime.arguments import ArgumentParser
from temporl_jax.runtime.files import inside, read_json, write_atomic, write_json

from experiments.studies.seed_failures import FAIL, METRIC, SUCCEED, classify, optimum_reference

# name -> (algo, MDP, gamma, Config overrides on top of the paper's agent settings)
UNITS = {
    "ppo-g0.9-paper": ("ppo", 1, 0.9, {}),
    "ppo-g0.9-mix0.2": ("ppo", 1, 0.9, {"bad_start_fraction": 0.2}),
    "ppo-g0.9-mix0.5": ("ppo", 1, 0.9, {"bad_start_fraction": 0.5}),
    "ppo-g0.7-paper": ("ppo", 1, 0.7, {}),
    "ppo-g0.7-mix0.2": ("ppo", 1, 0.7, {"bad_start_fraction": 0.2}),
    "trpo-g0.8-paper": ("trpo", 1, 0.8, {}),
    "trpo-g0.8-mix0.2": ("trpo", 1, 0.8, {"bad_start_fraction": 0.2}),
    "sac-g0.9-paper": ("sac", 1, 0.9, {}),
    "sac-g0.9-te-6": ("sac", 1, 0.9, {"target_entropy": -6.0}),
    "sac-g0.9-rs10": ("sac", 1, 0.9, {"reward_scale": 10.0}),
    "sac-g0.9-mix0.2": ("sac", 1, 0.9, {"bad_start_fraction": 0.2}),
}
HELD_OUT = {"draws": 4000, "seed": 0, "starts": 200}  # bad_starts' default draws; training's bank uses seed 39


def _parse(argv):
    p = ArgumentParser(prog="python -m experiments.studies.seed_screen",
                       description="Screen issue 39's fix candidates on development seeds: each unit is a paper "
                       "group (algo, MDP, gamma) with one candidate's settings; units advance one evaluation "
                       "chunk at a time, resumably, their table rewritten after every chunk.")
    p.add_argument("--units", nargs="+", metavar="UNIT", choices=list(UNITS), default=list(UNITS)[:2],
                   help=f"units to train (default the first two); known: {', '.join(UNITS)}")
    p.add_argument("--seeds", nargs="+", type=int, default=[100, 101, 102, 103, 104],
                   help="development seeds (default 100-104; the study's seeds are 0-4)")
    p.add_argument("--steps", type=int, default=700_000, help="env steps per run (default 700,000, the paper's)")
    p.add_argument("--eval-episodes", type=int, default=25, help="episodes per evaluation (default 25)")
    p.add_argument("--runs", metavar="DIR", default="runs/seed-screen", help="checkpoints (default runs/seed-screen)")
    p.add_argument("--out", metavar="DIR", default="results/seed-screen", help="table (default results/seed-screen)")
    p.add_argument("--report-only", action="store_true", help="rebuild report.md / summary.json from the unit files")
    p.add_argument("--held-out-now", action="store_true",
                   help="with the screen stopped: the held-out bad starts on every unit's latest checkpoint (a "
                   "budget cut short), then the table")
    args = p.parse_args(argv)
    for name in ("steps", "eval_episodes"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be a positive integer, got {getattr(args, name)}")
    if any(s < 100 for s in args.seeds):
        p.error(f"--seeds are development seeds >= 100 (0-4 are the study's), got {args.seeds}")
    return args


def unit_config(name: str, steps: int, eval_episodes: int):
    """(algo, env spec, Config) of a unit: the paper preset's agent settings, the budget, the candidate."""
    from experiments.engine.presets import PAPER_AGENTS
    from temporl_jax.agents import get_algorithm

    algo, mdp, _, extra = UNITS[name]
    cfg = get_algorithm(algo).Config(**dict(PAPER_AGENTS[algo], total_timesteps=steps, eval_episodes=eval_episodes,
                                            **extra)).validate()
    return algo, (f"TempoRL-MDP{mdp}", {"reward_coefficients": [1.0, 1.0]}), cfg


def held_out_rescue(res, seeds_n: int) -> dict:
    """Per seed: the share of held-out bad starts the final policy's first step
    saves, and of those that survive the whole episode."""
    import jax
    import jax.numpy as jnp

    from temporl_jax.agents import common, evaluate
    from temporl_jax.envs.laser import LaserEnvState

    env, params = res.env, res.env_params
    bank = common.bad_start_bank(env, params, draws=HELD_OUT["draws"], seed=HELD_OUT["seed"])[: HELD_OUT["starts"]]
    starts = jax.vmap(lambda s: env.reset(jax.random.PRNGKey(0), params)[1].replace(
        state=s, time=jnp.zeros((), jnp.int32)))(jnp.asarray(bank))
    key = jax.random.PRNGKey(0)  # the laser steps are deterministic

    @jax.jit
    def saved(st):  # one seed's train state -> (first step saved, episode survived) per start
        act = lambda obs: res.trainer.act(st, obs)  # a batch or a single observation
        term = jax.vmap(lambda s, a: env.step_env(key, s, a, params)[3])(starts, act(starts.state))
        return ~term, evaluate.survives(env, params, act, starts.state, starts, key)

    first, whole = [], []
    for i in range(seeds_n):
        f, w = saved(jax.tree.map(lambda x: x[i], res.states))
        first.append(float(np.mean(np.asarray(f))))
        whole.append(float(np.mean(np.asarray(w))))
    return {"starts": int(len(bank)), "first_step_saved": first, "episode_survived": whole}


def unit_figures(name: str, res, seeds, ref: float, rescue: dict | None) -> dict:
    algo, mdp, gamma, extra = UNITS[name]
    metric = np.asarray(res.metrics[METRIC[mdp]], np.float64)  # (seeds, chunks)
    term = np.asarray(res.metrics["terminated"], np.float64)
    final = metric[:, -1]
    return {"unit": name, "algo": algo, "mdp": mdp, "gamma": gamma, "settings": extra, "seeds": list(seeds),
            "env_steps": int(res.env_steps), "chunks_done": int(res.chunks_done), "num_chunks": int(res.num_chunks),
            "wall_s": float(res.meta.get("wall_time_total", res.wall_time)), "metric": METRIC[mdp], "reference": ref,
            "final": final.tolist(), "ratio": (final / ref).tolist(),
            "verdict": [classify(mdp, float(v), ref) for v in final],
            "terminated_final": term[:, -1].tolist(),
            "evals_with_termination": [float(np.mean(t > 0)) for t in term],
            "curve": metric.tolist(), "held_out": rescue}


# What the screen does not settle, and the commands that would (written under the table).
NEXT = """
## Not screened here, and the commands that would

The failure modes show late: PPO reaches ~1.2 L1* at ~400k steps and its failing seeds' terminated evaluation
episodes come after 450k (results/paper-mdp1 curves); SAC settles at 1.1-1.8 L1* after ~250k. A short screen
can only say whether a candidate changes what it acts on (the rescue rate of bad starts; the level reached),
not the issue's failure rates. The full screen on the development seeds (every unit, 700k steps):

    nice -n 15 python -m experiments.studies.seed_screen --units {units} \\
        --steps 700000 --runs runs/seed-screen-700k --out results/seed-screen-700k

If a candidate holds there (no failing seed where the paper settings have some, no worse median), the seed 0-4
reruns of the affected groups (the paper settings stay the default; these set the candidate, written with the
fraction 0.5, which moved the held-out rescue here: put in the one that held):

    python -m experiments.sweep --preset paper-mdp1 --algos ppo trpo --seeds 0,1,2,3,4 --group-by-gamma \\
        --set ppo.bad_start_fraction=0.5 --set trpo.bad_start_fraction=0.5 \\
        --only ppo_mdp1_c1-1_gamma0.7 ppo_mdp1_c1-1_gamma0.9 trpo_mdp1_c1-1_gamma0.8 --out runs/issue39-mix0.5-mdp1
    python -m experiments.sweep --preset paper-mdp1 --algos sac --seeds 0,1,2,3,4 --group-by-gamma \\
        --set sac.target_entropy=-6 --only sac_mdp1_c1-1_gamma0.9 --out runs/issue39-sac-te-6-mdp1
    python -m experiments.sweep --preset paper-mdp2 --algos ppo trpo --seeds 0,1,2,3,4 --group-by-gamma \\
        --set ppo.bad_start_fraction=0.5 --set trpo.bad_start_fraction=0.5 --out runs/issue39-mix0.5-mdp2
    python -m experiments.studies.seed_failures --studies runs/issue39-mix0.5-mdp1 runs/issue39-mix0.5-mdp2 \\
        --out runs/issue39-failures  # failure rates beside results/seed-failures (a folder's name ends in its MDP)
"""


def _median(xs) -> str:
    return "" if xs is None or not len(xs) else f"{float(np.median(xs)):.3g}"


def write_table(out: str) -> dict:
    units = [read_json(p) for p in sorted(glob.glob(os.path.join(out, "units", "*.json")))]
    lines = ["# Issue 39: fix candidates on development seeds", "",
             "Made by `python -m experiments.studies.seed_screen` (its docstring says what each column is). A run "
             f"fails at L1_T > {FAIL[1]} L1* (MDP-1) or x_T < {FAIL[2]} x* (MDP-2) and succeeds at <= {SUCCEED[1]} "
             f"L1* / >= {SUCCEED[2]} x*, judged on its final evaluation: at a budget under the paper's 700k these "
             "are early verdicts, not the issue's. `bad starts saved`: of 200 held-out starts of rho_0's bad part, "
             "the median over seeds of the share the final policy's first step saves / that survive the episode.", "",
             "| unit | settings | seeds | env steps | final / ref (median, per seed) | fails | succeeds | "
             "final evals with a termination | evaluations with a termination | bad starts saved (step 1 / episode) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for u in units:
        h = u.get("held_out") or {}
        per_seed = ", ".join(f"{r:.2f}" for r in u["ratio"])
        saved = f"{_median(h.get('first_step_saved'))} / {_median(h.get('episode_survived'))}" if h else "(at the end)"
        lines.append(f"| {u['unit']} | {u['settings'] or 'paper'} | {len(u['seeds'])} | {u['env_steps']:,} | "
                     f"{np.median(u['ratio']):.3f} ({per_seed}) | {u['verdict'].count('fails')} | "
                     f"{u['verdict'].count('succeeds')} | {sum(t > 0 for t in u['terminated_final'])} | "
                     f"{np.mean(u['evals_with_termination']):.0%} | {saved} |")
    lines.append(NEXT.format(units=" ".join(UNITS)))
    summary = {"units": [{k: v for k, v in u.items() if k != "curve"} for u in units]}
    os.makedirs(out, exist_ok=True)
    write_atomic(os.path.join(out, "report.md"), "\n".join(lines) + "\n")
    write_json(os.path.join(out, "summary.json"), summary)
    return summary


def _advance(name, args, stop: int, ref: float):
    """Train unit ``name`` up to ``stop`` chunks (resuming), write its figures; returns (done, total)."""
    from temporl_jax.agents import runner
    from temporl_jax.agents.hparams import batch_hparams

    import jax

    algo, env, cfg = unit_config(name, args.steps, args.eval_episodes)
    keys = jax.random.wrap_key_data(np.stack([np.asarray(jax.random.key_data(jax.random.key(s))) for s in args.seeds]))
    hp = batch_hparams(cfg, {"gamma": [UNITS[name][2]] * len(args.seeds)})
    res = runner.run(algo, cfg, env, keys, hparams=hp, progress=False, max_chunks=stop,
                     checkpoint_dir=os.path.abspath(inside(args.runs, name, what="unit")), resume=True)
    finished = res.chunks_done == res.num_chunks
    rescue = held_out_rescue(res, len(args.seeds)) if finished else None
    write_json(inside(os.path.join(args.out, "units"), f"{name}.json", what="unit"),
               unit_figures(name, res, args.seeds, ref, rescue))
    return res.chunks_done, res.num_chunks


def _latest(name, args) -> int:
    from temporl_jax.agents import checkpoint as ckpt

    mngr = ckpt.manager(os.path.abspath(inside(args.runs, name, what="unit")), None, read_only=True)
    try:
        return int(mngr.latest_step() or 0)
    finally:
        mngr.close()


def _held_out_now(name, args, ref: float, step: int):
    """The held-out rescue of unit ``name`` at chunk ``step`` (the level every
    unit reached: equal budgets), its figures rewritten."""
    import types

    from temporl_jax.agents import runner

    run = runner.load_run(os.path.abspath(inside(args.runs, name, what="unit")), step=step)
    res = types.SimpleNamespace(
        metrics=run.metrics, env_steps=int(np.max(run.metrics["env_steps"][:, -1])), chunks_done=run.step,
        num_chunks=run.trainer.num_chunks, meta=run.meta, wall_time=0.0, states=run.states, trainer=run.trainer,
        env=run.env, env_params=run.env_params)
    seeds = run.meta.get("seeds") or args.seeds
    write_json(inside(os.path.join(args.out, "units"), f"{name}.json", what="unit"),
               unit_figures(name, res, seeds, ref, held_out_rescue(res, len(seeds))))


def main(argv=None) -> int:
    from temporl_jax.runtime.cpu import configure_cpu

    configure_cpu()
    args = _parse(sys.argv[1:] if argv is None else argv)
    if args.report_only:
        write_table(args.out)
        return 0
    if args.held_out_now:
        step = min(_latest(name, args) for name in args.units)
        if step < 1:
            raise SystemExit(f"{_parse.__module__}: no unit of {args.units} has a checkpoint in {args.runs}")
        for name in args.units:
            _held_out_now(name, args, optimum_reference(UNITS[name][1]), step)
        write_table(args.out)
        return 0
    refs = {m: optimum_reference(m) for m in {UNITS[n][1] for n in args.units}}
    stop, pending = 1, list(args.units)
    while pending:
        for name in list(pending):
            done, total = _advance(name, args, stop, refs[UNITS[name][1]])
            print(f"[seed_screen] {name}: chunk {done} of {total}", flush=True)
            if done >= total:
                pending.remove(name)
        write_table(args.out)
        stop += 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
