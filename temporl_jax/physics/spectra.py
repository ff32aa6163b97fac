"""Input spectrum and gain curve: host-side loading and preprocessing, once.

A ``Spectrum`` is plain data (a pytree of arrays on the 5000-point frequency
grid), so a user can bring their own laser: load measured files with
``load_spectrum`` or use ``default_spectrum()``, the embedded parametric fit
(13 Gaussians + baseline for the spectrum, exp of a degree-6 polynomial for
the gain; no measured data ship with the project).

Preprocessing follows PHYSICS.md sections 1-2 (the reference's conventions,
including its quirks in parity mode).
"""

from __future__ import annotations

import os
from typing import Sequence

import jax.numpy as jnp
import numpy as np
from flax import struct
from scipy.interpolate import UnivariateSpline

from temporl_jax.physics import constants as K

__all__ = [
    "Spectrum",
    "SpectrumError",
    "load_spectrum",
    "default_spectrum",
    "read_spectrum_file",
    "read_gain_file",
    "check_gain_covers",
]


class SpectrumError(ValueError):
    """A spectrum or gain file (or array) that cannot be used, and why."""


@struct.dataclass
class Spectrum:
    """The laser's amplified input spectrum on an equidistant grid.

    ``amplitude`` (= field * g^50) and ``omega_ps`` are all the pulse physics
    reads; the other leaves are kept for plots and diagnostics.
    """

    frequency_thz: jnp.ndarray  # (N,) grid, THz
    omega_ps: jnp.ndarray  # (N,) 2 pi (f - f0) in rad/ps (computed in float64)
    field: jnp.ndarray  # (N,) sqrt of normalised spectral intensity
    gain_field: jnp.ndarray  # (N,) gain field g, index-aligned with ``field``
    amplitude: jnp.ndarray  # (N,) field * g^50: the spectrum after gain narrowing
    f0_thz: float  # central frequency
    df_hz: float  # grid step used for the time axis (first difference)
    parity: bool = struct.field(pytree_node=False, default=True)
    source: str = struct.field(pytree_node=False, default="default")

    @property
    def n(self) -> int:
        return int(self.amplitude.shape[-1])

    @property
    def wavelength_nm(self):
        return K.C / (self.frequency_thz * 1e12) * 1e9


# ---------------------------------------------------------------- file parsing


