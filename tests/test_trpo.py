"""Tests of the hand-written TRPO (temporl_jax.agents.trpo): the natural-gradient
pieces in isolation, the trust region, GAE truncation, and the training loop
on the probe environments (tiny budgets: every full-train program here costs
one XLA compile, so the tests share them through module-scoped fixtures)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from temporl_jax.agents import onpolicy, trpo
from temporl_jax.envs.probe import PointProbe, TimeLimitProbe

SMALL = dict(num_envs=4, n_steps=64, batch_size=64, n_critic_updates=5, eval_episodes=16,
             hidden=(16, 16), gamma=0.9, learning_rate=1e-3)
POINT_CFG = trpo.Config(total_timesteps=16 * 256, eval_every=512, **SMALL)  # 8 chunks of 2 rollouts


@pytest.fixture(scope="module")
def point_runs():
    # two compiled programs (single seed, vmapped seeds), reused by four tests
    env = PointProbe()
    trainer = trpo.make_train(POINT_CFG, env, env.default_params)
    single = jax.jit(trainer.train)
    keys = jax.random.split(jax.random.key(0), 2)
    out = {
        "single0": single(keys[0]),
        "single0_again": single(keys[0]),
        "single1": single(keys[1]),
        "vmapped": jax.jit(jax.vmap(trainer.train))(keys),
    }
    as_data = lambda x: jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x
    return jax.device_get(jax.tree.map(as_data, out))


def _random_policy_return(params, episodes=2000, seed=0):
    """Uniform random actions on PointProbe, in numpy (its dynamics are two lines)."""
    rng = np.random.default_rng(seed)
    target = np.asarray(params.target)
    pos = rng.uniform(size=(episodes, target.size))
    ret = np.zeros(episodes)
    for _ in range(params.max_steps_in_episode):
        pos = np.clip(pos + params.step_fraction * rng.uniform(-1, 1, pos.shape), 0.0, 1.0)
        ret += 1.0 - np.linalg.norm(pos - target, axis=-1)
    return float(ret.mean())


# ---------------------------------------------------------------- training loop
def test_beats_random_policy_on_point_probe(point_runs):
    random_return = _random_policy_return(PointProbe().default_params)
    _, metrics = point_runs["single0"]
    final = metrics["return"][-1]
    assert metrics["return"].shape == (POINT_CFG.num_chunks,)
    assert final > random_return + 3.0, (final, random_return)
    assert final > metrics["return"][0] + 2.0
    assert np.all(metrics["line_search_accepted"] > 0)
    assert np.all(metrics["kl"] <= POINT_CFG.target_kl + 1e-6)


def test_env_steps_and_chunks_are_truthful(point_runs):
    _, metrics = point_runs["single0"]
    per_chunk = POINT_CFG.steps_per_chunk
    assert per_chunk == 2 * 256 and POINT_CFG.num_chunks == 8
    np.testing.assert_array_equal(metrics["env_steps"], per_chunk * np.arange(1, 9))
    # the study's setting: a 12288-step rollout per evaluation, 57 rollouts >= 700k
    study = trpo.Config()
    assert (study.steps_per_iteration, study.iterations_per_chunk, study.num_chunks) == (12288, 1, 57)
    assert study.num_chunks * study.steps_per_chunk == 700_416
    assert trpo.Config(eval_every=30_000).iterations_per_chunk == 3


def test_same_key_is_bit_identical(point_runs):
    a, b = point_runs["single0"], point_runs["single0_again"]
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # and a different key gives a different run
    assert not np.array_equal(point_runs["single1"][1]["return"], a[1]["return"])


def test_vmap_over_seeds_equals_separate_runs(point_runs):
    state_v, metrics_v = point_runs["vmapped"]
    for i, name in enumerate(("single0", "single1")):
        state_s, metrics_s = point_runs[name]
        for k in ("return", "env_steps", "kl", "value_loss", "policy_std"):
            np.testing.assert_allclose(metrics_v[k][i], metrics_s[k], rtol=1e-4, atol=1e-5, err_msg=k)
        for x, y in zip(jax.tree.leaves(state_v.actor_params), jax.tree.leaves(state_s.actor_params)):
            np.testing.assert_allclose(x[i], y, rtol=1e-4, atol=1e-5)


def test_truncation_bootstrap_on_time_limit_probe():
    env = TimeLimitProbe()  # reward 1 per step, 10-step time limit, constant obs
    cfg = trpo.Config(total_timesteps=30 * 200, eval_every=200, num_envs=4, n_steps=50, batch_size=50,
                      n_critic_updates=10, eval_episodes=1, hidden=(16,), gamma=0.9, learning_rate=1e-2)
    trainer = trpo.make_train(cfg, env, env.default_params)
    # bootstrap_truncation is a traced leaf: both treatments in one vmapped jit
    flags = {"bootstrap_truncation": jnp.array([1.0, 0.0])}
    state, _ = jax.jit(jax.vmap(trainer.train, in_axes=(None, 0)))(jax.random.key(3), flags)
    critic = trpo.MLP((16,), 1, "tanh")
    v = jax.vmap(lambda p: critic.apply(p, jnp.full((3,), 0.5))[0])(state.critic_params)
    with_bootstrap, without = float(v[0]), float(v[1])
    true_value = 1.0 / (1.0 - 0.9)  # 10: the time limit is not the end of the world
    assert abs(with_bootstrap - true_value) < 0.1 * true_value, with_bootstrap
    # treating the time limit as failure averages returns-to-go over the episode (about 4.1)
    assert without < 0.65 * true_value, without


# ---------------------------------------------------------------- pieces
def test_gae_cuts_at_episode_end_and_bootstraps_only_truncation():
    gamma, lam = 0.5, 1.0
    rewards = jnp.ones((3, 2))
    values = jnp.zeros((3, 2))
    next_values = jnp.full((3, 2), 4.0)
    # env 0: truncated at t=1; env 1: terminated at t=1
    terminated = jnp.array([[False, False], [False, True], [False, False]])
    truncated = jnp.array([[False, False], [True, False], [False, False]])
    adv, ret = onpolicy.gae(rewards, values, next_values, terminated, truncated, gamma, lam, True)
    # t=1: truncation bootstraps gamma * 4, termination does not
    np.testing.assert_allclose(adv[1], [1.0 + 0.5 * 4.0, 1.0])
    # t=0 continues into t=1 (no reset in between): delta_0 + gamma * lam * A_1
    np.testing.assert_allclose(adv[0], [1.0 + 2.0 - 0.0 + 0.5 * 3.0, 3.0 + 0.5 * 1.0])
    np.testing.assert_allclose(ret, adv)  # values are zero
    adv_f, _ = onpolicy.gae(rewards, values, next_values, terminated, truncated, gamma, lam, False)
    np.testing.assert_allclose(adv_f[1], [1.0, 1.0])  # done = terminated or truncated


def test_conjugate_gradient_solves_spd_system():
    rng = np.random.default_rng(0)
    m = rng.normal(size=(6, 6))
    a = jnp.asarray(m @ m.T + 0.5 * np.eye(6), jnp.float32)
    b = jnp.asarray(rng.normal(size=6), jnp.float32)
    x, ax = jax.jit(lambda b: trpo.conjugate_gradient(lambda v: a @ v, b, 15))(b)
    np.testing.assert_allclose(np.asarray(a @ x), np.asarray(b), atol=1e-4)
    np.testing.assert_allclose(ax, a @ x, atol=1e-4)  # the accumulated A x
    np.testing.assert_allclose(x, np.linalg.solve(np.asarray(a, np.float64), np.asarray(b)), rtol=1e-3, atol=1e-4)
    # a zero right-hand side stays exactly zero (no 0/0 in the converged no-op iterations)
    x0, _ = trpo.conjugate_gradient(lambda v: a @ v, jnp.zeros(6), 15)
    np.testing.assert_array_equal(x0, 0.0)


_TINY_ACTOR = trpo.GaussianActor(2, (4,))


@jax.jit
def _tiny_policy_batch(key, n=256):
    # jitted: eager flax init and sampling would compile dozens of single-op programs
    k_init, k_obs, k_act, k_perturb = jax.random.split(key, 4)
    obs = jax.random.uniform(k_obs, (n, 3))
    params = _TINY_ACTOR.init(k_init, obs[0])
    # move away from the 0.01-gain init so the Fisher is not nearly diagonal
    flat, unravel = ravel_pytree(params)
    params = unravel(flat + 0.5 * jax.random.normal(k_perturb, flat.shape))
    mean, log_std = _TINY_ACTOR.apply(params, obs)
    actions = mean + jnp.exp(log_std) * jax.random.normal(k_act, mean.shape)
    return params, obs, actions, trpo.gaussian_log_prob(actions, mean, log_std)


def test_fisher_vector_product_matches_explicit_hessian():
    params, obs, _, _ = _tiny_policy_batch(jax.random.key(1))
    theta0, unravel = ravel_pytree(params)
    mean0, log_std0 = _TINY_ACTOR.apply(params, obs)

    def kl_fn(theta):  # KL(pi_old || pi_theta), pi_old fixed at theta0
        mean, log_std = _TINY_ACTOR.apply(unravel(theta), obs)
        return jnp.mean(trpo.gaussian_kl(mean0, log_std0, mean, log_std))

    v = jax.random.normal(jax.random.key(2), theta0.shape)
    fisher, fvp = jax.jit(lambda th, v: (jax.hessian(kl_fn)(th),
                                         trpo.fisher_vector_product(kl_fn, th, v, 0.1)))(theta0, v)
    np.testing.assert_allclose(fvp, fisher @ v + 0.1 * v, rtol=1e-4, atol=1e-5)
    # the Hessian of KL(pi_old || pi_theta) at theta_old is a Fisher: symmetric PSD
    eig = np.linalg.eigvalsh(np.asarray(fisher, np.float64))
    assert eig.min() > -1e-5


@jax.jit
def _policy_step(params, obs, actions, logp, adv):
    return trpo.trpo_policy_step(_TINY_ACTOR.apply, params, obs, actions, logp, adv, 0.01, 0.1, 0.8,
                                 cg_iters=15, line_search_iters=10)


def test_accepted_step_respects_trust_region_and_improves_surrogate():
    params, obs, actions, logp = _tiny_policy_batch(jax.random.key(4))
    adv = actions[:, 0] - 0.5 * actions[:, 1]  # prefers some actions: a clear gradient
    adv = (adv - adv.mean()) / adv.std()
    new_params, diag = _policy_step(params, obs, actions, logp, adv)
    assert diag["line_search_accepted"] == 1.0

    mean0, log_std0 = _TINY_ACTOR.apply(params, obs)
    mean1, log_std1 = _TINY_ACTOR.apply(new_params, obs)
    kl = float(jnp.mean(trpo.gaussian_kl(mean0, log_std0, mean1, log_std1)))
    surr_old = float(jnp.mean(jnp.exp(trpo.gaussian_log_prob(actions, mean0, log_std0) - logp) * adv))
    surr_new = float(jnp.mean(jnp.exp(trpo.gaussian_log_prob(actions, mean1, log_std1) - logp) * adv))
    assert 0.0 < kl <= 1.5 * 0.01, kl
    assert surr_new > surr_old, (surr_new, surr_old)
    np.testing.assert_allclose(diag["kl"], kl, rtol=1e-3)
    np.testing.assert_allclose(diag["surrogate_gain"], surr_new - surr_old, rtol=1e-3, atol=1e-6)


def test_no_acceptable_step_keeps_old_params():
    params, obs, actions, logp = _tiny_policy_batch(jax.random.key(5))
    new_params, diag = _policy_step(params, obs, actions, logp, jnp.zeros(obs.shape[0]))
    assert diag["line_search_accepted"] == 0.0
    for x, y in zip(jax.tree.leaves(new_params), jax.tree.leaves(params)):
        np.testing.assert_array_equal(x, y)


# ---------------------------------------------------------------- configs
@pytest.mark.parametrize(
    "overrides, field",
    [
        (dict(learning_rate=-1e-3), "learning_rate"),
        (dict(gamma=1.5), "gamma"),
        (dict(gamma=0.0), "gamma"),
        (dict(gae_lambda=1.2), "gae_lambda"),
        (dict(target_kl=0.0), "target_kl"),
        (dict(cg_damping=-0.1), "cg_damping"),
        (dict(line_search_shrinking_factor=1.0), "line_search_shrinking_factor"),
        (dict(cg_max_steps=0), "cg_max_steps"),
        (dict(line_search_max_iter=2.5), "line_search_max_iter"),
        (dict(n_steps=100, num_envs=3, batch_size=64), "batch_size"),
        (dict(num_envs=0), "num_envs"),
        (dict(eval_every=-5), "eval_every"),
        (dict(hidden=(64, 0)), "hidden"),
        (dict(activation="gelu"), "activation"),
        (dict(normalize_advantage="yes"), "normalize_advantage"),
        # wrong types (the sweep passes --set values through unconverted)
        (dict(n_steps="512"), r"n_steps must be an integer, got '512' \(str\)"),
        (dict(target_kl="0.01"), "target_kl must be a number"),
        (dict(cg_damping=None), "cg_damping must be a number"),
        (dict(line_search_shrinking_factor=True), "line_search_shrinking_factor must be a number in \\(0, 1\\)"),
        (dict(bootstrap_truncation=1.0), "bootstrap_truncation must be a bool"),
        (dict(activation=None), "activation must be 'tanh' or 'relu', got None"),
        (dict(hidden=64), "hidden must be a non-empty tuple"),
    ],
)
def test_invalid_configs_raise_value_error(overrides, field):
    env = PointProbe()
    with pytest.raises(ValueError, match=field):
        trpo.make_train(trpo.Config(**overrides), env, env.default_params)


def test_eval_ood_needs_a_covariance_field():
    env = PointProbe()
    with pytest.raises(ValueError, match="eval_ood"):
        trpo.make_train(trpo.Config(eval_ood=True), env, env.default_params)


def test_hparams_are_the_traced_fields():
    hp = trpo.Config(gamma=0.7).hparams()
    assert set(hp) == {"gamma", "gae_lambda", "target_kl", "cg_damping",
                       "line_search_shrinking_factor", "learning_rate", "bootstrap_truncation"}
    assert float(hp["bootstrap_truncation"]) == 1.0
    assert hp["gamma"].dtype == jnp.float32 and float(hp["gamma"]) == pytest.approx(0.7)


@pytest.mark.slow  # ~1 min; the normaliser (agents/normalize.py) is checked against numpy and PPO trains with it (test_optional_features_run) in the fast tier
def test_normalize_obs_keeps_running_statistics():
    # VecNormalize semantics: the reset observations and every next observation
    # are counted; the networks (and act) see the normalised observation
    env = PointProbe()
    cfg = trpo.Config(total_timesteps=512, eval_every=256, normalize_obs=True,
                      **{**SMALL, "hidden": (8, 8), "eval_episodes": 2})
    trainer = trpo.make_train(cfg, env, env.default_params)
    state, metrics = jax.jit(trainer.train)(jax.random.key(0))
    assert all(bool(np.all(np.isfinite(v))) for v in jax.tree.leaves(metrics))
    n = cfg.num_envs * (cfg.total_timesteps // cfg.num_envs + 1)
    np.testing.assert_allclose(state.obs_rms.count, n + 1e-4, rtol=1e-6)
    assert float(jnp.abs(state.obs_rms.mean - 0.5).max()) < 0.5  # positions live in [0, 1]
    obs = jnp.full((3,), 0.3)
    x = (obs - state.obs_rms.mean) / jnp.sqrt(state.obs_rms.var + 1e-8)
    mean, _ = trpo.GaussianActor(3, (8, 8)).apply(state.actor_params, x)
    np.testing.assert_allclose(trainer.act(state, obs), jnp.clip(mean, -1, 1), rtol=1e-6)
    with pytest.raises(ValueError, match="normalize_obs"):
        trpo.Config(normalize_obs=None).validate()
