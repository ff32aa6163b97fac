"""Black-box baselines for the stretcher, measured in laser shots.

What a laser physicist would run instead of an RL agent, on the same JAX
physics, each evaluation of the model one shot:

========================  ==================================================
``bo``                    Bayesian optimisation, GP (tinygp) + expected improvement
``cmaes``                 CMA-ES (evosax)
``nelder_mead``           Nelder-Mead simplex (written here)
``random``                random search
``fd_gradient``           finite-difference gradient ascent, 2 x 3 shots a gradient
``gradient``              exact-gradient ascent through the model (an upper bound)
``facility_nm``           the facility's incumbent: Nelder-Mead over GDD and TOD, each evaluation
                          the mean of N readings (``facility``; not in the default set)
========================  ==================================================

each unconstrained and ``safe`` (no knob moves more than 10% of its range
between successive shots; ``core`` says how). Pure JAX: one
``jit(vmap(scan))`` runs a method for a fixed budget from many starts::

    from temporl_jax import baselines as BL
    problem = BL.laser_problem(model)                  # nominal laser
    trace = BL.run(BL.make_method("bo", 50, safe=True), BL.laser_x, problem, starts, key, 50, safe=True)
    # trace.points (S, 50, 3), trace.values (S, 50): every shot

A ``DriftingProblem`` (a laser per shot, noisy readings) runs the same
methods on a drifting laser. ``metrics`` turns traces into the study's
numbers, ``policy`` rolls out RL policies from the same starts (also on a
drifting laser, any observation: ``drift_rollout``), ``model_based`` is the
controller that calibrates the digital twin online.
"""

from __future__ import annotations

import functools

from temporl_jax.baselines.core import SAFE_LIMIT, SAFE_STEP, DriftingProblem, LaserProblem, Method, Trace, laser_problem, laser_x, run

__all__ = ["METHODS", "DEFAULT_METHODS", "LABELS", "SAFE_STEP", "SAFE_LIMIT", "Method", "Trace", "LaserProblem", "DriftingProblem",
           "laser_problem", "laser_x", "run", "make_method", "run_method"]

# The one table of methods: name -> (label, module, its factory, in the studies' default set). A new method is
# one module here and one line in this table (``temporl_jax.controllers`` names it ``baseline:<name>``).
_TABLE = {
    "bo": ("BO (GP, EI)", "bo", "make", True),
    "cmaes": ("CMA-ES", "cmaes", "make", True),
    "nelder_mead": ("Nelder-Mead", "nelder_mead", "make", True),
    "random": ("random search", "random_search", "make", True),
    "fd_gradient": ("FD gradient", "gradient", "make_fd", True),
    "gradient": ("exact gradient", "gradient", "make_exact", True),
    "facility_nm": ("facility Nelder-Mead (GDD, TOD; mean of N)", "facility", "make", False),
}


def __getattr__(name):
    # METHODS, DEFAULT_METHODS and LABELS are read from the table when asked for, never copied: a line added
    # to it (a new baseline) is in every front-end that asks (the registry, the studies, the laser loop)
    if name == "METHODS":
        return tuple(_TABLE)
    if name == "DEFAULT_METHODS":  # what a study runs unless told
        return tuple(m for m, row in _TABLE.items() if row[3])
    if name == "LABELS":
        return {m: row[0] for m, row in _TABLE.items()}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _factory(name: str):
    import importlib

    _, module, factory, _ = _TABLE[name]
    return getattr(importlib.import_module(f".{module}", __name__), factory)


@functools.lru_cache(maxsize=None)
def _make(name: str, budget: int, safe: bool, options: tuple) -> Method:
    return _factory(name)(budget, safe, **dict(options))


def make_method(name: str, budget: int, safe: bool = False, **options) -> Method:
    """The Method ``name`` (one of METHODS) for ``budget`` shots; ``options``
    override its settings (see each module). The same arguments return the
    same object, so the jitted shot loop compiles once per combination."""
    if name not in _TABLE:
        raise ValueError(f"unknown method {name!r}; choose from {', '.join(_TABLE)}")
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 2:
        raise ValueError(f"budget must be an integer >= 2 shots, got {budget!r}")
    return _make(name, int(budget), bool(safe), tuple(sorted(options.items())))


def run_method(name: str, objective, problem, starts, key, budget: int, *, safe: bool = False, **options) -> Trace:
    """``make_method`` + ``run``: ``budget`` shots of ``name`` from each start."""
    return run(make_method(name, budget, safe, **options), objective, problem, starts, key, budget, safe=safe)
