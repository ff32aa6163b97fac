"""The starts from rho_0 that end an MDP-2 episode on its first step, and what saves them.

About one start in seven drawn from rho_0 = N(0.5, 0.1 I) (clipped to the cube)
already has FWHM >= 20 ps, so unless the first action brings the pulse back under
20 ps the episode terminates at once with the -20 penalty, and its terminal FWHM
(>= 20 ps) dominates the 25-episode mean FWHM_T the paper reports. This script
measures, on the embedded default spectrum at B = 2:

- the fraction of bad starts, and which of them some single action can save
  (a grid of actions in [-1, 1]^3, the step being 10 % of each knob's range);
- the direction of the saving TOD move relative to the state's TOD, the reason
  a policy network with inputs in [0, 1] finds it hard (it flips sign at TOD
  ~ 0.5, in the middle of the input range; results/README.md, "Reproducing the paper");
- with ``--checkpoint``: how often a trained deterministic policy saves the bad
  starts on its first step and over the whole 50-step episode.

    python -m experiments.studies.bad_starts --json bad_starts.json
    python -m experiments.studies.bad_starts --checkpoint results/.../groups/ppo_mdp2_c1-1_gamma0.7/ckpt --seed-index 0
"""

from __future__ import annotations

import itertools
import os
import sys

import numpy as np

import temporl_jax
from temporl_jax.runtime.arguments import ArgumentParser
from temporl_jax.runtime.files import write_json


def _parse(argv):
    p = ArgumentParser(
        prog="python -m experiments.studies.bad_starts",
        description="Measure the MDP-2 starts that terminate on the first step, which single "
        "actions save them, and (with --checkpoint) how often a trained policy does.",
    )
    p.add_argument("--env", choices=("TempoRL-MDP2", "TempoRL-MDP1"), default="TempoRL-MDP2",
                   help="the MDP: MDP-2 terminates at FWHM >= 20 ps, MDP-1 at L1 >= 500 (default TempoRL-MDP2)")
    p.add_argument("--draws", type=int, default=4000, help="starts drawn from rho_0 (default 4000)")
    p.add_argument("--max-bad", type=int, default=300,
                   help="bad starts examined with the action grid (default 300)")
    p.add_argument("--grid", type=int, default=9, help="action grid points per axis (default 9)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the draws (default 0)")
    p.add_argument("--checkpoint", metavar="DIR", help="a run's checkpoint folder (groups/<g>/ckpt)")
    p.add_argument("--seed-index", type=int, default=0, help="which seed of the checkpoint (default 0)")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = p.parse_args(argv)
    for name in ("draws", "max_bad", "grid"):
        if getattr(args, name) < (2 if name == "grid" else 1):
            p.error(f"--{name.replace('_', '-')} must be a positive integer (grid >= 2), "
                    f"got {getattr(args, name)}")
    return args


def _policy_stats(args, env, params, s_bad, rescuable, fwhm_after, limit) -> dict:
    """How the policy of ``--checkpoint`` fares from the bad starts: its first step, its whole episode."""
    import jax
    import jax.numpy as jnp

    from temporl_jax.agents import evaluate
    from temporl_jax.agents.loading import load_policy
    from temporl_jax.envs.laser import LaserEnvState

    policy = load_policy(args.checkpoint, args.seed_index)
    a0 = policy(s_bad)
    first_ok = np.asarray(jax.jit(jax.vmap(fwhm_after))(s_bad, a0)) < limit

    starts = jax.vmap(lambda s: LaserEnvState(state=s, time=jnp.zeros((), jnp.int32)))(s_bad)
    act = lambda obs: policy.trainer.act(policy.state, obs)
    survived = np.asarray(jax.jit(lambda st: evaluate.survives(env, params, act, st.state, st,
                                                               jax.random.PRNGKey(0)))(starts))
    return {
        "checkpoint": os.path.abspath(args.checkpoint),
        "seed_index": args.seed_index,
        "first_step_saved_fraction": float(first_ok.mean()),
        "episode_survived_fraction": float(survived.mean()),
        "saved_of_rescuable_fraction": float(survived[rescuable].mean()) if rescuable.any() else float("nan"),
    }


