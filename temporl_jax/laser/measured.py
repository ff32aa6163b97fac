"""Measured FROG pulses: the retrieval exports of a FROG's software, and a dataset folder.

A Femtoeasy-style SHG-FROG retrieval is exported as two semicolon-separated
files with one header line naming the columns:

- spectral: ``Wavelength (nm); Pulsation (Prad); Spectral intensity (arb. u.);
  Spectral phase (rad); Phase fit (rad)``
- temporal: ``Time (fs); Temporal profile (arb. u.); FTL temporal profile
  (arb. u.); Temporal phase (rad)``

Phases (and the transform-limited profile) are left blank where the intensity
is negligible; they are read as NaN. Columns are found by their header names
(the order may differ), so a foreign file fails with the names it lacks.

A dataset folder holds ``configs.json`` (``{"configs": {name: {"beta":
{"beta2_ps2": ..., "beta3_ps3": ..., "beta4_ps4": ..., "beta5_ps5": ...},
...}}}``: the stretcher's dispersion for each measured setting) and, per
configuration ``name``, the file pair ``config{name}_Retrieval_Spectral-
Profile&Phase.csv`` and ``config{name}_Retrieval_Temporal-Profile&Phase.csv``
(or the names given as ``"spectral_file"`` / ``"temporal_file"`` in the
configuration, which must stay inside the folder).

Every problem raises :class:`FrogDataError` naming the file, line and column.
Measured data never go into the repository: point the loader at a folder.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

import numpy as np

__all__ = ["FrogDataError", "FrogSpectral", "FrogTemporal", "MeasuredConfig", "MeasuredDataset",
           "read_spectral_export", "read_temporal_export", "load_dataset", "BETA_KEYS"]

BETA_KEYS = ("beta2_ps2", "beta3_ps3", "beta4_ps4", "beta5_ps5")

# header name (lower case, whitespace collapsed) -> field; first listed is required
_SPECTRAL_COLUMNS = {
    "wavelength (nm)": "wavelength_nm",
    "pulsation (prad)": "omega_prad_s",
    "spectral intensity (arb. u.)": "intensity",
    "spectral phase (rad)": "phase_rad",
    "phase fit (rad)": "phase_fit_rad",
}
_SPECTRAL_REQUIRED = ("wavelength_nm", "intensity", "phase_rad")
_TEMPORAL_COLUMNS = {
    "time (fs)": "time_fs",
    "temporal profile (arb. u.)": "intensity",
    "ftl temporal profile (arb. u.)": "tl_intensity",
    "temporal phase (rad)": "phase_rad",
}
_TEMPORAL_REQUIRED = ("time_fs", "intensity")
_BLANK_OK = {"phase_rad", "phase_fit_rad", "tl_intensity"}  # blank where the intensity is ~0


class FrogDataError(ValueError):
    """A FROG export or dataset folder that cannot be used, and where."""


@dataclass(frozen=True)
class FrogSpectral:
    """Retrieved spectral intensity and phase, ascending in wavelength order of the file."""

    wavelength_nm: np.ndarray
    intensity: np.ndarray  # max 1
    phase_rad: np.ndarray  # NaN where blank
    omega_prad_s: np.ndarray | None = None
    phase_fit_rad: np.ndarray | None = None
    path: str = ""

    @property
    def frequency_thz(self) -> np.ndarray:
        return 299792458.0 / (self.wavelength_nm * 1e-9) * 1e-12


@dataclass(frozen=True)
class FrogTemporal:
    """Retrieved temporal intensity (max 1), its transform limit and phase."""

    time_fs: np.ndarray
    intensity: np.ndarray
    tl_intensity: np.ndarray | None = None  # NaN where blank
    phase_rad: np.ndarray | None = None
    path: str = ""

    @property
    def time_ps(self) -> np.ndarray:
        return self.time_fs * 1e-3


@dataclass(frozen=True)
class MeasuredConfig:
    name: str
    beta_ps: tuple  # (beta2 ps^2, beta3 ps^3, beta4 ps^4, beta5 ps^5) of the stretcher
    spectral: FrogSpectral
    temporal: FrogTemporal
    meta: dict = field(default_factory=dict)


@dataclass(frozen=True)
class MeasuredDataset:
    folder: str
    configs: tuple  # of MeasuredConfig, in configs.json order
    description: str = ""

    @property
    def names(self) -> list:
        return [c.name for c in self.configs]

    def subset(self, names) -> "MeasuredDataset":
        keep = [c for c in self.configs if c.name in set(names)]
        return MeasuredDataset(self.folder, tuple(keep), self.description)


def _norm_header(h: str) -> str:
    return " ".join(h.strip().lower().split())


def _read_export(path, columns: dict, required: tuple, what: str) -> dict:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FrogDataError(f"{what} export {path!r} does not exist")
    with open(path, encoding="utf-8-sig", errors="replace") as fh:
        lines = fh.read().splitlines()
    if not lines or not lines[0].strip():
        raise FrogDataError(f"{path}:1: empty file; expected a header line naming the columns")
    header = lines[0].split(";")
    names = [_norm_header(h) for h in header]
    index = {}
    for col, n in enumerate(names, start=1):
        if n in columns:
            if columns[n] in index:
                raise FrogDataError(f"{path}:1: column {col}: {header[col - 1].strip()!r} given twice")
            index[columns[n]] = col - 1
    missing = [k for k, v in columns.items() if v in required and v not in index]
    if missing:
        raise FrogDataError(f"{path}:1: not a FROG {what} export: header {lines[0][:120]!r} lacks the "
                            f"column(s) {missing} (semicolon-separated)")
    out = {k: [] for k in index}
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split(";")
        if len(parts) != len(header):
            raise FrogDataError(f"{path}:{lineno}: expected {len(header)} semicolon-separated columns "
                                f"(as the header), got {len(parts)}: {line[:80]!r}")
        for key, i in index.items():
            text = parts[i].strip()
            if text == "":
                if key not in _BLANK_OK:
                    raise FrogDataError(f"{path}:{lineno}: column {i + 1} ({header[i].strip()}) is blank")
                out[key].append(math.nan)
                continue
            try:
                v = float(text.replace(",", "."))
            except ValueError:
                raise FrogDataError(f"{path}:{lineno}: column {i + 1} ({header[i].strip()}) is not a number: "
                                    f"{text!r}") from None
            if not math.isfinite(v):
                raise FrogDataError(f"{path}:{lineno}: column {i + 1} ({header[i].strip()}) is not finite: {text!r}")
            out[key].append(v)
    rows = len(out[required[0]])
    if rows < 8:
        raise FrogDataError(f"{path}: {rows} data rows; a FROG {what} export needs at least 8")
    return {k: np.asarray(v, np.float64) for k, v in out.items()}, path


def _check_intensity(arr, path, what):
    if np.any(arr < 0):
        i = int(np.argmax(arr < 0))
        raise FrogDataError(f"{path}:{i + 2}: {what} must be >= 0, got {arr[i]}")
    if not np.any(arr > 0):
        raise FrogDataError(f"{path}: {what} is zero everywhere")
    return arr / arr.max()


def _check_monotonic(arr, path, what):
    d = np.diff(arr)
    if not (np.all(d > 0) or np.all(d < 0)):
        i = int(np.argmax(d <= 0) if d[0] > 0 else np.argmax(d >= 0))
        raise FrogDataError(f"{path}:{i + 3}: column 1 ({what}) must be strictly monotonic; "
                            f"{arr[i + 1]} follows {arr[i]}")


def read_spectral_export(path) -> FrogSpectral:
    """The spectral retrieval export (wavelength nm, intensity, phase rad, ...)."""
    cols, path = _read_export(path, _SPECTRAL_COLUMNS, _SPECTRAL_REQUIRED, "spectral")
    _check_monotonic(cols["wavelength_nm"], path, "wavelength nm")
    if np.any(cols["wavelength_nm"] <= 0):
        raise FrogDataError(f"{path}: wavelengths must be > 0 nm")
    return FrogSpectral(
        wavelength_nm=cols["wavelength_nm"],
        intensity=_check_intensity(cols["intensity"], path, "column 'Spectral intensity'"),
        phase_rad=cols["phase_rad"],
        omega_prad_s=cols.get("omega_prad_s"),
        phase_fit_rad=cols.get("phase_fit_rad"),
        path=path,
    )


def read_temporal_export(path) -> FrogTemporal:
    """The temporal retrieval export (time fs, intensity, TL intensity, phase rad)."""
    cols, path = _read_export(path, _TEMPORAL_COLUMNS, _TEMPORAL_REQUIRED, "temporal")
    t = cols["time_fs"]
    _check_monotonic(t, path, "time fs")
    if t[1] < t[0]:
        raise FrogDataError(f"{path}: column 1 (time fs) must increase")
    dt = np.diff(t)
    if np.max(np.abs(dt - dt.mean())) > 1e-3 * abs(dt.mean()):
        i = int(np.argmax(np.abs(dt - dt.mean())))
        raise FrogDataError(f"{path}:{i + 3}: column 1 (time fs) must be evenly spaced "
                            f"(step {dt[i]:g} fs against a mean {dt.mean():g} fs)")
    tl = cols.get("tl_intensity")
    return FrogTemporal(
        time_fs=t,
        intensity=_check_intensity(cols["intensity"], path, "column 'Temporal profile'"),
        tl_intensity=tl,
        phase_rad=cols.get("phase_rad"),
        path=path,
    )


def _inside(folder, name, what):
    if not isinstance(name, str) or not name or os.path.isabs(name) or os.sep in name or "/" in name \
            or name in (".", ".."):
        raise FrogDataError(f"{os.path.join(folder, 'configs.json')}: {what} must be a plain file name inside "
                            f"the folder, got {name!r}")
    return _no_link_out(folder, os.path.join(folder, name))


def _no_link_out(folder, path):
    """``path``, unless it is a link leading out of ``folder`` (refused unread: a planted link would open any file)."""
    real = os.path.realpath(folder)
    if os.path.islink(path) and os.path.commonpath([real, os.path.realpath(path)]) != real:
        raise FrogDataError(f"{path}: a link out of the dataset folder {folder!r}; a dataset opens only files inside "
                            "its folder (copy the file in)")
    return path


def _beta(cfg, name, cj):
    beta = cfg.get("beta")
    if not isinstance(beta, dict):
        raise FrogDataError(f"{cj}: configs.{name}.beta must be an object with {list(BETA_KEYS)} (ps^k)")
    out = []
    for k in BETA_KEYS:
        v = beta.get(k, 0.0 if k == "beta5_ps5" else None)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise FrogDataError(f"{cj}: configs.{name}.beta.{k} must be a finite number, got {v!r}")
        out.append(float(v))
    return tuple(out)


def load_dataset(folder) -> MeasuredDataset:
    """A dataset folder: ``configs.json`` and one file pair per configuration."""
    folder = os.fspath(folder)
    cj = os.path.join(folder, "configs.json")
    if os.path.isfile(cj):
        _no_link_out(folder, cj)
    else:
        raise FrogDataError(f"{folder!r}: no configs.json (a dataset folder holds configs.json and the "
                            "FROG exports of each configuration)")
    try:
        with open(cj, encoding="utf-8") as fh:
            meta = json.load(fh)
    except json.JSONDecodeError as e:
        raise FrogDataError(f"{cj}:{e.lineno}: column {e.colno}: not valid JSON ({e.msg})") from None
    configs = meta.get("configs") if isinstance(meta, dict) else None
    if not isinstance(configs, dict) or not configs:
        raise FrogDataError(f"{cj}: expected an object with a non-empty \"configs\" object")
    out = []
    for name, cfg in configs.items():
        if not isinstance(cfg, dict):
            raise FrogDataError(f"{cj}: configs.{name} must be an object, got {type(cfg).__name__}")
        spec = _inside(folder, cfg.get("spectral_file", f"config{name}_Retrieval_Spectral-Profile&Phase.csv"),
                       f"configs.{name}.spectral_file")
        temp = _inside(folder, cfg.get("temporal_file", f"config{name}_Retrieval_Temporal-Profile&Phase.csv"),
                       f"configs.{name}.temporal_file")
        out.append(MeasuredConfig(name=str(name), beta_ps=_beta(cfg, name, cj), spectral=read_spectral_export(spec),
                                  temporal=read_temporal_export(temp), meta=cfg))
    return MeasuredDataset(folder=folder, configs=tuple(out), description=str(meta.get("what", "")))
