"""PPO: learning on a probe, determinism, vmap, truncation, GAE, config checks.

Compilation dominates the cost on CPU, so the tests share one small PointProbe
configuration (compiled once un-vmapped and once vmapped) and the truncation
probe needs one compile per ``bootstrap_truncation`` setting.
"""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax.agents import normalize, onpolicy, ppo
from temporl_jax.agents.networks import MLP
from temporl_jax.envs.probe import PointProbe, TimeLimitProbe

# XLA's backend optimisations cost more compile time than these tiny programs
# ever run for; turn them off per function (no global flag, other tests unaffected).
jit = partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})

SMALL = dict(num_envs=4, n_steps=128, batch_size=128, n_epochs=4, eval_episodes=8,
             hidden=(32, 32))
POINT_CFG = ppo.Config(total_timesteps=16_384, eval_every=4096, gamma=0.9,
                       learning_rate=1e-3, **SMALL)


@pytest.fixture(scope="module")
def point():
    env = PointProbe()
    params = env.default_params
    trainer = ppo.make_train(POINT_CFG, env, params)
    jitted = jit(trainer.train)
    hp = POINT_CFG.hparams()
    # always pass hparams explicitly so every call hits the same compilation
    return env, params, trainer, lambda key, hparams=hp: jitted(key, hparams)


def _random_policy_return(env, params, key, episodes=64):
    """Mean return of uniform random actions in [-1, 1]^3 (same episode length)."""

    def episode(k):
        k0, k1 = jax.random.split(k)
        obs, state = env.reset_env(k0, params)

        def body(state, k):
            a = jax.random.uniform(k, (3,), minval=-1.0, maxval=1.0)
            _, state, r, _, _ = env.step_env(k, state, a, params)
            return state, r

        _, rewards = jax.lax.scan(body, state, jax.random.split(k1, params.max_steps_in_episode))
        return rewards.sum()

    return float(jnp.mean(jax.vmap(episode)(jax.random.split(key, episodes))))


def test_beats_random_policy_on_point_probe(point):
    env, params, trainer, train = point
    state, metrics = train(jax.random.PRNGKey(0))
    random_return = _random_policy_return(env, params, jax.random.PRNGKey(1))
    final = float(metrics["return"][-1])
    # optimum is ~19 (walk to the target within a few steps, then stay there)
    assert final > random_return + 5.0, (final, random_return)
    assert int(metrics["env_steps"][-1]) == trainer.num_chunks * 4096 == 16_384
    assert metrics["return"].shape == (trainer.num_chunks,)
    a = trainer.act(state, jnp.full((3,), 0.2))
    assert a.shape == (3,) and bool(jnp.all(jnp.abs(a) <= 1.0))


def test_same_key_identical(point):
    _, _, _, train = point
    s1, m1 = train(jax.random.PRNGKey(3))
    s2, m2 = train(jax.random.PRNGKey(3))
    assert jnp.issubdtype(s1.key.dtype, jax.dtypes.prng_key)  # a raw key is wrapped
    data = lambda x: jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x
    for a, b in zip(jax.tree.leaves((s1, m1)), jax.tree.leaves((s2, m2))):
        np.testing.assert_array_equal(np.asarray(data(a)), np.asarray(data(b)))
    _, m3 = train(jax.random.PRNGKey(4))
    assert not np.array_equal(m1["return"], m3["return"])


