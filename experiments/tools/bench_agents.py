"""Image agents' training throughput and where an env step's time goes (issue 27).

``python -m experiments.bench --no-env --agents --obs knobs measured frog`` trains
SAC and PPO with the robust preset's agent settings (``presets.resolve`` +
``groups.make_groups``: the groups the sweep itself would train for the
variants nominal-knobs, nominal-measured and nominal-frog; gamma 0.7) for 1 and
5 seeds (``jit(vmap(train_chunk))``, as the sweep) and reports, per case:

- env steps/s, all seeds together and per seed;
- the time per env step (wall / (env steps per seed x seeds)), and its CPU
  time (``process_time``, all this process's threads: what other processes on
  a shared machine move least), split (in CPU time, and in wall time beside it)
  into
  ``env_ms``: the env alone, a ``lax.scan`` of the same vmapped, auto-resetting
  batch of lean env steps (seeds x num_envs, uniform random actions: episodes
  end and reset as in training) and the observation it returns (the SHG-FROG
  trace included), timed on its own;
  ``encoder_ms`` (SAC with a conv encoder): a jitted, vmapped scan of SAC's
  gradient step (``sac.make_gradient_step``) on the trained state's replay
  buffer, minus the same gradient step on the encoder's feature vectors (an MLP
  SAC whose observation is the encoder's output, a replay buffer of those
  vectors): the encoder's forward passes (s, s' current and target), its
  backward pass and its Adam / Polyak share, and reading images rather than
  vectors from the buffer, times gradient steps per env step (env and
  gradient-step timings: the best of 5 repeats of >= 0.3 s each);
  ``update_rest_ms``: total - env - encoder: the heads' and actor's update,
  acting, the replay buffer, one evaluation episode per chunk (PPO: the whole
  update, its two conv encoders included: PPO's split has no encoder line);
- the reference ratio: each case's time per env step over the knob MLP SAC's
  at the same seed count, measured in the same run.

The "before" of FROG SAC is the conv design of issue 13 (``LEGACY_CONV``:
image_pool=1, conv_kernels=(8, 2, 2), feature_dim=0), timed in the same run.
Compile time and the first chunk (learning_starts' random steps, the warm-up)
are excluded from every figure; steps/s are from ``timed_chunks`` chunks of
``steps`` env steps per seed after it.
"""

from __future__ import annotations

import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

AGENT_OBS = ("knobs", "measured", "frog")
VARIANT_OF_OBS = {"knobs": "nominal-knobs", "measured": "nominal-measured", "frog": "nominal-frog"}
LEGACY_CONV = {"image_pool": 1, "conv_kernels": (8, 2, 2), "feature_dim": 0}
DEFAULT_STEPS = {"sac": 1200, "ppo": 1536}  # env steps per seed per timed chunk (PPO: one rollout of 6 x 256)
# XLA options of every program this module compiles (tests set faster compiles)
COMPILER_OPTIONS: dict = {}
GOALS = {"frog_sac_5seeds_per_seed_steps_per_s": 220.0, "frog_sac_over_knob_sac_time_per_step": 3.0}


def agent_group(preset: str, algo: str, obs: str):
    """The sweep's group of ``algo`` on the preset's variant for ``obs``:
    (env id, env kwargs, Config with the group's first gamma)."""
    from experiments.engine import groups as groups_lib
    from experiments.engine import presets

    spec = presets.resolve(preset, algos=(algo,), variants=[VARIANT_OF_OBS[obs]], seeds=1)
    (group,) = groups_lib.make_groups(spec)
    return group.env_id, dict(group.env_kwargs), group.config.replace(gamma=group.rows[0][0])


def _jit(fn):
    return jax.jit(fn, compiler_options=dict(COMPILER_OPTIONS) or None)


def make_env(env_id: str, env_kwargs: dict):
    """The env of a case (``runner.make_env``: built once per process)."""
    from temporl_jax.agents import runner

    return runner.make_env(env_id, env_kwargs)


