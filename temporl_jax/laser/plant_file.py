"""Plant files: a laser the controllers are tested on, which need not be any controller's twin.

A plant file (``"format": "temporl-jax-plant"``, ``"version": 1``; every field in docs/plants.md) says
what the laser is and how it differs from the twin the controllers carry:

- ``laser``: the spectrum and gain: the twin's own (``{"source": "twin"}``), a laser file of
  ``python -m temporl_jax calibrate`` (``{"source": "laser_file", "file": NAME}``: its spectrum, fitted
  shape, xi, its stretcher's scales and fifth order) or spectrum files (``{"source": "files",
  "spectrum": NAME, "gain": NAME}``); names inside the plant file's folder;
- ``xi``: B and the compressor (the laser file's or the nominal ones where absent), ``drift``: still or a
  ``laser.drift`` schedule;
- ``stretcher``: its calibration (knob k applied as ``gain_k`` times what the device reports plus
  ``offset_k``, in ps^2 / ps^3 / ps^4), the orders a stretcher has beyond the knobs (``beta5_ps5``,
  ``beta6_ps6``) and a residual spectral phase of the fixed optics (a ripple
  ``amplitude_rad sin(2 pi f / period_thz + phase_rad)``), both before the amplifier;
- ``spectrum``: a change of the amplified spectrum's shape (the twin's log-amplitude bumps,
  ``laser.twin.SHAPE_CENTRES_THZ``), added to the laser file's;
- ``b_jitter_rel``: the shot-to-shot jitter of B (pulse energy), ``plant.fired_schedule``;
- ``sensors``: the scalar readings' relative noise and detector nonlinearity, the FROG camera's counts,
  background, full well, bit depth and calibration errors (``sensors.Camera``).

Every term defaults to the twin's value: a plant file of the twin builds the study's own plant, bit
for bit. ``load_plant`` refuses a bad file with a ``PlantFileError`` naming the file and the field.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field

import numpy as np

from temporl_jax.laser.sensors import FROG_BACKGROUND_COUNTS, FROG_PEAK_COUNTS, Camera
from temporl_jax.physics import constants as K
from temporl_jax.runtime.json_fields import FieldChecker

__all__ = ["FORMAT", "VERSION", "PlantFileError", "PlantSpec", "load_plant", "plant_document"]

FORMAT = "temporl-jax-plant"
VERSION = 1
XI = ("b_integral", "compressor_gdd_ps2", "compressor_tod_ps3", "compressor_fod_ps4")
DRIFTS = ("none", "random_walk", "ramp")
_TOP = ("format", "version", "name", "family", "severity", "notes", "laser", "xi", "drift", "stretcher", "spectrum",
        "b_jitter_rel", "sensors")
_STRETCHER = ("gain", "offset", "beta5_ps5", "beta6_ps6", "ripple")
_RIPPLE = ("amplitude_rad", "period_thz", "phase_rad")
_SENSORS = ("noise_rel", "x_nonlinearity", "camera")
_CAMERA = ("peak_counts", "background_counts", "full_well", "bits", "gain_error", "background_error", "delay_error",
           "wavelength_error", "wavelength_shift_px")


class PlantFileError(ValueError):
    """A plant file that cannot be used, and why (one line naming the file and the field)."""


_FIELDS = FieldChecker(PlantFileError, "the plant file's folder")
_err, _num, _obj = _FIELDS.err, _FIELDS.num, _FIELDS.obj


def _nums(path, key, v, n, lo=-math.inf, hi=math.inf):
    return tuple(_FIELDS.nums(path, key, v, n, lo, hi))


def _name(path, key, v):
    """``v`` as a path inside the plant file's folder (a planted link out of it refused)."""
    _FIELDS.relative_name(path, key, v)
    folder = os.path.realpath(os.path.dirname(os.path.abspath(path)))
    full = os.path.join(os.path.dirname(os.path.abspath(path)), v)
    if os.path.commonpath([folder, os.path.realpath(full)]) != folder:  # a planted link would open any file
        raise _err(path, key, f"{v!r} is a link out of the plant file's folder; copy the file in")
    return full


