"""A plant: the laser as the controllers see it, one type for the studies and the simulated laser.

A ``Plant`` is the laser's physics (its ``PulseModel``: spectrum and gain), its xi over the shots (the
laser at shot 0 and a ``drift.Drift``, drawn from the plant's ``key``), the stretcher's range and its
sensors (scalar readings with relative noise, the FROG camera of ``sensors``). It is a pytree: static
configuration (the drift's kind, the number of shots its schedule spans, the sensors' settings) and
data leaves (the model, xi at shot 0, the drift's scale and bounds, the keys, the knob bounds), so a
plant passes through ``jit`` and its keys batch: a plant whose ``key`` has a leading axis (n,) is n
runs of one laser, each its own path (``schedule``).

It is what a controller runs on, separate from the twin a controller carries: the drift study builds
its plants from its settings (``study_plant``), the simulated laser of ``temporl_jax.control`` from
its ``SimSettings`` (``sim_plant``), and the batched driver (``controllers.batch``) and the laser loop
read the same xi schedule and the same sensors from it. A plant may differ from every twin: that is
what it is for.

Pure functions of explicit keys:

- ``schedule(plant)``: xi of every shot (``drift.drift_schedule`` from ``plant.key``);
- ``laser_at(path, t)``: the laser at shot t of a schedule (later shots stay at its last laser);
- ``reading_key(plant, t)``: the key of shot t's reading noise (``fold_in(plant.noise_key, t)``);
- ``read(plant, key, fwhm_ps, x, trace)``: the sensors' reading of one shot's truth (the FWHM and x
  with relative noise, the FROG trace through the camera; a camera with ``peak_counts`` 0 is
  noiseless);
- ``shot(plant, laser, knobs_ps, key, frog)``: one shot fired and read (the simulated laser's shot).

Faults of a real camera (``sensors.Camera``: saturation, bit depth, calibration errors of its counts
and of its axes) ride in ``faults``, a scalar detector's nonlinearity in ``x_nonlinearity``
(``sensors.detector_response``) and the shot-to-shot jitter of the pulse energy in ``b_jitter_rel``
(``fired_schedule``: B of shot t is B_t exp(b_jitter_rel eps_t), eps_t standard normal from the
plant's key: the laser each shot really fires at), all off by default; with every one off a reading
is the one the project has always made. A plant file (``laser.plant_file``, docs/plants.md) sets them.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from temporl_jax.physics import constants as K
from temporl_jax.laser.drift import Drift, drift_schedule
from temporl_jax.physics.pulse import LaserParams, PulseModel
from temporl_jax.laser.sensors import (FROG_BACKGROUND_COUNTS, FROG_PEAK_COUNTS, Camera, camera_reading,
                                      detector_response, frog_noise, scalar_noise)

__all__ = ["Plant", "make_plant", "study_plant", "sim_plant", "schedule", "laser_at", "reading_key", "read",
           "shot", "shot_program", "camera_of", "has_faults", "NO_FAULTS", "fired_schedule"]

NO_FAULTS = Camera()  # the camera's fault fields all off (its counts come from the plant's own fields)
_FAULTS = ("full_well", "bits", "gain_error", "background_error", "delay_error", "wavelength_error",
           "wavelength_shift_px")


@struct.dataclass
class Plant:
    """A laser as the controllers see it (module docstring)."""

    model: PulseModel  # the laser's physics: spectrum, gain, stretcher and compressor orders
    laser0: LaserParams  # xi at shot 0 (scalar leaves)
    drift: Drift  # how xi moves (its kind static)
    key: jax.Array  # typed key(s) of the xi schedule: () one run, (n,) n runs of this laser
    noise_key: jax.Array  # typed key(s) of the readings' noise (the simulated laser's shot-by-shot draw)
    low_ps: jax.Array  # (3,) the stretcher's knob bounds (GDD ps^2, TOD ps^3, FOD ps^4)
    high_ps: jax.Array  # (3,)
    shots: int = struct.field(pytree_node=False, default=10_000)  # the schedule's length
    noise_rel: float = struct.field(pytree_node=False, default=0.0)  # relative std of the FWHM and x readings
    peak_counts: float = struct.field(pytree_node=False, default=0.0)  # FROG counts at the maximum (0: noiseless)
    background_counts: float = struct.field(pytree_node=False, default=FROG_BACKGROUND_COUNTS)
    faults: Camera = struct.field(pytree_node=False, default=NO_FAULTS)  # the camera's faults (default off)
    x_nonlinearity: float = struct.field(pytree_node=False, default=0.0)  # the x detector's (0: linear)
    b_jitter_rel: float = struct.field(pytree_node=False, default=0.0)  # shot-to-shot relative std of B


def _key(seed_or_key):
    return jax.random.key(seed_or_key) if isinstance(seed_or_key, (int, np.integer)) else seed_or_key


def _check(shots, noise_rel, peak_counts, background_counts, faults, x_nonlinearity=0.0, b_jitter_rel=0.0):
    if isinstance(shots, bool) or not isinstance(shots, (int, np.integer)) or shots < 1:
        raise ValueError(f"plant shots must be an integer >= 1 (the schedule's length), got {shots!r}")
    for name, v in (("noise_rel", noise_rel), ("peak_counts", peak_counts), ("background_counts", background_counts)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
            raise ValueError(f"plant {name} must be a finite number >= 0, got {v!r}")
    if not isinstance(faults, Camera):
        raise ValueError(f"plant faults must be a sensors.Camera, got {type(faults).__name__}")
    for name, v, lo, hi in (("x_nonlinearity", x_nonlinearity, -0.5, 1.0), ("b_jitter_rel", b_jitter_rel, 0.0, 0.5)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
            raise ValueError(f"plant {name} must be a number in [{lo:g}, {hi:g}], got {v!r}")


def make_plant(model: PulseModel, laser0: LaserParams, *, key, noise_key=None, drift: Drift | None = None,
               shots: int = 10_000, noise_rel: float = 0.0, peak_counts: float = 0.0,
               background_counts: float = FROG_BACKGROUND_COUNTS, faults: Camera = NO_FAULTS,
               low_ps=K.BOUNDS_LOW_PS, high_ps=K.BOUNDS_HIGH_PS, x_nonlinearity: float = 0.0,
               b_jitter_rel: float = 0.0) -> Plant:
    """A plant (module docstring); ``key``, ``noise_key``: typed keys or integer seeds (``noise_key``
    default: the schedule's key folded with 2). ValueError naming a bad setting."""
    _check(shots, noise_rel, peak_counts, background_counts, faults, x_nonlinearity, b_jitter_rel)
    key = _key(key)
    if noise_key is None:  # one per run
        noise_key = jax.vmap(lambda k: jax.random.fold_in(k, 2))(key) if jnp.ndim(key) else jax.random.fold_in(key, 2)
    else:
        noise_key = _key(noise_key)
    return Plant(model=model, laser0=laser0, drift=Drift() if drift is None else drift, key=key, noise_key=noise_key,
                 low_ps=jnp.asarray(low_ps), high_ps=jnp.asarray(high_ps), shots=int(shots),
                 noise_rel=float(noise_rel), peak_counts=float(peak_counts),
                 background_counts=float(background_counts), faults=faults, x_nonlinearity=float(x_nonlinearity),
                 b_jitter_rel=float(b_jitter_rel))


def study_plant(model: PulseModel, cell: dict, drift: str, scale, keys, shots: int, noise: float,
                low_ps=K.BOUNDS_LOW_PS, high_ps=K.BOUNDS_HIGH_PS) -> Plant:
    """The drift study's laser: the cell's xi at shot 0 (``b_integral`` and the compressor fields, float32),
    the ``drift`` of ``scale``, one run per key of ``keys`` (n,), ``shots`` shots, readings with relative
    ``noise`` and, where noise > 0, a FROG camera of ``sensors.FROG_PEAK_COUNTS`` counts."""
    laser0 = LaserParams(**{k: jnp.asarray(v, jnp.float32) for k, v in cell.items() if k != "grid"})
    # the batched drivers draw each run's reading noise from the unit's key, as they always have
    return make_plant(model, laser0, key=keys, noise_key=jax.random.key(0), drift=Drift(kind=drift, scale=scale),
                      shots=shots, noise_rel=float(noise), peak_counts=FROG_PEAK_COUNTS if noise > 0 else 0.0,
                      low_ps=low_ps, high_ps=high_ps)


def sim_plant(model: PulseModel, settings) -> Plant:
    """The simulated laser's plant (``control.simlaser.SimSettings``): xi from ``key(seed)`` folded with 1,
    the readings' noise from it folded with 2, as the simulator has always drawn them."""
    key = jax.random.key(settings.seed)
    c = settings.compressor_ps
    laser0 = LaserParams(b_integral=settings.b_integral, compressor_gdd_ps2=c[0], compressor_tod_ps3=c[1],
                         compressor_fod_ps4=c[2])
    drift = Drift(scale=tuple(float(v) for v in settings.drift_scale), kind=settings.drift)
    return make_plant(model, laser0, key=jax.random.fold_in(key, 1), noise_key=jax.random.fold_in(key, 2),
                      drift=drift, shots=settings.max_shots, noise_rel=settings.noise_rel,
                      peak_counts=settings.peak_counts, background_counts=settings.background_counts)


def schedule(plant: Plant) -> LaserParams:
    """xi of every shot: LaserParams with leaves (shots,), or (n, shots) for a plant of n keys."""
    one = functools.partial(drift_schedule, drift=plant.drift, laser0=plant.laser0, n_shots=plant.shots)
    if jnp.ndim(plant.key) == 0:
        return one(plant.key)
    return jax.vmap(lambda k: one(k))(plant.key)


def fired_schedule(plant: Plant, path: LaserParams | None = None) -> LaserParams:
    """xi each shot really fires at: ``schedule`` (or ``path``, leaves (shots,) or (n, shots)) with B
    jittered shot to shot (module docstring; the draw from each run's key folded with 3); the schedule
    itself where ``b_jitter_rel`` is 0."""
    path = schedule(plant) if path is None else path
    if not plant.b_jitter_rel:
        return path
    b = path.b_integral

    def one(key, b_run):
        eps = jax.random.normal(jax.random.fold_in(key, 3), b_run.shape, b_run.dtype)
        return b_run * jnp.exp(jnp.asarray(plant.b_jitter_rel, b_run.dtype) * eps)

    keys = plant.key if jnp.ndim(plant.key) else plant.key[None]
    runs = jax.vmap(one)(keys[np.arange(b.reshape(-1, b.shape[-1]).shape[0]) % keys.shape[0]],
                         b.reshape(-1, b.shape[-1]))
    return path.replace(b_integral=runs.reshape(b.shape))


def laser_at(path: LaserParams, t) -> LaserParams:
    """The laser of shot ``t`` (0-based) of a schedule (leaves (shots,)); past its end, its last laser."""
    n = jax.tree.leaves(path)[0].shape[0]
    return jax.tree.map(lambda a: a[jnp.minimum(t, n - 1)], path)


def reading_key(plant: Plant, t):
    """The key of shot ``t``'s reading noise."""
    return jax.random.fold_in(plant.noise_key, t)


def has_faults(plant: Plant) -> bool:
    """Whether any of the camera's faults is on (static)."""
    return any(getattr(plant.faults, f) != getattr(NO_FAULTS, f) for f in _FAULTS)


def _read(key, fwhm_ps, x, trace, noise_rel, peak_counts, background_counts, faults=None, nonlinearity=0.0):
    """The sensors' reading with the settings as (possibly traced) values; ``faults`` a static Camera or None,
    ``nonlinearity`` the x detector's (a static number)."""
    k_scalar, k_frog = jax.random.split(key)
    x = detector_response(x, nonlinearity)
    fwhm, x_read = scalar_noise(k_scalar, jnp.stack([fwhm_ps, x]), noise_rel)
    if trace is not None:
        if faults is None:
            noisy = frog_noise(k_frog, trace, jnp.maximum(peak_counts, 1.0), background_counts)
        else:
            noisy = camera_reading(k_frog, trace, faults)
        trace = jnp.where(peak_counts > 0, noisy, trace)
    return fwhm, x_read, trace


def camera_of(plant: Plant):
    """The plant's camera with its faults (a static ``sensors.Camera``), None with every fault off."""
    if not has_faults(plant):
        return None
    return plant.faults._replace(peak_counts=max(plant.peak_counts, 1.0), background_counts=plant.background_counts)


def read(plant: Plant, key, fwhm_ps, x, trace=None):
    """The reading of one shot whose truth is (``fwhm_ps``, ``x``, FROG ``trace`` or None): (FWHM, x, trace)
    through the plant's sensors, drawn from ``key``."""
    return _read(key, fwhm_ps, x, trace, plant.noise_rel, plant.peak_counts, plant.background_counts, camera_of(plant),
                 plant.x_nonlinearity)


def shot(plant: Plant, laser: LaserParams, knobs_ps, key, frog: bool = False):
    """One shot at the stretcher's ``knobs_ps`` (3,) on ``laser``, read through the plant's sensors: the read
    FWHM (ps), x and peak intensity (the read x times PI_TL), the true x and the read trace (None without
    ``frog``)."""
    return _shot(plant.model, laser, knobs_ps, key, plant.noise_rel, plant.peak_counts, plant.background_counts,
                 frog=frog, faults=camera_of(plant), nonlinearity=plant.x_nonlinearity)


def _shot(model, laser, knobs_ps, key, noise_rel, peak_counts, background_counts, *, frog, faults=None,
          nonlinearity=0.0):
    from temporl_jax.physics import frog as F
    from temporl_jax.physics.pulse import pulse_metrics

    if frog:
        met, trace = F.pulse_frog_trace(model, laser, knobs_ps, with_l1=False)
    else:
        met, trace = pulse_metrics(model, laser, knobs_ps, with_l1=False), None
    fwhm, x, trace = _read(key, met.fwhm_ps, met.x, trace, noise_rel, peak_counts, background_counts, faults,
                           nonlinearity)
    return fwhm, x, x * model.tl_peak_intensity, met.x, trace


@functools.lru_cache(maxsize=8)
def shot_program(frog: bool, faults: Camera | None = None, nonlinearity: float = 0.0):
    """``shot`` jitted with the model, laser, knobs, key and sensor settings as arguments (one compilation per
    kind of reading, whatever the settings): (model, laser, knobs, key, noise_rel, peak_counts,
    background_counts) -> ``shot``'s outputs."""
    return jax.jit(functools.partial(_shot, frog=frog, faults=faults, nonlinearity=nonlinearity))
