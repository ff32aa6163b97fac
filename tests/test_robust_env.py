"""Issue 13, environment side: laser drift (xi in the env state) and the
diagnostic observations ("measured" pulse quantities, SHG-FROG traces)."""

import gymnax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import temporl_jax
from temporl_jax.physics import constants as K
from temporl_jax.physics import frog as F
from temporl_jax.physics import pulse as P
from temporl_jax.envs import LaserEnvState, make_params, privileged_xi, xi_bounds

TRAIN_RANGES = dict(b_integral_range=(1.0, 3.5), compressor_gdd_range_ps2=(-287.0, -247.0))
NOMINAL_FIXED = dict(
    b_integral_range=(K.B_INTEGRAL, K.B_INTEGRAL),
    compressor_gdd_range_ps2=(K.COMPRESSOR_PS[0],) * 2,
    compressor_tod_range_ps3=(K.COMPRESSOR_PS[1],) * 2,
    compressor_fod_range_ps4=(K.COMPRESSOR_PS[2],) * 2,
)


def _one_rollout(env, params, key, n_steps):
    """(obs0, s0, per step (obs, r, term, trunc, info, xi)): auto-resetting, random actions."""
    k0, ks = jax.random.split(key)
    obs0, s = env.reset(k0, params)

    def body(s, k):
        ka, kst = jax.random.split(k)
        a = jax.random.uniform(ka, (3,), minval=-1, maxval=1)
        obs, s2, r, term, trunc, info = env.step(kst, s, a, params)
        return s2, (obs, r, term, trunc, info, s2.xi)

    return obs0, s, jax.lax.scan(body, s, jax.random.split(ks, n_steps))[1]


def _rollout(env, params, key, n_steps, batch):
    """jit(vmap) of _one_rollout over ``batch`` keys split from ``key``; params passed as arguments."""
    keys = jax.random.split(key, batch)
    return jax.jit(jax.vmap(lambda k, q: _one_rollout(env, q, k, n_steps), in_axes=(0, None)))(keys, params)


# ------------------------------------------------------------------ laser drift


@pytest.fixture(scope="module")
def drifting_rollout():
    """The randomised MDP-2 with the measured observation: 16 episodes' worth
    of 14 steps, 6-step episodes (jit(vmap); shared by two tests)."""
    env, p = temporl_jax.make("TempoRL-MDP2-Measured", full_info=False, max_steps_in_episode=6, **TRAIN_RANGES)
    return env, p, _rollout(env, p, jax.random.key(0), 14, 16)


def test_sampled_xi_in_range_fixed_within_episode_and_changes_at_reset(drifting_rollout):
    env, p, (_, s0, (_, _, term, trunc, _, xi)) = drifting_rollout
    low, high = (np.asarray(v) for v in xi_bounds(p))
    np.testing.assert_allclose(low, [1.0, -287.0, K.COMPRESSOR_PS[1], K.COMPRESSOR_PS[2]], rtol=1e-6)
    np.testing.assert_allclose(high, [3.5, -247.0, K.COMPRESSOR_PS[1], K.COMPRESSOR_PS[2]], rtol=1e-6)
    xi = np.concatenate([np.asarray(s0.xi)[:, None], np.asarray(xi)], axis=1)  # (batch, 15, 4)
    assert xi.dtype == np.float32
    assert np.all(xi >= low) and np.all(xi <= high)
    done = np.asarray(term | trunc)  # (batch, 14): step t's done makes xi[:, t + 1] a new episode's
    changed = np.any(xi[:, 1:] != xi[:, :-1], axis=-1)
    np.testing.assert_array_equal(changed, done)  # fixed within an episode, new at every reset
    assert done.any() and (~done).any()
    np.testing.assert_array_equal(xi[..., 2:], np.broadcast_to(low[2:], xi[..., 2:].shape))  # fixed coords
    # spread over the range (16 x 3 episodes)
    assert xi[..., 0].min() < 1.5 and xi[..., 0].max() > 3.0


