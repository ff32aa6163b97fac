"""temporl_jax.laser.plant: one laser for the studies, the batched driver and the simulated laser (in-process, EPICS)."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax.laser import plant as P
from temporl_jax.laser.drift import Drift, drift_schedule, laser_vector
from temporl_jax.physics.pulse import LaserParams
from temporl_jax.laser.sensors import Camera, frog_noise, scalar_noise

RAMP = dict(drift="ramp", drift_scale=(0.5, 10.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def physics():
    from temporl_jax.control.simlaser import SimPhysics

    return SimPhysics()


def test_a_plant_of_n_keys_is_n_runs_and_passes_through_jit(physics):
    keys = jax.random.split(jax.random.key(4), 3)
    plant = P.make_plant(physics.model, LaserParams(b_integral=2.5), key=keys, drift=Drift(kind="random_walk",
                         scale=(0.05, 1.0, 0.0, 0.0)), shots=7, noise_rel=0.02)
    paths = laser_vector(P.schedule(plant))
    assert paths.shape == (3, 7, 4)
    for i in range(3):  # run i is the schedule of key i, as the drift study has always drawn it
        one = drift_schedule(keys[i], plant.drift, plant.laser0, 7)
        np.testing.assert_array_equal(paths[i], laser_vector(one))
    assert not np.array_equal(paths[0], paths[1])
    np.testing.assert_array_equal(laser_vector(jax.jit(P.schedule)(plant)), paths)
    leaves, treedef = jax.tree.flatten(plant)
    back = jax.tree.unflatten(treedef, leaves)
    assert (back.shots, back.noise_rel, back.drift.kind) == (7, 0.02, "random_walk")
    one = P.schedule(plant.replace(key=keys[0]))
    np.testing.assert_array_equal(laser_vector(P.laser_at(one, 99)), paths[0, -1])  # past the end: the last laser
    for bad, match in ((dict(noise_rel=-0.1), "plant noise_rel must be a finite number >= 0, got -0.1"),
                       (dict(shots=0), "plant shots must be an integer >= 1"),
                       (dict(peak_counts=float("nan")), "plant peak_counts must be a finite number >= 0, got nan"),
                       (dict(faults="saturating"), "plant faults must be a sensors.Camera, got str")):
        with pytest.raises(ValueError, match=match):
            P.make_plant(physics.model, LaserParams(), key=0, **bad)


def test_the_simulated_laser_reads_its_plant_as_it_always_has(physics):
    """SimLaser's shots are the documented draw (xi from fold_in(key(seed), 1), the noise of shot t from
    fold_in(fold_in(key(seed), 2), t), split into the scalar and the camera's), recomputed here from drift and
    sensors alone; and a SimLaser given the plant reads exactly what the one built from its settings reads."""
    from temporl_jax.physics import frog as F
    from temporl_jax.control.simlaser import SimLaser, SimSettings

    settings = SimSettings(seed=5, noise_rel=0.02, frog=True, peak_counts=1e4, max_shots=4, **RAMP)
    sim, twin = SimLaser(settings, physics), SimLaser(settings, physics, plant=P.sim_plant(physics.model, settings))
    key = jax.random.key(5)
    xi = drift_schedule(jax.random.fold_in(key, 1), Drift(kind="ramp", scale=RAMP["drift_scale"]),
                        LaserParams(b_integral=2.0, compressor_gdd_ps2=-267.422, compressor_tod_ps3=2.384,
                                    compressor_fod_ps4=-0.0954893), 4)
    for t in range(5):
        knobs = sim.knobs() + np.array([0.4 * t, 0.02 * t, -0.0005 * t])
        sim.set_knobs(knobs)
        twin.set_knobs(knobs)
        r, q = sim.measure(), twin.measure()
        assert (r.fwhm_ps, r.x, r.peak_intensity) == (q.fwhm_ps, q.x, q.peak_intensity)
        np.testing.assert_array_equal(r.frog, q.frog)
        laser = jax.tree.map(lambda a: a[min(t, 3)], xi)
        met, trace = F.pulse_frog_trace(physics.model, laser, jnp.asarray(knobs, jnp.float32), with_l1=False)
        k_scalar, k_frog = jax.random.split(jax.random.fold_in(jax.random.fold_in(key, 2), t))
        fwhm, x = scalar_noise(k_scalar, jnp.stack([met.fwhm_ps, met.x]), 0.02)
        np.testing.assert_allclose([r.fwhm_ps, r.x, sim.true_x[-1]], [fwhm, x, met.x], rtol=2e-5)
        np.testing.assert_allclose(r.frog, frog_noise(k_frog, trace, 1e4), atol=2e-5)


def test_the_cameras_faults_are_off_by_default_and_read_when_set(physics):
    base = P.make_plant(physics.model, LaserParams(), key=1, noise_rel=0.01, peak_counts=100.0)
    trace = jnp.linspace(0.0, 1.0, 64).reshape(8, 8)
    k = jax.random.key(9)
    assert not P.has_faults(base) and P.camera_of(base) is None
    _, _, clean = P.read(base, k, 1.0, 0.5, trace)
    np.testing.assert_array_equal(clean, frog_noise(jax.random.split(k)[1], trace, 100.0))
    sat = base.replace(faults=Camera(full_well=60.0))
    _, _, clipped = P.read(sat, k, 1.0, 0.5, trace)
    assert P.has_faults(sat) and float(jnp.max(clipped)) <= (60.0 - 10.0) / 100.0 + 1e-6  # full well less background
    assert float(jnp.max(clean)) > 0.9
    still = base.replace(peak_counts=0.0, faults=Camera(full_well=60.0))  # 0 counts: a noiseless camera, faults aside
    np.testing.assert_array_equal(P.read(still, k, 1.0, 0.5, trace)[2], trace)


def _batched(plant, name, starts, key, loaded=None, rows=None, setup=None, draws="unit"):
    from temporl_jax.controllers.batch import run_batch

    return run_batch(name, setup or {}, plant, starts, key, loaded=loaded, rows=rows, draws=draws)


def _loop(controller, laser, path, shots):
    from temporl_jax.control import GuardSettings, run_control
    from temporl_jax.controllers.protocol import to_unit

    # the batched driver has no collapse stop: Nelder-Mead's far vertices would end the loop's run early
    out = run_control(controller, laser, str(path), shots, settings=GuardSettings(collapse_shots=0))
    sets = [json.loads(line)["reading"]["knobs_ps"] for line in path.read_text().splitlines() if '"result"' in line]
    return np.asarray([to_unit(s) for s in sets]), np.asarray(out.xs)


NOISY_RAMP = dict(noise_rel=0.02, **RAMP)


def _same_shots(name, make, plant_settings, physics, tmp_path, shots, setup=None):
    """``make(seed)``'s controller through run_control on the in-process simulator of ``plant_settings`` and
    ``name`` through run_batch(draws="plant") on its plant, the loop's controller seeded as the batch's run 0:
    the same knobs (float32, as the batch holds them) and the same true x, shot for shot, bit for bit."""
    from temporl_jax.control.simlaser import SimLaser

    plant = P.sim_plant(physics.model, plant_settings)
    key = jax.random.key(5)
    sim = SimLaser(plant_settings, physics, plant=plant)
    knobs, xs = _loop(make(jax.random.fold_in(key, 0)), sim, tmp_path / f"{name}.jsonl", shots)
    res = _batched(plant, name, jnp.full((1, 3), 0.5, jnp.float32), key, setup=setup, draws="plant")
    np.testing.assert_array_equal(knobs.astype(np.float32), res["points"][0, 0])
    np.testing.assert_array_equal(np.asarray(sim.true_x, np.float32), res["x"][0, 0])
    assert len({tuple(np.round(k, 5)) for k in knobs}) > 3  # it moved
    return plant, xs, res


def test_a_baseline_on_the_laser_loop_and_the_batched_driver_give_the_same_shots(physics, tmp_path):
    """Nelder-Mead on a ramping plant read with 2 % noise: run_control on the in-process simulator and
    run_batch on the same plant with the loop's draws go through the same knobs and the same x per shot,
    bit for bit; the studies' own draw ("unit") and a still plant give other shots."""
    from temporl_jax.controllers.shot import MethodController
    from temporl_jax.control.simlaser import SimSettings

    shots = 8
    plant, _, res = _same_shots("baseline:nelder_mead", lambda seed: MethodController("nelder_mead", shots, seed=seed),
                                SimSettings(seed=11, max_shots=shots, **NOISY_RAMP), physics, tmp_path, shots)
    start = jnp.full((1, 3), 0.5, jnp.float32)
    unit = _batched(plant, "baseline:nelder_mead", start, jax.random.key(5))
    assert not np.array_equal(unit["points"], res["points"])  # another draw of the readings' noise
    still = _batched(P.sim_plant(physics.model, SimSettings(seed=11, max_shots=shots, noise_rel=0.02)),
                     "baseline:nelder_mead", start, jax.random.key(5), draws="plant")
    assert not np.allclose(still["x"], res["x"])  # the ramp is the plant's, in both drivers
    with pytest.raises(ValueError, match="draws must be one of \\('unit', 'plant'\\), got 'shot'"):
        _batched(plant, "baseline:nelder_mead", start, jax.random.key(5), draws="shot")


