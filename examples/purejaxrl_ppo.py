"""PureJaxRL's continuous-action PPO on TempoRL-MDP2, its own script unchanged.

    git clone https://github.com/luchris429/purejaxrl   # a folder of scripts, not a package
    pip install distrax                                 # what its PPO imports (or: pip install -e ".[examples]")
    python examples/purejaxrl_ppo.py --purejaxrl ./purejaxrl --plot purejaxrl.png   # 40k env steps: ~1 min
    PUREJAXRL=./purejaxrl python examples/purejaxrl_ppo.py --steps 200000

``purejaxrl/ppo_continuous_action.py``'s ``make_train`` builds its env as
``BraxGymnaxWrapper(ENV_NAME)`` with params None, then wraps it in its own
``LogWrapper``, ``ClipAction`` (to [-1, 1], our action box), ``VecEnv`` and
the normalisers, all speaking gymnax's older five-value step. So this script

1. stands in empty modules for brax and navix where they are not installed
   (``purejaxrl/wrappers.py`` imports both at the top; neither is used here);
2. replaces the script's ``BraxGymnaxWrapper`` with our env in gymnax's
   ``LegacyStepAPIWrapper`` (``done`` = terminated or truncated; params None
   is the env's default laser).

Wrapper order: PureJaxRL's ``LogWrapper`` goes *over* ``LegacyStepAPIWrapper``
(it unpacks five values). gymnax's own ``LogWrapper`` speaks the six-value
API, so it goes *under* it: ``LegacyStepAPIWrapper(gymnax LogWrapper(env))``;
the other way round fails with "not enough values to unpack (expected 6, got 5)".
Prints the x_T (x after the last action) of the training episodes that ended
in the last updates, beside x* of the nominal laser.
"""

import argparse
import importlib
import importlib.util
import json
import os
import sys
import types

import numpy as np

import temporl_jax

CONFIG = {  # PureJaxRL's continuous-PPO settings, sized for a CPU and 50-step episodes
    "LR": 3e-4, "NUM_ENVS": 16, "NUM_STEPS": 50, "UPDATE_EPOCHS": 4, "NUM_MINIBATCHES": 4,
    "GAMMA": 0.9, "GAE_LAMBDA": 0.95, "CLIP_EPS": 0.2, "ENT_COEF": 0.0, "VF_COEF": 0.5, "MAX_GRAD_NORM": 0.5,
    "ACTIVATION": "tanh", "ENV_NAME": "TempoRL-MDP2", "ANNEAL_LR": False, "NORMALIZE_ENV": True, "DEBUG": False,
}


def import_ppo(checkout: str):
    """PureJaxRL's ppo_continuous_action module from a checkout (the repository
    or its ``purejaxrl/`` folder), with brax and navix stood in where missing."""
    folder = os.path.join(checkout, "purejaxrl") if os.path.isdir(os.path.join(checkout, "purejaxrl")) else checkout
    if not os.path.isfile(os.path.join(folder, "ppo_continuous_action.py")):
        raise SystemExit(f"error: no ppo_continuous_action.py in {checkout} (nor in its purejaxrl/ folder): "
                         "give a checkout of https://github.com/luchris429/purejaxrl")
    if importlib.util.find_spec("brax") is None:
        for name in ("brax", "brax.envs", "brax.envs.wrappers", "brax.envs.wrappers.training"):
            sys.modules[name] = types.ModuleType(name)
        training = sys.modules["brax.envs.wrappers.training"]
        training.EpisodeWrapper = training.AutoResetWrapper = None  # imported by name, used by Brax envs only
    if importlib.util.find_spec("navix") is None:
        sys.modules["navix"] = types.ModuleType("navix")
    sys.path.insert(0, folder)  # the script imports `wrappers` as a top-level module
    return importlib.import_module("ppo_continuous_action")


def nominal_x_star(params) -> float:
    """x*, the best x over the knob cube for the env's laser (the packaged table)."""
    from temporl_jax.adapters.gymnasium_env import X_STAR_TABLE
    from temporl_jax.physics.optimum import x_star_lookup

    with open(X_STAR_TABLE, encoding="utf-8") as f:
        return float(x_star_lookup(params.model, params.laser, table=json.load(f)).x_star)


def train(checkout: str, steps: int, seed: int):
    import jax
    from gymnax.wrappers.compat import LegacyStepAPIWrapper

    ppo = import_ppo(checkout)
    env, _ = temporl_jax.make("TempoRL-MDP2")
    env = LegacyStepAPIWrapper(env.lean())  # the lean twin: MDP-2's reward, fewer info entries
    ppo.BraxGymnaxWrapper = lambda env_name, **kwargs: env
    config = {**CONFIG, "TOTAL_TIMESTEPS": steps}
    out = jax.jit(ppo.make_train(config))(jax.random.key(seed))
    m = jax.device_get(out["metrics"])  # (updates, NUM_STEPS, NUM_ENVS) each
    ended = m["returned_episode"]
    per_update = lambda v: [float(v[u][ended[u]].mean()) if ended[u].any() else float("nan") for u in range(len(v))]
    last = slice(max(len(ended) - 2, 0), None)  # the episodes that ended in the last two updates
    return {"x_T": float(m["x"][last][ended[last]].mean()), "curve_x_T": per_update(m["x"]),
            "curve_return": per_update(m["returned_episode_returns"]),
            "steps_per_update": config["NUM_ENVS"] * config["NUM_STEPS"], "metric_shape": list(ended.shape)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--purejaxrl", default=os.environ.get("PUREJAXRL"), metavar="DIR",
                    help="a PureJaxRL checkout (default: $PUREJAXRL)")
    ap.add_argument("--steps", type=int, default=40_000, help="env steps (default 40000; 800 per update)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plot", metavar="FILE.png", help="x_T of the training episodes over training")
    ap.add_argument("--json", metavar="FILE.json", help="write the results")
    args = ap.parse_args(argv)
    if not args.purejaxrl:
        ap.error("give --purejaxrl DIR or set PUREJAXRL (git clone https://github.com/luchris429/purejaxrl)")
    temporl_jax.configure_cpu()
    r = train(args.purejaxrl, args.steps, args.seed)
    r["x_star"] = x_star = nominal_x_star(temporl_jax.make("TempoRL-MDP2")[1])
    print(f"PureJaxRL PPO, {args.steps} steps: x_T {r['x_T']:.3f} (x* {x_star:.3f}, x_T / x* "
          f"{r['x_T'] / x_star:.2f}); episode return {r['curve_return'][0]:.1f} -> {r['curve_return'][-1]:.1f}")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.2))
        steps = (np.arange(len(r["curve_x_T"])) + 1) * r["steps_per_update"]
        ax.plot(steps, r["curve_x_T"], label="PureJaxRL PPO (training episodes)")
        ax.axhline(x_star, color="k", lw=0.8, ls="--", label="x* (nominal laser)")
        ax.set(xlabel="env steps", ylabel="x_T", title="TempoRL-MDP2")
        ax.legend(loc="lower right")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(r, f, indent=1)
    return r


if __name__ == "__main__":
    main()