def _chunked(algo: str, cfg, steps: int):
    """``cfg`` with chunks of ``steps`` env steps per seed (rounded to whole
    iterations), 3 chunks in all and one evaluation episode per chunk. PPO's
    rollout becomes ``steps / num_envs`` steps per env (its cost per env step is
    n_epochs passes over each sample whatever the rollout's length)."""
    if algo == "ppo":  # n_steps * num_envs a multiple of batch_size
        unit = np.lcm(cfg.batch_size, cfg.num_envs) // cfg.num_envs
        cfg = cfg.replace(n_steps=int(max(unit, steps // cfg.num_envs // unit * unit)))
    vec = cfg.steps_per_iteration
    chunk = max(vec, steps // vec * vec)
    return cfg.replace(eval_every=chunk, total_timesteps=3 * chunk, eval_episodes=1)


def _train_timing(trainer, n_seeds: int, timed_chunks: int):
    """(the state after the timed chunks, env steps per seed timed, wall s)."""
    keys = jax.random.split(jax.random.key(0), n_seeds)
    state = _jit(jax.vmap(trainer.init))(keys)
    chunk_fn = _jit(jax.vmap(trainer.train_chunk))
    state, m = chunk_fn(state)  # compile + first chunk (learning_starts, warm-up)
    jax.block_until_ready(m)
    steps0 = int(np.asarray(m["env_steps"])[0])
    c, t = time.process_time(), time.perf_counter()
    for _ in range(timed_chunks):
        state, m = chunk_fn(state)
    jax.block_until_ready(m)
    return state, int(np.asarray(m["env_steps"])[0]) - steps0, time.perf_counter() - t, time.process_time() - c


def _best_of(fn, args, repeats: int, min_time: float = 0.3) -> np.ndarray:
    """(best wall s, best CPU s) per call over ``repeats`` repeats of as many
    calls as last ``min_time`` s together, compile excluded."""
    jax.block_until_ready(fn(*args))  # compile
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    n = max(1, int(np.ceil(min_time / max(time.perf_counter() - t, 1e-6))))
    best = np.array([np.inf, np.inf])
    for _ in range(repeats):
        c, t = time.process_time(), time.perf_counter()
        for _ in range(n):
            out = fn(*args)
        jax.block_until_ready(out)
        best = np.minimum(best, np.array([time.perf_counter() - t, time.process_time() - c]) / n)
    return best


def env_only_ms(env, params, num_envs: int, n_seeds: int, n_steps: int, repeats: int = 5) -> np.ndarray:
    """(wall, CPU) ms per env step of a scanned, vmapped (seeds x num_envs) auto-resetting
    rollout of ``env`` with uniform random actions."""
    from temporl_jax.agents import common

    env = common.unit_action_env(env, params)
    reset, step = common.vector_env(env, params, num_envs)
    act_dim = int(np.prod(env.action_space(params).shape))

    def rollout(key):
        obs, state = reset(key)

        def body(carry, k):
            state, _ = carry
            ka, ks = jax.random.split(k)
            a = jax.random.uniform(ka, (num_envs, act_dim), jnp.float32, -1.0, 1.0)
            obs, state, r, *_ = step(ks, state, a)
            return (state, obs), r

        (_, obs), r = jax.lax.scan(body, (state, obs), jax.random.split(key, n_steps))
        return obs, r

    fn = _jit(jax.vmap(rollout))
    keys = jax.random.split(jax.random.key(7), n_seeds)
    return 1e3 * _best_of(fn, (keys,), repeats) / (n_steps * num_envs * n_seeds)


def _feature_sac(cfg, nets, learner, buffer, xi_shape):
    """(nets, learner, buffer) of an MLP SAC whose observations are ``nets``'
    encoder features: the same heads, actor, batch and buffer fill, no encoder."""
    from temporl_jax.agents import buffer as replay
    from temporl_jax.agents import networks, sac

    pooled = jnp.zeros(nets.stored_shape, jnp.float32)
    enc = jax.tree.map(lambda x: x[0], learner.critic_params["encoder"])
    feat_dim = int(np.prod(jax.eval_shape(nets.encoder.apply, enc, pooled).shape))
    act_dim = int(buffer.data.action.shape[-1])
    mlp = sac.make_networks(cfg.replace(encoder="mlp"), (feat_dim,), act_dim)
    asym = xi_shape is not None

    def one(key, size):
        k_a, k_q1, k_q2, k_d = jax.random.split(key, 4)
        x, a = jnp.zeros((feat_dim,)), jnp.zeros((act_dim,))
        xi = (jnp.zeros(xi_shape),) if asym else ()
        actor_params = mlp.actor.init(k_a, x)
        critic = jax.vmap(lambda k: mlp.qnet.init(k, x, a, *xi))(jnp.stack([k_q1, k_q2]))
        opt = optax.adam(1.0)
        lrn = sac.Learner(actor_params=actor_params, critic_params=critic, target_params=critic,
                          log_alpha=jnp.zeros(()), actor_opt=opt.init(actor_params), critic_opt=opt.init(critic),
                          alpha_opt=opt.init(jnp.zeros(())))
        row = replay.Transition(obs=x, action=a, reward=jnp.zeros(()), next_obs=x, terminated=jnp.zeros(()))
        if asym:
            row = sac.PrivilegedTransition(*row, xi=xi[0])
        buf = replay.init(int(buffer.capacity), row)
        data = jax.tree.map(lambda d: jax.random.uniform(k_d, d.shape, d.dtype, -1.0, 1.0), buf.data)
        return lrn, buf.replace(data=data, size=size, ptr=size % buf.capacity)

    keys = jax.random.split(jax.random.key(11), int(buffer.size.shape[0]))
    lrn, buf = jax.vmap(one)(keys, buffer.size)
    return mlp, lrn, buf


def encoder_ms_per_gradient_step(cfg, env, params, state, n_grad: int = 24, repeats: int = 5):
    """((wall, CPU) ms per gradient step with the encoder, the same without it), all seeds
    of ``state`` (a vmapped SAC TrainState after training) together."""
    from temporl_jax.agents import networks, sac

    nets = sac.make_networks(cfg, networks.obs_shape(env, params), int(state.buffer.data.action.shape[-1]))
    asym = bool(cfg.asymmetric_critic)
    xi_shape = tuple(state.buffer.data.xi.shape[2:]) if asym else None

    def scanned(gs):
        def run(learner, key, buf, hp):
            return jax.lax.scan(lambda l, k: gs(l, k, buf, hp), learner, jax.random.split(key, n_grad))[1]
        return _jit(jax.vmap(run))

    keys = jax.random.split(jax.random.key(5), int(state.env_steps.shape[0]))
    with_enc = _best_of(scanned(sac.make_gradient_step(cfg, nets, asym)),
                        (state.learner, keys, state.buffer, state.hparams), repeats)
    mlp, lrn, buf = _feature_sac(cfg, nets, state.learner, state.buffer, xi_shape)
    without = _best_of(scanned(sac.make_gradient_step(cfg.replace(encoder="mlp"), mlp, asym)),
                       (lrn, keys, buf, state.hparams), repeats)
    return 1e3 * with_enc / n_grad, 1e3 * without / n_grad


def time_agent(algo: str, cfg, env, params, n_seeds: int, *, timed_chunks: int = 2,
               env_steps_split: int = 100, split: bool = True) -> dict:
    """One case: training throughput and the per-env-step split (CPU and wall)."""
    from temporl_jax.agents import get_algorithm, runner

    module = get_algorithm(algo)
    trainer = runner.build_trainer(module, cfg, env, params)  # what the sweep trains (the lean env)
    state, done, wall, cpu = _train_timing(trainer, n_seeds, timed_chunks)
    total = 1e3 * np.array([wall, cpu]) / (done * n_seeds)
    out = {"algo": algo, "seeds": n_seeds, "env_steps_per_s": done * n_seeds / wall,
           "env_steps_per_s_per_seed": done / wall, "steps_timed_per_seed": done, "wall_s": wall, "cpu_s": cpu,
           "ms_per_env_step": total[0], "cpu_ms_per_env_step": total[1]}
    if not split:
        return out
    train_env = env.lean() if hasattr(env, "lean") else env
    env_ms = env_only_ms(train_env, params, cfg.num_envs, n_seeds, env_steps_split)
    enc_ms = np.zeros(2)
    if algo == "sac" and isinstance(state.learner.critic_params, dict) and "encoder" in state.learner.critic_params:
        with_enc, without = encoder_ms_per_gradient_step(cfg, env, params, state)
        per_env_step = cfg.num_gradient_steps / cfg.steps_per_iteration / n_seeds  # gradient steps per env step
        enc_ms = (with_enc - without) * per_env_step
        out["encoder_timing"] = {
            "gradient_step_ms_all_seeds": with_enc[0], "gradient_step_ms_without_encoder": without[0],
            "gradient_step_cpu_ms_all_seeds": with_enc[1], "gradient_step_cpu_ms_without_encoder": without[1],
            "gradient_steps_per_env_step_per_seed": cfg.num_gradient_steps / cfg.steps_per_iteration}
    for key, i in (("split_cpu_ms_per_env_step", 1), ("split_ms_per_env_step", 0)):
        out[key] = {"env_ms": env_ms[i], "encoder_ms": enc_ms[i] if algo == "sac" else None,
                    "update_rest_ms": total[i] - env_ms[i] - enc_ms[i]}
    out["split_fraction_cpu"] = {k: (None if v is None else v / total[1])
                                 for k, v in out["split_cpu_ms_per_env_step"].items()}
    return out


def _case_name(algo, obs, n_seeds, legacy=False):
    return f"{algo}_{obs}{'_legacy_conv' if legacy else ''}_{n_seeds}seed" + ("s" if n_seeds > 1 else "")


FIELDS_SHOWN = ("num_envs", "batch_size", "gradient_steps", "hidden", "n_steps", "n_epochs", "buffer_size",
                "image_pool", "conv_kernels", "feature_dim", "conv_channels", "gamma")


def _fields(cfg) -> dict:
    return {f.name: list(v) if isinstance(v := getattr(cfg, f.name), tuple) else v
            for f in dataclasses.fields(cfg) if f.name in FIELDS_SHOWN}


def bench_image_agents(algos=("sac", "ppo"), observations=AGENT_OBS, seeds_list=(1, 5), preset="robust",
                       steps=None, legacy=True, timed_chunks=2, split=True, quiet=False, overrides=None) -> dict:
    """Issue 27's agent figures, all in one run: {"image_agents_<algos>_<observations>": {...}}.
    The knob MLP SAC is always timed (the reference of every ratio).
    ``steps``: {algo: env steps per seed per chunk}; ``overrides``: {algo:
    Config fields} over the preset's (tests shrink the agents with it)."""
    # one entry per (algorithms, observations) asked for: runs of other sets merge beside it
    entry = "image_agents_" + "_".join(dict.fromkeys(algos)) + "_" + "_".join(dict.fromkeys(observations))
    observations = tuple(dict.fromkeys(("knobs",) + tuple(observations)))  # the reference first
    algos = tuple(dict.fromkeys(("sac",) + tuple(algos)))
    load_before = os.getloadavg()
    cases = {}
    for algo in algos:
        for obs in observations:
            env_id, env_kwargs, cfg = agent_group(preset, algo, obs)
            cfg = cfg.replace(**(overrides or {}).get(algo, {}))
            variants = [(False, cfg)]
            if legacy and algo == "sac" and obs == "frog":
                variants.append((True, cfg.replace(**LEGACY_CONV)))
            for is_legacy, c in variants:
                c = _chunked(algo, c, (steps or {}).get(algo, DEFAULT_STEPS[algo]))
                for n_seeds in seeds_list:
                    name = _case_name(algo, obs, n_seeds, is_legacy)
                    r = time_agent(algo, c, *make_env(env_id, env_kwargs), n_seeds, timed_chunks=timed_chunks,
                                   split=split)
                    cases[name] = dict(r, env_id=env_id, obs=obs, config_fields=_fields(c), config=(
                        f"preset {preset}, variant {VARIANT_OF_OBS[obs]}"
                        + (", issue 13's conv design (LEGACY_CONV)" if is_legacy else "")))
                    if not quiet:
                        _print_case(name, r)
    for name, r in cases.items():  # the reference ratios: the knob MLP SAC's (and the same algorithm's on knobs)
        for key, ref_algo in (("time_per_step_over_knob_sac", "sac"), ("time_per_step_over_knob_same_algo", r["algo"])):
            ref = cases.get(_case_name(ref_algo, "knobs", r["seeds"]))
            if ref is not None:
                r[key] = r["ms_per_env_step"] / ref["ms_per_env_step"]
                r[key + "_cpu"] = r["cpu_ms_per_env_step"] / ref["cpu_ms_per_env_step"]
    out = {"preset": preset, "cases": cases, "load_average_before": list(load_before),
           "load_average_after": list(os.getloadavg()), "timing": __doc__.split("\n\n", 1)[1].strip()}
    out["goals"] = goals(cases)
    if not quiet:
        for k, v in out["goals"].items():
            print(f"goal {k}: {v}", flush=True)
    return {entry: out}


def goals(cases: dict) -> dict:
    """Issue 27's agent goals from the cases measured (those present)."""
    out = {}
    frog5, legacy5 = cases.get("sac_frog_5seeds"), cases.get("sac_frog_legacy_conv_5seeds")
    if frog5 is not None:
        per_seed = frog5["env_steps_per_s_per_seed"]
        out["frog_sac_5seeds_per_seed_env_steps_per_s"] = {
            "value": per_seed, "goal": f">= {GOALS['frog_sac_5seeds_per_seed_steps_per_s']:.0f}",
            "met": bool(per_seed >= GOALS["frog_sac_5seeds_per_seed_steps_per_s"]),
            "before_legacy_conv": None if legacy5 is None else legacy5["env_steps_per_s_per_seed"]}
        ratio = frog5.get("time_per_step_over_knob_sac")
        if ratio is not None:
            out["frog_sac_over_knob_sac_time_per_step_5seeds"] = {
                "value": ratio, "goal": f"<= {GOALS['frog_sac_over_knob_sac_time_per_step']:.0f}",
                "met": bool(ratio <= GOALS["frog_sac_over_knob_sac_time_per_step"]),
                "before_legacy_conv": None if legacy5 is None else legacy5.get("time_per_step_over_knob_sac"),
                "value_cpu_time": frog5.get("time_per_step_over_knob_sac_cpu"),
                "before_legacy_conv_cpu_time": None if legacy5 is None
                else legacy5.get("time_per_step_over_knob_sac_cpu")}
    return out


def _print_case(name: str, r: dict):
    line = (f"{name:28s} {r['env_steps_per_s']:8.0f} env steps/s ({r['env_steps_per_s_per_seed']:7.0f} per seed, "
            f"{r['steps_timed_per_seed']} steps/seed in {r['wall_s']:.1f} s) {r['ms_per_env_step']:.3f} ms/step")
    s = r.get("split_cpu_ms_per_env_step")
    if s:
        line += f"; CPU {r['cpu_ms_per_env_step']:.3f} ms/step"
        enc = "-" if s["encoder_ms"] is None else f"{s['encoder_ms']:.3f}"
        line += f" = env {s['env_ms']:.3f} + encoder {enc} + rest {s['update_rest_ms']:.3f}"
    print(line, flush=True)
