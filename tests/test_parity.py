"""Parity with the reference implementation's golden numbers (../shared/reference).

Tolerances (acceptance of issue 2): x64: FWHM, x, L1 within 0.1 % relative
(L1 within 1e-3 absolute near TL), profiles within 1e-8 absolute, rewards
within 1e-4 absolute, termination flags identical. float32: within 0.05 %.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import temporl_jax
from temporl_jax.physics import constants as K
from temporl_jax.physics import pulse as P
from temporl_jax.envs import LaserEnvState
from temporl_jax.physics.spectra import load_spectrum


def _model(paths):
    return P.build_pulse_model(load_spectrum(*paths))


def _controls(cases):
    return jax.vmap(lambda s: P.denormalise(s, K.BOUNDS_LOW_PS, K.BOUNDS_HIGH_PS))(jnp.asarray(cases["states"]))


def test_preprocessing_matches_reference_grid(ref, measured_paths, x64):
    g = ref["grid"]
    s = load_spectrum(*measured_paths)
    assert s.f0_thz * 1e12 == pytest.approx(float(g["f0"]), rel=1e-15)
    # the reference's grid went through THz<->Hz round trips (<= 0.06 Hz)
    np.testing.assert_allclose(np.asarray(s.frequency_thz) * 1e12, g["frequency"], rtol=0, atol=0.1)
    np.testing.assert_allclose(np.asarray(s.field), g["field"], atol=1e-11)
    np.testing.assert_allclose(np.asarray(s.gain_field), g["g"], atol=1e-11)


def test_time_axis_is_reference_float32_axis_bit_for_bit(ref, measured_paths, x64):
    m = _model(measured_paths)
    np.testing.assert_array_equal(np.asarray(m.time_ps) * 1e-12, ref["grid"]["time"] * 1.0)


def test_forward_pass_intermediates(ref, measured_paths, x64):
    it = ref["inter"]
    m = _model(measured_paths)
    ctrl = jnp.asarray(it["control_si"]) / jnp.asarray(K.PS_UNITS)
    e3 = P.compressed_spectrum(m, P.LaserParams(), ctrl)
    np.testing.assert_allclose(np.asarray(e3), it["E3"], rtol=0, atol=1e-9 * np.abs(it["E3"]).max())
    prof = P.temporal_profile(m, P.LaserParams(), ctrl)
    np.testing.assert_allclose(np.asarray(prof), it["intensity"], atol=1e-8)


def test_tl_pulse(ref, measured_paths, x64):
    g = ref["grid"]
    m = _model(measured_paths)
    np.testing.assert_allclose(np.asarray(m.target), g["tl_intensity"], atol=1e-8)
    assert float(m.tl_fwhm_ps) == pytest.approx(float(g["tl_fwhm_ps"]), rel=1e-4)
    assert float(m.tl_peak_intensity) == pytest.approx(float(g["tl_peak_intensity"]), rel=1e-9)


@pytest.mark.parametrize("dtype", ["x64", "f32"])
def test_metrics_on_golden_cases(ref, measured_paths, dtype):
    c = ref["cases"]
    ctx = jax.enable_x64(dtype == "x64")
    with ctx:
        m = _model(measured_paths)
        ctrl = _controls(c)
        met = jax.jit(jax.vmap(lambda u: P.pulse_metrics(m, P.LaserParams(), u)))(ctrl)
        prof = jax.jit(jax.vmap(lambda u: P.temporal_profile(m, P.LaserParams(), u)))(ctrl)
    rel = 1e-3 if dtype == "x64" else 5e-4
    np.testing.assert_allclose(np.asarray(met.fwhm_ps), c["fwhm_ps"], rtol=rel)
    np.testing.assert_allclose(np.asarray(met.x), c["x"], rtol=rel)
    np.testing.assert_allclose(np.asarray(met.peak_intensity), c["peak_intensity"], rtol=rel)
    l1 = np.asarray(met.l1)
    np.testing.assert_allclose(l1, c["l1"], rtol=rel, atol=1e-3 if dtype == "x64" else 0)
    if dtype == "x64":
        np.testing.assert_allclose(np.asarray(prof), c["intensity"], atol=1e-8)
        # the local cubic reproduces the reference spline FWHM far better than 0.1 %
        assert np.max(np.abs(np.asarray(met.fwhm_ps) / c["fwhm_ps"] - 1)) < 5e-5
    else:
        np.testing.assert_allclose(np.asarray(prof), c["intensity"], atol=1e-4)


@pytest.mark.parametrize("dtype", ["x64", "f32"])
def test_rewards_and_termination_on_golden_cases(ref, measured_paths, dtype):
    c = ref["cases"]
    with jax.enable_x64(dtype == "x64"):
        spec = load_spectrum(*measured_paths)
        out = {}
        for eid in ("TempoRL-MDP1", "TempoRL-MDP2"):
            env, p = temporl_jax.make(eid, spectrum=spec)
            f = jax.jit(jax.vmap(lambda s: env.reward_and_termination(env.metrics(s, p), p)))
            out[eid] = f(jnp.asarray(c["states"], jnp.float32))
    r1, t1, _ = out["TempoRL-MDP1"]
    r2, t2, cause2 = out["TempoRL-MDP2"]
    tol = 1e-4 if dtype == "x64" else 5e-4
    np.testing.assert_allclose(np.asarray(r1), c["reward_mdp1"], atol=tol)
    np.testing.assert_allclose(np.asarray(r2), c["reward_mdp2_step"], atol=tol * 10 if dtype == "f32" else tol)
    np.testing.assert_array_equal(np.asarray(t1), c["terminated_mdp1"])
    np.testing.assert_array_equal(np.asarray(t2), c["terminated_mdp2"])
    np.testing.assert_array_equal(np.asarray(cause2) == 2, c["terminated_mdp2"])


@pytest.mark.parametrize("seed", [0, 2])
@pytest.mark.parametrize("version", ["v1", "v2"])
def test_reference_trajectories_replayed(ref, measured_paths, x64, seed, version):
    """Replay the recorded actions from the recorded initial states."""
    tr = ref["trajectory"]
    eid = {"v1": "TempoRL-MDP1", "v2": "TempoRL-MDP2"}[version]
    env, p = temporl_jax.make(eid, spectrum=load_spectrum(*measured_paths))
    obs = tr[f"seed{seed}_{version}_obs"]
    state = LaserEnvState(state=jnp.asarray(obs[0]), time=jnp.zeros((), jnp.int32))
    step = jax.jit(env.step_env)
    rewards, terms, l1s, states = [], [], [], []
    for a in tr["actions"]:
        # the reference kept stepping whatever `done` said: step_env has no auto-reset
        _, state, r, term, info = step(jax.random.key(0), state, jnp.asarray(a), p)
        rewards.append(float(r)), terms.append(bool(term)), l1s.append(float(info["l1"]))
        states.append(np.asarray(state.state))
    # float32 state updates agree with the reference to one ulp (XLA may fuse
    # the affine action map into an FMA)
    np.testing.assert_allclose(np.array(states), obs[1:], rtol=0, atol=6e-8)
    np.testing.assert_allclose(rewards, tr[f"seed{seed}_{version}_reward"], atol=1e-4)
    np.testing.assert_array_equal(terms, tr[f"seed{seed}_{version}_terminated"])
    np.testing.assert_allclose(l1s, tr[f"seed{seed}_{version}_l1"], rtol=1e-3, atol=1e-3)


def test_dispersion_conversion_matches_reference(ref, x64):
    t = ref["translate"]
    f0_thz = float(t["f0"]) * 1e-12
    psi_ps = t["psi_si"] / np.array(K.PS_UNITS)
    disp_user = np.asarray(jax.vmap(lambda p: P.to_dispersion(p, f0_thz))(jnp.asarray(psi_ps)))
    # user units ps/nm, ps/nm^2, ps/nm^3 -> SI s/m, s/m^2, s/m^3
    disp_si = disp_user * np.array([1e-12 / 1e-9, 1e-12 / 1e-18, 1e-12 / 1e-27])
    np.testing.assert_allclose(disp_si, t["disp"], rtol=1e-9)
    assert disp_user[0, 0] == pytest.approx(-474.0, abs=1.0)  # -474 ps/nm at the cube centre
    back = np.asarray(jax.vmap(lambda d: P.from_dispersion(d, f0_thz))(jnp.asarray(disp_user)))
    np.testing.assert_allclose(back, psi_ps, rtol=1e-10, atol=1e-14)


def test_embedded_default_spectrum_tl_close_to_measured(ref):
    from temporl_jax.physics.spectra import default_spectrum

    m = P.build_pulse_model(default_spectrum())
    measured = float(ref["grid"]["tl_fwhm_ps"])
    assert abs(float(m.tl_fwhm_ps) / measured - 1) < 0.01