@dataclass(frozen=True)
class PlantSpec:
    """A loaded plant file (module docstring); numbers as floats, the camera a ``sensors.Camera``."""

    path: str
    name: str
    family: str
    severity: float
    laser_source: dict  # {"source": "twin"} | {"source": "laser_file", "file": PATH} | {"source": "files", ...}
    xi: dict  # the four XI fields, floats
    drift_kind: str = "none"
    drift_scale: tuple = (0.0, 0.0, 0.0, 0.0)
    knob_gain: tuple = (1.0, 1.0, 1.0)
    knob_offset_ps: tuple = (0.0, 0.0, 0.0)
    beta5_ps5: float = 0.0
    beta6_ps6: float = 0.0
    ripple: tuple = (0.0, 0.1, 0.0)  # amplitude rad, period THz, phase rad
    shape: tuple = (0.0,) * 7  # log-amplitude weights on the twin's bumps
    b_jitter_rel: float = 0.0
    noise_rel: float = 0.02
    x_nonlinearity: float = 0.0
    camera: Camera = Camera()
    document: dict = field(default_factory=dict, compare=False)

    @property
    def digest(self) -> str:
        """What tells this plant from another (16 hex digits of the canonical document and any laser file)."""
        h = hashlib.sha256(json.dumps(self.document, sort_keys=True).encode())
        if self.laser_source["source"] != "twin":
            for k in ("file", "spectrum", "gain"):
                if k in self.laser_source:
                    with open(self.laser_source[k], "rb") as fh:
                        h.update(fh.read())
        return h.hexdigest()[:16]

    @property
    def physics_digest(self) -> str:
        """The digest of what the laser's x* depends on (its laser, xi, stretcher and spectrum, not its
        sensors, jitter or labels)."""
        doc = {k: v for k, v in self.document.items() if k in ("laser", "xi", "stretcher", "spectrum", "format",
                                                                "version")}
        return PlantSpec(**{**self.__dict__, "document": doc}).digest

    def applied_bounds(self, low_ps=K.BOUNDS_LOW_PS, high_ps=K.BOUNDS_HIGH_PS):
        """Where the knobs' ends really are on this laser (ps): gain times the reported end plus offset."""
        g, o = np.asarray(self.knob_gain), np.asarray(self.knob_offset_ps)
        return g * np.asarray(low_ps, np.float64) + o, g * np.asarray(high_ps, np.float64) + o

    def has_phase(self) -> bool:
        return bool(self.beta5_ps5 or self.beta6_ps6 or self.ripple[0])

    def model(self, twin_model):
        """The plant's PulseModel: ``twin_model`` itself for the twin's spectrum unchanged; otherwise the
        spectrum (shape applied, then the transform limit of that spectrum rebuilt) with the fixed optics'
        phase folded into its amplitude (the transform limit is the zero-phase pulse: unchanged by it)."""
        import jax.numpy as jnp

        from temporl_jax.laser import twin as T
        from temporl_jax.physics import pulse as P

        model = twin_model
        if self.laser_source["source"] != "twin" or any(self.shape):
            spec = self._spectrum()
            base = P.build_pulse_model(spec, m=spec.n)
            amp = np.asarray(spec.amplitude, np.float64) * np.exp(np.asarray(self.shape) @ np.asarray(
                T._shape_basis(base), np.float64))
            model = P.build_pulse_model(spec.replace(amplitude=jnp.asarray(amp)), m=twin_model.m,
                                        parity=twin_model.parity)
        if self.has_phase():
            w = np.asarray(model.omega_ps, np.float64)
            a, period, phase = self.ripple
            phi = self.beta5_ps5 * w**5 / 120 + self.beta6_ps6 * w**6 / 720
            phi = phi + (a * np.sin(w / period + phase) if a else 0.0)  # 2 pi f / period, f = w / 2 pi (THz)
            amp = np.asarray(model.amplitude, np.float64) * np.exp(1j * phi)
            model = model.replace(amplitude=jnp.asarray(amp, P._complex()))
        return model

    def _spectrum(self):
        from temporl_jax.physics.spectra import default_spectrum, load_spectrum

        src = self.laser_source
        if src["source"] == "laser_file":
            from temporl_jax.laser.laser_file import load_laser

            return load_laser(src["file"]).shaped_spectrum(parity=True)
        if src["source"] == "files":
            return load_spectrum(src["spectrum"], src["gain"], parity=True)
        return default_spectrum()

    def plant(self, twin_model, keys, shots: int, *, low_ps=K.BOUNDS_LOW_PS, high_ps=K.BOUNDS_HIGH_PS):
        """The ``laser.plant.Plant`` of this file for ``keys`` (n,) runs of ``shots`` shots: the drift study's
        plant (``study_plant``) with this laser, its knobs' true ends and its sensors."""
        from temporl_jax.laser.plant import study_plant

        low, high = self.applied_bounds(low_ps, high_ps)
        same = self.knob_gain == (1.0, 1.0, 1.0) and self.knob_offset_ps == (0.0, 0.0, 0.0)
        p = study_plant(self.model(twin_model), self.xi, self.drift_kind, self.drift_scale, keys, shots,
                        self.noise_rel, low_ps=low_ps if same else low, high_ps=high_ps if same else high)
        cam = self.camera
        given = "peak_counts" in self.document.get("sensors", {}).get("camera", {})
        counts = float(cam.peak_counts) if given or self.noise_rel > 0 else 0.0  # study_plant's rule where unsaid
        return p.replace(peak_counts=counts, background_counts=float(cam.background_counts),
                         faults=cam._replace(peak_counts=Camera().peak_counts,
                                             background_counts=Camera().background_counts),
                         x_nonlinearity=self.x_nonlinearity, b_jitter_rel=self.b_jitter_rel)


