"""LASER.json: everything the twin needs to stand in for one measured laser.

Format (``"format": "temporl-jax-laser"``, ``"version": 1``; docs/laser.md)::

    {"format": "temporl-jax-laser", "version": 1, "name": "L1 pump, FROG 18 Aug 2022",
     "spectrum": {"source": "default"},            # or "files": {"spectrum": "s.csv", "gain": "g.txt"}
     "xi": {"b_integral": {"value": 2.1, "std": 0.3}, "compressor_gdd_ps2": {...},
            "compressor_tod_ps3": {...}, "compressor_fod_ps4": {...}},
     "extra": {"fifth_order": true, "compressor_ps5": 0.0, "stretcher_scale": [1, 1, 1, 1],
               "stretcher_shift_thz": 0.0, "shape": [...], "shape_centres_thz": [...],
               "shape_sigma_thz": 0.075},
     "covariance": {"names": [...], "matrix": [[...]]},   # of the fitted physical values
     "calibration": {...}}                                 # provenance, free text and numbers

Spectrum files named by a laser file are plain relative paths inside the
laser file's folder (a name read from a file never leads outside it). Every
problem raises :class:`LaserFileError` naming the file and the key.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from temporl_jax.physics import constants as K
from temporl_jax.laser import twin as T
from temporl_jax.runtime.json_fields import FieldChecker

__all__ = ["LaserFileError", "Laser", "load_laser", "save_laser", "laser_document", "laser_digest", "FORMAT",
           "VERSION"]

FORMAT = "temporl-jax-laser"
VERSION = 1
XI = ("b_integral", "compressor_gdd_ps2", "compressor_tod_ps3", "compressor_fod_ps4")
_EXTRA_KEYS = ("fifth_order", "compressor_ps5", "stretcher_scale", "stretcher_shift_thz", "shape",
               "shape_centres_thz", "shape_sigma_thz")


class LaserFileError(ValueError):
    """A laser file that cannot be used, and why."""


@dataclass(frozen=True)
class Laser:
    """A loaded laser file: the twin's parameters, its spectrum and the posterior."""

    path: str
    name: str
    twin: T.TwinParams
    xi_std: dict
    covariance_names: tuple
    covariance: np.ndarray | None
    spectrum_source: dict
    document: dict

    def spectrum(self, parity: bool = True):
        """The twin's input ``Spectrum`` (its fitted shape not yet applied)."""
        from temporl_jax.physics.spectra import default_spectrum, load_spectrum

        src = self.spectrum_source
        if src["source"] == "default":
            return default_spectrum(parity=parity)
        folder = os.path.dirname(os.path.abspath(self.path))
        paths = [os.path.join(folder, src[k]) for k in ("spectrum", "gain")]
        real = os.path.realpath(folder)
        for key, path in zip(("spectrum.spectrum", "spectrum.gain"), paths):  # a planted link would open any file
            if os.path.commonpath([real, os.path.realpath(path)]) != real:
                raise _err(self.path, key, f"{src[key.split('.')[1]]!r} is a link out of the laser file's folder; "
                                           "a laser file opens only files inside its folder (copy the file in)")
        return load_spectrum(*paths, parity=parity)

    def shaped_spectrum(self, parity: bool = True):
        """The input spectrum with the fitted shape folded into its amplitude
        (what an environment needs: ``make(..., laser=...)``)."""
        import jax.numpy as jnp

        from temporl_jax.physics import pulse as P

        spec = self.spectrum(parity)
        model = P.build_pulse_model(spec, m=spec.n)
        amp = T.twin_amplitude(model, self.twin.replace(fifth_order=False))
        return spec.replace(amplitude=jnp.asarray(np.asarray(amp, np.float64)))

    def model(self, m: int = K.M_TIME, parity: bool = False):
        return T.twin_model(self.spectrum(True), m=m, parity=parity)

    @property
    def env_overrides(self) -> dict:
        """make_params overrides for the laser's xi (B and the compressor)."""
        return {k: float(getattr(self.twin, k)) for k in XI}


_FIELDS = FieldChecker(LaserFileError, "the laser file's folder")
_err, _num, _nums, _relative_name = _FIELDS.err, _FIELDS.num, _FIELDS.nums, _FIELDS.relative_name


def _spectrum_source(path, doc):
    src = doc.get("spectrum", {"source": "default"})
    if not isinstance(src, dict) or src.get("source") not in ("default", "files"):
        raise _err(path, "spectrum", f'expected {{"source": "default"}} or {{"source": "files", "spectrum": '
                                     f'NAME, "gain": NAME}}, got {src!r}')
    if src["source"] == "files":
        return {"source": "files", "spectrum": _relative_name(path, "spectrum.spectrum", src.get("spectrum")),
                "gain": _relative_name(path, "spectrum.gain", src.get("gain"))}
    return {"source": "default"}