def test_fixed_distribution_is_the_nominal_env_bit_for_bit():
    env, p = temporl_jax.make("TempoRL-MDP2", full_info=False, max_steps_in_episode=5)
    _, p_fixed = temporl_jax.make("TempoRL-MDP2", max_steps_in_episode=5, **NOMINAL_FIXED)
    assert p.xi_low is None and p_fixed.xi_low is not None
    np.testing.assert_array_equal(np.asarray(p_fixed.xi_low), np.asarray(p_fixed.xi_high))
    key = jax.random.key(7)
    a = _rollout(env, p, key, 12, 3)  # auto-resets included
    b = _rollout(env, p_fixed, key, 12, 3)
    assert np.asarray(a[2][3]).any()
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # s0: the pre-change reset, same keys (both jitted alike: XLA may fuse into an FMA)
    def old_reset(key, params):
        std = jnp.sqrt(jnp.asarray(params.init_variance, jnp.float32))
        s0 = params.init_mean + std * jax.random.normal(key, (3,), jnp.float32)
        return jnp.clip(s0, 0.0, 1.0).astype(jnp.float32)

    keys = jax.random.split(jax.random.key(8), 64)
    for params in (p, p_fixed):
        new_obs, new_s = jax.jit(jax.vmap(env.reset_env, in_axes=(0, None)))(keys, params)
        old_obs = jax.jit(jax.vmap(old_reset, in_axes=(0, None)))(keys, params)
        np.testing.assert_array_equal(np.asarray(new_obs), np.asarray(old_obs))
        np.testing.assert_array_equal(np.asarray(new_s.state), np.asarray(old_obs))


@pytest.mark.parametrize("closed_over", [False, True])
def test_nominal_step_is_the_old_computation(closed_over):
    """The nominal step still computes with params.laser: the same bits as the
    physics called directly, whether the params are jit arguments or
    constants XLA may fold."""
    env, p = temporl_jax.make("TempoRL-MDP2", full_info=False)
    _, s = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.key(2), 8), p)
    acts = jax.random.uniform(jax.random.key(3), (8, 3), minval=-1, maxval=1)

    def new(s, a, p):
        return jax.vmap(env.step_env, in_axes=(None, 0, 0, None))(jax.random.key(0), s, a, p)

    def old(s, a, p):  # the step's physics as it was: pulse_metrics at params.laser
        nxt = jax.vmap(lambda u, v: jnp.clip(u + (-0.1 + 0.1 * (v + 1.0)), 0.0, 1.0))(s.state, a)
        m = jax.vmap(lambda u: pulse_metrics_old(env, p, u))(nxt)
        return nxt, m

    if closed_over:
        out, ref = jax.jit(lambda s, a: new(s, a, p))(s, acts), jax.jit(lambda s, a: old(s, a, p))(s, acts)
    else:
        out, ref = jax.jit(new)(s, acts, p), jax.jit(old)(s, acts, p)
    np.testing.assert_array_equal(np.asarray(out[1].state), np.asarray(ref[0]))
    for k in ("x", "fwhm_ps", "l1", "peak_intensity"):
        np.testing.assert_array_equal(np.asarray(out[4][k]), np.asarray(getattr(ref[1], k)))
    np.testing.assert_array_equal(np.asarray(out[1].xi), np.asarray(s.xi))  # xi carried unchanged


def pulse_metrics_old(env, p, s01):
    return P.pulse_metrics(p.model, p.laser, env.control_ps(s01, p), with_l1=False)


def test_randomised_step_uses_the_episode_xi():
    env, p = temporl_jax.make("TempoRL-MDP2", **TRAIN_RANGES)
    s = LaserEnvState(state=jnp.full((3,), 0.5, jnp.float32), time=jnp.zeros((), jnp.int32),
                      xi=jnp.asarray([3.0, -250.0, K.COMPRESSOR_PS[1], K.COMPRESSOR_PS[2]], jnp.float32))
    _, s2, r, _, info = jax.jit(env.step_env)(jax.random.key(0), s, jnp.zeros(3), p)
    laser = P.LaserParams(b_integral=3.0, compressor_gdd_ps2=-250.0)
    ref = P.pulse_metrics(p.model, laser, env.control_ps(s2.state, p))
    assert float(info["x"]) == pytest.approx(float(ref.x), rel=1e-5)
    assert float(info["fwhm_ps"]) == pytest.approx(float(ref.fwhm_ps), rel=1e-5)
    # a state without xi runs at params.laser (the nominal laser), and keeps no xi
    _, s3, _, _, info0 = jax.jit(env.step_env)(jax.random.key(0), s.replace(xi=None), jnp.zeros(3), p)
    assert s3.xi is None
    ref0 = P.pulse_metrics(p.model, p.laser, env.control_ps(s3.state, p))
    assert float(info0["x"]) == pytest.approx(float(ref0.x), rel=1e-5)
    # env.metrics / is_terminated follow xi
    m = env.metrics(s2.state, p, s.xi)
    assert float(m.x) == pytest.approx(float(info["x"]), rel=1e-5)


