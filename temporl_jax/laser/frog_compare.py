"""Measured and modelled pulses compared, up to what an SHG-FROG cannot tell apart.

SHG-FROG measures a pulse E(t) only up to a constant phase, a time shift and
the direction of time: E(t) and its time-reversed conjugate E*(-t) give the
same trace (``frog.shg_frog_trace``; tested). So a retrieved temporal
intensity I(t) may be the laser's I(-t), and a retrieved spectral phase
phi(w) its -phi(w). Every comparison here therefore takes both branches and
says which one matched ("direct" or "reversed").

The metrics of issue 36 (host side, numpy):

- x: peak over energy relative to the transform-limited profile's,
  ``sum(TL) / sum(I)`` for profiles normalised to max 1 on one grid;
- FWHM: the first and last half-maximum crossings, linearly interpolated;
- L1: the area-normalised temporal profiles (each integrating to 1 over time
  in ps), aligned by cross-correlation, ``int |a - b| dt`` (0: equal, 2:
  disjoint), on the measured grid.
"""

from __future__ import annotations

import numpy as np

__all__ = ["fwhm_linear", "x_ratio", "aligned_l1", "compare_profiles", "time_reversed_field",
           "aligned_phase", "BRANCHES"]

BRANCHES = ("direct", "reversed")


def fwhm_linear(t, intensity) -> float:
    """FWHM of a sampled profile: outermost half-maximum crossings, linear interpolation."""
    t = np.asarray(t, np.float64)
    y = np.nan_to_num(np.asarray(intensity, np.float64))
    y = y / y.max()
    above = np.nonzero(y >= 0.5)[0]
    i0, i1 = int(above[0]), int(above[-1])
    if i0 == 0 or i1 == y.size - 1:
        return float("nan")  # the crossing lies outside the window
    tl = t[i0 - 1] + (0.5 - y[i0 - 1]) / (y[i0] - y[i0 - 1]) * (t[i0] - t[i0 - 1])
    tr = t[i1] + (0.5 - y[i1]) / (y[i1 + 1] - y[i1]) * (t[i1 + 1] - t[i1])
    return float(tr - tl)


def x_ratio(intensity, tl_intensity) -> float:
    """Peak over energy relative to the TL profile's, on one uniform grid."""
    a = np.nan_to_num(np.asarray(intensity, np.float64))
    b = np.nan_to_num(np.asarray(tl_intensity, np.float64))
    return float((b.sum() / b.max()) / (a.sum() / a.max()))


def _resample(t_src, y_src, t_dst):
    return np.interp(t_dst, t_src, y_src, left=0.0, right=0.0)


def _area(t, y):
    dt = float(np.mean(np.diff(t)))
    return y / (np.sum(y) * dt), dt


def aligned_l1(t_meas, i_meas, t_model, i_model, *, max_shift_ps: float = 15.0, step_ps: float | None = None):
    """(L1, shift ps) of a model profile against a measured one, the model
    shifted by the cross-correlation's best lag and resampled on the measured
    grid; both area-normalised. One time direction (see compare_profiles)."""
    t_meas = np.asarray(t_meas, np.float64)
    a, dt = _area(t_meas, np.nan_to_num(np.asarray(i_meas, np.float64)))
    t_model = np.asarray(t_model, np.float64)
    i_model = np.asarray(i_model, np.float64)
    step = step_ps or float(np.mean(np.diff(t_model)))
    lags = np.arange(-max_shift_ps, max_shift_ps + step / 2, step)
    # the model's peak placed at the measured peak first, then the lag scanned about it
    t0 = t_model[int(np.argmax(i_model))] - t_meas[int(np.argmax(a))]
    grid = t_meas[None, :] + (t0 + lags)[:, None]
    shifted = np.interp(grid.ravel(), t_model, i_model, left=0.0, right=0.0).reshape(grid.shape)
    best = int(np.argmax(shifted @ a))
    b, _ = _area(t_meas, shifted[best])
    return float(np.sum(np.abs(a - b)) * dt), float(t0 + lags[best])


def compare_profiles(t_meas, i_meas, t_model, i_model, **kw) -> dict:
    """The comparison up to SHG-FROG's time-direction ambiguity: the model's
    I(t) and I(-t) against the measurement; the smaller L1 wins.

    Returns ``{"l1", "branch" ("direct"/"reversed"), "shift_ps", "l1_direct",
    "l1_reversed", "fwhm_ps"}`` (the model's FWHM, which both branches share)."""
    t_model = np.asarray(t_model, np.float64)
    i_model = np.asarray(i_model, np.float64)
    d, sd = aligned_l1(t_meas, i_meas, t_model, i_model, **kw)
    r, sr = aligned_l1(t_meas, i_meas, -t_model[::-1], i_model[::-1], **kw)
    branch = "direct" if d <= r else "reversed"
    return {"l1": min(d, r), "branch": branch, "shift_ps": sd if branch == "direct" else sr,
            "l1_direct": d, "l1_reversed": r, "fwhm_ps": fwhm_linear(t_model, i_model)}


def time_reversed_field(e):
    """E*(-t) on a symmetric sample grid: conj of the reversed samples (same SHG-FROG trace)."""
    return np.conj(np.asarray(e)[..., ::-1])


def aligned_phase(omega, phase, weight, *, sign: float = 1.0):
    """A spectral phase with its constant and linear parts (a constant phase,
    a time shift: invisible to a FROG) removed by a weighted fit; ``sign``
    -1 gives the time-reversed branch's phase. NaN where ``phase`` is."""
    omega = np.asarray(omega, np.float64)
    phase = sign * np.asarray(phase, np.float64)
    w = np.nan_to_num(np.asarray(weight, np.float64)) * np.isfinite(phase)
    ok = w > 0
    A = np.stack([np.ones(ok.sum()), omega[ok]], 1)
    sw = np.sqrt(w[ok])
    coef = np.linalg.lstsq(A * sw[:, None], phase[ok] * sw, rcond=None)[0]
    return phase - (coef[0] + coef[1] * omega)
