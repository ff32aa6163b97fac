"""What every command line of the project shares (the library's ``python -m temporl_jax ...``, the control
loop and the simulated laser, the experiments): the argument parser whose errors are one line, the usage
error and the runner that turns it into one line and exit 2, the guard that keeps a negative number a value,
number parsers and the plot path check. Nothing here knows the physics, so every room may import it."""

from __future__ import annotations

import argparse
import os
import re
import sys

__all__ = ["ArgumentParser", "UsageError", "run", "_protect_negative_numbers", "_check_plot_path", "finite_number", "prog",
           "positive_int", "version_line"]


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


# console script -> the command line it stands for (pyproject.toml's [project.scripts]). The study code
# (experiments/) is repository material and has no console script: `python -m experiments.sweep` from a checkout.
SCRIPTS = {"temporl-jax": "python -m temporl_jax"}


def prog(default: str) -> str:
    """argparse's ``prog`` for a command line written ``default`` (``"python
    -m temporl_jax pulse"``): the console script's name in its place where
    the program runs as that script (``"temporl-jax pulse"``), so a usage
    line names what the user typed."""
    from pathlib import Path

    name = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else ""
    for script, module_form in SCRIPTS.items():
        if name == script and (default == module_form or default.startswith(module_form + " ")):
            return script + default[len(module_form):]
    return default


def version_line(name: str) -> str:
    from temporl_jax.runtime.version import __version__

    return f"{name} (temporl-jax {__version__})" if name != "temporl-jax" else f"temporl-jax {__version__}"
