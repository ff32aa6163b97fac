"""SAC on image observations: the shared conv encoder (issue 27).

On ``_image_probe.XiProbe``: a point walks to a target drawn per episode;
the observation is a 16 x 16 image of both, pooled to 8 x 8 (``image_pool``
2; the default 4 is sized for the 64 x 64 SHG-FROG trace). The shared-encoder SAC learns it where a random policy
does not, vmap over seeds equals a loop, jit equals eager, and the pieces
(pooling, the encoder's projection, the buffer's layout) do what they say.
Programs compiled without LLVM's expensive passes, tiny budgets.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _image_probe import XiProbe

from temporl_jax.agents import networks, sac

# Fast compiles: LLVM's expensive passes off and XLA's backend at level 1 (level
# 0, as test_sac.py uses, miscompiles this program: NaN after a few gradient
# steps for some seeds, the code of issue 13 as well; level 1 is exact here).
FAST_COMPILE = {"xla_backend_optimization_level": 1, "xla_llvm_disable_expensive_passes": True}
IMAGE = (16, 16)


def compiled(fn, *args):
    return jax.jit(fn).lower(*args).compile(FAST_COMPILE)


def _close(a, b, **tol):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(np.asarray(x, np.float64), np.asarray(y, np.float64), **tol)


# ----------------------------------------------------------------------------- learning

# Chunks of 240 steps: the first ends 10 gradient steps after learning_starts
# (few enough that float32 round-off cannot grow: vmap == loop is compared
# there), then 16 more to 4,080 steps for the learning check.
CFG = sac.Config(
    total_timesteps=4_000, eval_every=240, eval_episodes=16, num_envs=4, hidden=(64, 64),
    batch_size=64, learning_starts=200, learning_rate=1e-3, init_alpha=0.05, gamma=0.8,
    conv_channels=(8, 16), image_pool=2,
)


@pytest.fixture(scope="module")
def first_chunk():
    """Two seeds' first chunk, vmapped and one seed at a time (the fast tier's tests)."""
    env = XiProbe(image=IMAGE)
    trainer = sac.make_train(CFG, env, env.default_params)
    keys = jax.random.split(jax.random.key(0), 2)
    init_v = compiled(jax.vmap(trainer.init), keys)
    chunk_v = compiled(jax.vmap(trainer.train_chunk), init_v(keys))
    init_1 = compiled(trainer.init, keys[0])
    chunk_1 = compiled(trainer.train_chunk, init_1(keys[0]))
    first_v = chunk_v(init_v(keys))
    first_1 = [chunk_1(init_1(k)) for k in keys]
    return dict(env=env, trainer=trainer, chunk_v=chunk_v, first_v=first_v, first_1=first_1, state=first_v[0])


@pytest.fixture(scope="module")
def image_run(first_chunk):
    """The same two seeds trained on to 4,080 steps (slow tier: ~16 more chunks)."""
    state, history = first_chunk["first_v"][0], [first_chunk["first_v"][1]]
    for _ in range(first_chunk["trainer"].num_chunks - 1):
        state, m = first_chunk["chunk_v"](state)
        history.append(m)
    metrics = {k: np.stack([np.asarray(h[k]) for h in history], axis=1) for k in history[0]}
    return dict(first_chunk, state=state, metrics=metrics)


def _random_policy(env, params, key, episodes=64):
    """(mean return, mean terminal x) of uniformly random actions."""

    def episode(k):
        k0, ks = jax.random.split(k)
        _, s = env.reset_env(k0, params)

        def body(carry, kk):
            s, ret = carry
            a = jax.random.uniform(kk, (3,), jnp.float32, -1.0, 1.0)
            _, s, r, _, info = env.step_env(kk, s, a, params)
            return (s, ret + r), info["x"]

        (_, ret), x = jax.lax.scan(body, (s, 0.0), jax.random.split(ks, params.max_steps_in_episode))
        return ret, x[-1]

    ret, x_T = jax.jit(jax.vmap(episode))(jax.random.split(key, episodes))
    return float(jnp.mean(ret)), float(jnp.mean(x_T))


@pytest.mark.slow  # ~5 min of the fast tier's 10 on 2 cores; the pieces below run there
def test_shared_encoder_sac_learns_the_image_probe(image_run):
    m, env = image_run["metrics"], image_run["env"]
    np.testing.assert_array_equal(m["env_steps"][:, -1], [4_080, 4_080])
    final, final_x = m["return"][:, -1], m["x_T"][:, -1]
    rand, rand_x = _random_policy(env, env.default_params, jax.random.key(5))
    # reward 1 - distance to the target, at most 10 per episode: random ~5.1 (x_T ~0.5); the
    # policy that walks to the target it sees in the image ~8.5; seen after 4k steps: ~7.5
    assert np.all(final > rand + 2.0), (final, rand)
    assert np.all(final_x > rand_x + 0.2), (final_x, rand_x)
    assert np.all(m["return"][:, 0] < rand + 1.0)  # the first chunk: not yet


def test_conv_sac_vmap_over_seeds_equals_a_loop(first_chunk):
    state_v, metrics_v = first_chunk["first_v"]
    assert int(state_v.learner.critic_opt[0].count[0]) == 10  # gradient steps taken
    for i, (state_1, metrics_1) in enumerate(first_chunk["first_1"]):
        _close({k: v[i] for k, v in metrics_v.items()}, metrics_1, rtol=1e-5, atol=1e-5)
        _close(jax.tree.map(lambda x: x[i], state_v.learner), state_1.learner, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(state_v.buffer.data.obs[i], state_1.buffer.data.obs)


def test_conv_critic_path_jit_equals_eager(first_chunk):
    """The image path of training, jitted and run op by op: pooling, the shared
    encoder, the twin heads and the critic loss's gradient through the
    encoder (what each gradient step differentiates), the actor on the
    features, from a (briefly) trained state's params and stored observations."""
    state_v = first_chunk["state"]
    learner = jax.tree.map(lambda x: x[0], state_v.learner)
    nets = sac.make_networks(CFG, IMAGE, 3)
    obs = nets.from_buffer(state_v.buffer.data.obs[0, :8])
    action = state_v.buffer.data.action[0, :8]

    def critic_path(critic_params, actor_params):
        loss, grads = jax.value_and_grad(lambda cp: jnp.mean(nets.q(cp, obs, action) ** 2))(critic_params)
        mu, log_std = nets.actor.apply(actor_params, sac.actor_features(nets, critic_params, obs))
        return loss, grads, mu, log_std

    jitted = jax.jit(critic_path)(learner.critic_params, learner.actor_params)
    with jax.disable_jit():
        eager = critic_path(learner.critic_params, learner.actor_params)
    _close(eager, jitted, rtol=1e-5, atol=1e-6)
    assert float(jnp.max(jnp.abs(jitted[1]["encoder"]["params"]["Dense_0"]["kernel"]))) > 0  # reaches the encoder


