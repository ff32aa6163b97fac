"""render_mode="human" for the Gymnasium adapters: the pulse frame in one
matplotlib window (nothing where the backend opens no window)."""

from __future__ import annotations

import warnings

import numpy as np


class HumanWindow:
    """render_mode="human": the rgb frame in one matplotlib window."""

    def __init__(self, fps: float, dpi: int):
        self._fps, self._dpi = fps, dpi
        self._fig = self._image = None
        self._warned = False

    def show(self, frame: np.ndarray):
        import matplotlib

        backend = matplotlib.get_backend().lower()
        if not backend.startswith(_INTERACTIVE):
            # pyplot would only warn at every frame that Agg cannot show it
            if not self._warned:
                warnings.warn(f"render_mode='human': matplotlib's backend {backend!r} opens no window (no "
                              "display?); use render_mode='rgb_array' to get the frames", stacklevel=4)
                self._warned = True
            return
        import matplotlib.pyplot as plt

        if self._fig is None or not plt.fignum_exists(self._fig.number):
            self._fig = plt.figure(figsize=(frame.shape[1] / self._dpi, frame.shape[0] / self._dpi))
            ax = self._fig.add_axes((0, 0, 1, 1))
            ax.set_axis_off()
            self._image = ax.imshow(frame)
        else:
            self._image.set_data(frame)
        plt.pause(1 / self._fps)  # draws and lets the window's event loop run

    def close(self):
        if self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            self._fig = self._image = None


# matplotlib backends that open windows (the rest: agg, pdf, svg, ... and the inline one)
_INTERACTIVE = ("qt", "tk", "gtk", "wx", "macosx", "nbagg", "webagg", "ipympl", "widget")
