"""The traced hyperparameters of a run: one row, or a batch of rows.

Every agent's ``Config.hparams()`` is a dict {name: scalar} of its traced
(vmappable) fields. A TrainState stores one row as float32
(:func:`resolve_hparams`, called by ``Trainer.init``); ``jit(vmap(init))``
over a batch of rows (:func:`batch_hparams`: a leading axis on every leaf)
trains a grid of seeds x hyperparameters in one compiled program. The
runner and the sweep build their batches here.
"""

from __future__ import annotations

from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["batch_hparams", "resolve_hparams"]


def _check_names(config, overrides) -> dict:
    """``overrides`` as a dict, every name one of ``config.hparams()``."""
    base = config.hparams()
    overrides = {} if overrides is None else overrides
    if not isinstance(overrides, Mapping):
        raise TypeError(f"hyperparameter overrides must be a dict {{name: value}}, got {type(overrides).__name__}")
    unknown = sorted(set(overrides) - set(base))
    if unknown:
        raise ValueError(f"unknown hyperparameter(s) {unknown}: {type(config).__module__}.Config.hparams() "
                         f"has {sorted(base)}")
    return base


def resolve_hparams(config, hparams=None) -> dict:
    """One row: ``config.hparams()`` updated by ``hparams`` (a partial dict:
    missing names take the config's), every value a float32 array (bools as
    1.0 / 0.0). Values may be traced (under ``vmap``)."""
    hp = {**_check_names(config, hparams), **(hparams or {})}
    return {k: jnp.asarray(v, jnp.float32) for k, v in hp.items()}


def _is_leaf(x) -> bool:
    return jax.tree.leaves(x) == [x]


def _rows(base, overrides) -> int | None:
    """The batch size the overrides imply: the leading axis of any value
    that has one more axis than its hyperparameter."""
    for name, value in overrides.items():
        for b, x in zip(jax.tree.leaves(base[name]), jax.tree.leaves(value)):
            if np.ndim(x) == np.ndim(b) + 1:
                return int(np.shape(x)[0])
    return None


def batch_hparams(config, overrides=None, n: int | None = None) -> dict:
    """``config.hparams()`` with a leading batch axis of ``n`` rows on every
    leaf, ``overrides`` {name: value} replacing some of them: a value of the
    hyperparameter's own shape is every row's, one with a leading axis of
    ``n`` gives one value per row (``{"gamma": [0.7, 0.8, 0.9]}``: three
    rows, ``n`` inferred). A value of another kind than its hyperparameter
    keeps its dtype (an int for a float is not rounded); of the same kind it
    takes the hyperparameter's (float64 -> float32). Returns jax arrays.

    ``batch_hparams(cfg, {"gamma": gammas})`` is the sweep's batch: a row
    per (gamma, seed), every other hyperparameter the config's.
    """
    base = _check_names(config, overrides)
    # a list or tuple for a scalar hyperparameter is its per-row values, not a pytree
    overrides = {k: np.asarray(v) if isinstance(v, (list, tuple)) and _is_leaf(base[k]) else v
                 for k, v in (overrides or {}).items()}
    rows = _rows(base, overrides)
    if n is None:
        if rows is None:
            raise ValueError("batch_hparams needs the number of rows n when no override gives one value per row")
        n = rows
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"the number of rows n must be an integer >= 1, got {n!r}")
    hp = {**base, **overrides}
    if jax.tree.structure(hp) != jax.tree.structure(base):
        raise ValueError(
            f"hparams must have the structure of config.hparams() {jax.tree.structure(base)}, "
            f"got {jax.tree.structure(hp)}"
        )

    def batch(path, b, x):
        b = jnp.asarray(b)
        x = jnp.asarray(x)
        x = x.astype(b.dtype if x.dtype.kind == b.dtype.kind else x.dtype)
        if x.shape == b.shape:
            return jnp.broadcast_to(x, (n,) + b.shape)
        if x.shape == (n,) + b.shape:
            return x
        raise ValueError(
            f"hparams{jax.tree_util.keystr(path)} must have shape {b.shape} or {(n,) + b.shape} "
            f"(one value per row), got {x.shape}"
        )

    return jax.tree_util.tree_map_with_path(batch, base, hp)
