"""The agents on image observations (conv encoder) and SAC's asymmetric critic (issue #13.3).

On ``_image_probe.XiProbe``: a point walks to a target drawn per episode
(its xi); the observation is the position or a 16 x 16 image of it. Tiny
networks and budgets, programs compiled without LLVM's expensive passes.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _image_probe import XiProbe

from temporl_jax.agents import checkpoint, networks, ppo, sac, trpo

FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
IMAGE = (16, 16)


def compiled(fn, *args):
    return jax.jit(fn).lower(*args).compile(FAST_COMPILE)


def _raw(x):
    return np.asarray(jax.random.key_data(x) if checkpoint.is_key(x) else x)


def _same(a, b):
    return all(np.array_equal(_raw(x), _raw(y), equal_nan=True) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


# ----------------------------------------------------------------------------- the encoder choice


def test_encoder_is_chosen_by_the_observation_shape():
    assert networks.resolve_encoder("auto", (3,)) == "mlp"
    assert networks.resolve_encoder("auto", (64, 64)) == "conv"
    assert networks.resolve_encoder("auto", (8, 8, 2)) == "conv"
    assert networks.resolve_encoder("mlp", (64, 64)) == "mlp"  # flattened
    with pytest.raises(ValueError, match="encoder='conv' needs an image"):
        networks.resolve_encoder("conv", (11,))
    with pytest.raises(ValueError, match="encoder must be one of"):
        sac.Config(encoder="cnn").validate()
    with pytest.raises(ValueError, match="conv_channels must be"):
        ppo.Config(conv_channels=(8, 0)).validate()
    enc = networks.ConvEncoder((16, 32))
    p = enc.init(jax.random.key(0), jnp.zeros((64, 64)))
    assert enc.apply(p, jnp.zeros((64, 64))).shape == (4 * 4 * 32,)
    assert enc.apply(p, jnp.zeros((2, 5, 64, 64))).shape == (2, 5, 4 * 4 * 32)
    assert enc.apply(enc.init(jax.random.key(0), jnp.zeros((20, 12))), jnp.zeros((20, 12))).shape == (2 * 1 * 32,)


def test_conv_encoder_layer_is_a_strided_convolution():
    """A layer of non-overlapping patches (reshape + matmul) is nn.Conv with kernel = stride."""
    import flax.linen as nn

    x = jax.random.normal(jax.random.key(0), (3, 16, 16, 2))
    enc = networks.ConvEncoder((5,), image_ndim=3)
    p = enc.init(jax.random.key(1), x)
    w = p["params"]["Dense_0"]["kernel"].reshape(8, 8, 2, 5)  # (kh, kw, c_in) flattened in that order
    conv = nn.Conv(5, (8, 8), strides=(8, 8), padding="VALID")
    ref = jax.nn.relu(conv.apply({"params": {"kernel": w, "bias": p["params"]["Dense_0"]["bias"]}}, x))
    np.testing.assert_allclose(enc.apply(p, x), ref.reshape(3, -1), rtol=1e-5, atol=1e-5)
    assert networks.pooled_statistics((64, 64)) and not networks.pooled_statistics((3,))


def test_new_fields_keep_old_configs_readable():
    for module, new in ((sac, ("encoder", "conv_channels", "asymmetric_critic")),
                        (ppo, ("encoder", "conv_channels")), (trpo, ("encoder", "conv_channels"))):
        stored = checkpoint.config_to_dict(module.Config())
        for name in new:
            del stored[name]  # a config written before the fields existed
        assert checkpoint.config_matches(stored, module.Config())
        assert checkpoint.config_from_dict(module.Config, stored) == module.Config()
        assert not checkpoint.config_matches(stored, module.Config(encoder="mlp"))
        assert set(new).isdisjoint(module.Config().hparams())  # static: old train states keep their layout


# ----------------------------------------------------------------------------- SAC on images


SAC_IMAGE = sac.Config(total_timesteps=240, eval_every=120, eval_episodes=2, num_envs=2, hidden=(16, 16),
                       batch_size=16, learning_starts=60, conv_channels=(4, 8), asymmetric_critic=True,
                       image_pool=1, conv_kernels=(8, 2, 2), feature_dim=0)  # issue 13's design: the
# layout asserted below (flat 1 x 1 x 8 conv features); the pooled, projected default is tests/test_sac_image


@pytest.fixture(scope="module")
def sac_image():
    env = XiProbe(image=IMAGE)
    trainer = sac.make_train(SAC_IMAGE, env, env.default_params)
    key = jax.random.key(0)
    train = compiled(trainer.train, key)
    return dict(env=env, trainer=trainer, key=key, out=train(key), again=train(key))


def test_conv_sac_trains_and_is_deterministic(sac_image):
    (state, metrics), (state2, metrics2) = sac_image["out"], sac_image["again"]
    assert _same(state, state2) and _same(metrics, metrics2)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in metrics.values())
    assert np.all(np.asarray(metrics["critic_loss"]) > 0)
    # one encoder, in the critic's params (SAC-AE / DrQ): the twin heads and the actor read its features
    critic = state.learner.critic_params
    assert set(critic) == {"encoder", "q"} and "Dense_0" in critic["encoder"]["params"]
    assert critic["q"]["params"]["Dense_0"]["kernel"].shape == (2, 8 + 3 + 3, 16)  # 1 x 1 x 8 features + xi + action
    assert state.learner.actor_params["params"]["Dense_0"]["kernel"].shape == (8, 16)
    assert set(state.learner.target_params) == {"encoder", "q"}
    q = sac.q_values(SAC_IMAGE, critic, jnp.zeros((5,) + IMAGE), jnp.zeros((5, 3)), jnp.zeros((5, 3)),
                     obs_shape=IMAGE)
    assert q.shape == (2, 5)
    data = state.buffer.data
    assert data.obs.shape == (240,) + IMAGE and data.obs.dtype == jnp.float16  # images stored as float16
    assert int(state.buffer.size) == 240
    act = sac_image["trainer"].act(state, jnp.zeros(IMAGE))
    assert act.shape == (3,) and np.all(np.abs(np.asarray(act)) <= 1)


def test_asymmetric_critic_stores_each_transitions_episode_xi(sac_image):
    """xi in the buffer is that of the episode the transition belongs to, also at
    auto-resets (where the env state is already the next episode's): the reward of
    XiProbe is 1 - |s' - target| with the episode's target = xi."""
    state, _ = sac_image["out"]
    p = sac_image["env"].default_params
    data = jax.device_get(state.buffer.data)
    assert data.xi.shape == (240, 3) and np.all((data.xi >= 0) & (data.xi <= 1))
    # xi is constant within an episode: one env's rows change xi only where its episode ended
    per_env = data.xi.reshape(-1, 2, 3)  # (steps, num_envs, 3): add_batch writes num_envs rows per step
    changes = np.any(per_env[1:] != per_env[:-1], axis=-1).sum(axis=0)
    episodes = 240 // 2 // p.max_steps_in_episode
    assert np.all(changes == episodes - 1), changes
    # (the reward check against each row's xi is on the vector twin below: positions are exact there)


def test_asymmetric_critic_on_vectors_sees_xi_and_the_actor_does_not():
    env = XiProbe()
    p = env.default_params
    cfg = sac.Config(total_timesteps=120, eval_every=120, eval_episodes=1, num_envs=2, hidden=(8, 8),
                     batch_size=8, learning_starts=40, asymmetric_critic=True)
    trainer = sac.make_train(cfg, env, p)
    state, _ = compiled(trainer.train, jax.random.key(1))(jax.random.key(1))
    data = jax.device_get(state.buffer.data)
    # the stored xi is the episode's: reward = 1 - |s' - target(xi)| on every row, auto-resets included
    target = p.xi_low + data.xi * (p.xi_high - p.xi_low)
    np.testing.assert_allclose(data.reward, 1 - np.linalg.norm(data.next_obs - target, axis=-1), atol=1e-5)
    # the critics' first layer reads obs (3) + xi (3) + action (3); the actor's obs alone
    assert state.learner.critic_params["params"]["Dense_0"]["kernel"].shape == (2, 9, 8)
    assert state.learner.actor_params["params"]["Dense_0"]["kernel"].shape == (3, 8)
    obs, a = jnp.full((3,), 0.5), jnp.zeros((3,))
    q = lambda xi: sac.q_values(cfg, state.learner.critic_params, obs, a, xi)
    assert not np.allclose(q(jnp.zeros(3)), q(jnp.ones(3)))  # the critic depends on xi
    assert trainer.act(state, obs).shape == (3,)  # the policy is a function of obs only
    # asymmetric off: the old layout (no xi anywhere)
    off = sac.make_train(cfg.replace(asymmetric_critic=False), env, p)
    s_off = jax.eval_shape(off.init, jax.random.key(1))
    assert not hasattr(s_off.buffer.data, "xi")
    assert s_off.learner.critic_params["params"]["Dense_0"]["kernel"].shape == (2, 6, 8)


def test_asymmetric_critic_needs_privileged_information():
    from temporl_jax.envs.probe import PointProbe

    env = PointProbe()
    cfg = sac.Config(total_timesteps=120, eval_every=120, num_envs=2, asymmetric_critic=True)
    with pytest.raises(ValueError, match="asymmetric_critic=True needs privileged information"):
        sac.make_train(cfg, env, env.default_params)


# ----------------------------------------------------------------------------- PPO and TRPO on images


@pytest.mark.parametrize("module", [ppo, trpo], ids=["ppo", "trpo"])
def test_conv_on_policy_agents_train_and_are_deterministic(module):
    env = XiProbe(image=IMAGE)
    extra = {"n_epochs": 1} if module is ppo else {"n_critic_updates": 1, "cg_max_steps": 3}
    cfg = module.Config(total_timesteps=80, n_steps=20, num_envs=2, batch_size=20, eval_every=40, eval_episodes=2,
                        hidden=(8,), conv_channels=(4,), normalize_obs=True, **extra)
    trainer = module.make_train(cfg, env, env.default_params)
    key = jax.random.key(2)
    train = compiled(trainer.train, key)
    (state, metrics), (state2, metrics2) = train(key), train(key)
    assert _same(state, state2) and _same(metrics, metrics2)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in metrics.values())
    assert state.obs_rms.mean.shape == ()  # one mean / variance over all pixels
    assert float(state.obs_rms.count) > 80 * IMAGE[0] * IMAGE[1]
    actor = state.params["actor"] if module is ppo else state.actor_params
    assert "ConvEncoder_0" in actor["params"]
    assert np.asarray(metrics["x_T"]).shape == (2,)
