"""The one way a report draws and saves a figure.

``pyplot()`` gives matplotlib's pyplot on the Agg backend, unless pyplot is in
use already (a notebook keeps its inline backend); ``save(fig, path)`` writes
the PNG atomically (``files.write_png``) and closes the figure, so a reader
never sees half a PNG and a long report does not pile up open figures.
"""

from __future__ import annotations

import sys

from temporl_jax.runtime.files import write_png


def pyplot():
    import matplotlib

    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: str, *, dpi: int = 100, tight: bool = True, layout: bool = False) -> str:
    """``fig`` as a PNG at ``path`` (``layout``: ``tight_layout`` first), closed; returns ``path``."""
    plt = pyplot()
    if layout:
        fig.tight_layout()
    write_png(path, fig, dpi=dpi, tight=tight)
    plt.close(fig)
    return path


def steps_axis(ax):
    """Environment steps in thousands: full numbers overlap at 200k and beyond."""
    from matplotlib.ticker import FuncFormatter

    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v / 1e3:.0f}k"))