def _extra(path, doc):
    ex = doc.get("extra", {})
    if not isinstance(ex, dict):
        raise _err(path, "extra", f"expected an object, got {ex!r}")
    unknown = sorted(set(ex) - set(_EXTRA_KEYS))
    if unknown:
        raise _err(path, "extra", f"unknown keys {unknown}; expected some of {list(_EXTRA_KEYS)}")
    fifth = ex.get("fifth_order", False)
    if not isinstance(fifth, bool):
        raise _err(path, "extra.fifth_order", f"expected true or false, got {fifth!r}")
    n = len(T.SHAPE_CENTRES_THZ)
    shape = _nums(path, "extra.shape", ex.get("shape", [0.0] * n), n)
    if any(abs(v) > 20 for v in shape):
        raise _err(path, "extra.shape", f"log-amplitude weights must lie in [-20, 20], got {shape}")
    for key, want in (("shape_centres_thz", list(T.SHAPE_CENTRES_THZ)), ("shape_sigma_thz", T.SHAPE_SIGMA_THZ)):
        if key in ex and not np.allclose(np.asarray(ex[key], float), want, rtol=0, atol=1e-9):
            raise _err(path, f"extra.{key}", f"this version's bumps are {want}; got {ex[key]!r}")
    return dict(fifth_order=fifth,
                compressor_ps5=_num(path, "extra.compressor_ps5", ex.get("compressor_ps5", 0.0), -1e3, 1e3),
                stretcher_scale=_nums(path, "extra.stretcher_scale", ex.get("stretcher_scale", [1.0] * 4), 4),
                stretcher_shift_thz=_num(path, "extra.stretcher_shift_thz", ex.get("stretcher_shift_thz", 0.0),
                                         -1.0, 1.0),
                shape=shape)


def _xi(path, doc):
    xi = doc.get("xi")
    if not isinstance(xi, dict):
        raise _err(path, "xi", f"expected an object with {list(XI)}, got {xi!r}")
    vals, std = {}, {}
    for k in XI:
        item = xi.get(k)
        if not isinstance(item, dict) or "value" not in item:
            raise _err(path, f"xi.{k}", f'expected {{"value": number, "std": number}}, got {item!r}')
        lim = (0.0, K.B_INTEGRAL_MAX_RAD) if k == "b_integral" else (-K.COMPRESSOR_MAX_PS[XI.index(k) - 1],
                                                                      K.COMPRESSOR_MAX_PS[XI.index(k) - 1])
        vals[k] = _num(path, f"xi.{k}.value", item["value"], *lim)
        std[k] = _num(path, f"xi.{k}.std", item.get("std", 0.0), 0.0)
    return vals, std


def _covariance(path, doc):
    cov = doc.get("covariance")
    if cov is None:
        return (), None
    names, mat = (cov.get("names"), cov.get("matrix")) if isinstance(cov, dict) else (None, None)
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise _err(path, "covariance.names", f"expected a list of parameter names, got {names!r}")
    known = list(XI) + ["compressor_ps5", "stretcher_shift_thz", "frog_blur_ps"] + [f"scale{k}" for k in range(2, 6)] \
        + [f"shape{i}" for i in range(len(T.SHAPE_CENTRES_THZ))]
    bad = [n for n in names if n not in known] or [n for i, n in enumerate(names) if n in names[:i]]
    if bad:  # an unknown one was looked up at prediction (AttributeError); a repeated one drew twice
        raise _err(path, "covariance.names", f"unknown or repeated {bad}; expected distinct names of {known}")
    try:
        m = np.asarray(mat, np.float64)
    except (TypeError, ValueError):
        m = None
    if m is None or m.shape != (len(names), len(names)) or not np.all(np.isfinite(m)):
        raise _err(path, "covariance.matrix", f"expected a finite {len(names)} x {len(names)} matrix")
    if not np.allclose(m, m.T, rtol=1e-6, atol=1e-12) or np.min(np.linalg.eigvalsh(0.5 * (m + m.T))) < -1e-9 * max(
            1.0, float(np.max(np.abs(m)))):
        raise _err(path, "covariance.matrix", "must be symmetric positive semi-definite")
    return tuple(names), m


