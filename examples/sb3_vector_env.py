"""Stable-Baselines3's PPO and SAC on TempoRL-MDP2 through our Gymnasium vector env.

    pip install torch --index-url https://download.pytorch.org/whl/cpu   # a CPU torch first (not GBs of CUDA)
    pip install -e ".[sb3]"
    python examples/sb3_vector_env.py                       # both, 10k env steps each: ~6 min on 2 busy cores
    python examples/sb3_vector_env.py --algos ppo --steps 100000 --plot sb3.png

``gym.make_vec("TempoRL-MDP2-v0", num_envs=N)`` steps N copies in one jitted
call; ``SB3VecEnv`` puts it behind SB3's own VecEnv interface (SB3 does not
step Gymnasium's VectorEnv), and SB3's ``VecMonitor`` records the episodes.
Prints each agent's x_T (x after an episode's last action, deterministic
policy, one episode per copy) beside x*, and the fraction of those episodes
that ended with ``is_success`` (x >= 0.98 x*).
"""

import argparse
import json

import numpy as np


def episode_log():
    """An SB3 callback keeping (env steps so far, x_T) of every training episode."""
    from stable_baselines3.common.callbacks import BaseCallback

    class EpisodeLog(BaseCallback):
        episodes: list

        def _on_step(self):
            for done, info in zip(self.locals["dones"], self.locals["infos"]):
                if done:  # info is the ended step's: x of the episode's last state
                    self.episodes.append((self.num_timesteps, float(info["x"])))
            return True

    log = EpisodeLog()
    log.episodes = []
    return log


def make_venv(num_envs, seed):
    import gymnasium as gym
    from stable_baselines3.common.vec_env import VecMonitor

    import temporl_jax.adapters.gymnasium_env  # noqa: F401  (registers the ids)
    from temporl_jax.adapters.sb3_vec_env import SB3VecEnv

    venv = VecMonitor(SB3VecEnv(gym.make_vec("TempoRL-MDP2-v0", num_envs=num_envs)))
    venv.seed(seed)
    return venv


def evaluate(model, venv):
    """x_T and is_success of one deterministic episode per copy."""
    venv.seed(10_000)
    obs, x_t, success = venv.reset(), [None] * venv.num_envs, [None] * venv.num_envs
    while any(v is None for v in x_t):
        obs, _, dones, infos = venv.step(model.predict(obs, deterministic=True)[0])
        for i in np.flatnonzero(dones):
            if x_t[i] is None:
                x_t[i], success[i] = float(infos[i]["x"]), bool(infos[i]["is_success"])
    return float(np.mean(x_t)), float(np.mean(success))


def train(name, steps, seed, gamma, num_envs=8):
    import stable_baselines3 as sb3

    venv = make_venv(num_envs, seed)
    settings = {"ppo": dict(n_steps=256, batch_size=256), "sac": dict(learning_starts=1000)}[name]
    model = {"ppo": sb3.PPO, "sac": sb3.SAC}[name]("MlpPolicy", venv, gamma=gamma, seed=seed, device="cpu",
                                                   **settings)
    log = episode_log()
    model.learn(steps, callback=log)
    x_t, success = evaluate(model, venv)
    x_star = venv.unwrapped.venv.x_star  # VecMonitor -> SB3VecEnv -> TempoRLVectorEnv
    venv.close()
    return {"x_T": x_t, "x_star": x_star, "success_rate": success, "episodes": log.episodes,
            "num_timesteps": model.num_timesteps}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algos", nargs="+", choices=["ppo", "sac"], default=["ppo", "sac"])
    ap.add_argument("--steps", type=int, default=10_000, help="env steps per agent (default 10000)")
    ap.add_argument("--gamma", type=float, default=0.9)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plot", metavar="FILE.png", help="x_T of the training episodes over training")
    ap.add_argument("--json", metavar="FILE.json", help="write the results")
    args = ap.parse_args(argv)
    import temporl_jax

    temporl_jax.configure_cpu()
    results = {}
    for name in args.algos:
        r = results[name] = train(name, args.steps, args.seed, args.gamma)
        x_star = results["x_star"] = r["x_star"]
        print(f"SB3 {name.upper()}, {r['num_timesteps']} steps: x_T {r['x_T']:.3f} (x* {x_star:.3f}, x_T / x* "
              f"{r['x_T'] / x_star:.2f}), is_success {r['success_rate']:.0%}; {len(r['episodes'])} training episodes",
              flush=True)
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.2))
        for name in args.algos:
            steps, x = np.array(results[name]["episodes"]).T
            window = max(len(x) // 20, 1)  # a running mean over ~5 % of the episodes
            ax.plot(steps[window - 1:], np.convolve(x, np.ones(window) / window, "valid"), label=f"SB3 {name.upper()}")
        ax.axhline(results["x_star"], color="k", lw=0.8, ls="--", label="x* (nominal laser)")
        ax.set(xlabel="env steps", ylabel="x_T (training episodes)", title="TempoRL-MDP2")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=1)
    return results


if __name__ == "__main__":
    main()
