"""The simulated laser in-process: a plant (``temporl_jax.laser.plant``) behind the ``Laser`` protocol.

The laser is ``plant.sim_plant(model, settings)`` (or a ``Plant`` given):
shot t (0-based: the device's counter before it) fires at the laser
xi_t = ``plant.schedule(plant)[t]`` (``drift.drift_schedule`` from
``fold_in(key(seed), 1)``) with the stretcher's setpoint, and is read
through the plant's sensors (``plant.shot``: ``sensors.scalar_noise`` on
FWHM and x, ``noise_rel``; the peak intensity is the noisy x times PI_TL;
with ``frog``, ``sensors.frog_noise``, ``peak_counts`` > 0; 0: a noiseless
camera), the noise drawn from ``plant.reading_key(plant, t)`` =
``fold_in(fold_in(key(seed), 2), t)``: a run of the simulator is a pure function
of its seed and the setpoints it is given, in-process as over the wire
(``control.sim`` serves this object). Faults for tests, as an operator
would see them: ``inject(nan_shots=n)`` makes the next n shots read NaN,
``inject(delay_s=d)`` publishes every reading d seconds after its shot.
The physics computes in float32 (``physics``); setpoints and readbacks
are float64 as written.
"""

from __future__ import annotations

import dataclasses
import functools
import threading
import time

import numpy as np

from temporl_jax.laser.sensors import FROG_BACKGROUND_COUNTS
from temporl_jax.controllers.protocol import HIGH_PS, LOW_PS, DeviceError, LateReading, Reading, as_knobs, to_unit

__all__ = ["SimSettings", "SimPhysics", "SimLaser"]


MAX_SHOTS = 10**8  # the drift schedule is precomputed: 1.6 GB at most
# the field a SimSettings error names first -> the simulator's option (control's: "--sim-" + the name)
OPTIONS = {"seed": "seed", "b_integral": "b-integral", "compressor": "compressor", "drift_scale": "drift-scale",
           "a drifting laser": "drift", "drift": "drift", "noise_rel": "noise", "peak_counts": "peak-counts",
           "max_shots": "max-shots", "start_ps": "start"}


def option_error(e: ValueError, prefix: str = "--") -> str:
    """A SimSettings error prefixed with the command-line option it is about."""
    msg = str(e)
    name = next((opt for field, opt in OPTIONS.items() if msg.startswith(field)), None)
    return msg if name is None else f"{prefix}{name}: {msg}"


def _finite(values, n, what, high=None):
    """``values``: ``n`` finite numbers >= 0 (and <= ``high``), else a ValueError naming ``what``."""
    try:
        v = np.asarray(values, np.float64)
        ok = v.shape == (n,) and all(not isinstance(x, bool) for x in values)
    except (TypeError, ValueError):
        ok = False
    if not ok or not np.all(np.isfinite(v) & (v >= 0)) or (high is not None and np.any(v > high)):
        span = ">= 0" + ("" if high is None else f" and <= {high:g}")
        said = f"{n} finite numbers" if n > 1 else "a finite number"
        raise ValueError(f"{what} must be {said} {span}, got {list(values) if n > 1 else values[0]!r}")