def _stack(trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


def test_vmap_seeds_and_hparams_match_separate_runs(point):
    _, _, trainer, train = point
    vtrain = jit(jax.vmap(trainer.train))
    keys = jnp.stack([jax.random.PRNGKey(5), jax.random.PRNGKey(6)])
    base = POINT_CFG.hparams()
    # 2 seeds, same hyperparameters
    same = _stack([base, base])
    # 2 seeds x different learning rates and gammas (same compiled program)
    diff = _stack([base, {**base, "learning_rate": jnp.float32(3e-4), "gamma": jnp.float32(0.7)}])
    for hps in (same, diff):
        _, vm = vtrain(keys, hps)
        for i in range(2):
            _, m = train(keys[i], jax.tree.map(lambda x: x[i], hps))
            np.testing.assert_array_equal(vm["env_steps"][i], m["env_steps"])
            for name in ("return", "v_loss", "approx_kl"):
                # batched matmuls round differently from unbatched ones (~1e-7
                # relative), and training amplifies it: tight after the first
                # chunk, looser at the end
                np.testing.assert_allclose(vm[name][i, 0], m[name][0], rtol=1e-4, atol=1e-6, err_msg=name)
                np.testing.assert_allclose(vm[name][i], m[name], rtol=3e-2, atol=1e-3, err_msg=name)
    # the two hyperparameter settings really trained differently
    assert not np.allclose(vm["v_loss"][0], vm["v_loss"][1])


def test_truncation_bootstrap_on_time_limit_probe():
    env = TimeLimitProbe()
    params = env.default_params  # 10 steps, reward 1, constant observation
    gamma = 0.9
    cfg = ppo.Config(total_timesteps=4000, num_envs=4, n_steps=50, batch_size=50, n_epochs=4,
                     eval_every=4000, eval_episodes=1, gamma=gamma, learning_rate=3e-3,
                     hidden=(16, 16))
    # bootstrap_truncation is a traced hyperparameter: both treatments in one jit
    hp = cfg.hparams()
    hps = _stack([hp, {**hp, "bootstrap_truncation": jnp.float32(0.0)}])
    keys = jnp.stack([jax.random.PRNGKey(0)] * 2)
    state, _ = jit(jax.vmap(ppo.make_train(cfg, env, params).train))(keys, hps)
    critic = MLP(hidden=(16, 16), out=1)
    v_boot, v_cut = jax.vmap(lambda p: critic.apply(p, jnp.full((3,), 0.5))[0])(state.params["critic"])
    target = 1.0 / (1.0 - gamma)  # 10
    assert abs(float(v_boot) - target) < 0.5, (v_boot, v_cut)
    # treating the limit as failure averages over the episode positions (~4.1)
    assert float(v_cut) < target - 3.0, (v_boot, v_cut)
    assert ppo.Config(bootstrap_truncation=False).hparams()["bootstrap_truncation"] == 0.0


def test_optional_features_run():
    # one compile for the optional features: obs / reward normalisation, the
    # clipped value loss, target_kl early stopping and the lr schedule
    env = PointProbe()
    cfg = ppo.Config(total_timesteps=1024, num_envs=4, n_steps=64, batch_size=64, n_epochs=2,
                     eval_every=512, eval_episodes=2, hidden=(8, 8), normalize_obs=True,
                     normalize_reward=True, clip_value_loss=True, gamma=0.9)
    train = jit(ppo.make_train(cfg, env, env.default_params).train)
    hp = cfg.hparams()
    state, metrics = train(jax.random.PRNGKey(0), hp)
    assert all(bool(jnp.all(jnp.isfinite(v))) for v in metrics.values())
    np.testing.assert_array_equal(metrics["update_fraction"], 1.0)  # target_kl off (inf)
    # a tiny target_kl: the first minibatch step (KL exactly 0) is taken, the
    # second one's KL exceeds 1.5 target_kl, so 1 of 4 x 2 steps per rollout
    _, m_kl = train(jax.random.PRNGKey(0), {**hp, "target_kl": jnp.float32(1e-9)})
    np.testing.assert_allclose(m_kl["update_fraction"], 1.0 / 8.0)
    np.testing.assert_array_equal(m_kl["approx_kl"], 0.0)
    # linear learning-rate schedule: lr (1 - steps / total) after each 256-step
    # rollout (0.75, 0.5 | 0.25, 0), averaged over the 2 rollouts of a chunk
    _, m_lr = train(jax.random.PRNGKey(0), {**hp, "anneal_lr": jnp.float32(1.0)})
    np.testing.assert_allclose(m_lr["learning_rate"], [0.625 * 3e-4, 0.125 * 3e-4], rtol=1e-5)
    np.testing.assert_allclose(metrics["learning_rate"], 3e-4, rtol=1e-6)
    # 1024 reward updates of the return statistics (+ the 1e-4 pseudo-count)
    np.testing.assert_allclose(state.ret_rms.count, 4 * 256 + 1e-4, rtol=1e-6)
    np.testing.assert_allclose(state.obs_rms.count, 4 * 257 + 1e-4, rtol=1e-6)
    assert float(state.ret_rms.var) != 1.0


def ppo_gae(rewards, values, dones, last_value, gamma, lam):
    """GAE as PPO calls it: the "reward" truncation mode, values from the trajectory."""
    values = jnp.asarray(values)
    dones = jnp.asarray(dones)
    return onpolicy.gae(jnp.asarray(rewards), values, onpolicy.trajectory_next_values(values, jnp.asarray(last_value)),
                        dones, jnp.zeros_like(dones), gamma, lam, truncation="reward")


def test_gae_matches_numpy_loop():
    rng = np.random.default_rng(0)
    T, N, gamma, lam = 7, 3, 0.9, 0.8
    rewards = rng.normal(size=(T, N)).astype(np.float32)
    values = rng.normal(size=(T, N)).astype(np.float32)
    dones = rng.random((T, N)) < 0.3
    last = rng.normal(size=(N,)).astype(np.float32)
    adv_ref = np.zeros((T, N))
    gae = np.zeros(N)
    for t in reversed(range(T)):
        next_v = last if t == T - 1 else values[t + 1]
        nonterm = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_v * nonterm - values[t]
        gae = delta + gamma * lam * nonterm * gae
        adv_ref[t] = gae
    adv, ret = ppo_gae(rewards, values, dones, last, gamma, lam)
    np.testing.assert_allclose(adv, adv_ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, adv_ref + values, rtol=1e-5, atol=1e-5)
    # tiny hand example: one env, done at t=1 -> A_1 = r_1 - V_1, no leak from t=2
    adv, _ = ppo_gae(np.array([[1.0], [2.0], [3.0]]), np.array([[0.5], [1.0], [0.0]]),
                     np.array([[False], [True], [False]]), np.array([4.0]), 0.5, 1.0)
    a2 = 3.0 + 0.5 * 4.0 - 0.0
    a1 = 2.0 - 1.0
    a0 = (1.0 + 0.5 * 1.0 - 0.5) + 0.5 * a1
    np.testing.assert_allclose(np.asarray(adv)[:, 0], [a0, a1, a2], rtol=1e-6)


def test_gae_truncation_modes_agree():
    """PPO's mode (gamma V(s'_t) folded into a time limit's reward, next values
    from the trajectory) and TRPO's (V(s'_t) read by GAE) are the same estimator."""
    rng = np.random.default_rng(1)
    T, N, gamma, lam = 9, 4, 0.9, 0.8
    rewards = rng.normal(size=(T, N)).astype(np.float32)
    values = rng.normal(size=(T, N)).astype(np.float32)
    last = rng.normal(size=(N,)).astype(np.float32)
    terminated = rng.random((T, N)) < 0.15
    truncated = (rng.random((T, N)) < 0.2) & ~terminated
    done = terminated | truncated
    # V(s'_t): the next step's value unless the episode ended there (then the real, reset-replaced one)
    final_values = np.concatenate([values[1:], last[None]])
    final_values = np.where(done, rng.normal(size=(T, N)), final_values).astype(np.float32)
    for bootstrap in (1.0, 0.0):
        folded = rewards + gamma * final_values * (truncated & ~terminated) * bootstrap
        adv_r, ret_r = onpolicy.gae(jnp.asarray(folded), jnp.asarray(values),
                                    onpolicy.trajectory_next_values(jnp.asarray(values), jnp.asarray(last)),
                                    terminated, truncated, gamma, lam, bootstrap, truncation="reward")
        adv_n, ret_n = onpolicy.gae(jnp.asarray(rewards), jnp.asarray(values), jnp.asarray(final_values),
                                    terminated, truncated, gamma, lam, bootstrap, truncation="next_value")
        np.testing.assert_allclose(adv_r, adv_n, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(ret_r, ret_n, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="truncation"):
        onpolicy.gae(jnp.asarray(rewards), values, values, terminated, truncated, gamma, lam, truncation="none")


@pytest.mark.parametrize("kwargs, field", [
    (dict(learning_rate=-1e-3), "learning_rate"),
    (dict(gamma=1.5), "gamma"),
    (dict(gamma=0.0), "gamma"),
    (dict(gae_lambda=1.2), "gae_lambda"),
    (dict(batch_size=100), "batch_size"),  # 2048 * 6 = 12288 is not a multiple of 100
    (dict(n_steps=0), "n_steps"),
    (dict(num_envs=2.5), "num_envs"),
    (dict(clip_range=0.0), "clip_range"),
    (dict(max_grad_norm=-1.0), "max_grad_norm"),
    (dict(ent_coef=-0.1), "ent_coef"),
    (dict(eval_every=0), "eval_every"),
    (dict(hidden=()), "hidden"),
    (dict(target_kl=0.0), "target_kl"),
    # wrong types (the sweep passes --set values through unconverted)
    (dict(n_steps="64"), "n_steps must be an integer, got '64' \\(str\\)"),
    (dict(n_epochs=2.0), "n_epochs must be an integer"),
    (dict(learning_rate="1e-3"), "learning_rate must be a number, got '1e-3'"),
    (dict(anneal_lr=1), "anneal_lr must be a bool"),
    (dict(normalize_obs="true"), "normalize_obs must be a bool"),
    (dict(hidden="64,64"), "hidden must be a non-empty tuple of positive ints"),
    (dict(hidden=(64, True)), "hidden"),
    (dict(log_std_init=float("nan")), "log_std_init must be a finite number"),
    (dict(target_kl="inf"), "target_kl must be a number"),
    (dict(gae_lambda=None), "gae_lambda must be a number in \\[0, 1\\], got None"),
])
def test_invalid_configs_raise(kwargs, field):
    env = PointProbe()
    with pytest.raises(ValueError, match=field):
        ppo.make_train(ppo.Config(**kwargs), env, env.default_params)


def test_chunk_semantics_and_defaults():
    cfg = ppo.Config()
    assert (cfg.learning_rate, cfg.n_steps, cfg.batch_size, cfg.n_epochs, cfg.gamma,
            cfg.gae_lambda, cfg.clip_range, cfg.ent_coef, cfg.vf_coef, cfg.max_grad_norm,
            cfg.num_envs) == (3e-4, 2048, 64, 10, 0.99, 0.95, 0.2, 0.0, 0.5, 0.5, 6)
    # 10k-step evaluations with 12288-step rollouts: one rollout per chunk,
    # 57 chunks = 700,416 steps (SB3 also stops at the first rollout boundary)
    assert cfg.steps_per_iteration == 12288
    assert cfg.iterations_per_chunk == 1 and cfg.steps_per_chunk == 12288
    assert cfg.num_chunks == 57
    assert ppo.Config(eval_every=24576).iterations_per_chunk == 2
    ppo.Config(target_kl=float("inf"), learning_rate=1).validate()  # inf: no early stop; ints are numbers
    assert set(cfg.hparams()) >= {"learning_rate", "gamma", "gae_lambda", "clip_range"}
    assert "n_steps" not in cfg.hparams()


def test_running_mean_std_matches_numpy():
    rng = np.random.default_rng(1)
    data = rng.normal(2.0, 3.0, size=(50, 4)).astype(np.float32)
    rms = normalize.init((4,))
    for chunk in np.split(data, 5):
        rms = normalize.update(rms, chunk)
    np.testing.assert_allclose(rms.mean, data.mean(0), rtol=1e-4)
    np.testing.assert_allclose(rms.var, data.var(0), rtol=1e-3)
    x = normalize.normalize(rms, data)
    assert float(jnp.max(jnp.abs(x.mean(0)))) < 1e-3