def _tiny_act(state, obs):  # a policy of one linear layer: module level, so its program is cached
    return jnp.tanh(state["w"] @ obs + state["b"])


class _TinyPolicy:
    """What load_policy returns, for a policy of one linear layer on the env's own observation."""

    def __init__(self, env, env_params, state):
        self.env, self.env_params, self.state = env, env_params, state

    def __call__(self, obs):
        return _tiny_act(self.state, obs)


def test_a_policy_on_the_laser_loop_and_the_batched_driver_give_the_same_shots(tmp_path):
    """A tiny policy observing its readings (measured, history 2, measuring at reset) through run_control
    on the simulator and through run_batch's drift_rollout on the same still plant: the same knobs and x per
    shot, bit for bit (the rollout's points begin at the start, which the loop's shot 1 reads). Noiseless:
    the rollout draws its own reading noise (draws='plant' refuses a noisy plant for a policy)."""
    import types

    from temporl_jax.control.simlaser import SimLaser, SimPhysics, SimSettings
    from temporl_jax.controllers.shot import PolicyController
    from temporl_jax.envs.registry import make

    env, params = make("TempoRL-MDP2", observation="measured", history=2, measure_at_reset=True)
    n = env.observation_space(params).shape[0]
    state = {"w": jnp.asarray(np.random.default_rng(0).normal(0, 0.5, (3, n)), jnp.float32),
             "b": jnp.asarray([0.3, -0.2, 0.1], jnp.float32)}
    shots, settings, physics = 5, SimSettings(seed=2, max_shots=5), SimPhysics(params.model)
    plant = P.sim_plant(physics.model, settings)
    sim = SimLaser(settings, physics, plant=plant)
    knobs, _ = _loop(PolicyController(_TinyPolicy(env, params, state)), sim, tmp_path / "tiny.jsonl", shots)
    loaded = types.SimpleNamespace(env=env, env_params=params, trainer=types.SimpleNamespace(act=_tiny_act),
                                   states=jax.tree.map(lambda a: a[None], state))
    res = _batched(plant, "rl:tiny", jnp.full((1, 3), 0.5, jnp.float32), jax.random.key(0), loaded, [0],
                   draws="plant")
    np.testing.assert_array_equal(knobs.astype(np.float32), res["points"][0, 0, :-1])
    np.testing.assert_array_equal(np.asarray(sim.true_x[1:], np.float32), res["x"][0, 0, :-1])
    assert len({tuple(np.round(k, 5)) for k in knobs}) == shots  # it moved every shot
    with pytest.raises(ValueError, match="rl:tiny: a policy's rollout draws its own reading noise"):
        _batched(plant.replace(noise_rel=0.02), "rl:tiny", jnp.full((1, 3), 0.5, jnp.float32), jax.random.key(0),
                 loaded, [0], draws="plant")