@dataclasses.dataclass(frozen=True)
class SimSettings:
    seed: int = 0
    b_integral: float = 2.0  # rad, at shot 0
    compressor_ps: tuple = (-267.422, 2.384, -0.0954893)  # ps^2, ps^3, ps^4 at shot 0
    drift: str = "none"  # drift.DRIFT_KINDS
    drift_scale: tuple = (0.0, 0.0, 0.0, 0.0)  # B rad, GDD ps^2, TOD ps^3, FOD ps^4 (drift.Drift.scale)
    noise_rel: float = 0.0  # relative std of the FWHM and x readings
    frog: bool = False  # the diagnostics include an SHG-FROG trace
    peak_counts: float = 0.0  # FROG camera counts at the maximum (0: noiseless)
    background_counts: float = FROG_BACKGROUND_COUNTS
    start_ps: tuple | None = None  # the stretcher at power-on (default: the centre of the region)
    max_shots: int = 10_000  # length of the drift schedule (later shots stay at its last laser)

    def __post_init__(self):
        """The environments' rules (``envs.make_params``) for the laser, and finite, non-negative noise."""
        from temporl_jax.laser.drift import DRIFT_KINDS, XI_HIGH, XI_LOW
        from temporl_jax.envs import LaserEnvParams, make_params

        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or not -2**63 <= self.seed < 2**63:
            raise ValueError(f"seed must be a 64-bit integer, got {self.seed!r}")
        if self.drift not in DRIFT_KINDS:
            raise ValueError(f"drift must be one of {DRIFT_KINDS}, got {self.drift!r}")
        if len(self.compressor_ps) != 3:
            raise ValueError(f"compressor_ps must hold 3 numbers (GDD ps^2, TOD ps^3, FOD ps^4), got {self.compressor_ps!r}")
        make_params(LaserEnvParams(), b_integral=self.b_integral,  # B >= 0 and the float32 model's bounds
                    **dict(zip(("compressor_gdd_ps2", "compressor_tod_ps3", "compressor_fod_ps4"), self.compressor_ps)))
        _finite(self.drift_scale, 4, "drift_scale (B rad, GDD ps^2, TOD ps^3, FOD ps^4)")
        xi0 = np.asarray([self.b_integral, *self.compressor_ps], np.float64)
        if self.drift != "none" and not np.all((xi0 >= np.asarray(XI_LOW)) & (xi0 <= np.asarray(XI_HIGH))):
            raise ValueError(f"a drifting laser is kept in B, GDD, TOD, FOD {list(XI_LOW)} .. {list(XI_HIGH)} "
                             f"(drift.XI_LOW / XI_HIGH): its start {xi0.tolist()} would be clipped at the first shot")
        _finite([self.noise_rel], 1, "noise_rel (the readings' relative std)", high=1.0)
        _finite([self.peak_counts, self.background_counts], 2, "peak_counts and background_counts", high=1e30)
        if isinstance(self.max_shots, bool) or not isinstance(self.max_shots, int) or not 1 <= self.max_shots <= MAX_SHOTS:
            raise ValueError(f"max_shots must be an integer in [1, {MAX_SHOTS}] (16 B of schedule per shot), "
                             f"got {self.max_shots!r}")
        if self.start_ps is not None:
            s = as_knobs(self.start_ps, "start_ps")
            if not np.all((s >= LOW_PS) & (s <= HIGH_PS)):
                raise ValueError(f"start_ps {s.tolist()} lies outside the stretcher's region "
                                 f"{LOW_PS.tolist()} .. {HIGH_PS.tolist()}")

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@functools.lru_cache(maxsize=None)
def _denormalise():
    import jax

    from temporl_jax.physics.pulse import denormalise

    return jax.jit(denormalise)


class SimPhysics:
    """The pulse model and the jitted shot (built once: seconds; share it between simulators)."""

    def __init__(self, model=None):
        from temporl_jax.physics.pulse import build_pulse_model
        from temporl_jax.physics.spectra import default_spectrum

        self.model = build_pulse_model(default_spectrum()) if model is None else model

    @staticmethod
    def program(frog: bool, faults=None):
        """The jitted shot (``plant.shot_program``)."""
        from temporl_jax.laser.plant import shot_program

        return shot_program(frog, faults)