def test_privileged_xi():
    env, p = temporl_jax.make("TempoRL-MDP2", **TRAIN_RANGES)
    _, s = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.key(5), 64), p)
    px = np.asarray(jax.vmap(privileged_xi, in_axes=(0, None))(s, p))
    assert px.shape == (64, 4) and px.dtype == np.float32
    assert np.all((px >= 0) & (px <= 1)) and np.all(px[:, 2:] == 0.5)
    np.testing.assert_allclose(px[:, 0], (np.asarray(s.xi)[:, 0] - 1.0) / 2.5, rtol=1e-5)
    np.testing.assert_allclose(px[:, 1], (np.asarray(s.xi)[:, 1] + 287.0) / 40.0, rtol=1e-4, atol=1e-5)
    env0, p0 = temporl_jax.make("TempoRL-MDP2")
    _, s0 = env0.reset(jax.random.key(0), p0)
    np.testing.assert_array_equal(np.asarray(privileged_xi(s0, p0)), 0.5)
    assert temporl_jax.envs.privileged_xi is privileged_xi


def test_single_values_keep_working_and_fix_a_coordinate():
    _, p = temporl_jax.make("TempoRL-MDP2", b_integral=1.0)
    assert p.xi_low is None and float(p.laser.b_integral) == 1.0
    p2 = make_params(make_params(p, **TRAIN_RANGES), b_integral=1.5)
    assert float(p2.laser.b_integral) == 1.5
    assert float(p2.xi_low[0]) == float(p2.xi_high[0]) == 1.5
    assert float(p2.xi_low[1]) == -287.0 and float(p2.xi_high[1]) == -247.0
    # a range on params that already have one replaces only that coordinate
    p3 = make_params(p2, compressor_tod_range_ps3=(2.0, 3.0))
    np.testing.assert_allclose(np.asarray(p3.xi_low), [1.5, -287.0, 2.0, K.COMPRESSOR_PS[2]], rtol=1e-6)


@pytest.mark.parametrize(
    "kw, msg",
    [
        ({"b_integral_range": (-0.5, 2.0)}, r"b_integral_range must be >= 0"),
        ({"b_integral_range": (3.0, 1.0)}, r"b_integral_range must have low <= high, got low=3.0 > high=1.0"),
        ({"compressor_gdd_range_ps2": (-287.0, float("nan"))}, "compressor_gdd_range_ps2 must be finite"),
        ({"compressor_tod_range_ps3": (1.0,)}, r"compressor_tod_range_ps3 must be two numbers \(low, high\) in ps\^3"),
        ({"compressor_fod_range_ps4": ("a", "b")}, "compressor_fod_range_ps4 must be two numbers"),
        ({"b_integral": 2.0, "b_integral_range": (1.0, 3.0)}, "give b_integral .* not both"),
        ({"observation": "pixels"}, "observation must be one of"),
        ({"observation": "measured", "history": 0}, "history must be a positive integer"),
    ],
)
def test_bad_ranges_and_observations_raise(kw, msg):
    with pytest.raises(ValueError, match=msg):
        temporl_jax.make("TempoRL-MDP2", **kw)[1]


def test_ranges_as_lists_like_json_env_kwargs():
    _, p = temporl_jax.make("TempoRL-MDP2", b_integral_range=[1, 3.5])
    assert float(p.xi_high[0]) == 3.5


# ------------------------------------------------------------------ observations


def test_registered_ids_names_and_spaces():
    for mdp in (1, 2):
        env, p = temporl_jax.make(f"TempoRL-MDP{mdp}-Measured")
        assert env.name == f"TempoRL-MDP{mdp}-Measured" and env.observation == "measured" and env.history == 4
        assert env.observation_space(p).shape == (11,)
        env, p = temporl_jax.make(f"TempoRL-MDP{mdp}-FROG")
        assert env.name == f"TempoRL-MDP{mdp}-FROG" and env.observation_space(p).shape == (64, 64)
        assert gymnax.make(f"TempoRL-MDP{mdp}-FROG")[0].observation == "frog"
    env, p = temporl_jax.make("TempoRL-MDP2", observation="measured", history=2)
    assert env.observation_space(p).shape == (7,) and env.name == "TempoRL-MDP2-Measured"
    assert "TempoRL-MDP2-FROG" in temporl_jax.ENV_IDS
    with pytest.raises(ValueError, match="TempoRL-MDP2-FROG has observation='frog'"):
        temporl_jax.make("TempoRL-MDP2-FROG", observation="measured")


