"""rejax's PPO and SAC on TempoRL-MDP2, trained entirely on the device.

    pip install -e ".[examples]"                  # rejax 0.1.3 (and distrax)
    python examples/rejax_ppo_sac.py              # both, 40k env steps each: ~3 min on 2 busy cores
    python examples/rejax_ppo_sac.py --algos ppo --steps 100000 --plot rejax.png

rejax speaks gymnax's older API, a step returning five values (one ``done``):
gymnax's ``LegacyStepAPIWrapper`` gives it that from our six (``done`` =
terminated or truncated). rejax deep-copies its configuration, and with it
the env; that wrapper's attribute forwarding recurses on a copy, so the
subclass below hands over the same object (an env holds no mutable state).
Prints each agent's x_T (the peak-intensity ratio after an episode's last
action, mean of 16 episodes, rejax's policies sampling their actions) beside
x* of the nominal laser; ``--plot`` draws x_T over training.
"""

import argparse
import json

import jax
import jax.numpy as jnp

import temporl_jax


def nominal_x_star(params) -> float:
    """x*, the best x over the knob cube for the env's laser (the packaged table)."""
    from temporl_jax.adapters.gymnasium_env import X_STAR_TABLE
    from temporl_jax.physics.optimum import x_star_lookup

    with open(X_STAR_TABLE, encoding="utf-8") as f:
        return float(x_star_lookup(params.model, params.laser, table=json.load(f)).x_star)


def terminal_metrics(env, params, act, key, episodes=16):
    """Means over ``episodes`` episodes of ``act(obs, key)``: x after the
    last action (x_T) and the return. Jittable: rejax calls it as its
    evaluation during training."""
    def episode(k):
        k_reset, k_steps = jax.random.split(k)
        obs, state = env.reset(k_reset, params)

        def step(carry, k):
            obs, state, alive, x, ret = carry
            k_act, k_env = jax.random.split(k)
            obs, state, reward, terminated, truncated, info = env.step(k_env, state, act(obs, k_act), params)
            x = jnp.where(alive, info["x"], x)  # frozen once the episode has ended
            ret = ret + jnp.where(alive, reward, 0.0)
            return (obs, state, alive & ~(terminated | truncated), x, ret), None

        init = (obs, state, jnp.bool_(True), jnp.float32(0.0), jnp.float32(0.0))
        (_, _, _, x, ret), _ = jax.lax.scan(step, init, jax.random.split(k_steps, params.max_steps_in_episode))
        return x, ret

    x, ret = jax.vmap(episode)(jax.random.split(key, episodes))
    return {"x_T": x.mean(), "return": ret.mean()}


def train(name, steps, seed, gamma, evaluations=8):
    from gymnax.wrappers.compat import LegacyStepAPIWrapper
    from rejax import PPO, SAC

    class FiveValueStep(LegacyStepAPIWrapper):
        def __deepcopy__(self, memo):
            return self

    env, params = temporl_jax.make("TempoRL-MDP2")
    settings = {"ppo": dict(num_envs=16, num_steps=50, num_minibatches=4, num_epochs=4, ent_coef=0.0,
                            normalize_observations=True, normalize_rewards=True),
                "sac": dict(num_envs=4, fill_buffer=1000, batch_size=256, buffer_size=100_000)}[name]
    algo = {"ppo": PPO, "sac": SAC}[name].create(
        env=FiveValueStep(env.lean()), env_params=params, total_timesteps=steps,
        eval_freq=max(steps // evaluations, 1), gamma=gamma, **settings)
    # evaluate on the full env (x_T, return), 16 episodes, in place of rejax's 128-episode return
    algo = algo.replace(eval_callback=lambda algo, ts, rng: terminal_metrics(env, params, algo.make_act(ts), rng))
    _, curve = jax.jit(algo.train)(jax.random.key(seed))
    return {"x_T": float(curve["x_T"][-1]), "curve_x_T": curve["x_T"].tolist(),
            "curve_return": curve["return"].tolist(), "eval_every": algo.eval_freq}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algos", nargs="+", choices=["ppo", "sac"], default=["ppo", "sac"])
    ap.add_argument("--steps", type=int, default=40_000, help="env steps per agent (default 40000)")
    ap.add_argument("--gamma", type=float, default=0.9)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plot", metavar="FILE.png", help="x_T over training")
    ap.add_argument("--json", metavar="FILE.json", help="write the results")
    args = ap.parse_args(argv)
    temporl_jax.configure_cpu()
    x_star = nominal_x_star(temporl_jax.make("TempoRL-MDP2")[1])
    results = {"x_star": x_star}
    for name in args.algos:
        r = results[name] = train(name, args.steps, args.seed, args.gamma)
        print(f"rejax {name.upper()}, {args.steps} steps: x_T {r['x_T']:.3f} (x* {x_star:.3f}, "
              f"x_T / x* {r['x_T'] / x_star:.2f}); x_T before training {r['curve_x_T'][0]:.3f}, "
              f"return {r['curve_return'][0]:.1f} -> {r['curve_return'][-1]:.1f}", flush=True)
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.2))
        for name in args.algos:
            r = results[name]
            ax.plot([i * r["eval_every"] for i in range(len(r["curve_x_T"]))], r["curve_x_T"], label=f"rejax {name.upper()}")
        ax.axhline(x_star, color="k", lw=0.8, ls="--", label="x* (nominal laser)")
        ax.set(xlabel="env steps", ylabel="x_T (16 episodes)", title="TempoRL-MDP2")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=1)
    return results


if __name__ == "__main__":
    main()
