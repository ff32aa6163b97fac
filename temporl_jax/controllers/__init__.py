"""Every controller of the project under one name: the registry the studies and the laser loop share.

One naming scheme, ``kind:id``:

=========================  =====================================================================
``baseline:<method>``      a method of ``temporl_jax.baselines`` (``baselines.METHODS``; the safe
                           variant on a laser), a pure ask/tell ``baselines.Method``
``model:scalar``           the model-based controller (``baselines.model_based``) on (x, FWHM)
``model:frog``             the same on SHG-FROG traces
``oracle:now``             a reference, not a controller: it knows xi of this shot
``oracle:lag1``            a reference that knows xi of the last shot
``rl:<label>``             a trained policy (the drift study: a policy export or checkpoint folder
                           named ``label``; the laser loop: ``rl:DIR[:SEED]``)
=========================  =====================================================================

Each is one pure init / ask / tell over pytrees; two drivers run them, the same code in both: the batched
``lax.scan`` of the studies, vmapped over runs (``batch.run_batch``), and the laser loop of
``temporl_jax.control`` one shot at a time through its safety guard (``shot_controller``). Every move of
every controller passes ``baselines.core.safe_step``. A name that is not here is an error
(``resolve``), never taken for another kind. A new baseline is one file in ``baselines/`` and one line in
``baselines._TABLE``: it is then ``baseline:<name>`` here, in the drift and baselines studies and in
``python -m temporl_jax control``.

The laser loop's older spellings (``nelder-mead``, ``model``, ``model-frog``, ``policy:DIR[:SEED]``) are
read as their names here (``canonical``).
"""

from __future__ import annotations

import os
from typing import NamedTuple

__all__ = ["KINDS", "Entry", "resolve", "names", "canonical", "kind_of", "shot_controller"]

KINDS = ("baseline", "model", "oracle", "rl")
MODELS = {"model:scalar": "scalar", "model:frog": "frog"}
ORACLES = {"oracle:now": 0, "oracle:lag1": 1}  # the lag: xi of shot t - lag is known
_ALIASES = {"model": "model:scalar", "model-frog": "model:frog"}


class Entry(NamedTuple):
    """A registered controller."""

    name: str  # kind:id
    kind: str  # one of KINDS
    id: str  # the method, the readings, the lag's name or the policy's label / DIR[:SEED]
    reference: bool  # knows the laser's xi (an oracle): no laser has it
    on_laser: bool  # can run on a laser (the oracles and the model-gradient baseline cannot)


def names() -> tuple:
    """Every registered name (``rl:<label>`` stands for any policy)."""
    from temporl_jax import baselines as BL

    return tuple(f"baseline:{m}" for m in BL.METHODS) + tuple(MODELS) + tuple(ORACLES) + ("rl:<label>",)


def _unknown(name: str) -> ValueError:
    shown = ", ".join(names())
    return ValueError(f"unknown controller {name!r}: expected one of {shown}")


def resolve(name: str) -> Entry:
    """The entry of ``name`` (``kind:id``); ValueError naming it and every known name otherwise."""
    from temporl_jax import baselines as BL

    if not isinstance(name, str):
        raise _unknown(repr(name))
    kind, sep, ident = name.partition(":")
    if not sep or not ident:
        raise _unknown(name)
    if kind == "baseline" and ident in BL.METHODS:
        return Entry(name, kind, ident, False, not BL.make_method(ident, 2, True).needs_grad)
    if name in MODELS:
        return Entry(name, kind, MODELS[name], False, True)
    if name in ORACLES:
        return Entry(name, kind, ident, True, False)
    if kind == "rl":
        return Entry(name, kind, ident, False, True)
    raise _unknown(name)


def kind_of(name: str) -> str:
    """``baseline``, ``model``, ``reference`` (an oracle) or ``rl``; ValueError for an unknown name."""
    entry = resolve(name)
    return "reference" if entry.reference else entry.kind


def canonical(spec: str) -> str:
    """The registered name of a laser-loop spelling: ``nelder-mead`` -> ``baseline:nelder_mead``,
    ``model`` / ``model-frog`` -> ``model:scalar`` / ``model:frog``, ``policy:DIR[:SEED]`` ->
    ``rl:DIR[:SEED]``; a registered name as it is. ValueError for anything else."""
    from temporl_jax import baselines as BL

    if spec in _ALIASES:
        return _ALIASES[spec]
    if spec.startswith("policy:"):
        return "rl:" + spec[len("policy:"):]
    if ":" not in spec and spec.replace("-", "_") in BL.METHODS:
        return "baseline:" + spec.replace("-", "_")
    return resolve(spec).name


def _policy_path(ident: str) -> tuple[str, int]:
    """(folder, seed index, default 0) of ``DIR[:SEED]`` (``agents.loading.split_seed_index``: a negative index
    is an error naming it; ``rl:DIR:-1`` was read as a folder named ``DIR:-1``)."""
    from temporl_jax.agents.loading import split_seed_index

    try:
        path, index = split_seed_index(ident)
    except ValueError as e:
        raise ValueError(f"rl:{e}") from None
    return path, 0 if index is None else index


def shot_controller(name: str, shots: int, seed: int, *, model=None, table=None):
    """The controller ``name`` for ``shots`` shots on a laser, one shot at a time (the ``control.Controller``
    protocol), seeded by ``seed``. ``model``, ``table``: the twin's PulseModel and ``drift.OptimumTable``
    (``model:*`` only; ``table`` may be a callable returning it, built only when needed). ValueError for a
    name that cannot run on a laser, FileNotFoundError for a policy folder that is not there."""
    entry = resolve(canonical(name))
    if not entry.on_laser:
        why = "it knows the laser's xi" if entry.reference else "it needs the model's gradient"
        raise ValueError(f"{entry.name} cannot run on a laser: {why}")
    if entry.kind == "baseline":
        from temporl_jax.controllers.shot import MethodController

        return MethodController(entry.id, shots, seed)
    if entry.kind == "model":
        from temporl_jax.baselines import model_based as MB
        from temporl_jax.controllers.shot_model import ModelBasedController

        table = table() if callable(table) else table
        return ModelBasedController(model, table, shots, seed=seed, settings=MB.Settings(readings=entry.id))
    from temporl_jax.agents.loading import load_policy
    from temporl_jax.controllers.shot import PolicyController

    path, index = _policy_path(entry.id)
    if not os.path.isdir(path):
        raise FileNotFoundError(f"no checkpoint folder {path!r}")
    return PolicyController(load_policy(path, index), name=f"policy:{path}")
