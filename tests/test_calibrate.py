"""The model-based controller: its fit of xi, and its shots on a drifting laser."""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax.physics import constants as K
from temporl_jax.laser import drift as D
from temporl_jax.physics import pulse as P
from temporl_jax.baselines import SAFE_STEP
from temporl_jax.baselines import model_based as MB
from temporl_jax.physics.optimum import LASER_FIELDS, table_row
from temporl_jax.physics.spectra import default_spectrum

ROOT = pathlib.Path(__file__).resolve().parents[1]
F32 = jnp.float32
IDX = np.array([0, 1])  # B and compressor GDD fitted
BASE = jnp.asarray([K.B_INTEGRAL, *K.COMPRESSOR_PS], F32)
SCALE = jnp.asarray([1.0, 15.0], F32)  # prior std: 1 rad, 15 ps^2
VAGUE = MB.Prior(jnp.zeros(2, F32), 1e6 * jnp.eye(2, dtype=F32))  # no pull towards the belief


def _theta(b, gdd):
    return (jnp.asarray([b, gdd], F32) - BASE[:2]) / SCALE


def _xi(theta):
    return BASE[:2] + SCALE * theta


@pytest.fixture(scope="module")
def model():
    return P.build_pulse_model(default_spectrum())


def test_frog_fit_recovers_xi_from_one_noiseless_trace(model):
    settings = MB.Settings(readings="frog", drift=False)
    low, high = jnp.asarray(K.BOUNDS_LOW_PS, F32), jnp.asarray(K.BOUNDS_HIGH_PS, F32)
    predict = MB.predictor(settings, model, low, high)
    truth = BASE.at[:2].set(jnp.asarray([2.6, -262.0], F32))
    state = jnp.asarray([0.44, 0.5, 0.2], F32)  # ~0.7 ps^2 off the crest
    trace = predict(truth, state)
    window = MB.Window(state[None], trace[None], jnp.sqrt(D.frog_variance(trace))[None], jnp.ones((1,), bool))
    start = _theta(2.3, -265.0)[None]  # 0.3 rad and 3 ps^2 off
    fit = jax.jit(MB.fit_window, static_argnums=(0, 7, 8))(predict, start, window, VAGUE, BASE, SCALE, IDX, False, 12)
    got = _xi(fit.theta[0])
    np.testing.assert_allclose(got, truth[:2], rtol=1e-3)


def _analytic(xi, state):
    """A chirped Gaussian pulse: net GDD = knob + compressor, broadened by B; (log x, log FWHM)."""
    net = 64.4 * state[0] + xi[1] + 267.0  # ps^2
    stretch = jnp.sqrt(1 + (net / 0.6) ** 2)
    return jnp.stack([-0.08 * xi[0] - jnp.log(stretch), jnp.log(1.4 * stretch) + 0.03 * xi[0]])


def test_scalar_fit_recovers_xi_and_its_spread_on_an_analytic_pulse():
    states = jnp.asarray([[0.0, 0.5, 0.5], [0.012, 0.5, 0.5], [-0.02, 0.5, 0.5]], F32)
    truth = BASE.at[:2].set(jnp.asarray([2.4, -266.5], F32))
    clean = jax.vmap(_analytic, in_axes=(None, 0))(truth, states)
    sigma = jnp.full(clean.shape, 0.02, F32)
    start = _theta(1.9, -267.5)[None]

    def fit(readings):
        window = MB.Window(states, readings, sigma, jnp.ones((3,), bool))
        return MB.fit_window(_analytic, start, window, VAGUE, BASE, SCALE, IDX, False, 12)

    # noiseless first, then 400 draws of 2 % noise, in one vmapped fit
    noise = 0.02 * jax.random.normal(jax.random.key(0), (400,) + clean.shape, F32)
    fits = jax.jit(jax.vmap(fit))(jnp.concatenate([clean[None], clean + noise]))
    np.testing.assert_allclose(_xi(fits.theta[0, 0]), truth[:2], rtol=1e-5)
    # the noisy estimates scatter as the fit's own curvature says (its covariance drives the probes)
    spread = np.std(np.asarray(fits.theta[1:, 0]), axis=0)
    predicted = np.sqrt(np.diag(np.linalg.inv(np.asarray(fits.hess[0, 0]))))
    np.testing.assert_allclose(spread, predicted, rtol=0.2)


