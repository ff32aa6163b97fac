"""The model's optimum x*(xi) over the laser grid, as a table and a figure.

    python -m experiments.optimum_table                        # results/optimum, embedded spectrum
    python -m experiments.optimum_table --spectrum S.csv --gain G.txt --out runs/optimum-measured

The grid is the one the robust-control study evaluates on: B in {1, 1.5, 2, 2.5,
3, 3.5} rad x compressor GDD in {-287, -277, -267.422, -257, -247} ps^2
(compressor TOD and FOD nominal), ``temporl_jax.physics.ranges.OPTIMUM_*``: the
training range's corners and inner points. Every cell's x*, the state reaching it, its
FWHM and L1, and L1* (``temporl_jax.physics.optimum.find_optimum``, one jit for all
30 cells) go to ``summary.json`` with the call's wall time, split into
compile and run, its CPU time and the machine's load average (``--note``:
what else ran); ``table.md`` and ``figures/x_star.png`` show them. Agents'
results are quoted as x_T / x*(xi) against this file:
``temporl_jax.physics.optimum.x_star_lookup`` reads it (the sweep's summary through
``experiments.engine.summary.env_x_star``, the robust study per cell), and
``figures/x_star.png`` is ``experiments.reports.robust.x_star_figure``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

from experiments.reports.robust import cell_row, x_star_figure
from temporl_jax.runtime.arguments import ArgumentParser
from temporl_jax.physics.ranges import OPTIMUM_B_GRID_RAD as B_GRID
from temporl_jax.physics.ranges import OPTIMUM_COMPRESSOR_GDD_GRID_PS2 as COMPRESSOR_GDD_GRID
_ROW_NUMBERS = ("b_integral", "compressor_gdd_ps2", "x_star", "fwhm_ps")


def read_table(path: str) -> dict:
    """An x*(xi) table (this study's summary.json format) read from ``path``;
    ``experiments.engine.folder.FormatError`` naming the file (and the row)
    where it is not readable JSON or not such a table."""
    import math

    from experiments.engine.folder import FormatError
    from temporl_jax.runtime.files import read_json

    try:
        table = read_json(path)
    except FileNotFoundError:
        raise FormatError(f"{path}: no such x* table (--optimum FILE, or 'none' to compute every cell)") from None
    except (OSError, ValueError) as e:
        raise FormatError(f"{path}: not a readable x* table ({type(e).__name__}: {e})") from None
    rows = table.get("rows") if isinstance(table, dict) else None
    if not isinstance(rows, list):
        raise FormatError(f"{path}: an x* table is a JSON object with a list of 'rows' "
                          "(python -m experiments.optimum_table writes one)")
    for i, r in enumerate(rows):
        ok = isinstance(r, dict) and all(isinstance(r.get(k), (int, float)) and not isinstance(r.get(k), bool)
                                         and math.isfinite(r[k]) for k in _ROW_NUMBERS)
        state = r.get("state") if isinstance(r, dict) else None
        if not ok or not (isinstance(state, list) and len(state) == 3):
            raise FormatError(f"{path}: row {i} is not an x* row (finite {', '.join(_ROW_NUMBERS)} and a 3-knob "
                              "state)")
    return table


def compute(spectrum_path=None, gain_path=None) -> dict:
    import jax

    from temporl_jax.physics import pulse as P
    from temporl_jax.physics.optimum import laser_grid, timed_find_optimum
    from temporl_jax.physics.spectra import default_spectrum, load_spectrum

    spectrum = load_spectrum(spectrum_path, gain_path) if spectrum_path else default_spectrum()
    model = P.build_pulse_model(spectrum)
    lasers = laser_grid(B_GRID, COMPRESSOR_GDD_GRID)
    import resource

    cpu = lambda: sum(getattr(resource.getrusage(resource.RUSAGE_SELF), f) for f in ("ru_utime", "ru_stime"))
    load_before, cpu0 = os.getloadavg()[0], cpu()
    t0 = time.perf_counter()
    opt, times = timed_find_optimum(model, lasers)
    wall = time.perf_counter() - t0
    load_after, cpu_s = os.getloadavg()[0], cpu() - cpu0
    rows = []
    for i, b in enumerate(B_GRID):
        for j, g in enumerate(COMPRESSOR_GDD_GRID):
            rows.append({
                "b_integral": b, "compressor_gdd_ps2": g,
                "compressor_tod_ps3": float(lasers.compressor_tod_ps3[i, j]),
                "compressor_fod_ps4": float(lasers.compressor_fod_ps4[i, j]),
                "x_star": float(opt.x_star[i, j]),
                "state": [float(v) for v in opt.state[i, j]],
                "knobs_ps": [float(v) for v in opt.knobs_ps[i, j]],
                "fwhm_ps": float(opt.fwhm_ps[i, j]), "l1": float(opt.l1[i, j]),
                "l1_min": float(opt.l1_min[i, j]),
            })
    return {
        "spectrum": "embedded default" if spectrum_path is None else os.path.basename(spectrum_path),
        "b_grid": list(B_GRID), "compressor_gdd_grid_ps2": list(COMPRESSOR_GDD_GRID),
        "wall_s": wall, "compile_s": times["compile_s"], "run_s": times["run_s"], "cpu_s": cpu_s,
        "load_average_1min": [load_before, load_after], "cpu_count": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "jax": jax.__version__, "x64": bool(jax.config.jax_enable_x64),
        "rows": rows,
    }


def lookup(summary: dict, b_integral: float, compressor_gdd_ps2: float) -> dict | None:
    """The row of ``summary`` for a laser cell (None when it is not on the grid)."""
    return cell_row(summary, b_integral, compressor_gdd_ps2)


def env_x_star(env_id: str, env_kwargs: dict | None = None, **kw) -> dict:
    """x* for an environment's laser (``experiments.engine.summary.env_x_star``,
    on ``temporl_jax.physics.optimum.x_star_lookup``): the sweep summary's quote."""
    from experiments.engine.summary import env_x_star as summary_x_star

    return summary_x_star(env_id, env_kwargs, **kw)