def test_measured_history_sentinel_then_measurements():
    env, p = temporl_jax.make("TempoRL-MDP1-Measured", full_info=False, history=3)  # lean MDP-1 skips FWHM ...
    obs, s = env.reset(jax.random.key(0), p)
    assert obs.shape == (9,) and obs.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(obs[:3]), np.asarray(s.state))
    np.testing.assert_array_equal(np.asarray(obs[3:]), 0.0)  # no measurement yet
    step = jax.jit(env.step_env)
    readings = []
    for t in range(4):
        obs, s, r, term, info = step(jax.random.key(t), s, jnp.full((3,), 0.3 * (-1) ** t), p)
        ref = P.pulse_metrics(p.model, p.laser, env.control_ps(s.state, p))  # ... but its measurement does not
        readings.append([np.log(float(ref.fwhm_ps) / float(p.model.tl_fwhm_ps)), float(ref.x)])
        assert env.observation_space(p).contains(obs)
        np.testing.assert_array_equal(np.asarray(obs[:3]), np.asarray(s.state))
    hist = np.asarray(obs[3:]).reshape(3, 2)  # oldest first: the last three readings
    np.testing.assert_allclose(hist, readings[-3:], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("env_id", ["TempoRL-MDP2-Measured", "TempoRL-MDP2-FROG"])
def test_reset_runs_no_physics_unless_asked(env_id):
    env, p = temporl_jax.make(env_id)
    assert "fft" not in str(jax.make_jaxpr(env.reset_env)(jax.random.key(0), p))
    obs, _ = env.reset(jax.random.key(0), p)
    np.testing.assert_array_equal(np.asarray(obs)[3:] if obs.ndim == 1 else np.asarray(obs), 0.0)
    env_m, _ = temporl_jax.make(env_id, measure_at_reset=True)
    obs_m, s_m = jax.jit(env_m.reset)(jax.random.key(0), p)
    if obs_m.ndim == 1:  # the newest slot holds the measurement of s0
        m = P.pulse_metrics(p.model, p.laser, env.control_ps(s_m.state, p))
        np.testing.assert_allclose(np.asarray(obs_m[-2:]),
                                   [np.log(float(m.fwhm_ps) / float(p.model.tl_fwhm_ps)), float(m.x)], rtol=1e-4)
        np.testing.assert_array_equal(np.asarray(obs_m[3:-2]), 0.0)
    else:
        assert float(obs_m.max()) == pytest.approx(1.0, abs=1e-6)
    # its auto-resetting step is gymnax's protocol (the reset merely ordered after the step):
    # against step_env and reset_env called one after the other
    s_end = s_m.replace(time=jnp.asarray(p.max_steps_in_episode - 1, jnp.int32))  # this step truncates
    a, k = jnp.asarray([0.2, -0.1, 0.0]), jax.random.key(4)
    got = jax.jit(env_m.step)(k, s_end, a, p)
    k_step, k_reset = jax.random.split(k)
    obs_st, _, r, term, info = jax.jit(env_m.step_env)(k_step, s_end, a, p)
    obs_re, s_re = jax.jit(env_m.reset_env)(k_reset, p)
    assert bool(got[4]) and not bool(got[3])
    np.testing.assert_allclose(np.asarray(got[0]), np.asarray(obs_re), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(got[5]["final_observation"]), np.asarray(obs_st), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(got[1].state), np.asarray(s_re.state))
    assert float(got[2]) == pytest.approx(float(r), rel=1e-5)


def _check_vmap_equals_loop_and_jit_equals_eager(env, p, batched, key, n_steps):
    row_keys = jax.random.split(key, 3)
    one = jax.jit(lambda k, params: _one_rollout(env, params, k, n_steps))
    for i in range(3):
        for x, y in zip(jax.tree.leaves(batched), jax.tree.leaves(one(row_keys[i], p))):
            np.testing.assert_allclose(np.asarray(x)[i], np.asarray(y), rtol=1e-5, atol=1e-6)
    obs = np.asarray(batched[2][0])  # (batch, steps, ...)
    assert obs.shape[2:] == env.observation_space(p).shape and obs.dtype == np.float32
    assert all(bool(env.observation_space(p).contains(jnp.asarray(o))) for o in obs.reshape((-1,) + obs.shape[2:]))
    # jit against eager, one step_env
    _, s = env.reset(row_keys[0], p)
    a = jnp.asarray([0.3, -0.2, 0.1])
    eager = env.step_env(row_keys[0], s, a, p)
    jitted = jax.jit(env.step_env)(row_keys[0], s, a, p)
    for x, y in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5)


