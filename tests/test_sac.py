"""SAC: learning on a probe, determinism, vmap over seeds and hyperparameters,
truncation handling, the squashed-Gaussian density, config validation.

Kept cheap: three compiled programs in all (shared by module fixtures),
compiled without LLVM's expensive passes, tiny networks and budgets.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax.agents import common, evaluate, sac
from temporl_jax.envs.probe import PointProbe, TimeLimitProbe

# Fast compiles for small test programs (run time barely changes at this size).
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def compiled(fn, *args):
    return jax.jit(fn).lower(*args).compile(FAST_COMPILE)


# A small, quick learner: temperature and lr raised from the SB3 defaults so
# that ~1k gradient steps are enough on a 20-step probe.
POINT_CFG = sac.Config(
    total_timesteps=2_400, eval_every=1_200, eval_episodes=25, num_envs=2,
    hidden=(64, 64), batch_size=64, learning_starts=200,
    learning_rate=3e-3, init_alpha=0.05, gamma=0.9,
)


@pytest.fixture(scope="module")
def point():
    env = PointProbe()
    params = env.default_params
    trainer = sac.make_train(POINT_CFG, env, params)
    keys = jax.random.split(jax.random.key(0), 2)
    train_v = compiled(jax.vmap(trainer.train), keys)
    return dict(env=env, params=params, keys=keys, out=train_v(keys), out_again=train_v(keys))


# Few gradient steps, so that float32 round-off (XLA picks other matmul
# kernels for batched shapes) has no time to grow through training.
MINI_CFG = sac.Config(
    total_timesteps=240, eval_every=240, eval_episodes=2, num_envs=2,
    hidden=(16, 16), batch_size=32, learning_starts=100, learning_rate=1e-3,
)


@pytest.fixture(scope="module")
def mini():
    env = PointProbe()
    trainer = sac.make_train(MINI_CFG, env, env.default_params)
    keys = jax.random.split(jax.random.key(1), 2)
    vmapped = compiled(jax.vmap(trainer.train), keys)(keys)
    train_1 = compiled(trainer.train, keys[0])
    return dict(trainer=trainer, keys=keys, vmapped=vmapped, singles=[train_1(k) for k in keys])


def _random_policy_return(env, params, key, num_episodes=25):
    """Mean return of uniformly random actions (the bar SAC must clear)."""

    def episode(k):
        k_reset, k_steps = jax.random.split(k)
        _, state = env.reset_env(k_reset, params)

        def body(carry, k_step):
            state, ret = carry
            a = jax.random.uniform(k_step, (3,), jnp.float32, -1.0, 1.0)
            _, state, r, _, _ = env.step_env(k_step, state, a, params)
            return (state, ret + r), None

        (_, ret), _ = jax.lax.scan(body, (state, 0.0), jax.random.split(k_steps, params.max_steps_in_episode))
        return ret

    return float(jnp.mean(jax.jit(jax.vmap(episode))(jax.random.split(key, num_episodes))))


def test_sac_beats_random_on_point_probe(point):
    _, metrics = point["out"]
    rand = _random_policy_return(point["env"], point["params"], jax.random.key(7))
    final = np.asarray(metrics["return"][:, -1])  # (seed,) after 2.4k steps
    # Optimal is ~17-18 (walk to the target in a few steps, stay); random ~10.
    assert np.all(final > rand + 4.0), (final, rand)
    assert np.all(np.asarray(metrics["x_T"][:, -1]) > 0.8)
    np.testing.assert_array_equal(metrics["env_steps"], [[1_200, 2_400]] * 2)
    for k in evaluate.EVAL_KEYS + ("env_steps", "critic_loss", "actor_loss", "alpha", "train_reward"):
        assert k in metrics and metrics[k].shape == (2, POINT_CFG.total_timesteps // POINT_CFG.eval_every)
    assert np.all(np.isfinite(np.asarray(metrics["critic_loss"])))


def test_same_key_is_bit_identical(point):
    a, b = point["out"], point["out_again"]
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(x, y)
    # and different seeds really differ
    _, m = point["out"]
    assert not np.array_equal(m["return"][0], m["return"][1])


def test_vmap_over_seeds_equals_separate_runs(mini):
    state_v, metrics_v = mini["vmapped"]
    assert int(state_v.learner.critic_opt[0].count[0]) == 70  # gradient steps taken
    for i, (state_1, metrics_1) in enumerate(mini["singles"]):
        for k in metrics_1:
            np.testing.assert_allclose(metrics_v[k][i], metrics_1[k], rtol=1e-5, atol=1e-5, err_msg=k)
        for x, y in zip(jax.tree.leaves(state_v.learner), jax.tree.leaves(state_1.learner)):
            np.testing.assert_allclose(x[i], y, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(state_v.buffer.data.obs[i], state_1.buffer.data.obs, rtol=1e-5, atol=1e-6)


def test_init_twin_critics_differ_and_targets_copy_them(mini):
    trainer = mini["trainer"]
    state = compiled(trainer.init, jax.random.key(3))(jax.random.key(3))
    c = state.learner.critic_params
    w = jax.tree.leaves(c)
    assert all(x.shape[0] == 2 for x in w)
    assert all(not np.allclose(x[0], x[1]) for x in w)  # different init keys
    for x, y in zip(w, jax.tree.leaves(state.learner.target_params)):
        np.testing.assert_array_equal(x, y)
    assert float(jnp.exp(state.learner.log_alpha)) == pytest.approx(MINI_CFG.init_alpha)
    assert state.hparams["target_entropy"] == -3.0  # 'auto' = -|A|
    assert state.buffer.capacity == MINI_CFG.total_timesteps  # min(buffer_size, total)
    assert int(state.buffer.size) == 0 and state.obs.shape == (MINI_CFG.num_envs, 3)
    a = jax.jit(trainer.act)(state, jnp.full((3,), 0.5))
    assert a.shape == (3,) and np.all(np.abs(np.asarray(a)) <= 1.0)


# --- truncation and hyperparameter batching --------------------------------

TL_CFG = sac.Config(
    total_timesteps=2_000, eval_every=1_000, eval_episodes=2, num_envs=2,
    hidden=(32, 32), batch_size=64, learning_starts=100,
    learning_rate=3e-3, tau=0.05,
    # alpha fixed at 0: the soft value then equals the plain discounted one.
    autotune_alpha=False, init_alpha=0.0,
)


def test_truncation_bootstrap_and_vmapped_gammas():
    """TimeLimitProbe: reward 1 forever, constant observation, a time limit
    of T = 10. Bootstrapping through the limit, Q -> 1 / (1 - gamma) for each
    vmapped gamma. The published runs' bug (truncation stored as terminal)
    converges instead to the fixed point of Q = 1 + gamma (1 - 1/T) Q."""
    env = TimeLimitProbe()
    params = env.default_params
    trainer = sac.make_train(TL_CFG, env, params)
    gammas = jnp.array([0.8, 0.9, 0.8, 0.9])
    hps = {"gamma": gammas, "bootstrap_truncation": jnp.array([True, True, False, False])}
    keys = jax.random.split(jax.random.key(0), 4)
    state, metrics = compiled(jax.vmap(trainer.train), keys, hps)(keys, hps)
    obs = jnp.full((3,), 0.5, jnp.float32)
    q = jax.vmap(lambda s: sac.q_values(TL_CFG, s.learner.critic_params, obs, trainer.act(s, obs)))(state)
    q = np.asarray(jnp.mean(q, axis=1))
    g = np.asarray(gammas)
    T = params.max_steps_in_episode
    np.testing.assert_allclose(q[:2], 1.0 / (1.0 - g[:2]), rtol=0.04)  # 5 and 10
    np.testing.assert_allclose(q[2:], 1.0 / (1.0 - g[2:] * (1 - 1 / T)), rtol=0.06)  # 3.57, 5.26
    assert q[1] - q[3] > 3.0  # the bias the correct handling removes
    np.testing.assert_array_equal(np.asarray(state.hparams["gamma"]), g)
    assert np.all(np.asarray(metrics["truncated"]) == 1.0)


# --- pieces ---------------------------------------------------------------------


def test_squashed_gaussian_log_prob():
    mu = jnp.array([[0.3, -1.0, 2.0], [25.0, -30.0, 0.0]], jnp.float32)
    log_std = jnp.array([[-0.5, 0.2, -1.0], [0.0, 0.0, -20.0]], jnp.float32)

    @jax.jit
    def both(mu, log_std):
        a, logp = sac.squashed_gaussian(mu, log_std, jax.random.key(0))
        u = mu + jnp.exp(log_std) * jax.random.normal(jax.random.key(0), mu.shape)
        naive = jax.scipy.stats.norm.logpdf(u, mu, jnp.exp(log_std)) - jnp.log(1.0 - jnp.tanh(u) ** 2)
        return a, logp, u, naive

    a, logp, u, naive = both(mu, log_std)
    assert np.all(np.abs(np.asarray(a)) <= 1.0)
    np.testing.assert_allclose(a, jnp.tanh(u), atol=1e-6)
    # naive change of variables where it is well conditioned (first row)
    np.testing.assert_allclose(logp[0], jnp.sum(naive[0]), rtol=1e-5)
    # the stable form stays finite where 1 - tanh(u)^2 underflows to 0
    assert np.all(np.isfinite(np.asarray(logp)))
    assert not np.isfinite(float(jnp.sum(naive[1])))


def test_default_config_is_sb3():
    c = sac.Config()
    assert (c.learning_rate, c.buffer_size, c.learning_starts, c.batch_size) == (3e-4, 1_000_000, 100, 256)
    assert (c.tau, c.gamma, c.train_freq, c.gradient_steps, tuple(c.hidden)) == (0.005, 0.99, 1, 1, (256, 256))
    assert (c.log_std_min, c.log_std_max, c.init_alpha, c.target_entropy) == (-20.0, 2.0, 1.0, None)
    assert c.num_envs == 6 and c.bootstrap_truncation is True and c.autotune_alpha is True
    assert c.buffer_capacity == 700_000
    # the chunk fields every agent has: eval_every is whole iterations of 6 env steps
    assert (c.steps_per_iteration, c.iterations_per_chunk) == (6, 1667)
    assert (c.steps_per_chunk, c.num_chunks) == (10_002, 70)  # 700,140 steps >= 700k
    assert set(c.hparams()) == {"learning_rate", "gamma", "tau", "init_alpha", "target_entropy", "bootstrap_truncation"}
    assert np.isnan(c.hparams()["target_entropy"])  # "auto", resolved to -|A| by init
    c.validate()


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"learning_rate": -1e-3}, "learning_rate"),
        ({"gamma": 0.0}, "gamma"),
        ({"gamma": 1.5}, "gamma"),
        ({"tau": 1.5}, "tau"),
        ({"tau": 0.0}, "tau"),
        ({"eval_every": 10_000}, "eval_every"),  # not a multiple of 6 envs
        ({"total_timesteps": 996, "eval_every": 9_996}, "total_timesteps"),
        ({"batch_size": 0}, "batch_size"),
        ({"num_envs": 2.5}, "num_envs"),
        ({"gradient_steps": 0}, "gradient_steps"),
        ({"learning_starts": -1}, "learning_starts"),
        ({"buffer_size": 0}, "buffer_size"),
        ({"hidden": ()}, "hidden"),
        ({"hidden": (64, -1)}, "hidden"),
        ({"log_std_min": 3.0}, "log_std_min"),
        ({"init_alpha": 0.0}, "init_alpha"),  # log(0) with a learned alpha
        ({"target_entropy": float("nan")}, "target_entropy"),
        ({"bootstrap_truncation": "yes"}, "bootstrap_truncation"),
        # wrong types (the sweep passes --set values through unconverted)
        ({"learning_rate": "3e-4"}, "learning_rate must be a number, got '3e-4'"),
        ({"tau": None}, "tau must be a number in"),
        ({"batch_size": "128"}, "batch_size must be an integer"),
        ({"gradient_steps": True}, "gradient_steps must be an int >= 1 or -1, got True"),
        ({"learning_starts": 1.5}, "learning_starts must be an integer"),
        ({"autotune_alpha": "no"}, "autotune_alpha must be a bool"),
        ({"eval_ood": 1}, "eval_ood must be a bool"),
        ({"log_std_max": "2"}, "log_std_max must be a finite number"),
        ({"hidden": "wide"}, "hidden must be a non-empty tuple of positive ints"),
    ],
)
def test_invalid_configs_raise(overrides, field):
    with pytest.raises(ValueError, match=field):
        sac.Config(**overrides).validate()
    with pytest.raises(ValueError, match=field):
        sac.make_train(sac.Config(**overrides), PointProbe(), PointProbe().default_params)


def test_eval_ood_needs_laser_params():
    with pytest.raises(ValueError, match="init_variance"):
        sac.make_train(sac.Config(eval_ood=True), PointProbe(), PointProbe().default_params)


def test_agents_share_the_contract():
    # one make_train signature, one Trainer type, the chunk fields on every Config
    import inspect

    from temporl_jax.agents import ALGORITHMS, get_algorithm

    sigs = set()
    for name in ALGORITHMS:
        mod = get_algorithm(name)
        params = inspect.signature(mod.make_train).parameters.values()
        sigs.add(tuple((p.name, p.kind.name, p.default) for p in params))
        cfg = mod.Config()
        assert isinstance(cfg, common.AgentConfig)
        assert cfg.num_chunks == -(-cfg.total_timesteps // cfg.steps_per_chunk)
        assert cfg.steps_per_chunk >= cfg.eval_every
    empty = inspect.Parameter.empty
    assert sigs == {(("config", "POSITIONAL_OR_KEYWORD", empty), ("env", "POSITIONAL_OR_KEYWORD", empty),
                     ("env_params", "POSITIONAL_OR_KEYWORD", empty), ("eval_env", "KEYWORD_ONLY", None))}, sigs