def table_md(summary: dict) -> str:
    gdds = summary["compressor_gdd_grid_ps2"]
    head = "| B (rad) \\ compressor GDD (ps^2) | " + " | ".join(f"{g:g}" for g in gdds) + " |"
    lines = [f"# The model's optimum x*(xi) ({summary['spectrum']} spectrum)", "",
             "x* = best peak-intensity ratio over the control cube; below it, L1* = smallest L1.", "",
             head, "|---" * (len(gdds) + 1) + "|"]
    for b in summary["b_grid"]:
        cells = [lookup(summary, b, g) for g in gdds]
        lines.append(f"| {b:g} | " + " | ".join(f"{c['x_star']:.4f}" for c in cells) + " |")
    lines += ["", "L1*:", "", head, "|---" * (len(gdds) + 1) + "|"]
    for b in summary["b_grid"]:
        cells = [lookup(summary, b, g) for g in gdds]
        lines.append(f"| {b:g} | " + " | ".join(f"{c['l1_min']:.3f}" for c in cells) + " |")
    lines += ["", "x* is precise to ~3e-4 (relative): the crest has kinks, and searches that differ only in float "
              "rounding differ by that much. L1* at B = 1 is the least certain figure: the L1 landscape is "
              "multimodal there (a search seeded from a grid rather than from the x* crest found values 0.06-0.27 "
              "higher).",
              "", _timing_line(summary) + (f" {summary['note']}" if summary.get("note") else ""),
              "Regenerate: `python -m experiments.optimum_table`.", ""]
    return "\n".join(lines)


def _timing_line(summary: dict) -> str:
    n, prec = len(summary["rows"]), "float64" if summary["x64"] else "float32"
    if "compile_s" not in summary:  # tables written before the split was recorded
        return f"All {n} cells in one call: {summary['wall_s']:.1f} s (jax {summary['jax']}, {prec})."
    load = summary.get("load_average_1min") or [float("nan")] * 2
    return (f"All {n} cells in one call (`find_optimum`, one jitted program): {summary['wall_s']:.1f} s = "
            f"compile {summary['compile_s']:.1f} s + run {summary['run_s']:.1f} s, on {summary.get('cpu_count', '?')} "
            f"CPUs ({summary.get('processor', '?')}); it had {summary.get('cpu_s', float('nan')):.0f} CPU-seconds "
            f"({summary.get('cpu_s', float('nan')) / summary['wall_s']:.2f} cores on average), 1-minute load average "
            f"{load[0]:.1f} before and {load[1]:.1f} after (jax {summary['jax']}, {prec}).")


def figure(summary: dict, path: str):
    from experiments.reports import figures

    figures.save(x_star_figure(summary, figures.pyplot()), path, dpi=110, tight=False)


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m experiments.optimum_table", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results/optimum", metavar="DIR", help="output folder (default results/optimum)")
    p.add_argument("--spectrum", metavar="FILE", help="measured spectrum CSV (default: the embedded fit)")
    p.add_argument("--gain", metavar="FILE", help="measured gain file")
    p.add_argument("--note", metavar="TEXT", help="what else ran on the machine meanwhile (kept beside the timing)")
    args = p.parse_args(argv)
    if bool(args.spectrum) != bool(args.gain):
        p.error("give both --spectrum and --gain")
    import temporl_jax

    temporl_jax.configure_cpu()
    from temporl_jax.runtime.files import write_atomic, write_json

    summary = compute(args.spectrum, args.gain)
    import shlex
    import sys

    given = sys.argv[1:] if argv is None else list(argv)
    summary["command"] = " ".join(["python -m experiments.optimum_table", *map(shlex.quote, given)])
    if args.note:
        summary["note"] = args.note
    write_json(os.path.join(args.out, "summary.json"), summary)
    write_atomic(os.path.join(args.out, "table.md"), table_md(summary))
    figure(summary, os.path.join(args.out, "figures", "x_star.png"))
    print(table_md(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