# ----------------------------------------------------------------------------- pieces


def test_pool_image_is_the_block_mean():
    x = np.random.default_rng(0).uniform(size=(3, 2, 8, 12)).astype(np.float32)
    ref = x.reshape(3, 2, 4, 2, 6, 2).mean(axis=(3, 5))

    @jax.jit
    def pooled(x):
        hwc = jnp.stack([x, 2 * x], axis=-1)  # (..., H, W, C): each channel pooled alike
        return (networks.pool_image(x, 2, 2), networks.pool_image(hwc, 2, 3)[..., 1],
                networks.pool_image(jnp.ones((5, 5)), 2, 2))

    hw, hwc, odd = pooled(x)
    np.testing.assert_allclose(hw, ref, rtol=1e-6)
    np.testing.assert_allclose(hwc, 2 * ref, rtol=1e-6)
    # a size that is no multiple: zero-padded at the bottom / right, as the encoder's patches
    assert odd.shape == networks.pooled_shape((5, 5), 2) == (3, 3)
    np.testing.assert_allclose(odd, [[1, 1, 0.5], [1, 1, 0.5], [0.5, 0.5, 0.25]])
    assert networks.pool_image(x, 1, 2) is x


def test_encoder_projection_and_the_stored_layout(first_chunk):
    state = first_chunk["state"]
    critic = jax.tree.map(lambda x: x[0], state.learner.critic_params)
    enc = critic["encoder"]["params"]
    # 8 x 8 (pooled) -> 2 x 2 x 8 (kernel 4) -> 1 x 1 x 16 (kernel 2) -> Dense(50), LayerNorm, tanh
    assert enc["Dense_0"]["kernel"].shape == (16, 8) and enc["Dense_1"]["kernel"].shape == (32, 16)
    assert enc["Dense_2"]["kernel"].shape == (16, 50) and "LayerNorm_0" in enc
    assert critic["q"]["params"]["Dense_0"]["kernel"].shape == (2, 50 + 3, 64)  # features + action
    assert state.learner.actor_params["params"]["Dense_0"]["kernel"].shape == (2, 50, 64)
    assert state.buffer.data.obs.shape == (2, 4_000, 8, 8) and state.buffer.data.obs.dtype == jnp.float16
    nets = sac.make_networks(CFG, IMAGE, 3)
    img = jax.random.uniform(jax.random.key(2), (4,) + IMAGE)
    a = jnp.zeros((4, 3))

    @jax.jit
    def paths(critic, img):
        f = nets.features(critic, nets.prepare(img))
        q = sac.q_values(CFG, critic, img, a, obs_shape=IMAGE)
        return f, q, nets.q_twin(nets.heads(critic), f, a), nets.from_buffer(nets.to_buffer(img)), nets.prepare(img)

    f, q, q_heads, stored, pooled = paths(critic, img)
    assert f.shape == (4, 50) and np.all(np.abs(np.asarray(f)) < 1)  # tanh-bounded
    # the buffer's float16 rows give the pooled image to float16 precision
    np.testing.assert_allclose(stored, pooled, rtol=1e-3, atol=1e-3)
    # q_values is the training path: the same features and heads
    np.testing.assert_array_equal(q, q_heads)