def _committed_table():
    """An OptimumTable from the committed x* table's column at the nominal compressor."""
    summary = json.loads((ROOT / "results" / "optimum" / "summary.json").read_text())
    bs = summary["b_grid"]
    rows = [table_row(summary, dict(zip(LASER_FIELDS, (b, *K.COMPRESSOR_PS)))) for b in bs]
    return D.OptimumTable(jnp.asarray(bs, F32), jnp.asarray([r["x_star"] for r in rows], F32),
                          jnp.asarray([r["state"] for r in rows], F32), jnp.asarray(K.COMPRESSOR_PS, F32),
                          jnp.asarray(K.BOUNDS_LOW_PS, F32), jnp.asarray(K.BOUNDS_HIGH_PS, F32))


def test_controller_on_a_drifting_laser_is_safe_and_beats_its_start(model):
    table = _committed_table()
    lasers = D.linear_ramp(P.LaserParams(b_integral=2.8, compressor_gdd_ps2=-258.0), [0.3, 2.0, 0.0, 0.0], 12)
    starts = jnp.clip(0.5 + 0.1 * jax.random.normal(jax.random.key(1), (2, 3)), 0, 1)
    settings = MB.Settings(rel_noise=0.002)
    trace = jax.device_get(MB.run(settings, model, table, lasers, starts, jax.random.key(0)))
    assert trace.points.shape == (2, 12, 3) and trace.values.shape == (2, 12) and trace.readings.shape == (2, 12, 2)
    assert trace.xi_hat.shape == (2, 12, 4) and trace.probed.shape == (2, 12)
    np.testing.assert_array_equal(trace.points[:, 0], starts)
    steps = np.abs(np.diff(trace.points, axis=1))
    assert steps.max() <= SAFE_STEP + 1e-6 and trace.points.min() >= 0 and trace.points.max() <= 1
    # the readings are the shots' x and FWHM (noiseless here)
    np.testing.assert_allclose(trace.readings[..., 0], trace.values, rtol=1e-6)
    x_star = np.asarray(D.table_x_star(table, lasers))  # x*(xi_t), per shot
    assert x_star.shape == (12,) and x_star[-1] < x_star[0]  # B grows: the best pulse gets worse
    ratio = trace.values / x_star
    assert np.all(ratio[:, -1] > 0.95) and np.all(ratio[:, -1] > ratio[:, 0] + 0.3)
    xi_true = np.asarray(D.laser_vector(lasers))
    # the last shot was chosen with xi-hat fitted to the shots before it: one shot of drift behind at most
    assert np.all(np.abs(trace.xi_hat[:, -1, :2] - xi_true[-2, :2]) < [0.1, 0.5])
    again = jax.device_get(MB.run(settings, model, table, lasers, starts, jax.random.key(0)))
    for a, b in zip(trace, again):
        np.testing.assert_array_equal(a, b)  # a pure function of its key


def test_bad_controller_settings_raise(model):
    table = _committed_table()
    lasers = D.linear_ramp(P.LaserParams(), [0, 0, 0, 0], 5)
    starts = jnp.full((2, 3), 0.5)
    with pytest.raises(ValueError, match="readings must be one of"):
        MB.run(MB.Settings(readings="camera"), model, table, lasers, starts, jax.random.key(0))
    with pytest.raises(ValueError, match="fit must be distinct names"):
        MB.run(MB.Settings(fit=("b_integral", "gdd")), model, table, lasers, starts, jax.random.key(0))
    with pytest.raises(ValueError, match="starts must be shaped"):
        MB.run(MB.Settings(), model, table, lasers, starts[:, :2], jax.random.key(0))
    with pytest.raises(TypeError, match="unknown controller settings"):
        MB.controller(model, table, lasers, starts, jax.random.key(0), windw=3)
    with pytest.raises(ValueError, match="lasers must have leaves"):
        MB.run(MB.Settings(), model, table, D.linear_ramp(P.LaserParams(), [0, 0, 0, 0], 1), starts,
               jax.random.key(0))