class SimLaser:
    """``SimSettings`` behind the ``Laser`` protocol (module docstring). ``plant``: the laser to simulate
    (one run: a ``Plant`` of one key; default ``plant.sim_plant(physics.model, settings)``); then
    ``settings`` says only whether a trace is read (``frog``) and where the stretcher starts."""

    needs_trigger = True

    def __init__(self, settings: SimSettings = SimSettings(), physics: SimPhysics | None = None, plant=None):
        from temporl_jax.laser.drift import laser_vector
        from temporl_jax.laser.plant import camera_of, schedule, sim_plant

        self.settings = settings
        self.physics = SimPhysics() if physics is None else physics
        self.plant = sim_plant(self.physics.model, settings) if plant is None else plant
        if np.ndim(self.plant.key) != 0:
            raise ValueError(f"the simulated laser is one run of a plant: one key, got keys shaped {np.shape(self.plant.key)}")
        self._xi = np.asarray(laser_vector(schedule(self.plant)))
        self._noise_key = self.plant.noise_key
        self._program = self.physics.program(settings.frog, camera_of(self.plant))
        start = (LOW_PS + HIGH_PS) / 2 if settings.start_ps is None else as_knobs(settings.start_ps)
        self._setpoint = np.array(start, np.float64)
        self._count = 0
        self._published: list[tuple[float, Reading]] = []  # (time it is readable, reading)
        self._nan_shots = 0
        self._delay_s = 0.0
        self._lock = threading.Lock()
        self.closed = False
        self.true_x: list[float] = []  # the noiseless x of every shot (what a scorer compares with)

    # ------------------------------------------------------------------ faults
    def inject(self, *, nan_shots: int | None = None, delay_s: float | None = None):
        if nan_shots is not None and not 0 <= int(nan_shots) < 2**31:
            raise ValueError(f"nan_shots must be an integer >= 0, got {nan_shots!r}")
        if delay_s is not None and not (np.isfinite(delay_s) and 0 <= delay_s <= 3600):
            raise ValueError(f"delay_s must be a finite number of seconds in [0, 3600], got {delay_s!r}")
        with self._lock:
            if nan_shots is not None:
                self._nan_shots = int(nan_shots)
            if delay_s is not None:
                self._delay_s = float(delay_s)

    # ------------------------------------------------------------------ Laser
    def _check_open(self):
        if self.closed:
            raise DeviceError("the simulated laser is closed")

    def knobs(self) -> np.ndarray:
        self._check_open()
        return self._setpoint.copy()

    def set_knobs(self, knobs_ps) -> None:
        self._check_open()
        k = as_knobs(knobs_ps)
        if not np.all(np.isfinite(k)) or not np.all((k >= LOW_PS) & (k <= HIGH_PS)):
            raise DeviceError(f"the stretcher refuses {k.tolist()}: outside {LOW_PS.tolist()} .. {HIGH_PS.tolist()}")
        self._setpoint = k.copy()

    def shot_count(self) -> int:
        self._check_open()
        return self._count

    def warm_up(self):
        """Compile the shot's program (seconds) without firing: the first real shot is then on time."""
        import jax
        import jax.numpy as jnp

        from temporl_jax.laser.drift import vector_laser

        p = self.plant
        out = self._program(p.model, vector_laser(jnp.asarray(self._xi[0])), self._knobs32(), self._noise_key,
                            p.noise_rel, p.peak_counts, p.background_counts)
        jax.block_until_ready(out)

    def _knobs32(self):
        """The float32 knobs (ps) the physics sees at the setpoint: through the normalised cube, as every
        batched driver computes them (``physics.denormalise`` of the float32 cube point, compiled as there),
        so a setting a controller chose in the cube is the same laser, bit for bit, in both drivers (a
        float32 cast of the float64 setpoint differs by an ulp in half the knobs, and so does an eager
        denormalise: compiled, its multiply-add is fused)."""
        import jax.numpy as jnp

        unit = jnp.asarray(to_unit(self._setpoint), jnp.float32)
        return _denormalise()(unit, self.plant.low_ps, self.plant.high_ps)

    def measure(self) -> Reading:
        """Fire one shot now and publish its reading (after the injected delay); the reading."""
        import jax.numpy as jnp

        from temporl_jax.laser.drift import vector_laser
        from temporl_jax.laser.plant import reading_key

        with self._lock:
            t = self._count
            xi = self._xi[min(t, len(self._xi) - 1)]
            p = self.plant
            fwhm, x, peak, x_true, trace = self._program(
                p.model, vector_laser(jnp.asarray(xi)), self._knobs32(), reading_key(p, t), p.noise_rel,
                p.peak_counts, p.background_counts)
            values = [float(v) for v in (fwhm, x, peak)]
            if self._nan_shots > 0:
                self._nan_shots -= 1
                values = [float("nan")] * 3
            now = time.time()
            reading = Reading(shot=t + 1, knobs_ps=tuple(float(v) for v in self._setpoint), fwhm_ps=values[0],
                              x=values[1], peak_intensity=values[2],
                              frog=None if trace is None else np.asarray(trace, np.float32), t_device=now)
            self._count = t + 1
            self.true_x.append(float(x_true))
            self._published.append((now + self._delay_s, reading))
            del self._published[:-2]
            return reading

    def latest(self) -> Reading | None:
        self._check_open()
        now = time.time()
        ready = [r for when, r in self._published if when <= now]
        return dataclasses.replace(ready[-1], t_read=now) if ready else None

    def _await(self, after: int, timeout_s: float) -> Reading:
        deadline = time.monotonic() + timeout_s
        while True:
            r = self.latest()
            if r is not None and r.shot > after:
                return r
            if time.monotonic() >= deadline:
                raise LateReading(f"no reading of shot {after + 1} within {timeout_s:g} s")
            time.sleep(min(0.01, max(deadline - time.monotonic(), 0.0)))

    def fire(self, timeout_s: float) -> Reading:
        self._check_open()
        before = self._count
        self.measure()
        return self._await(before, timeout_s)

    def wait_shot(self, after: int, timeout_s: float) -> Reading:
        """A free-running laser in-process: the next shot happens when it is waited for."""
        self._check_open()
        if self._count <= after:
            self.measure()
        return self._await(after, timeout_s)

    def close(self) -> None:
        self.closed = True