def _parse_columns(path, *, skip: int, sep: str | None, what: str) -> np.ndarray:
    """Read two numeric columns; every problem names the file and line."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise SpectrumError(f"{what} file {path!r} does not exist")
    rows, seen = [], {}
    with open(path, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            if lineno <= skip:
                continue
            text = line.strip()
            if not text:
                continue
            parts = [p for p in (text.split(sep) if sep else text.split()) if p.strip() != ""]
            if len(parts) != 2:
                raise SpectrumError(
                    f"{path}:{lineno}: expected 2 columns (wavelength nm, intensity)"
                    f"{' separated by ' + repr(sep) if sep else ''}, got {len(parts)}: {text[:80]!r}"
                )
            try:
                vals = [float(p) for p in parts]
            except ValueError:
                for col, p in enumerate(parts, start=1):
                    try:
                        float(p)
                    except ValueError:
                        raise SpectrumError(
                            f"{path}:{lineno}: column {col} "
                            f"({'wavelength nm' if col == 1 else 'intensity'}) is not a number: {p.strip()!r}"
                        ) from None
            if not np.all(np.isfinite(vals)):
                raise SpectrumError(f"{path}:{lineno}: non-finite value in {text[:80]!r}")
            if vals[0] <= 0:
                raise SpectrumError(f"{path}:{lineno}: column 1 (wavelength nm) must be > 0, got {vals[0]}")
            if vals[0] in seen:
                raise SpectrumError(f"{path}:{lineno}: wavelength {parts[0].strip()} nm given twice "
                                    f"(first on line {seen[vals[0]]}); wavelengths must be distinct")
            seen[vals[0]] = lineno
            rows.append(vals)
    if not rows:
        raise SpectrumError(f"{path}: no data rows found (expected 2 numeric columns)")
    return np.asarray(rows, dtype=np.float64)


def read_spectrum_file(path) -> np.ndarray:
    """Measured spectrum: CSV, no header, (wavelength nm, counts) per line."""
    return _parse_columns(path, skip=0, sep=",", what="spectrum")


def read_gain_file(path) -> np.ndarray:
    """Gain curve: two header lines, then whitespace-separated (nm, gain)."""
    return _parse_columns(path, skip=2, sep=None, what="gain")


# ------------------------------------------------------------- preprocessing


def _spline(x, y):
    # The reference resamples with an interpolating cubic spline (s = 0).
    return UnivariateSpline(x, y, s=0)


def _nm(freq_thz, shift_nm=0.0):
    return K.C / (np.asarray(freq_thz, np.float64) * 1e12) * 1e9 - shift_nm


def _to_field(wavelength_nm, intensity, *, shift_nm=0.0, name="spectrum"):
    """(nm, counts) -> (frequency THz ascending, field = sqrt(I / max I))."""
    intensity = np.clip(np.asarray(intensity, np.float64), 0.0, None)
    if not np.any(intensity > 0):
        raise SpectrumError(f"{name}: intensity is zero or negative everywhere (nothing to normalise)")
    freq_thz = K.C / ((np.asarray(wavelength_nm, np.float64) + shift_nm) * 1e-9) * 1e-12
    order = np.argsort(freq_thz, kind="stable")
    freq_thz, intensity = freq_thz[order], intensity[order]
    same = np.nonzero(np.diff(freq_thz) <= 0)[0]
    if same.size:
        raise SpectrumError(f"{name}: wavelengths must be distinct; {_nm(freq_thz[same[0]], shift_nm):.6g} nm "
                            "is given twice")
    return freq_thz, np.sqrt(intensity / intensity.max())


def central_frequency(freq_thz: np.ndarray, field: np.ndarray) -> float:
    """Mean of the first and last half-maximum root of the *field* (reference)."""
    roots = _spline(freq_thz, field - field.max() / 2).roots()
    if len(roots) < 2:
        raise SpectrumError("spectrum: the field does not cross half its maximum twice; cannot find f0")
    return float((roots[0] + roots[-1]) / 2)


def _cut(freq, field, lo, hi, *, name, min_samples=8):
    keep = (freq >= lo) & (freq <= hi)
    if keep.sum() < min_samples:
        raise SpectrumError(
            f"{name}: only {int(keep.sum())} samples inside the window {lo:.4f}-{hi:.4f} THz "
            f"(need at least {min_samples}); the data cover {freq.min():.4f}-{freq.max():.4f} THz"
        )
    return freq[keep], field[keep]


def check_gain_covers(gain_thz, grid_thz, *, name: str = "gain", shift_nm: float = K.GAIN_WAVELENGTH_SHIFT_NM):
    """Raise SpectrumError unless the gain samples (frequencies after the
    reference's wavelength shift) reach both ends of the spectrum grid, each
    to within the gain's own sample spacing there (the measured files stop
    0.12 THz short of each end, inside one 0.14 THz spacing). A gain that
    covers only part of the spectrum would be stretched over the whole grid
    (parity mode) or extrapolated (correct mode)."""
    g = np.sort(np.asarray(gain_thz, np.float64))
    lo, hi = float(grid_thz[0]), float(grid_thz[-1])
    tol_lo, tol_hi = (g[1] - g[0], g[-1] - g[-2]) if g.size > 1 else (0.0, 0.0)
    if g[0] <= lo + tol_lo and g[-1] >= hi - tol_hi:
        return
    g_nm, s_nm = np.sort(_nm([g[0], g[-1]], shift_nm)), np.sort(_nm([lo, hi]))
    raise SpectrumError(
        f"{name}: the gain covers {g_nm[0]:.2f}-{g_nm[1]:.2f} nm ({g[0]:.4f}-{g[-1]:.4f} THz after the "
        f"{shift_nm:g} nm shift) but the spectrum grid spans {s_nm[0]:.2f}-{s_nm[1]:.2f} nm ({lo:.4f}-{hi:.4f} THz); "
        "the gain must cover the whole spectrum, to within one gain sample spacing at each end"
    )


def _build(freq_thz, field, gain_field, f0_thz, parity, source, df_hz=None):
    freq_thz = np.asarray(freq_thz, np.float64)
    if df_hz is None:
        df_hz = (freq_thz[1] - freq_thz[0]) * 1e12  # the reference takes the first difference
    amplitude = field * gain_field**K.GAIN_PASSES
    if not np.all(np.isfinite(amplitude)) or not np.any(amplitude > 0):
        raise SpectrumError(f"{source}: amplified spectrum field * g^{K.GAIN_PASSES} is zero or not finite")
    omega = 2 * np.pi * (freq_thz - f0_thz)  # rad/ps, in float64 before any cast
    return Spectrum(
        frequency_thz=jnp.asarray(freq_thz),
        omega_ps=jnp.asarray(omega),
        field=jnp.asarray(field),
        gain_field=jnp.asarray(gain_field),
        amplitude=jnp.asarray(amplitude),
        f0_thz=float(f0_thz),
        df_hz=float(df_hz),
        parity=bool(parity),
        source=source,
    )


def preprocess(
    spectrum_nm_counts: np.ndarray,
    gain_nm_values: np.ndarray,
    *,
    parity: bool = True,
    n: int = K.N_SPECTRUM,
    window_thz: Sequence[float] = K.SPECTRUM_WINDOW_THZ,
    source: str = "arrays",
    gain_source: str | None = None,
) -> Spectrum:
    """PHYSICS.md sections 1-2 on raw (wavelength nm, value) arrays.

    The gain must cover the spectrum grid (``check_gain_covers``)."""
    lo, hi = float(window_thz[0]), float(window_thz[1])
    if not lo < hi:
        raise SpectrumError(f"window_thz must be increasing, got {window_thz!r}")
    f, fld = _to_field(spectrum_nm_counts[:, 0], spectrum_nm_counts[:, 1], name=f"{source} spectrum")
    f, fld = _cut(f, fld, lo, hi, name=f"{source} spectrum")
    grid = np.linspace(f.min(), f.max(), n)
    field = _spline(f, fld)(grid)
    f0 = central_frequency(grid, field)

    gain_name = gain_source or f"{source} gain"
    gf, gfld = _to_field(
        gain_nm_values[:, 0], gain_nm_values[:, 1], shift_nm=K.GAIN_WAVELENGTH_SHIFT_NM, name=gain_name
    )
    check_gain_covers(gf, grid, name=gain_name)
    if parity:
        # Reference: keep gain samples inside the spectrum grid, resample them on
        # their OWN span and multiply index by index (grids differ slightly).
        gf, gfld = _cut(gf, gfld, grid[0], grid[-1], name=gain_name, min_samples=4)
        gain = _spline(gf, gfld)(np.linspace(gf.min(), gf.max(), n))
    else:
        # Correct: evaluate the gain on the spectrum's own grid; one extra sample
        # on each side lets the spline interpolate instead of extrapolate.
        inside = np.nonzero((gf >= grid[0]) & (gf <= grid[-1]))[0]
        if inside.size < 4:
            raise SpectrumError(
                f"{gain_name}: only {inside.size} samples inside the spectrum grid "
                f"{grid[0]:.4f}-{grid[-1]:.4f} THz (need at least 4)"
            )
        sel = slice(max(inside[0] - 1, 0), min(inside[-1] + 2, gf.size))
        gain = np.clip(_spline(gf[sel], gfld[sel])(grid), 0.0, None)
    return _build(grid, field, gain, f0, parity, source)


def load_spectrum(spectrum_path, gain_path, *, parity: bool = True, **kw) -> Spectrum:
    """Load measured spectrum and gain files (formats of ``shared/data``)."""
    spec = read_spectrum_file(spectrum_path)
    gain = read_gain_file(gain_path)
    return preprocess(spec, gain, parity=parity, source=os.path.basename(os.fspath(spectrum_path)),
                      gain_source=os.path.basename(os.fspath(gain_path)), **kw)


# ------------------------------------------------ embedded parametric default
# Fitted jointly to the measured L1 spectrum and Yb:YAG gain so that
# field * g^50 is reproduced (shared/reference/default_spectrum.json).
# Spectrum: S(f) = baseline + sum_k a_k exp(-0.5 ((y - c_k) / s_k)^2),
# gain: G(f) = exp(polyval(p, y)), y = f_THz - 290.85.

_F_REF_THZ = 290.85
_GRID_HZ = (289954308318744.94, 291899495637949.8)
_GAIN_GRID_HZ = (290074947266569.9, 291768815571776.1)  # parity: the gain's own span
# f0 of the measured field: recomputing it from the smooth fit moves it by
# 0.83 GHz and doubles the worst error in x, so it is a constant.
_F0_HZ = 290847677232153.6
_BASELINE = 0.008496251745701964
_GAUSSIANS = np.array(
    [  # amplitude, centre offset THz, sigma THz
        [0.3569207169112503, 0.1654161769546091, 0.06261174434658755],
        [0.5639597863035852, -0.04747328170774706, 0.017197961034556848],
        [0.37495512622149785, -0.09322829998614279, 0.013745747591120757],
        [0.35255789869078524, -0.008199292535285634, 0.013110399536168327],
        [0.6386195673487067, -0.13052416791289323, 0.07449518376868546],
        [0.619585605188361, 0.04089104133449964, 0.04073799464396356],
        [0.05383020266489276, 0.31153905465959386, 0.11237545088733694],
        [0.0606341628764498, -0.3093563176184446, 0.04244557344883719],
        [0.12228327731832302, -0.13841631750497865, 0.010950388033725396],
        [0.14974366693846816, 0.11142893708413466, 0.014651891054754678],
        [0.024467327638649578, 0.04815450686758611, 0.41901240477629326],
        [0.018029723420582962, 0.19352557473952678, 0.006722635774807973],
        [0.09139067849553473, 0.1478303989661461, 0.013968133592941497],
    ]
)
_GAIN_POLY = np.array(  # numpy.polyval order (degree 6 first)
    [
        -0.1611288711657969,
        -0.08566848268429271,
        0.31917539800546557,
        0.16889044869751285,
        -0.3975483088823583,
        -0.015311842439817196,
        0.0006937357829718789,
    ]
)


def default_spectral_intensity(f_thz):
    y = np.asarray(f_thz, np.float64) - _F_REF_THZ
    a, c, s = _GAUSSIANS.T
    return _BASELINE + np.sum(a[:, None] * np.exp(-0.5 * ((y[None] - c[:, None]) / s[:, None]) ** 2), axis=0)


def default_gain_intensity(f_thz):
    return np.exp(np.polyval(_GAIN_POLY, np.asarray(f_thz, np.float64) - _F_REF_THZ))


def default_spectrum(*, parity: bool = True, n: int = K.N_SPECTRUM) -> Spectrum:
    """The embedded L1-pump spectrum and gain (parametric fit, no data files)."""
    grid = np.linspace(*_GRID_HZ, n) * 1e-12
    field = np.sqrt(np.clip(default_spectral_intensity(grid), 0.0, None))
    gain_grid = np.linspace(*_GAIN_GRID_HZ, n) * 1e-12 if parity else grid
    gain = np.sqrt(default_gain_intensity(gain_grid))
    return _build(grid, field, gain, _F0_HZ * 1e-12, parity, "default")