def _laser(path, doc):
    src = _obj(path, "laser", doc.get("laser", {"source": "twin"}), ("source", "file", "spectrum", "gain"))
    kind = src.get("source")
    if kind == "twin":
        return {"source": "twin"}, {}, {}
    if kind == "files":
        return {"source": "files", "spectrum": _name(path, "laser.spectrum", src.get("spectrum")),
                "gain": _name(path, "laser.gain", src.get("gain"))}, {}, {}
    if kind != "laser_file":
        raise _err(path, "laser.source", f'expected "twin", "laser_file" or "files", got {kind!r}')
    from temporl_jax.laser.laser_file import LaserFileError, load_laser

    full = _name(path, "laser.file", src.get("file"))
    try:
        laser = load_laser(full)
    except LaserFileError as e:
        raise _err(path, "laser.file", str(e)) from None
    tw = laser.twin
    if float(tw.stretcher_shift_thz) or float(tw.compressor_ps5):  # neither is a per-knob gain or a stretcher term
        raise _err(path, "laser.file", "a laser with stretcher_shift_thz or compressor_ps5 is not a plant of "
                                       "this version (docs/plants.md)")
    scale = np.asarray(tw.stretcher_scale, np.float64)[:3]
    ref = np.asarray(K.COMPRESSOR_PS, np.float64) * -1.0
    stretch = {"gain": scale, "offset": -(scale - 1) * ref, "shape": np.asarray(tw.shape, np.float64)}
    return {"source": "laser_file", "file": full}, {k: float(getattr(tw, k)) for k in XI}, stretch


def _stretcher(path, doc, inherited):
    st = _obj(path, "stretcher", doc.get("stretcher", {}), _STRETCHER)
    gain = _nums(path, "stretcher.gain", st.get("gain", [1.0] * 3), 3, 0.5, 1.5)
    span = np.asarray(K.BOUNDS_HIGH_PS) - np.asarray(K.BOUNDS_LOW_PS)
    offset = st.get("offset", [0.0] * 3)
    offset = tuple(_num(path, f"stretcher.offset[{i}]", v, -span[i], span[i]) for i, v in
                   enumerate(_nums(path, "stretcher.offset", offset, 3)))
    if inherited:  # the laser file's scales (u -> g0 u + o0) after this file's calibration (r -> g r + o)
        g0, o0 = inherited["gain"], inherited["offset"]
        gain, offset = (tuple(float(v) for v in g0 * np.asarray(gain)),
                        tuple(float(v) for v in g0 * np.asarray(offset) + o0))
    rip = _obj(path, "stretcher.ripple", st.get("ripple", {}), _RIPPLE)
    ripple = (_num(path, "stretcher.ripple.amplitude_rad", rip.get("amplitude_rad", 0.0), 0.0, 10.0),
              _num(path, "stretcher.ripple.period_thz", rip.get("period_thz", 0.1), 0.01, 10.0),
              _num(path, "stretcher.ripple.phase_rad", rip.get("phase_rad", 0.0), -10.0, 10.0))
    return dict(knob_gain=gain, knob_offset_ps=offset,
                beta5_ps5=_num(path, "stretcher.beta5_ps5", st.get("beta5_ps5", 0.0), -100.0, 100.0),
                beta6_ps6=_num(path, "stretcher.beta6_ps6", st.get("beta6_ps6", 0.0), -100.0, 100.0), ripple=ripple)


def _xi(path, doc, inherited):
    xi = _obj(path, "xi", doc.get("xi", {}), XI)
    out = dict(zip(XI, (K.B_INTEGRAL,) + tuple(K.COMPRESSOR_PS)))
    out.update(inherited)
    for i, k in enumerate(XI):
        lim = (0.0, K.B_INTEGRAL_MAX_RAD) if i == 0 else (-K.COMPRESSOR_MAX_PS[i - 1], K.COMPRESSOR_MAX_PS[i - 1])
        if k in xi:
            out[k] = _num(path, f"xi.{k}", xi[k], *lim)
    return out