def _print(out: dict, name: str, limit: float, unit: str) -> None:
    print(f"bad starts ({name} >= {limit:g}{unit} at s0): {out['bad_fraction']:.1%} of {out['draws']} draws")
    print(f"  saveable by one step: {out['rescuable_fraction']:.1%} of {out['examined']} examined; "
          f"median fraction of the action grid that saves: {out['rescue_volume_quantiles']['q50']:.2f}")
    print(f"  the saving TOD move points away from TOD = 0.5 in {out['tod_move_away_from_centre_fraction']:.0%} of "
          f"{out['tod_move_examined']} cases")
    if "policy" in out:
        pol = out["policy"]
        print(f"  policy: first step saves {pol['first_step_saved_fraction']:.1%}, "
              f"whole episode survives {pol['episode_survived_fraction']:.1%} of the bad starts")


def main(argv=None) -> dict:
    temporl_jax.configure_cpu()  # before jax starts its backend (allocator tuning, XLA flags)
    args = _parse(sys.argv[1:] if argv is None else argv)
    import jax
    import jax.numpy as jnp

    from temporl_jax.envs.laser import LaserEnvState

    env, params = temporl_jax.make(args.env, full_info=False)
    # what ends an episode early: MDP-2 a pulse of FWHM >= 20 ps, MDP-1 an L1 >= l1_max
    name, limit, unit = (("fwhm_ps", float(params.fwhm_max_ps), " ps") if args.env == "TempoRL-MDP2"
                         else ("l1", float(params.l1_max), ""))
    fwhm = jax.jit(jax.vmap(lambda s: getattr(env.metrics(s, params), name)))
    step_key = jax.random.PRNGKey(0)  # the laser step is deterministic

    def fwhm_after(s, a):  # the terminating metric after one environment step from state s
        start = LaserEnvState(state=s, time=jnp.zeros((), jnp.int32))
        return env.step_env(step_key, start, a, params)[4][name]

    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.draws)
    _, st = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    f0 = np.asarray(fwhm(st.state))
    bad_idx = np.flatnonzero(f0 >= limit)
    s_bad = st.state[bad_idx[: args.max_bad]]

    g = np.linspace(-1.0, 1.0, args.grid)
    actions = jnp.asarray(list(itertools.product(g, g, g)), jnp.float32)

    # one bad start at a time over the whole grid keeps memory flat
    f1 = np.asarray(jax.lax.map(lambda s: jax.vmap(fwhm_after, in_axes=(None, 0))(s, actions), s_bad))
    saved = f1 < limit  # (bad, grid^3)
    rescuable = saved.any(axis=1)
    volume = saved.mean(axis=1)
    # sign of the mean saving TOD move against the sign of (TOD - 0.5)
    tod_dev = np.asarray(s_bad[:, 1]) - 0.5
    mean_tod = np.array([np.asarray(actions)[m, 1].mean() if m.any() else 0.0 for m in saved])
    clear = rescuable & (np.abs(mean_tod) > 0.2) & (np.abs(tod_dev) > 0.02)
    away = float(np.mean(np.sign(mean_tod[clear]) == np.sign(tod_dev[clear]))) if clear.any() else float("nan")
    out = {
        "env": args.env,
        "draws": args.draws,
        "bad_fraction": float(len(bad_idx) / args.draws),
        "examined": int(len(s_bad)),
        "rescuable_fraction": float(rescuable.mean()),
        "rescue_volume_quantiles": dict(zip(("q10", "q25", "q50", "q75", "q90"),
                                            map(float, np.quantile(volume, [0.1, 0.25, 0.5, 0.75, 0.9])))),
        "tod_move_away_from_centre_fraction": away,
        "tod_move_examined": int(clear.sum()),
    }

    if args.checkpoint:
        out["policy"] = _policy_stats(args, env, params, s_bad, rescuable, fwhm_after, limit)
    _print(out, name, limit, unit)
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
