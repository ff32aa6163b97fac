"""Drifting lasers: schedules of xi, measurement noise, x*(xi_t) per shot."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax.physics import constants as K
from temporl_jax.laser import drift as D
from temporl_jax.physics import pulse as P
from temporl_jax.physics.optimum import find_optimum
from temporl_jax.physics.spectra import default_spectrum

LASER = P.LaserParams(b_integral=2.0, compressor_gdd_ps2=-267.422)
WALK = D.Drift(scale=(0.02, 0.2, 0.05, 0.001), kind="random_walk")
RAMP = D.Drift(scale=(0.5, 10.0, 0.0, 0.0), kind="ramp")


@pytest.mark.parametrize("drift", [D.Drift(), WALK, RAMP], ids=lambda d: d.kind)
def test_schedules_are_pure_functions_of_the_key(drift):
    keys = jax.random.split(jax.random.key(3), 4)
    one = jax.jit(D.drift_schedule, static_argnums=3)
    batch = jax.vmap(D.drift_schedule, in_axes=(0, None, None, None))(keys, drift, LASER, 50)
    xi = D.laser_vector(batch)
    assert xi.shape == (4, 50, 4)
    # vmap over runs == one run at a time == eager (to float rounding); the same key, the same bits
    for i in range(4):
        np.testing.assert_allclose(D.laser_vector(one(keys[i], drift, LASER, 50)), xi[i], rtol=1e-6)
    np.testing.assert_array_equal(D.laser_vector(one(keys[1], drift, LASER, 50)),
                                  D.laser_vector(one(keys[1], drift, LASER, 50)))
    np.testing.assert_allclose(D.laser_vector(D.drift_schedule(keys[0], drift, LASER, 50)), xi[0], rtol=1e-6)
    np.testing.assert_allclose(xi[:, 0], np.broadcast_to(D.laser_vector(LASER), (4, 4)), rtol=1e-7)
    moved = np.abs(np.asarray(xi[:, -1] - xi[:, 0])).max(axis=-1)
    if drift.kind == "none":
        assert moved.max() == 0
    else:  # different keys, different schedules
        assert moved.min() > 0 and len({float(v) for v in xi[:, -1, 1]}) == 4


def test_random_walk_steps_have_the_given_scale_and_stay_in_bounds():
    keys = jax.random.split(jax.random.key(0), 400)
    batch = jax.jit(jax.vmap(D.drift_schedule, in_axes=(0, None, None, None)), static_argnums=3)
    xi = np.asarray(D.laser_vector(batch(keys, WALK, LASER, 41)))
    steps = np.diff(xi, axis=1).reshape(-1, 4)
    np.testing.assert_allclose(steps.std(0), WALK.scale, rtol=0.04)
    assert np.abs(steps.mean(0) / np.asarray(WALK.scale)).max() < 0.03
    tight = D.Drift(scale=(0.5, 0.0, 0.0, 0.0), low=(1.5, -300, -50, -1), high=(2.5, -235, 50, 1), kind="random_walk")
    b = np.asarray(batch(keys[:50], tight, LASER, 41).b_integral)
    assert b.min() == 1.5 and b.max() == 2.5  # clipped into [low, high], and it gets there


def test_ramps_are_linear_and_within_their_scale():
    keys = jax.random.split(jax.random.key(1), 200)
    xi = np.asarray(D.laser_vector(jax.vmap(D.drift_schedule, in_axes=(0, None, None, None))(keys, RAMP, LASER, 50)))
    total = xi[:, -1] - xi[:, 0]
    assert np.all(np.abs(total) <= np.asarray(RAMP.scale) * (1 + 1e-5))
    assert np.abs(total[:, 1]).max() > 9.0 and np.abs(total[:, 0]).max() > 0.45  # "up to" the scale
    np.testing.assert_allclose(np.diff(xi, 2, axis=1), 0, atol=2e-4)  # straight lines
    fixed = D.laser_vector(D.linear_ramp(LASER, [0.5, 10.0, 0.0, 0.0], 51))
    np.testing.assert_allclose(fixed[25], [2.25, -262.422, *K.COMPRESSOR_PS[1:]], rtol=1e-6)
    np.testing.assert_allclose(fixed[-1, :2], [2.5, -257.422], rtol=1e-6)


def test_bad_drift_settings_raise():
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="drift kind must be one of"):
        D.drift_schedule(key, D.Drift(kind="sine"), LASER, 10)
    with pytest.raises(ValueError, match="n_shots must be an integer >= 1, got 0"):
        D.drift_schedule(key, WALK, LASER, 0)
    with pytest.raises(ValueError, match="drift scale must hold 4 numbers"):
        D.drift_schedule(key, D.Drift(scale=(0.1, 1.0), kind="ramp"), LASER, 10)


def test_scalar_noise_is_multiplicative_with_the_given_std():
    y = jnp.broadcast_to(jnp.asarray([0.85, 1.6]), (20000, 2))
    a = D.scalar_noise(jax.random.key(5), y, 0.02)
    np.testing.assert_array_equal(a, D.scalar_noise(jax.random.key(5), y, 0.02))
    ratio = np.asarray(a / y)
    np.testing.assert_allclose(ratio.std(0), 0.02, rtol=0.03)
    np.testing.assert_allclose(ratio.mean(0), 1.0, atol=5e-4)
    assert abs(np.corrcoef(ratio.T)[0, 1]) < 0.03  # x and FWHM independently
    assert not np.array_equal(a, D.scalar_noise(jax.random.key(6), y, 0.02))


def test_frog_noise_has_the_counting_statistics_it_states():
    trace = jnp.broadcast_to(jnp.asarray([0.0, 0.01, 0.3, 1.0]), (50000, 4))
    noisy = np.asarray(D.frog_noise(jax.random.key(2), trace, peak_counts=1e4, background_counts=10.0))
    var = np.asarray(D.frog_variance(trace[0], 1e4, 10.0))
    np.testing.assert_allclose(var, (1e4 * np.asarray(trace[0]) + 10.0) / 1e8, rtol=1e-6)
    assert np.all(np.abs(noisy.mean(0) - np.asarray(trace[0])) < 4 * np.sqrt(var / 50000))
    np.testing.assert_allclose(noisy.var(0), var, rtol=0.03)


@pytest.fixture(scope="module")
def model():
    return P.build_pulse_model(default_spectrum())


# x*(xi_t): the table against find_optimum with the same (small) search
SEARCH = dict(grid=7, starts=2, steps=60)


def test_table_x_star_and_state_match_find_optimum_between_its_grid_points(model):
    grid = np.array([1.5, 2.0, 2.5])
    off = P.LaserParams(b_integral=jnp.asarray([1.7, 2.3, 2.45]),
                        compressor_gdd_ps2=jnp.asarray([-280.0, -255.0, -290.0]))
    both = D.vector_laser(jnp.concatenate([D.laser_vector(P.LaserParams(b_integral=jnp.asarray(grid))),
                                           D.laser_vector(off)]))
    opt = find_optimum(model, both, **SEARCH)  # table and references in one search
    f = jnp.float32
    table = D.OptimumTable(jnp.asarray(grid, f), opt.x_star[:3], opt.state[:3], jnp.asarray(K.COMPRESSOR_PS, f),
                           jnp.asarray(K.BOUNDS_LOW_PS, f), jnp.asarray(K.BOUNDS_HIGH_PS, f))
    exact_x, exact_s = np.asarray(opt.x_star[3:]), np.asarray(opt.state[3:])
    # x* per shot of a schedule: interpolated in B, here 0.5 rad apart: < 4e-3 (0.125 apart, the
    # measuring script's table: < 6e-4 on 12 random lasers against the default search)
    assert np.abs(np.asarray(D.table_x_star(table, off)) / exact_x - 1).max() < 4e-3
    # the state: within the crest's width of find_optimum's (1e-3 of the range), and as good
    state = D.table_state(table, off)
    np.testing.assert_allclose(state[:, :2], exact_s[:, :2], atol=1e-3)
    low, high = jnp.asarray(K.BOUNDS_LOW_PS, f), jnp.asarray(K.BOUNDS_HIGH_PS, f)
    x_at = jax.vmap(lambda l, s: P.pulse_metrics(model, l, P.denormalise(s, low, high)).x)(
        D.vector_laser(D.laser_vector(off)), state)
    assert np.min(np.asarray(x_at) / exact_x) > 0.997
    # one laser at a time == the schedule at once; outside the grid: its end values
    for i in range(3):
        one = jax.tree.map(lambda a: a[i], D.vector_laser(D.laser_vector(off)))
        assert float(D.table_x_star(table, one)) == pytest.approx(float(D.table_x_star(table, off)[i]), rel=1e-6)
    assert float(D.table_x_star(table, P.LaserParams(b_integral=9.0))) == pytest.approx(float(opt.x_star[2]))