@pytest.mark.slow  # the model-based controller's programs compile twice (loop and batch): ~2 min on busy cores
def test_the_model_based_controller_on_the_laser_loop_gives_the_batched_drivers_shots(physics, tmp_path):
    """model:scalar on a ramping plant read with 2 % noise: the laser loop's adapter (its first / ask / tell
    vmapped over one run) and run_batch's scan give the same knobs and x per shot, bit for bit (unbatched,
    they parted at shot 7 by 8e-3 in the knobs)."""
    from temporl_jax.baselines import model_based as MB
    from temporl_jax.control.cli import _model_table
    from temporl_jax.control.simlaser import SimSettings
    from temporl_jax.controllers.shot_model import ModelBasedController

    table = _model_table(physics.model, os.path.join(os.path.dirname(__file__), "..", "results", "optimum",
                                                     "summary.json"), str(tmp_path / "log"))
    shots = 8
    make = lambda seed: ModelBasedController(physics.model, table, shots, seed=seed,
                                             settings=MB.Settings(rel_noise=0.02))
    _same_shots("model:scalar", make, SimSettings(seed=3, max_shots=shots, **NOISY_RAMP), physics, tmp_path, shots,
                setup={"model": physics.model, "table": table})


@pytest.mark.slow  # the FROG policy export, the FROG and model-based programs, three EPICS servers: ~5 min busy
def test_the_loop_over_epics_the_in_process_sim_and_the_batched_driver_give_the_same_shots(physics, tmp_path,
                                                                                           monkeypatch):
    """Nelder-Mead and model:scalar on a ramping plant read with 2 % noise, the committed FROG SAC export on a
    still FROG plant, three ways each: run_control over the EPICS simulator (control.sim on 127.0.0.1, the
    plant from its command line), over the in-process SimLaser, and run_batch with the loop's draws
    (draws='plant', the loop's controller seeded as the batch's run 0): the same knobs and x per shot, bit
    for bit. The policy's rollout begins at the start, which the loop's shot 1 reads (measure at reset)."""
    from test_control_server import Server

    from temporl_jax import controllers as C
    from temporl_jax.agents import export
    from temporl_jax.baselines import model_based as MB
    from temporl_jax.control.cli import _model_table
    from temporl_jax.control.epics import EpicsLaser
    from temporl_jax.control.simlaser import SimLaser, SimSettings
    from temporl_jax.controllers.shot import MethodController
    from temporl_jax.controllers.shot_model import ModelBasedController

    path = os.path.join(os.path.dirname(__file__), "..", "results", "drift", "policies", "sac_mdp2_c1-1_adaptive-frog")
    table = _model_table(physics.model, os.path.join(os.path.dirname(__file__), "..", "results", "optimum",
                                                     "summary.json"), str(tmp_path / "log"))
    shots, seed, start, key = 6, 13, jnp.full((1, 3), 0.5, jnp.float32), jax.random.key(1)
    noisy = SimSettings(seed=seed, max_shots=shots, **NOISY_RAMP)
    flags = ["--drift", "ramp", "--drift-scale", "0.5", "10", "0", "0", "--noise", "0.02"]
    run0 = jax.random.fold_in(key, 0)
    cases = {"nm": (noisy, lambda: MethodController("nelder_mead", shots, seed=run0), flags,
                    lambda plant: _batched(plant, "baseline:nelder_mead", start, key, draws="plant")),
             "mb": (noisy, lambda: ModelBasedController(physics.model, table, shots, seed=run0,
                                                        settings=MB.Settings(rel_noise=0.02)), flags,
                    lambda plant: _batched(plant, "model:scalar", start, key, draws="plant",
                                           setup={"model": physics.model, "table": table})),
             "rl": (SimSettings(seed=seed, max_shots=shots, frog=True), lambda: C.shot_controller(f"rl:{path}:0",
                    shots, 0), ["--frog"], lambda plant: _batched(plant, "rl:sac", start, key,
                                                                  export.load_export_run(path), [0], draws="plant"))}
    for name, (settings, make, flags, batched) in cases.items():
        plant = P.sim_plant(physics.model, settings)
        sim = SimLaser(settings, physics, plant=plant)
        here = _loop(make(), sim, tmp_path / f"{name}-sim.jsonl", shots)
        prefix = f"PLANT{name.upper()}:"
        server = Server(tmp_path, prefix, "--seed", str(seed), "--max-shots", str(shots), *flags)
        try:
            server.wait_ready()
            for k, v in server.env.items():
                monkeypatch.setenv(k, v)
            laser = EpicsLaser(prefix, frog=settings.frog, timeout_s=10.0)
            try:
                wire = _loop(make(), laser, tmp_path / f"{name}-epics.jsonl", shots)
            finally:
                laser.close()
        finally:
            server.stop()
        np.testing.assert_array_equal(here[0], wire[0])
        np.testing.assert_array_equal(here[1], wire[1])
        res = batched(plant)
        pts, x, true_x = res["points"][0, 0], res["x"][0, 0], np.asarray(sim.true_x, np.float32)
        if name == "rl":
            pts, x, true_x = pts[:-1], x[:-1], true_x[1:]
        np.testing.assert_array_equal(here[0].astype(np.float32), pts, err_msg=name)
        np.testing.assert_array_equal(true_x, x, err_msg=name)
