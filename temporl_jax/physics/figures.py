"""Figures of the pulse physics, drawn on a bare ``matplotlib.figure.Figure``: what the command line's
``pulse --plot`` and the Gymnasium env's ``render()`` both draw (below both, so neither imports the other)."""

from __future__ import annotations

import math

__all__ = ["pulse_figure"]


def pulse_figure(t, tl, profiles, out, b_integral, *, title=None, figsize=(10, 4.2), dpi=None,
                 legend_outside=True, fontsize=8):
    """The pulse figure: profiles in units of the TL peak (each
    own-peak-normalised profile times its x, same pulse energy, so the
    printed x is the curve's height) against the TL pulse. A bare
    ``matplotlib.figure.Figure`` (no pyplot, no backend switched: the CLI's
    --plot and the Gymnasium env's ``render()`` share it, the latter inside
    programs that chose their own backend)."""
    from matplotlib.figure import Figure

    results = out["results"]
    fig = Figure(figsize=figsize, dpi=dpi)
    ax = fig.add_subplot()
    ax.plot(t, tl, "k--", lw=1.2, label=f"transform limit: FWHM {out['tl_fwhm_ps']:.3f} ps, x = 1")
    for r, prof in zip(results, profiles):
        g, tt, f = r["control"]
        ax.plot(t, prof * r["peak_intensity_ratio"],
                label=f"GDD {g:.2f} ps², TOD {tt:.2f} ps³, FOD {f:.4f} ps⁴:\n"
                      f"FWHM {r['fwhm_ps']:.3f} ps, x = {r['peak_intensity_ratio']:.3f}")
    fwhms = [r["fwhm_ps"] for r in results if math.isfinite(r["fwhm_ps"])]
    width = min(max([5.0] + [3 * w for w in fwhms]), 60.0, float(t[-1]))  # +-3 FWHM, at most +-60 ps
    ax.set_xlim(-width, width)
    peaks = [r["peak_intensity_ratio"] for r in results if math.isfinite(r["peak_intensity_ratio"])]
    ax.set_ylim(0, 1.08 * max([1.0] + peaks))
    ax.set_xlabel("time (ps)")
    ax.set_ylabel("intensity / transform-limited peak")
    ax.set_title(title or f"L1 pump compressed pulse, B = {b_integral:g} rad")
    ax.grid(alpha=0.3)
    if legend_outside:
        ax.legend(fontsize=fontsize, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)  # off the curves
    else:  # a frame of fixed size (render): the legend must stay inside it
        ax.legend(fontsize=fontsize, loc="upper right")
    fig.tight_layout()
    return fig
