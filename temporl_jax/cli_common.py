"""What the library's command lines share (``python -m temporl_jax pulse``, ``optimum``, ``control`` ...): the
usage error and the runner that turns it into one line and exit 2, the guard that keeps a negative number a
value, the laser check, the time-window warnings and the plot path check. Each command's module imports them
from here, so the dispatcher (``cli.main``) imports the commands and no command imports the dispatcher."""

from __future__ import annotations

import argparse
import os
import re
import sys

__all__ = ["ArgumentParser", "UsageError", "WINDOW_FRACTION", "window_warnings", "check_laser", "run", "_protect_negative_numbers",
           "_check_plot_path"]


class UsageError(SystemExit):
    """A bad value on the command line: ``main`` prints "error: <message>" on
    stderr and exits 2, as argparse does (``str(e)`` is the message)."""

    def __init__(self, message: str):
        super().__init__(2)
        self.message = message

    def __str__(self):
        return self.message


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser whose error is one line on stderr, ``prog: error: <message> (see --help)``, exit 2:
    the usage lines argparse prints first buried the one line that names the bad value (``--help`` still
    prints them). Subcommands' parsers are of the same class (``add_subparsers`` takes the parent's)."""

    def error(self, message):
        text = " ".join(str(message).split())  # a multi-line message (a project error's text) kept on one line
        self.exit(2, f"{self.prog}: error: {text} (see --help)\n")


# A pulse is measured only while it fits well inside the model's time window
# (35000 samples, +-1285 ps): its wings wrap around the FFT's period beyond
# that, and the FWHM, x and L1 printed are capped by the window, not physical
# (B = 1e6 rad gave "FWHM 2541.6 ps" of a 2570 ps window, exit 0).
WINDOW_FRACTION = 0.25


def window_warnings(time_ps, fwhm_ps, settings) -> list[str]:
    """A warning line per pulse whose FWHM is NaN or above ``WINDOW_FRACTION``
    of the time window ``time_ps`` spans; ``settings``: a text per pulse
    naming the laser and knobs that gave it."""
    import numpy as np

    t = np.asarray(time_ps, np.float64)
    window = float(t[-1] - t[0])
    limit = WINDOW_FRACTION * window
    lines = []
    for f, what in zip(np.asarray(fwhm_ps, np.float64).reshape(-1), settings):
        if not np.isfinite(f) or f > limit:
            got = "a non-finite FWHM (the values overflow float32)" if not np.isfinite(f) else f"FWHM {f:.1f} ps"
            lines.append(f"warning: {what}: {got}, beyond what the model resolves: it holds pulses up to "
                         f"FWHM {limit:.0f} ps ({WINDOW_FRACTION:g} of its {window:.0f} ps time window); FWHM, x "
                         "and L1 there are capped by the window, not physical. Keep B and the compressor near "
                         "the defaults (B 2 rad, compressor GDD -267.422 ps^2).")
    return lines


def check_laser(b_integral=None, compressor=None, what="") -> None:
    """The laser values as the environments take them (``envs.make_params``:
    finite, B >= 0, and whatever range it supports); UsageError naming the
    option otherwise."""
    from .envs import LaserEnvParams, make_params

    values = {} if b_integral is None else {"b_integral": b_integral}
    if compressor is not None:
        values.update(zip(("compressor_gdd_ps2", "compressor_tod_ps3", "compressor_fod_ps4"), compressor))
    try:
        make_params(LaserEnvParams(), **values)
    except ValueError as e:
        raise UsageError(f"{what}{e}") from None


def run(command, argv) -> int:
    """``command(argv)``'s exit status, a UsageError printed as one line (exit 2)."""
    try:
        return command(argv)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


# A number that argparse would otherwise read as an option (-1e6, -.5e-3, -inf).
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


def _protect_negative_numbers(argv):
    """argparse takes '-1e6' for an option; a leading space makes it a value
    (float() ignores the space)."""
    return [" " + a if _NEGATIVE_NUMBER.match(a) else a for a in argv]


def _check_plot_path(path):
    """Before any computing: the folder exists and matplotlib knows the format."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise UsageError(f"--plot {path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise UsageError(f"--plot {path}: folder {folder} is not writable")
    from matplotlib.figure import Figure

    formats = Figure().canvas.get_supported_filetypes()
    ext = os.path.splitext(path)[1].lstrip(".").lower()
    if ext not in formats:
        raise UsageError(f"--plot {path}: unknown image format {ext!r}; use one of {', '.join(sorted(formats))}")


def finite_number(text) -> float:
    """argparse type: a finite float (inf, NaN and words are a one-line error naming the text)."""
    import math

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def positive_int(text) -> int:
    """argparse type: an integer >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v