def test_legacy_conv_design_is_the_unpooled_encoder():
    legacy = CFG.replace(conv_channels=(4, 8), image_pool=1, conv_kernels=(8, 2, 2), feature_dim=0)
    nets = sac.make_networks(legacy, IMAGE, 3)
    params = jax.jit(nets.encoder.init)(jax.random.key(0), jnp.zeros(IMAGE))
    ref = networks.ConvEncoder((4, 8), 2)  # the encoder PPO and TRPO use
    img = jax.random.uniform(jax.random.key(1), (3,) + IMAGE)
    ours = jax.jit(lambda p, x: nets.features({"encoder": p}, nets.prepare(x)))
    np.testing.assert_array_equal(ours(params, img), jax.jit(ref.apply)(params, img))
    assert nets.stored_shape == IMAGE


@pytest.mark.parametrize("overrides, match", [
    ({"image_pool": 0}, "image_pool must be"),
    ({"image_pool": 2.0}, "image_pool must be an integer"),
    ({"feature_dim": -1}, "feature_dim must be"),
    ({"conv_kernels": (4,)}, "conv_kernels must be positive ints, at least one per conv_channels entry"),
    ({"conv_kernels": (4, 0)}, "conv_kernels must be"),
    ({"conv_kernels": "4, 2"}, "conv_kernels must be"),
])
def test_invalid_image_fields_raise(overrides, match):
    with pytest.raises(ValueError, match=match):
        sac.Config(**overrides).validate()
