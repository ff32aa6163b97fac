"""The model's optimum x*(xi) over the laser grid, as a table and a figure.

    python -m experiments.optimum_table                        # results/optimum, embedded spectrum
    python -m experiments.optimum_table --spectrum S.csv --gain G.txt --out runs/optimum-measured

The grid is the one the robust-control study evaluates on: B in {1, 1.5, 2, 2.5,
3, 3.5} rad x compressor GDD in {-287, -277, -267.422, -257, -247} ps^2
(compressor TOD and FOD nominal). Every cell's x*, the state reaching it, its
FWHM and L1, and L1* (``temporl_jax.optimum.find_optimum``, one jit for all
30 cells) go to ``summary.json`` with the call's wall time, split into
compile and run, its CPU time and the machine's load average (``--note``:
what else ran); ``table.md`` and ``figures/x_star.png`` show them. Agents'
results are quoted as x_T / x*(xi) against this file: ``env_x_star`` gives
x* for any environment (this table's cell where it has the laser, else
computed once and cached), and the sweep's summary and report use it.
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import time

B_GRID = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5)
COMPRESSOR_GDD_GRID = (-287.0, -277.0, -267.422, -257.0, -247.0)


def compute(spectrum_path=None, gain_path=None) -> dict:
    import jax
    import numpy as np

    from temporl_jax import physics as P
    from temporl_jax.optimum import laser_grid, timed_find_optimum
    from temporl_jax.spectra import default_spectrum, load_spectrum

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
    for r in summary["rows"]:
        if abs(r["b_integral"] - b_integral) < 1e-9 and abs(r["compressor_gdd_ps2"] - compressor_gdd_ps2) < 1e-6:
            return r
    return None


# The committed table, wherever the process runs from.
COMMITTED = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "results", "optimum",
                         "summary.json")
_LASER_FIELDS = ("b_integral", "compressor_gdd_ps2", "compressor_tod_ps3", "compressor_fod_ps4")


def _fingerprint(model) -> str:
    """What x* depends on in a PulseModel: the amplified spectrum and its frequency grid."""
    import hashlib

    import numpy as np

    h = hashlib.sha1()
    for a in (model.amplitude, model.omega_ps):
        h.update(np.ascontiguousarray(np.asarray(a, np.float32)).tobytes())
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=None)
def _default_fingerprint() -> str:
    from temporl_jax import physics as P
    from temporl_jax.spectra import default_spectrum

    return _fingerprint(P.build_pulse_model(default_spectrum()))


def env_x_star(env_id: str, env_kwargs: dict | None = None, *, table: str | None = COMMITTED,
               cache: str | None = None, log=print) -> dict:
    """x* for an environment's laser, spectrum and knob bounds, for quoting x_T / x*.

    Read from the committed ``table`` when the environment uses the embedded
    spectrum, the default knob bounds and a laser on the table's grid (compressor
    TOD and FOD nominal); else from ``cache`` (a JSON file of earlier answers,
    keyed by all of these) or computed once with ``find_optimum`` and added to
    it. Returns ``{"x_star", "source", "laser", ...}``; ``x_star`` is None (and
    ``source`` says why) for environments without a laser (probes) or whose
    laser drifts within an episode (no single optimum)."""
    import numpy as np

    import temporl_jax
    from temporl_jax import constants as K
    from temporl_jax.files import read_json, write_json

    _, params = temporl_jax.make(env_id, **(env_kwargs or {}))
    if getattr(params, "laser", None) is None or getattr(params, "model", None) is None:
        return {"x_star": None, "source": f"{env_id} has no laser"}
    laser = {k: float(getattr(params.laser, k)) for k in _LASER_FIELDS}
    if getattr(params, "xi_low", None) is not None:
        return {"x_star": None, "source": "the laser drifts within an episode: no single x*", "laser": laser}
    low = [float(v) for v in np.asarray(params.bounds_low_ps)]
    high = [float(v) for v in np.asarray(params.bounds_high_ps)]
    spectrum = _fingerprint(params.model)
    if table and os.path.exists(table) and np.allclose(low, K.BOUNDS_LOW_PS, rtol=1e-6) \
            and np.allclose(high, K.BOUNDS_HIGH_PS, rtol=1e-6):
        summary = read_json(table)
        row = lookup(summary, laser["b_integral"], laser["compressor_gdd_ps2"])
        if row is not None and summary.get("spectrum") == "embedded default" \
                and np.isclose(row["compressor_tod_ps3"], laser["compressor_tod_ps3"], rtol=1e-6) \
                and np.isclose(row["compressor_fod_ps4"], laser["compressor_fod_ps4"], rtol=1e-6) \
                and spectrum == _default_fingerprint():
            source = "results/optimum/summary.json" if os.path.abspath(table) == COMMITTED else table
            return {"x_star": row["x_star"], "source": source, "laser": laser, "spectrum": "embedded default",
                    "state": row["state"], "fwhm_ps": row["fwhm_ps"]}
    key = {"laser": laser, "bounds_low_ps": low, "bounds_high_ps": high, "spectrum_sha1": spectrum}
    entries = read_json(cache).get("entries", []) if cache and os.path.exists(cache) else []
    for e in entries:
        if e.get("key") == key:
            return dict(e["result"], source=cache)
    from temporl_jax.optimum import find_optimum

    t0 = time.perf_counter()
    opt = find_optimum(params.model, params.laser, bounds_low_ps=params.bounds_low_ps,
                       bounds_high_ps=params.bounds_high_ps)
    result = {"x_star": float(opt.x_star), "laser": laser, "spectrum": spectrum,
              "state": [float(v) for v in np.asarray(opt.state)], "fwhm_ps": float(opt.fwhm_ps),
              "wall_s": time.perf_counter() - t0}
    log(f"x* = {result['x_star']:.4f} for {env_id} {env_kwargs or {}} ({result['wall_s']:.1f} s, find_optimum)")
    if cache:
        write_json(cache, {"entries": entries + [{"key": key, "env_id": env_id, "result": result}]})
    return dict(result, source=cache or "temporl_jax.optimum.find_optimum")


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


def x_star_figure(summary: dict, plt):
    """Left: x*(xi) over B x compressor GDD; right: the stretcher GDD at x*."""
    import numpy as np

    bs, gs = summary["b_grid"], summary["compressor_gdd_grid_ps2"]
    x = np.array([[lookup(summary, b, g)["x_star"] for g in gs] for b in bs])
    gdd_knob = np.array([[lookup(summary, b, g)["knobs_ps"][0] for g in gs] for b in bs])
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    im = axes[0].imshow(x, origin="lower", aspect="auto", cmap="viridis")
    for (i, j), v in np.ndenumerate(x):
        axes[0].text(j, i, f"{v:.3f}", ha="center", va="center", color="w" if v < x.mean() else "k", fontsize=8)
    axes[0].set(xticks=range(len(gs)), xticklabels=[f"{g:g}" for g in gs], yticks=range(len(bs)),
                yticklabels=[f"{b:g}" for b in bs], xlabel="compressor GDD (ps$^2$)", ylabel="B-integral (rad)",
                title="x* = max over the cube of PI / PI$_{TL}$")
    axes[0].grid(False)
    fig.colorbar(im, ax=axes[0], label="x*")
    for i, b in enumerate(bs):
        axes[1].plot(gs, gdd_knob[i], "o-", label=f"B = {b:g} rad")
    axes[1].set(xlabel="compressor GDD (ps$^2$)", ylabel="stretcher GDD at x* (ps$^2$)",
                title="The best GDD knob follows the compressor")
    axes[1].legend(fontsize=8)
    return fig


def figure(summary: dict, path: str):
    from experiments.reports import figures

    figures.save(x_star_figure(summary, figures.pyplot()), path, dpi=110, tight=False)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.optimum_table", description=__doc__,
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
    from temporl_jax.files import write_atomic, write_json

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