def load_laser(path) -> Laser:
    """Read and validate a laser file."""
    path = os.fspath(path)
    doc = _FIELDS.read_json(path, "the laser file")
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise _err(path, "format", f"expected {FORMAT!r} (a laser file of temporl-jax), got "
                                   f"{doc.get('format') if isinstance(doc, dict) else doc!r}")
    if doc.get("version") != VERSION:
        raise _err(path, "version", f"this temporl-jax reads version {VERSION}, got {doc.get('version')!r}")
    vals, std = _xi(path, doc)
    ex = _extra(path, doc)
    twin = T.TwinParams(**vals, compressor_ps5=ex["compressor_ps5"], stretcher_scale=tuple(ex["stretcher_scale"]),
                        stretcher_shift_thz=ex["stretcher_shift_thz"], shape=tuple(ex["shape"]),
                        fifth_order=ex["fifth_order"])
    names, cov = _covariance(path, doc)
    return Laser(path=path, name=str(doc.get("name", "")), twin=twin, xi_std=std, covariance_names=names,
                 covariance=cov, spectrum_source=_spectrum_source(path, doc), document=doc)


def laser_document(twin: T.TwinParams, *, name="", xi_std=None, covariance_names=(), covariance=None,
                   calibration=None, spectrum=None) -> dict:
    """The laser file's JSON object for a twin."""
    xi_std = xi_std or {}
    doc = {"format": FORMAT, "version": VERSION, "name": name, "spectrum": spectrum or {"source": "default"},
           "xi": {k: {"value": float(getattr(twin, k)), "std": float(xi_std.get(k, 0.0))} for k in XI},
           "extra": {"fifth_order": bool(twin.fifth_order), "compressor_ps5": float(twin.compressor_ps5),
                     "stretcher_scale": [float(v) for v in np.asarray(twin.stretcher_scale)],
                     "stretcher_shift_thz": float(twin.stretcher_shift_thz),
                     "shape": [float(v) for v in np.asarray(twin.shape)],
                     "shape_centres_thz": list(T.SHAPE_CENTRES_THZ), "shape_sigma_thz": T.SHAPE_SIGMA_THZ}}
    if covariance is not None:
        doc["covariance"] = {"names": list(covariance_names), "matrix": np.asarray(covariance).tolist()}
    if calibration is not None:
        doc["calibration"] = calibration
    return doc


def save_laser(path, doc: dict) -> None:
    """Write a laser file atomically (a temporary file, then a rename)."""
    path = os.fspath(path)
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=1)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:  # a full disk, a folder named as the file: no partial file left beside it
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def laser_digest(laser) -> str:
    """The SHA-256 of a laser file's bytes and of the spectrum files it names
    (hex): what tells one laser from another where a result is kept for a laser
    (the drift study's units, the Gymnasium programs). ``laser``: a ``Laser``
    or a path (loaded and checked first: a bad file is a ``LaserFileError``)."""
    import hashlib

    if not isinstance(laser, Laser):
        laser = load_laser(laser)
    h = hashlib.sha256()
    names = [laser.path]
    if laser.spectrum_source["source"] == "files":
        folder = os.path.dirname(os.path.abspath(laser.path))
        names += [os.path.join(folder, laser.spectrum_source[k]) for k in ("spectrum", "gain")]
    for name in names:
        try:
            with open(name, "rb") as fh:
                data = fh.read()
        except OSError as e:
            raise LaserFileError(f"{laser.path}: cannot read {name} ({e.strerror})") from None
        h.update(len(data).to_bytes(8, "little") + data)  # lengths: no two splits of the bytes collide
    return h.hexdigest()


def make_arguments(laser, *, spectrum, spectrum_path, gain_path, parity, params: dict):
    """``temporl_jax.make(..., laser=FILE)``: (spectrum, params) with the
    laser file's shaped spectrum and xi (B and the compressor). The
    environments' stretcher knobs are the physical GDD/TOD/FOD about the
    spectrum's centre, so the device's calibration (its beta scales, the
    centre it expands its beta about, beta5) does not enter; a term of the
    laser itself that the environments' physics lacks (a fifth-order
    compressor residual) is refused rather than dropped."""
    if spectrum is not None or spectrum_path or gain_path:
        raise ValueError("give laser= or spectrum / spectrum_path + gain_path, not both")
    if not isinstance(laser, Laser):
        if not isinstance(laser, (str, os.PathLike)):
            raise ValueError(f"laser must be a laser file path (LASER.json), got {laser!r}")
        laser = load_laser(laser)
    clash = sorted(set(params) & set(XI))
    if clash:
        raise ValueError(f"laser={laser.path!r} sets {clash}; give them in the laser file, not as overrides")
    if float(laser.twin.compressor_ps5) != 0:
        raise ValueError(f"laser={laser.path!r}: compressor_ps5 is {float(laser.twin.compressor_ps5):g}, not zero; "
                         "the environments' physics has no fifth-order compressor term (use the twin: "
                         "temporl_jax.laser.twin)")
    return laser.shaped_spectrum(parity=bool(parity)), {**params, **laser.env_overrides}
