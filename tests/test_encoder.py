"""The FROG-trace encoder pretrained on the twin's traces (temporl_jax.agents.encoder, issue 38)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax.agents import encoder as E

SPEC = E.EncoderSpec()


@pytest.fixture(scope="module")
def frog():
    return E.training_env()


@pytest.fixture(scope="module")
def traces(frog):
    env, params = frog
    train = E.sample_traces(jax.random.key(0), env, params, 384)
    held = E.sample_traces(jax.random.key(1), env, params, 128)
    return train, held


def test_traces_are_pooled_labelled_and_half_noisy(frog, traces):
    (x, y), _ = traces
    assert x.shape == (384, 16, 16) and y.shape == (384, len(E.TARGETS))
    assert np.all(np.isfinite(np.asarray(x))) and np.all(np.isfinite(np.asarray(y)))
    # camera readings carry counting noise: negative pixels after the background is subtracted
    assert np.min(np.asarray(x[:192])) < 0.0 <= np.min(np.asarray(x[192:]))
    b = np.asarray(y[:, E.TARGETS.index("b_integral")])
    assert 0.0 <= b.min() and b.max() <= 1.0 and b.std() > 0.1  # B drawn over its range
    xs = np.asarray(y[:, E.TARGETS.index("x")])
    assert 0.0 < xs.min() and xs.max() < 1.0


def test_pretrained_encoder_beats_the_trivial_predictor_on_held_out_traces(traces):
    (x, y), (xt, yt) = traces
    enc, losses = jax.jit(E.fit, static_argnums=(1, 4))(jax.random.key(2), SPEC, x, y, E.PretrainConfig(steps=300))
    assert float(np.mean(np.asarray(losses)[-20:])) < float(np.asarray(losses)[0])
    noisy, clean = E.accuracy(enc, SPEC, xt[:64], yt[:64], y), E.accuracy(enc, SPEC, xt[64:], yt[64:], y)
    for acc in (noisy, clean):  # the camera's noise included
        assert acc["mse_all"] < 0.95 * acc["trivial_mse_all"]
        assert acc["r2"]["x"] > 0.3 and acc["r2"]["gdd_net"] > 0.1


def test_fit_vmapped_over_seeds_equals_a_loop(traces):
    (x, y), _ = traces
    cfg = E.PretrainConfig(steps=5, batch_size=16)
    keys = jax.random.split(jax.random.key(3), 2)
    x, y = x[:32], y[:32]
    batched, _ = jax.jit(jax.vmap(lambda k: E.fit(k, SPEC, x, y, cfg)))(keys)
    single = jax.jit(lambda k: E.fit(k, SPEC, x, y, cfg))
    for i in range(2):
        one, _ = single(keys[i])
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(jax.tree.map(lambda v: v[i], batched))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


def test_features_jit_equals_eager_and_are_bounded(traces):
    (x, _), _ = traces
    params = E.init_params(jax.random.key(4), SPEC)
    eager = E.features(params, SPEC, x[:8])
    jitted = jax.jit(lambda p, v: E.features(p, SPEC, v))(params, x[:8])
    np.testing.assert_allclose(np.asarray(eager), np.asarray(jitted), rtol=1e-5, atol=1e-6)
    assert eager.shape == (8, SPEC.feature_dim) and float(jnp.max(jnp.abs(eager))) <= 1.0


def test_artefact_round_trip_is_exact(tmp_path):
    params = E.init_params(jax.random.key(5), SPEC)
    E.save_encoder(str(tmp_path), params, SPEC, {"command": "test"})
    loaded, spec, meta = E.load_encoder(str(tmp_path))
    assert spec == SPEC and meta["command"] == "test" and meta["version"] == E.VERSION
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(loaded)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_load_encoder_refuses_a_folder_that_is_not_one(tmp_path):
    with pytest.raises(ValueError, match="not an encoder folder"):
        E.load_encoder(str(tmp_path))
    params = E.init_params(jax.random.key(5), SPEC)
    E.save_encoder(str(tmp_path), params, SPEC, {})
    (tmp_path / "encoder.json").write_text('{"version": 99, "targets": []}')
    with pytest.raises(ValueError, match="version 99"):
        E.load_encoder(str(tmp_path))


def test_sample_traces_needs_the_randomised_laser():
    from temporl_jax.envs.registry import make

    env, params = make("TempoRL-MDP2-FROG")
    with pytest.raises(ValueError, match="vary B and compressor GDD"):
        E.sample_traces(jax.random.key(0), env, params, 4)


def test_encoded_env_observes_the_encoders_features_of_the_trace(frog):
    env, params = frog
    enc = E.init_params(jax.random.key(6), SPEC)
    wrapped = E.EncodedObservation(env, enc, SPEC)
    assert wrapped.observation_space(params).shape == (SPEC.feature_dim,)
    assert isinstance(wrapped.lean(), E.EncodedObservation)
    obs, state = wrapped.reset(jax.random.key(7), params)
    _, inner_state = env.reset(jax.random.key(7), params)
    np.testing.assert_allclose(np.asarray(obs), np.asarray(wrapped.encode(inner_state.trace)), rtol=1e-6)
    step = lambda k, s, a: wrapped.step(k, s, a, params)  # noqa: E731
    action = jnp.asarray([0.3, -0.2, 0.1])
    eager = step(jax.random.key(8), state, action)
    jitted = jax.jit(step)(jax.random.key(8), state, action)
    np.testing.assert_allclose(np.asarray(eager[0]), np.asarray(jitted[0]), rtol=1e-5, atol=1e-6)
    _, inner_next, reward, *_ = env.step(jax.random.key(8), state, action, params)
    np.testing.assert_allclose(np.asarray(eager[0]), np.asarray(wrapped.encode(inner_next.trace)), rtol=1e-5, atol=1e-6)
    assert float(eager[2]) == pytest.approx(float(reward))
    assert eager[5]["final_observation"].shape == (SPEC.feature_dim,)
