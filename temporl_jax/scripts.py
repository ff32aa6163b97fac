"""The ``temporl-sweep`` and ``temporl-report`` console scripts.

The study code (``experiments/``: presets, the sweep, the report) is
repository material, not library: it stays a top-level folder of the
checkout, so ``python -m experiments.sweep`` works there, and the wheel does
not install it (a top-level package named ``experiments`` would collide with
unrelated ones in site-packages). These two entry points run it from a
checkout:

    temporl-sweep --preset quick          # = python -m experiments.sweep --preset quick
    temporl-report runs/quick             # = python -m experiments.report runs/quick

The checkout is, in order: ``$TEMPORL_CHECKOUT``; the current directory or
one of its parents; the folder above this package (an editable install,
``pip install -e .``, which ``make install`` does). A wheel installed away
from any checkout says so and exits with status 2.
"""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
# console script -> the command line it stands for (pyproject.toml's [project.scripts])
SCRIPTS = {"temporl-jax": "python -m temporl_jax", "temporl-sweep": "python -m experiments.sweep",
           "temporl-report": "python -m experiments.report"}


def prog(default: str) -> str:
    """argparse's ``prog`` for a command line written ``default`` (``"python
    -m temporl_jax pulse"``): the console script's name in its place where
    the program runs as that script (``"temporl-jax pulse"``), so a usage
    line names what the user typed."""
    name = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else ""
    for script, module_form in SCRIPTS.items():
        if name == script and (default == module_form or default.startswith(module_form + " ")):
            return script + default[len(module_form):]
    return default


def version_line(name: str) -> str:
    from . import __version__

    return f"{name} (temporl-jax {__version__})" if name != "temporl-jax" else f"temporl-jax {__version__}"


def is_checkout(path: Path) -> bool:
    """A temporl-jax repository: experiments/sweep.py beside a pyproject.toml
    that names the project."""
    pyproject = path / "pyproject.toml"
    if not ((path / "experiments" / "sweep.py").is_file() and pyproject.is_file()):
        return False
    try:
        return 'name = "temporl-jax"' in pyproject.read_text(encoding="utf-8")
    except OSError:
        return False


def find_checkout(cwd: Path | None = None, package_dir: Path = PACKAGE_DIR) -> Path | None:
    """The repository checkout to run the study code from, or None (see the module docstring)."""
    env = os.environ.get("TEMPORL_CHECKOUT")
    if env:
        path = Path(env).expanduser().resolve()
        if not is_checkout(path):
            raise SystemExit(f"TEMPORL_CHECKOUT={env} is not a temporl-jax checkout "
                             "(no experiments/sweep.py beside its pyproject.toml)")
        return path
    here = Path.cwd() if cwd is None else Path(cwd)
    for path in (here.resolve(), *here.resolve().parents, package_dir.parent):
        if is_checkout(path):
            return path
    return None


def run(module: str, argv=None) -> int:
    """``experiments.<module>.main(argv)`` from the checkout."""
    args = sys.argv[1:] if argv is None else list(argv)
    script = f"temporl-{module}"
    if args == ["--version"]:
        print(version_line(script))
        return 0
    root = find_checkout()
    if root is None:
        what = (f"{script} runs `python -m experiments.{module}` of a temporl-jax repository checkout (its "
                "experiments/ folder, which the wheel does not install), and none was found: run it inside a "
                "checkout, set TEMPORL_CHECKOUT=/path/to/checkout, or install one with "
                "`pip install -e /path/to/checkout`.")
        if args and args[0] in ("-h", "--help"):
            print(f"usage: {script} [options]   (the options of python -m experiments.{module} --help, in a "
                  f"checkout)\n\n{what}\n\n  -h, --help  this message\n  --version   {version_line(script)}")
            return 0
        print(what, file=sys.stderr)
        return 2
    loaded = sys.modules.get("experiments")
    if loaded is not None and not _inside(getattr(loaded, "__file__", None), root):
        print(f"an unrelated package named 'experiments' is imported already ({loaded.__file__})",
              file=sys.stderr)
        return 2
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    mod = importlib.import_module(f"experiments.{module}")
    if not _inside(mod.__file__, root):  # another 'experiments' earlier on sys.path
        print(f"experiments.{module} resolved to {mod.__file__}, not to the checkout {root}", file=sys.stderr)
        return 2
    return mod.main(argv)  # None stays None: the sweep treats a command line (no argv) specially


def _inside(file, root: Path) -> bool:
    return file is not None and Path(file).resolve().is_relative_to(root)


def sweep() -> int:
    """``temporl-sweep``: ``python -m experiments.sweep`` of the checkout."""
    return run("sweep")


def report() -> int:
    """``temporl-report``: ``python -m experiments.report`` of the checkout."""
    return run("report")