def _drift(path, doc):
    d = _obj(path, "drift", doc.get("drift", {}), ("kind", "scale"))
    kind = d.get("kind", "none")
    if kind not in DRIFTS:
        raise _err(path, "drift.kind", f"expected one of {list(DRIFTS)}, got {kind!r}")
    return kind, _nums(path, "drift.scale", d.get("scale", [0.0] * 4), 4, 0.0, 50.0)


def _camera(path, cam):
    cam = _obj(path, "sensors.camera", cam, _CAMERA)
    full = cam.get("full_well")
    bits = cam.get("bits", 0)
    if isinstance(bits, bool) or not isinstance(bits, int) or not 0 <= bits <= 16:
        raise _err(path, "sensors.camera.bits", f"expected an integer in 0..16 (0: no converter), got {bits!r}")
    c = Camera(peak_counts=_num(path, "sensors.camera.peak_counts", cam.get("peak_counts", FROG_PEAK_COUNTS), 0.0, 1e9),
               background_counts=_num(path, "sensors.camera.background_counts",
                                      cam.get("background_counts", FROG_BACKGROUND_COUNTS), 0.0, 1e9),
               full_well=math.inf if full is None else _num(path, "sensors.camera.full_well", full, 1.0, 1e12),
               bits=bits,
               gain_error=_num(path, "sensors.camera.gain_error", cam.get("gain_error", 0.0), -0.9, 10.0),
               background_error=_num(path, "sensors.camera.background_error", cam.get("background_error", 0.0),
                                     -1e9, 1e9),
               delay_error=_num(path, "sensors.camera.delay_error", cam.get("delay_error", 0.0), -0.5, 0.5),
               wavelength_error=_num(path, "sensors.camera.wavelength_error", cam.get("wavelength_error", 0.0),
                                     -0.5, 0.5),
               wavelength_shift_px=_num(path, "sensors.camera.wavelength_shift_px",
                                        cam.get("wavelength_shift_px", 0.0), -32.0, 32.0))
    if bits and full is None:
        raise _err(path, "sensors.camera.bits", f"a {bits}-bit converter needs a finite full_well (its range)")
    if full is not None and c.full_well <= c.background_counts:
        raise _err(path, "sensors.camera.full_well", f"must exceed the background ({c.background_counts:g} counts)")
    return c


def _sensors(path, doc):
    s = _obj(path, "sensors", doc.get("sensors", {}), _SENSORS)
    return dict(noise_rel=_num(path, "sensors.noise_rel", s.get("noise_rel", 0.02), 0.0, 0.2),
                x_nonlinearity=_num(path, "sensors.x_nonlinearity", s.get("x_nonlinearity", 0.0), -0.5, 1.0),
                camera=_camera(path, s.get("camera", {})))


def plant_document(path, doc: dict) -> PlantSpec:
    """A plant file's JSON object, checked (``path`` names it in errors and anchors its file names)."""
    path = os.fspath(path)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else doc
        raise _err(path, "format", f"expected {FORMAT!r} (a plant file of temporl-jax), got {got!r}")
    if doc.get("version") != VERSION:
        raise _err(path, "version", f"this temporl-jax reads version {VERSION}, got {doc.get('version')!r}")
    _obj(path, "(top level)", doc, _TOP)
    for key in ("name", "family", "notes"):
        if key in doc and not isinstance(doc[key], str):
            raise _err(path, key, f"expected a string, got {doc[key]!r}")
    source, xi0, stretch0 = _laser(path, doc)
    sp = _obj(path, "spectrum", doc.get("spectrum", {}), ("shape",))
    shape = np.asarray(_nums(path, "spectrum.shape", sp.get("shape", [0.0] * 7), 7, -5.0, 5.0))
    if stretch0:
        shape = shape + stretch0["shape"]
    kind, scale = _drift(path, doc)
    return PlantSpec(path=path, name=doc.get("name", os.path.splitext(os.path.basename(path))[0]),
                     family=doc.get("family", "custom"),
                     severity=_num(path, "severity", doc.get("severity", 0.0), 0.0, 100.0), laser_source=source,
                     xi=_xi(path, doc, xi0), drift_kind=kind, drift_scale=scale,
                     shape=tuple(float(v) for v in shape),
                     b_jitter_rel=_num(path, "b_jitter_rel", doc.get("b_jitter_rel", 0.0), 0.0, 0.5),
                     **_stretcher(path, doc, stretch0), **_sensors(path, doc), document=doc)


def load_plant(path) -> PlantSpec:
    """Read and check a plant file (module docstring); PlantFileError naming the file and the field."""
    path = os.fspath(path)
    doc = _FIELDS.read_json(path, "the plant file")
    return plant_document(path, doc)