def test_measured_vmap_equals_loop_and_jit_equals_eager(drifting_rollout):
    env, p, batched = drifting_rollout
    _check_vmap_equals_loop_and_jit_equals_eager(env, p, batched, jax.random.key(0), 14)


@pytest.mark.slow  # ~50 s; the measured case stays in the fast tier, FROG traces have their exact-property test
def test_frog_vmap_equals_loop_and_jit_equals_eager():
    env, p = temporl_jax.make("TempoRL-MDP2-FROG", full_info=False, max_steps_in_episode=3, **TRAIN_RANGES)
    batched = _rollout(env, p, jax.random.key(11), 5, 3)  # 5 > 3 steps: auto-resets included
    _check_vmap_equals_loop_and_jit_equals_eager(env, p, batched, jax.random.key(11), 5)


# ------------------------------------------------------------------ SHG-FROG


def _direct_frog(e, n_delay, delay_step, n_freq, n_fft):
    """I[p, k] = |sum_j E_j E_{j - d_k} exp(-2 pi i q_p j / n_fft)|^2, double loop, float64."""
    n = len(e)
    out = np.zeros((n_freq, n_delay))
    for k in range(n_delay):
        d = (k - n_delay // 2) * delay_step
        prod = np.array([e[j] * e[j - d] if 0 <= j - d < n else 0.0 for j in range(n)])
        for p in range(n_freq):
            q = p - n_freq // 2
            out[p, k] = abs(np.sum(prod * np.exp(-2j * np.pi * q * np.arange(n) / n_fft))) ** 2
    return out


def _random_field(seed, n):
    rng = np.random.default_rng(seed)
    t = np.arange(n) - n / 2
    return (np.exp(-(t / (n / 5)) ** 2) * (rng.normal(size=n) + 1j * rng.normal(size=n))).astype(np.complex128)


@pytest.mark.parametrize("grid", [(12, 6, 1, 12, 12), (10, 5, 2, 6, 16)])
def test_frog_matches_direct_double_loop(grid):
    n, n_delay, delay_step, n_freq, n_fft = grid
    e = _random_field(n, n)
    ref = _direct_frog(e, n_delay, delay_step, n_freq, n_fft)
    trace = jax.jit(F.shg_frog_trace, static_argnames=("n_delay", "delay_step", "n_freq", "n_fft", "normalise"))
    kw = dict(n_delay=n_delay, delay_step=delay_step, n_freq=n_freq, n_fft=n_fft)
    with jax.enable_x64(True):
        got64 = np.asarray(trace(jnp.asarray(e), normalise=False, **kw))
    np.testing.assert_allclose(got64, ref, rtol=1e-10, atol=1e-12 * ref.max())
    got32 = np.asarray(trace(jnp.asarray(e, jnp.complex64), **kw))
    assert got32.dtype == np.float32 and got32.shape == (n_freq, n_delay)
    np.testing.assert_allclose(got32, ref / ref.max(), atol=2e-6)


def test_frog_exact_properties():
    n, n_delay = 24, 15  # odd n_delay: every delay has its negative
    e = _random_field(3, n)
    with jax.enable_x64(True):
        tr = lambda f, **kw: np.asarray(F.shg_frog_trace(jnp.asarray(f), n_delay=n_delay, normalise=False, **kw))
        full = tr(e, n_fft=32)
        # time-reversal ambiguity: E(t) and E*(-t) give the same trace
        np.testing.assert_allclose(tr(np.conj(e[::-1]), n_fft=32), full, rtol=1e-9, atol=1e-12 * full.max())
        # symmetry in delay: I(w, tau) = I(w, -tau)
        np.testing.assert_allclose(full, full[:, ::-1], rtol=1e-9, atol=1e-12 * full.max())
        # a constant phase changes nothing
        np.testing.assert_allclose(tr(e * np.exp(0.7j), n_fft=32), full, rtol=1e-9, atol=1e-12 * full.max())
        # delay marginal: over all n_fft frequencies, n_fft x the intensity autocorrelation
        i = np.abs(e) ** 2
        d = np.arange(n_delay) - n_delay // 2
        acf = np.array([np.sum(i[max(0, k):n + min(0, k)] * i[max(0, -k):n - max(0, k)]) for k in d])
        np.testing.assert_allclose(full.sum(axis=0), 32 * acf, rtol=1e-10)
    # an intensity-only "FROG" loses the phase: a chirped field's trace differs from its TL's
    t = np.arange(n) - n / 2
    tl = np.exp(-(t / 4) ** 2)
    chirped = tl * np.exp(0.05j * t**2)
    a, b = (np.asarray(F.shg_frog_trace(jnp.asarray(f, jnp.complex64), n_delay=n_delay)) for f in (tl, chirped))
    assert np.abs(a - b).max() > 0.1


def test_pulse_window_is_the_complex_field_and_metrics_unchanged():
    env, p = temporl_jax.make("TempoRL-MDP2")
    m = p.model
    offsets = F.window_offsets(16, 4)

    @jax.jit
    def both(s01):
        ctrl = env.control_ps(s01, p)
        met, win = P.pulse_metrics_and_field(m, p.laser, ctrl, offsets)
        return met, win, P.compressed_spectrum(m, p.laser, ctrl), P.pulse_metrics(m, p.laser, ctrl)

    met, win, e3, ref = both(jnp.asarray([0.55, 0.45, 0.5]))
    e3 = np.asarray(e3, np.complex128)
    # the model's field: spectrum sample j at frequency j df (the envelope
    # about the grid's first frequency; PHYSICS.md 5's centred padding
    # differs by a linear phase, invisible in |e|^2), t = 0 at sample M/2
    e = np.fft.ifftshift(np.fft.ifft(np.concatenate([e3, np.zeros(m.m - m.n)])))
    pad = (m.m - m.n) // 2
    e_centred = np.fft.ifftshift(np.fft.ifft(np.concatenate([np.zeros(pad), e3, np.zeros(pad)])))
    np.testing.assert_allclose(np.abs(e), np.abs(e_centred), atol=1e-9 * np.abs(e).max())
    c = int(np.argmax(np.abs(e) ** 2))
    np.testing.assert_allclose(np.asarray(win), e[c + offsets], rtol=0, atol=2e-5 * np.abs(e).max())
    for k in ("x", "fwhm_ps", "l1", "peak_intensity"):
        assert float(getattr(met, k)) == pytest.approx(float(getattr(ref, k)), rel=1e-6)


def test_env_frog_trace_of_near_tl_pulse():
    env, p = temporl_jax.make("TempoRL-MDP2-FROG")
    laser = P.LaserParams(b_integral=0.0)  # no SPM: the centre of the knob cube is the TL pulse
    met, tr = jax.jit(lambda s: F.pulse_frog_trace(p.model, laser, env.control_ps(s, p)))(jnp.full((3,), 0.5))
    tr = np.asarray(tr)
    assert tr.shape == (64, 64) and tr.max() == pytest.approx(1.0, abs=1e-6) and tr.min() >= 0
    pk = np.unravel_index(tr.argmax(), tr.shape)
    assert abs(pk[0] - 32) <= 2 and pk[1] == 32  # centred on 2 f0 and zero delay
    np.testing.assert_allclose(tr[:, 1:], tr[:, 1:][:, ::-1], atol=1e-5)  # symmetric in delay
    assert tr[:, [1, -1]].max() < 1e-3 and tr[[0, -1], :].max() < 1e-2  # inside the grid
    freq, delay = F.frog_axes(p.model)
    assert delay[32] == 0 and freq[32] == 0
    assert delay[1] - delay[0] == pytest.approx(4 / (K.M_TIME * float(p.model.omega_ps[1] - p.model.omega_ps[0])
                                                     / (2 * np.pi)), rel=1e-3)
