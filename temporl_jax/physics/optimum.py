"""The model's own optimum over the control cube, for any laser setting.

Every result should be measured against the best the stretcher can do for the
laser at hand: x* = max over the cube of the peak-intensity ratio x, and
L1* = min of the L1 to the target (MDP-1's optimum). Both move with the laser
parameters xi = (B, compressor GDD, TOD, FOD): x* is 0.8697 at the nominal
B = 2 and 0.957 at B = 1.

The landscape (probed on the 30-cell table's lasers): x is a sharp, narrow
crest in (GDD, TOD) -- a ridge ~1e-3 wide in normalised GDD with a kink in
TOD, where a step of 1e-4 costs ~0.3 % of x -- and nearly flat along FOD:
along the crest x varies by < 1 % over the whole FOD range at B = 1 and
< 0.1 % at B >= 2, with a dip or two in between, and its maximum is nearly
always on a face (FOD 0; FOD 1 at B = 1.5). Where the crest lies in (GDD,
TOD) barely depends on FOD (~1e-4 over the range). Along the crest the FOD
gradient is tiny and flips sign as the iterates cross the kink, so an
ascent free in FOD drifts off a face into a dip rather than travelling to
the best FOD.

Method, in one jitted program for every laser setting and start at once:

1. score a ``grid`` x ``grid`` (GDD, TOD) grid at mid FOD (forward passes
   only) and keep its best cell, on the flanks of the crest;
2. from that cell, at ``starts`` FOD levels evenly spaced over [0, 1] (both
   faces included), projected Adam ascent of x in (GDD, TOD) with FOD held
   at its level: ``steps`` steps in normalised units, cosine-decayed to
   1/1000, low momentum (b1 = 0.5: no overshooting the crest), clipped
   back into [0, 1]^3 after each step; the best state seen counts;
3. from the best of those, a short ascent free in all three knobs
   (``steps // 3`` steps, 1/5 of the step size), for an optimum between
   two levels;
4. L1*: projected Adam descent of L1 (``l1_steps``, 0.3 of the step size)
   from every end point of 2, free in all three knobs (the L1 optimum lies
   close to x's: the shortest pulses), keeping the best L1 seen, the starts
   included.

On the measured spectrum at B = 2 this gives x* = 0.8697 at (0.512, 0.497,
0.531), L1* = 3.224 (PHYSICS.md 12). Against a denser reference (21 FOD
levels, 200 steps each, from the old table's crest points) the default
search is within 6e-4 of x* on every cell of the 30-cell table, and mostly
within 1e-5; two searches that differ only in float rounding differ by up to
~3e-4 (the kinks): that is the precision of x* here.

Speed. jaxlib 0.11's CPU FFTs fan out into XLA's intra-op thread pool and
then block until their pieces finish; when two FFTs run at once (XLA runs
independent operations of one program concurrently) and hold every worker,
the process hangs at 0 % CPU (seen here: one 30-setting call in three, and
in a prototype of a single stage). The program is therefore compiled with
``xla_cpu_multi_thread_eigen=false`` (``jax.jit``'s ``compiler_options``, on
the CPU backend only): each FFT runs on one thread, which cannot wait for
another, while XLA still spreads the elementwise kernels over the cores (same
CPU time per evaluation, measured). That is what allows the one program.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from temporl_jax.physics import constants as K
from temporl_jax.physics.pulse import LaserParams, PulseModel, denormalise, pulse_metrics
from temporl_jax.physics.xi import XI_NAMES as LASER_FIELDS  # the x* tables' name for xi's fields

__all__ = ["Optimum", "find_optimum", "timed_find_optimum", "laser_grid", "XStar", "x_star_lookup",
           "spectrum_fingerprint", "table_row", "LASER_FIELDS"]

# The polish (3) and the L1 descent (4) start near their optimum: smaller steps.
POLISH_LEARNING_RATE_FACTOR = 0.2
L1_LEARNING_RATE_FACTOR = 0.3


class Optimum(NamedTuple):
    """The optimum for each laser setting (leading axes of the LaserParams)."""

    x_star: jax.Array  # best peak-intensity ratio x = PI / PI_TL
    state: jax.Array  # (..., 3) its normalised knobs in [0, 1]^3
    knobs_ps: jax.Array  # (..., 3) its GDD ps^2, TOD ps^3, FOD ps^4
    fwhm_ps: jax.Array  # FWHM at the x* state
    l1: jax.Array  # L1 to the target at the x* state
    l1_min: jax.Array  # L1* = smallest L1 over the cube
    l1_min_state: jax.Array  # (..., 3) where L1* is reached


def _ascend(objective, lasers, starts, steps: int, learning_rate: float, *, b1: float = 0.9, scale=(1.0, 1.0, 1.0)):
    """Projected Adam ascent of ``objective(laser, state)`` from every start:
    ``lasers`` and ``starts`` share their leading axis (one row per start).
    ``scale`` multiplies each knob's Adam step. Returns the best state seen on
    each row (the start included) and its value."""
    # Large steps first, to reach the crest and travel along the flat
    # directions (x barely depends on FOD), then small ones, for its tip.
    opt = optax.adam(optax.cosine_decay_schedule(learning_rate, steps, alpha=1e-3), b1=b1)
    value_and_grad = jax.vmap(jax.value_and_grad(objective, argnums=1))
    scale = jnp.asarray(scale, starts.dtype)

    def body(carry, _):
        s, opt_state, best_s, best_v = carry
        v, g = value_and_grad(lasers, s)
        improved = v > best_v  # keep the best state seen: Adam may overshoot
        best_s = jnp.where(improved[:, None], s, best_s)
        best_v = jnp.where(improved, v, best_v)
        updates, opt_state = opt.update(-g, opt_state, s)
        s = jnp.clip(s + scale * updates, 0.0, 1.0)
        return (s, opt_state, best_s, best_v), None

    v0 = jnp.full(starts.shape[:1], -jnp.inf, starts.dtype)
    init = (starts, opt.init(starts), starts, v0)
    (s, _, best_s, best_v), _ = jax.lax.scan(body, init, None, length=steps)
    v_last = jax.vmap(objective)(lasers, s)
    return jnp.where((v_last > best_v)[:, None], s, best_s), jnp.maximum(v_last, best_v)


def _objective(model, low, high, kind: str):
    """kind "x": x (maximised); "l1": -L1 (maximised)."""
    if kind == "x":
        return lambda laser, state: pulse_metrics(model, laser, denormalise(state, low, high),
                                                  with_l1=False, with_fwhm=False).x
    return lambda laser, state: -pulse_metrics(model, laser, denormalise(state, low, high), with_fwhm=False).l1


def _grid_cells(n: int, fod: float, dtype) -> jax.Array:
    """Cell centres of an n x n (GDD, TOD) grid at one FOD: (n * n, 3)."""
    a = (np.arange(n) + 0.5) / n
    g, t = np.meshgrid(a, a, indexing="ij")
    return jnp.asarray(np.stack([g.ravel(), t.ravel(), np.full(n * n, fod)], -1), dtype)


def _search(model, lasers, low, high, grid, starts, steps, learning_rate, l1_steps) -> Optimum:
    """The optimum for a flat batch of laser settings (leading axis L)."""
    dtype = low.dtype
    n = lasers.b_integral.shape[0]
    x_of, l1_of = _objective(model, low, high, "x"), _objective(model, low, high, "l1")
    # 1. the best (GDD, TOD) cell at mid FOD, per laser
    cells = _grid_cells(grid, 0.5, dtype)
    score = jax.vmap(lambda laser: jax.lax.map(lambda s: x_of(laser, s), cells, batch_size=128))(lasers)
    best_cell = cells[jnp.argmax(score, axis=1)]  # (L, 3)
    # 2. x ascent in (GDD, TOD) from that cell at `starts` FOD levels, FOD held
    levels = jnp.asarray(np.linspace(0.0, 1.0, starts) if starts > 1 else [0.5], dtype)
    seeds = jnp.concatenate([jnp.repeat(best_cell[:, None, :2], starts, 1),
                             jnp.broadcast_to(levels[None, :, None], (n, starts, 1))], -1).reshape(n * starts, 3)
    rows = jax.tree.map(lambda x: jnp.repeat(x, starts, axis=0), lasers)  # one per start

    def pick(s, v):  # the best start of each laser
        i = jnp.argmax(v.reshape(n, starts), 1)
        return jnp.take_along_axis(s.reshape(n, starts, 3), i[:, None, None], 1)[:, 0], jnp.max(v.reshape(n, starts), 1)

    s_lv, v_lv = _ascend(x_of, rows, seeds, steps, learning_rate, b1=0.5, scale=(1.0, 1.0, 0.0))
    # 3. polish the best level, free in all three knobs
    s_x, _ = _ascend(x_of, lasers, pick(s_lv, v_lv)[0], max(1, steps // 3),
                     learning_rate * POLISH_LEARNING_RATE_FACTOR, b1=0.5)
    # 4. L1 descent from every end point of 2
    s_l1, v_l1 = pick(*_ascend(l1_of, rows, s_lv, l1_steps, learning_rate * L1_LEARNING_RATE_FACTOR, b1=0.5))
    m = jax.vmap(lambda laser, s: pulse_metrics(model, laser, denormalise(s, low, high)))(lasers, s_x)
    return Optimum(x_star=m.x, state=s_x, knobs_ps=denormalise(s_x, low, high), fwhm_ps=m.fwhm_ps,
                   l1=m.l1, l1_min=-v_l1, l1_min_state=s_l1)


@functools.lru_cache(maxsize=None)
def _program(backend: str):
    """``_search`` jitted; on the CPU compiled with single-threaded FFTs (module docstring)."""
    options = {"xla_cpu_multi_thread_eigen": False} if backend == "cpu" else None
    return jax.jit(_search, static_argnums=(4, 5, 6, 7, 8), compiler_options=options)


def _prepare(model, laser, bounds_low_ps, bounds_high_ps, grid, starts, steps, learning_rate, l1_steps):
    """Checked settings and the flat batch: (jitted program, its arguments, batch shape)."""
    l1_steps = max(1, steps // 2) if l1_steps is None and isinstance(steps, (int, np.integer)) else l1_steps
    for name, v, lo in (("grid", grid, 2), ("starts", starts, 1), ("steps", steps, 1), ("l1_steps", l1_steps, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    if not (isinstance(learning_rate, (int, float)) and np.isfinite(learning_rate) and learning_rate > 0):
        raise ValueError(f"learning_rate must be a finite number > 0, got {learning_rate!r}")
    laser = LaserParams() if laser is None else laser
    leaves = [jnp.asarray(x) for x in jax.tree.leaves(laser)]
    batch = jnp.broadcast_shapes(*[x.shape for x in leaves])
    dtype = jnp.zeros(()).dtype
    laser = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, dtype), batch), laser)
    flat = jax.tree.map(lambda x: x.reshape(-1), laser)
    args = (model, flat, jnp.asarray(bounds_low_ps, dtype), jnp.asarray(bounds_high_ps, dtype), int(grid),
            int(starts), int(steps), float(learning_rate), int(l1_steps))
    return _program(jax.default_backend()), args, batch


def find_optimum(
    model: PulseModel,
    laser: LaserParams | None = None,
    *,
    bounds_low_ps=K.BOUNDS_LOW_PS,
    bounds_high_ps=K.BOUNDS_HIGH_PS,
    grid: int = 15,
    starts: int = 6,
    steps: int = 100,
    learning_rate: float = 0.01,
    l1_steps: int | None = None,
) -> Optimum:
    """x*, its state, FWHM and L1, and L1* for every laser setting in ``laser``.

    ``laser``: LaserParams whose leaves share leading batch axes (e.g. built by
    ``laser_grid``); default: the nominal laser. ``grid`` (points per axis of
    the (GDD, TOD) grid), ``starts`` (FOD levels), ``steps`` (of the x
    ascent), ``l1_steps`` (of the L1 descent; default ``steps // 2``) and
    ``learning_rate`` (the first Adam step size in normalised units,
    cosine-decayed to 1/1000 of it; 0.3 of it for L1) set the search (module
    docstring): its cost is about grid^2 + 1.75 (starts (steps + l1_steps) +
    steps / 3) evaluations of the model per setting (a value and its gradient
    cost ~1.75 evaluations). Returns an Optimum with the same leading axes."""
    program, args, batch = _prepare(model, laser, bounds_low_ps, bounds_high_ps, grid, starts, steps,
                                    learning_rate, l1_steps)
    return jax.tree.map(lambda x: x.reshape(batch + x.shape[1:]), program(*args))


def timed_find_optimum(model: PulseModel, laser: LaserParams | None = None, **search):
    """``find_optimum`` compiled ahead of time, to time its two parts:
    (Optimum, {"compile_s": ..., "run_s": ...}) (``search``: find_optimum's
    keywords). The run is timed to the results on the host."""
    import time

    kw = dict(bounds_low_ps=K.BOUNDS_LOW_PS, bounds_high_ps=K.BOUNDS_HIGH_PS, grid=15, starts=6, steps=100,
              learning_rate=0.01, l1_steps=None)
    unknown = set(search) - set(kw)
    if unknown:
        raise TypeError(f"unknown search settings {sorted(unknown)}")
    kw.update(search)
    program, args, batch = _prepare(model, laser, **kw)
    t0 = time.perf_counter()
    compiled = program.lower(*args).compile()
    t1 = time.perf_counter()
    out = jax.device_get(compiled(*args[:4]))
    t2 = time.perf_counter()
    out = jax.tree.map(lambda x: np.asarray(x).reshape(batch + x.shape[1:]), out)
    return out, {"compile_s": t1 - t0, "run_s": t2 - t1}


def laser_grid(b_integrals, compressor_gdds_ps2, base: LaserParams | None = None) -> LaserParams:
    """LaserParams on the (B, compressor GDD) grid, shape (len(B), len(GDD));
    compressor TOD and FOD from ``base`` (default: nominal)."""
    base = LaserParams() if base is None else base
    b, g = np.meshgrid(np.asarray(b_integrals, float), np.asarray(compressor_gdds_ps2, float), indexing="ij")
    return LaserParams(
        b_integral=jnp.asarray(b),
        compressor_gdd_ps2=jnp.asarray(g),
        compressor_tod_ps3=jnp.full(b.shape, base.compressor_tod_ps3),
        compressor_fod_ps4=jnp.full(b.shape, base.compressor_fod_ps4),
    )


# ------------------------------------------------------- x* with a table and a cache


class XStar(NamedTuple):
    """x* per laser setting (host numpy, float64 holding the search's float32
    values), with the leading axes of the lasers asked for."""

    x_star: np.ndarray
    state: np.ndarray  # (..., 3) normalised knobs in [0, 1]^3
    knobs_ps: np.ndarray  # (..., 3) GDD ps^2, TOD ps^3, FOD ps^4
    fwhm_ps: np.ndarray
    l1: np.ndarray  # L1 at the x* state (nan where the source does not hold it)
    l1_min: np.ndarray  # L1* (nan where the source does not hold it)
    source: np.ndarray  # str: "table", "cache" or "computed"


def spectrum_fingerprint(model: PulseModel) -> str:
    """What x* depends on in a PulseModel: its amplified spectrum and frequency
    grid (16 hex digits of a SHA-1 of both as float32: x64 or not, the same)."""
    import hashlib

    h = hashlib.sha1()
    for a in (model.amplitude, model.omega_ps):
        h.update(np.ascontiguousarray(np.asarray(a, np.float32)).tobytes())
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=None)
def _embedded_fingerprint() -> str:
    from temporl_jax.physics.pulse import build_pulse_model
    from temporl_jax.physics.spectra import default_spectrum

    return spectrum_fingerprint(build_pulse_model(default_spectrum()))


def table_row(table: dict, laser: dict) -> dict | None:
    """The row of an x* table (``experiments.optimum_table``'s summary.json
    format: ``{"rows": [{"b_integral", "compressor_gdd_ps2", ..., "x_star",
    "state", "fwhm_ps"}, ...]}``) for a laser given as a dict of
    ``LASER_FIELDS``; None when the table does not hold it. B, TOD and FOD
    match to 1e-6 relative, compressor GDD to 1e-4 ps^2 (float32 holds
    -267.422 as -267.4219971; a row without TOD or FOD holds the nominal ones)."""
    nominal = dict(zip(LASER_FIELDS[2:], K.COMPRESSOR_PS[1:]))
    for r in table.get("rows", []):
        if np.isclose(r["b_integral"], laser["b_integral"], rtol=1e-6, atol=0) \
                and abs(r["compressor_gdd_ps2"] - laser["compressor_gdd_ps2"]) < 1e-4 \
                and all(np.isclose(r.get(k, nominal[k]), laser[k], rtol=1e-6, atol=0) for k in LASER_FIELDS[2:]):
            return r
    return None


def _table_fingerprint(table: dict) -> str | None:
    """The spectrum a table was computed on: its ``spectrum_sha1`` where it
    records one, the embedded spectrum's for a table of "embedded default",
    else None (a table that cannot say which spectrum it holds is not used)."""
    if table.get("spectrum_sha1"):
        return str(table["spectrum_sha1"])
    return _embedded_fingerprint() if table.get("spectrum") == "embedded default" else None


def _read_cache(path: str) -> list:
    """The entries of an x* cache file; ValueError naming the file when it is not one."""
    import os

    from temporl_jax.runtime.files import read_json

    if not os.path.exists(path):
        return []
    try:
        data = read_json(path)
    except (OSError, ValueError) as e:
        raise ValueError(f"x* cache {path}: not readable JSON ({e}); delete it or give another cache path") from e
    entries = data.get("entries") if isinstance(data, dict) else None
    ok = isinstance(entries, list) and all(
        isinstance(e, dict) and isinstance(e.get("key"), dict) and isinstance(e.get("result"), dict)
        and isinstance(e["result"].get("x_star"), (int, float)) and len(e["result"].get("state") or []) == 3
        for e in entries)
    if not ok:
        raise ValueError(f"x* cache {path}: expected {{'entries': [{{'key': {{...}}, 'result': {{'x_star', "
                         f"'state', ...}}}}, ...]}}; delete it or give another cache path")
    return entries


def _cache_key(laser: dict, low, high, fingerprint: str, search: dict) -> dict:
    key = {"laser": laser, "bounds_low_ps": low, "bounds_high_ps": high, "spectrum_sha1": fingerprint}
    return dict(key, search=search) if search else key  # keys without "search": the default search


def _flat_lasers(lasers) -> tuple[list[dict], tuple]:
    leaves = [np.asarray(getattr(lasers, k), np.float64) for k in LASER_FIELDS]
    batch = np.broadcast_shapes(*[v.shape for v in leaves])
    flat = [np.broadcast_to(v, batch).reshape(-1) for v in leaves]
    return [{k: float(v[i]) for k, v in zip(LASER_FIELDS, flat)} for i in range(flat[0].size)], batch


def x_star_lookup(model: PulseModel, lasers: LaserParams | None = None, *, bounds_low_ps=K.BOUNDS_LOW_PS,
                  bounds_high_ps=K.BOUNDS_HIGH_PS, table: dict | None = None, cache: str | None = None,
                  search: dict | None = None, log=None) -> XStar:
    """x*, its state and knobs, FWHM and L1 for every laser setting in ``lasers``.

    Each setting comes from the first of: ``table`` (a dict in
    ``experiments.optimum_table``'s summary.json format, read by the caller),
    where it applies -- the table's spectrum is the model's (``spectrum_sha1``,
    or "embedded default" and the model has the embedded spectrum's
    fingerprint), the bounds are the defaults, ``search`` is the default and
    the table has a row for the setting (``table_row``); ``cache`` (a JSON file
    of earlier answers keyed by laser, bounds, spectrum fingerprint and
    search); else ``find_optimum(model, missing, bounds..., **search)``, one call
    for all the settings found nowhere, in the order given, whose answers are
    added to ``cache`` (written atomically). ``lasers``: LaserParams with any
    leading axes (default: the nominal laser). ``log(message)`` hears of each
    computation. A cache file that is not one raises ValueError naming it."""
    import time

    from temporl_jax.runtime.files import write_json

    search = dict(search or {})
    unknown = set(search) - {"grid", "starts", "steps", "learning_rate", "l1_steps"}
    if unknown:
        raise TypeError(f"x_star_lookup: unknown search settings {sorted(unknown)}")
    flat, batch = _flat_lasers(LaserParams() if lasers is None else lasers)
    low = [float(v) for v in np.asarray(bounds_low_ps, np.float64).reshape(-1)]
    high = [float(v) for v in np.asarray(bounds_high_ps, np.float64).reshape(-1)]
    if len(low) != 3 or len(high) != 3:
        raise ValueError(f"bounds must hold 3 knobs each, got {low} and {high}")
    fingerprint = spectrum_fingerprint(model)
    use_table = table is not None and not search and _table_fingerprint(table) == fingerprint \
        and np.allclose(low, K.BOUNDS_LOW_PS, rtol=1e-6) and np.allclose(high, K.BOUNDS_HIGH_PS, rtol=1e-6)
    entries = _read_cache(cache) if cache else []
    known = {_key_text(e["key"]): e["result"] for e in entries}
    found, missing = [None] * len(flat), []
    for i, laser in enumerate(flat):
        row = table_row(table, laser) if use_table else None
        if row is not None:
            found[i] = (row, "table")
            continue
        hit = known.get(_key_text(_cache_key(laser, low, high, fingerprint, search)))
        if hit is not None:
            found[i] = (hit, "cache")
        else:
            missing.append(i)
    if missing:
        todo = LaserParams(**{k: jnp.asarray([flat[i][k] for i in missing]) for k in LASER_FIELDS})
        t0 = time.perf_counter()
        opt = jax.device_get(find_optimum(model, todo, bounds_low_ps=jnp.asarray(low), bounds_high_ps=jnp.asarray(high),
                                          **search))
        wall = time.perf_counter() - t0
        if log is not None:
            log(f"x*: {len(missing)} laser setting(s) computed with find_optimum in {wall:.1f} s")
        new = []
        for j, i in enumerate(missing):
            res = {"x_star": float(opt.x_star[j]), "state": [float(v) for v in opt.state[j]],
                   "knobs_ps": [float(v) for v in opt.knobs_ps[j]], "fwhm_ps": float(opt.fwhm_ps[j]),
                   "l1": float(opt.l1[j]), "l1_min": float(opt.l1_min[j]), "laser": flat[i],
                   "spectrum": fingerprint, "wall_s": wall / len(missing)}
            found[i] = (res, "computed")
            new.append({"key": _cache_key(flat[i], low, high, fingerprint, search), "result": res})
        if cache:
            write_json(cache, {"entries": entries + new})
    return _assemble(found, batch, low, high)


def _key_text(key: dict) -> str:
    import json

    return json.dumps(key, sort_keys=True)


def _assemble(found, batch, low, high) -> XStar:
    def col(name, width=None):
        nan = [np.nan] * width if width else np.nan
        v = np.asarray([r.get(name, nan) if r.get(name) is not None else nan for r, _ in found], np.float64)
        return v.reshape(batch + ((width,) if width else ()))

    state = col("state", 3)
    knobs = np.asarray([r["knobs_ps"] if r.get("knobs_ps") is not None
                        else np.asarray(low) + np.asarray(r["state"]) * (np.asarray(high) - np.asarray(low))
                        for r, _ in found], np.float64).reshape(batch + (3,))
    return XStar(x_star=col("x_star"), state=state, knobs_ps=knobs, fwhm_ps=col("fwhm_ps"), l1=col("l1"),
                 l1_min=col("l1_min"), source=np.asarray([s for _, s in found], dtype=object).reshape(batch))
