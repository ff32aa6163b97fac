"""Execute the guided-tour notebooks top to bottom (what CI and `make notebooks` run).

    python -m experiments.tools.run_notebooks --inplace                 # what `make notebooks` does (real settings)
    python -m experiments.tools.run_notebooks --inplace 03 05           # a subset, by name prefix
    python -m experiments.tools.run_notebooks --small                   # all, small budgets, outputs dropped (CI smoke)
    python -m experiments.tools.run_notebooks --small --save /tmp/nb    # small budgets, keep outputs elsewhere

The budget is the notebooks' own business: each reads ``TEMPORL_SMALL``
(``--small`` / ``--full`` set it for the kernels). The committed notebooks
are saved at their real settings (brief training cells, then the committed
study policies), so ``--inplace`` runs them with ``TEMPORL_SMALL=0`` and
refuses ``--small``: small budgets are for checking the code path (the
slow-tier tests), never for what the repository shows. The kernel is this very
interpreter (a throw-away kernelspec with ``sys.executable``), so a fresh
``make install`` venv works whatever kernels the user has registered.

Every matplotlib figure a notebook displays is checked before it is drawn:
each axes with data needs an x label, a y label and a title (its own or the
figure's suptitle; a label may be left to a shared axis), each colorbar a
label. Problems fail the notebook like an exception does.

``--inplace`` writes each notebook that ran back into notebooks/ with its
outputs (figures as PNG at the notebooks' modest dpi, the widget state of
notebook 01's panel), execution counts from 1 and no timing metadata, so
the committed notebooks show their plots and a rerun changes only what the
code changed. A notebook that failed is not written.

Prints the wall time of every notebook; exits 1 if any failed.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

from temporl_jax.runtime.arguments import ArgumentParser

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOK_DIR = ROOT / "notebooks"
KERNEL_NAME = "temporl-run-notebooks"

# Prepended to every notebook before it runs (never saved into the repository).
FIGURE_CHECK = r'''
# Injected by experiments/tools/run_notebooks.py: check every figure before it is drawn.
import matplotlib.backend_bases as _temporl_mbb

_temporl_figure_problems = []
_temporl_figures_checked = [0]


def _temporl_check_figure(fig):
    _temporl_figures_checked[0] += 1
    sup = fig._suptitle.get_text() if getattr(fig, "_suptitle", None) is not None else ""
    where = f"figure {_temporl_figures_checked[0]} ({sup or 'no suptitle'})"
    for i, ax in enumerate(fig.axes):
        if not ax.get_visible() or not ax.axison:
            continue
        if ax.get_label() == "<colorbar>":
            if not (ax.get_ylabel() or ax.get_xlabel()):
                _temporl_figure_problems.append(f"{where}: colorbar {i} has no label")
            continue
        if not ax.has_data():
            continue
        title = sup or any(ax.get_title(loc=loc) for loc in ("left", "center", "right"))
        name = ax.get_title() or f"axes {i}"
        for axis, label in (("x", ax.get_xlabel()), ("y", ax.get_ylabel())):
            if label:
                continue
            shared = getattr(ax, f"get_shared_{axis}_axes")().get_siblings(ax)
            if any(o is not ax and getattr(o, f"get_{axis}label")() for o in shared):
                continue
            _temporl_figure_problems.append(f"{where}, {name}: no {axis} label")
        if not title:
            _temporl_figure_problems.append(f"{where}, {name}: no title")


_temporl_print_figure = _temporl_mbb.FigureCanvasBase.print_figure


def _temporl_checked_print_figure(self, *args, **kwargs):
    _temporl_check_figure(self.figure)
    return _temporl_print_figure(self, *args, **kwargs)


_temporl_mbb.FigureCanvasBase.print_figure = _temporl_checked_print_figure
'''

FIGURE_ASSERT = r'''
# Injected by experiments/tools/run_notebooks.py.
assert not _temporl_figure_problems, "figures without labels or titles:\n  " + "\n  ".join(_temporl_figure_problems)
print(f"figure check: {_temporl_figures_checked[0]} figures, all labelled")
'''


def _kernelspec_dir() -> str:
    """A kernelspec that runs this interpreter, on a private JUPYTER_PATH entry."""
    base = tempfile.mkdtemp(prefix="temporl-kernel-")
    spec = Path(base) / "kernels" / KERNEL_NAME
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(
        json.dumps(
            {
                # log_level: ipykernel 7 warns on every start that local TCP is unencrypted
                "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}",
                         "--IPKernelApp.log_level=ERROR"],
                "display_name": f"Python ({sys.executable})",
                "language": "python",
            }
        )
    )
    return base


def kernel_environment(small: bool | None = None) -> dict:
    """Environment variables the kernels need: the private kernelspec on
    JUPYTER_PATH, the repository on PYTHONPATH (the package imports even
    without an editable install) and, unless None, TEMPORL_SMALL."""
    env = {}
    if small is not None:
        env["TEMPORL_SMALL"] = "1" if small else "0"
    path = os.environ.get("JUPYTER_PATH")
    env["JUPYTER_PATH"] = _kernelspec_dir() + (os.pathsep + path if path else "")
    pp = os.environ.get("PYTHONPATH")
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + pp if pp else "")
    return env


def find_notebooks(names=()) -> list[Path]:
    """All notebooks in notebooks/ (sorted), or those whose file name starts with one of ``names``."""
    found = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
    if not names:
        return found
    chosen = [p for p in found if any(p.name.startswith(n) or p.stem == n for n in names)]
    missing = [n for n in names if not any(p.name.startswith(n) or p.stem == n for p in found)]
    if missing:
        raise SystemExit(f"no notebook matches {missing}; have {[p.name for p in found]}")
    return chosen


def run_notebook(path: Path, *, timeout: int = 3600, save_dir: Path | None = None, check_figures: bool = True,
                 save_failed: bool = True):
    """Execute one notebook in a fresh kernel; returns (ok, seconds, error message or None).

    ``save_dir``: write the executed notebook there (``save_failed=False``:
    only if it ran). The kernel named KERNEL_NAME must be findable: apply
    ``kernel_environment()`` to ``os.environ`` first (``main`` does)."""
    import nbformat
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError, CellTimeoutError, DeadKernelError

    nb = nbformat.read(path, as_version=4)
    if check_figures:
        nb.cells.insert(0, nbformat.v4.new_code_cell(FIGURE_CHECK))
        nb.cells.append(nbformat.v4.new_code_cell(FIGURE_ASSERT))
    client = NotebookClient(
        nb,
        timeout=timeout,
        kernel_name=KERNEL_NAME,
        resources={"metadata": {"path": str(path.parent)}},
        record_timing=False,  # no per-cell timestamps in the saved notebook
    )
    t0 = time.perf_counter()
    error = None
    try:
        client.execute()
    except (CellExecutionError, CellTimeoutError, DeadKernelError) as e:
        error = str(e)
    seconds = time.perf_counter() - t0
    if save_dir is not None and (save_failed or error is None):
        save_dir.mkdir(parents=True, exist_ok=True)
        if check_figures:
            nb.cells = nb.cells[1:-1]
        count = 0
        for cell in nb.cells:
            if cell.cell_type == "code":
                cell.outputs = _coalesce_streams(cell.outputs)
        for cell in nb.cells:  # numbered from 1 without the injected check cell
            if cell.cell_type == "code" and cell.get("execution_count") is not None:
                count += 1
                cell.execution_count = count
                for out in cell.outputs:
                    if "execution_count" in out:
                        out["execution_count"] = count
        nbformat.write(nb, save_dir / path.name)
    return error is None, seconds, error


def _coalesce_streams(outputs):
    """Consecutive stream outputs of one name merged, and each line cut to
    what follows its last carriage return: a progress bar saves as its final
    state, as a live frontend shows it."""
    merged = []
    for out in outputs:
        if (out.get("output_type") == "stream" and merged and merged[-1].get("output_type") == "stream"
                and merged[-1]["name"] == out["name"]):
            merged[-1]["text"] += out["text"]
        else:
            merged.append(out)
    for out in merged:
        if out.get("output_type") == "stream" and "\r" in out["text"]:
            out["text"] = "\n".join(line.rsplit("\r", 1)[-1] for line in out["text"].split("\n"))
    return merged


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help="notebook name prefixes (default: all in notebooks/)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--small", dest="small", action="store_true", default=None, help="set TEMPORL_SMALL=1")
    mode.add_argument("--full", dest="small", action="store_false", help="set TEMPORL_SMALL=0")
    parser.add_argument("--timeout", type=int, default=3600, help="seconds per cell (default 3600)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--save", type=Path, default=None, help="write the executed notebooks here")
    where.add_argument("--inplace", action="store_true",
                       help="write each notebook that ran back into notebooks/ with its outputs, at the real settings "
                            "(TEMPORL_SMALL=0; make notebooks)")
    parser.add_argument("--no-figure-check", action="store_true", help="skip the labels-and-titles check")
    args = parser.parse_args(argv)
    if args.inplace:
        if args.small:
            parser.error("--inplace saves the committed notebooks, which show the real settings: drop --small "
                         "(small budgets only check the code path; keep their outputs with --save DIR)")
        args.small = False

    notebooks = find_notebooks(args.names)
    if not notebooks:
        print(f"no notebooks in {NOTEBOOK_DIR}", file=sys.stderr)
        return 1
    os.environ.update(kernel_environment(args.small))
    print(f"TEMPORL_SMALL={os.environ.get('TEMPORL_SMALL', '')!r}; kernel {sys.executable}", flush=True)

    failures, total = [], time.perf_counter()
    for path in notebooks:
        print(f"{path.name} ...", end=" ", flush=True)
        ok, seconds, error = run_notebook(
            path, timeout=args.timeout, save_dir=NOTEBOOK_DIR if args.inplace else args.save,
            check_figures=not args.no_figure_check, save_failed=not args.inplace,
        )
        print(f"{'ok' if ok else 'FAILED'} in {seconds:.1f} s", flush=True)
        if not ok:
            failures.append(path.name)
            print(error, file=sys.stderr, flush=True)
    print(f"{len(notebooks) - len(failures)}/{len(notebooks)} notebooks ran in {time.perf_counter() - total:.1f} s")
    if failures:
        print(f"failed: {', '.join(failures)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
