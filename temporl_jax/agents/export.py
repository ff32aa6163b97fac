"""Policy exports: what a trained policy needs to act, in kilobytes.

A checkpoint holds everything a run needs to resume (SAC's replay buffer
alone is ~100 MB); a policy export holds what ``trainer.act`` reads of each
seed's TrainState (the actor's parameters, the observation normaliser, the
hyperparameters it applies) and the run's config, so that it can be
committed and loaded where no checkpoint is:

    export_policy("runs/quick/groups/sac_mdp2_c1-1/ckpt", "policies/sac")
    policy = loading.load_policy("policies/sac", seed_index=0)   # as from the checkpoint

The folder:

- ``policy.json``: ``format``, ``format_version``, the algorithm
  (``algo_module``, looked up only in ``temporl_jax.agents``' table or the
  registered modules, never imported), its ``config``, ``env_id`` and
  ``env_kwargs``, ``seeds`` / ``num_seeds`` (the checkpoint's batch rows,
  padding included: ``seed_index`` means the same in both), the checkpoint
  ``step``, and ``leaves``: the index, path, per-seed shape and dtype of each
  saved leaf of the TrainState, with the number of leaves the state has;
  ``files``: the SHA-256 of every other file of the folder.
- ``arrays.npz``: the saved leaves, ``leaf_<index>``, each with the seed axis.
- ``spectrum.csv`` / ``gain.txt`` / ``laser.json`` where the run used measured
  files or a laser file: copied,
  so that the export names no path outside its folder (``env_kwargs``
  records the copies' plain names).

Which leaves ``act`` reads is found from its traced program (dead-code
elimination of the jaxpr), not from a list per algorithm: a new agent, or a
new field an agent's ``act`` reads, is exported without a change here. At
load, the state's other leaves are zeros inside the jitted policy (XLA drops
them: nothing the size of a buffer is allocated) and the saved leaves must
match the rebuilt state's paths, shapes and dtypes, or loading refuses.
"""

from __future__ import annotations

import hashlib
import io
import os
import shutil
import zipfile
import zlib

import jax
import jax.numpy as jnp
import numpy as np

from temporl_jax.runtime.files import inside, plain_name, read_json, write_atomic, write_json
from temporl_jax.agents import UnknownAlgorithmError
from temporl_jax.agents import checkpoint as ckpt

FORMAT = "temporl-jax policy export"
FORMAT_VERSION = 1
POLICY_JSON = "policy.json"
ARRAYS = "arrays.npz"
# env_kwargs naming files (a laser file too): copied into the export under these names
_FILE_KWARGS = ckpt.FILE_KWARGS


class ExportError(ValueError):
    """A policy export that cannot be read as one (named, with what is wrong)."""


def is_export(path: str) -> bool:
    """``path`` is a policy export folder (it holds ``policy.json``)."""
    return os.path.lexists(os.path.join(path, POLICY_JSON))  # a link too: read_export refuses one leading out


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _used_inputs(fn, args) -> list[bool]:
    """Which flattened leaves of ``args`` ``fn``'s output depends on, from
    its jaxpr after dead-code elimination (every leaf where the jaxpr cannot
    be pruned: never fewer than needed)."""
    flat, treedef = jax.tree_util.tree_flatten(args)
    closed = jax.make_jaxpr(lambda leaves: fn(*jax.tree_util.tree_unflatten(treedef, leaves)))(flat)
    try:
        from jax._src.interpreters import partial_eval as pe

        _, used = pe.dce_jaxpr(closed.jaxpr, [True] * len(closed.jaxpr.outvars))
    except Exception:  # an internal API: without it every leaf is kept
        used = [True] * len(closed.jaxpr.invars)
    return [bool(u) for u in used[: len(flat)]]


def _single(states):
    return jax.tree.map(lambda x: x[0], states)


def _obs_example(env, env_params):
    space = env.observation_space(env_params)
    return jnp.zeros(space.shape, jnp.float32)


def write_export(out: str, *, states, meta: dict, trainer, env, env_params, step: int) -> str:
    """Write the export of a run's ``states`` (seed axis first; the whole
    batch) and checkpoint ``meta`` into the folder ``out`` (created; files
    replaced atomically). Returns ``out``."""
    used = _used_inputs(trainer.act, (_single(states), _obs_example(env, env_params)))
    with_paths, _ = jax.tree_util.tree_flatten_with_path(states)
    n_leaves = len(with_paths)
    used = used[:n_leaves]
    os.makedirs(out, exist_ok=True)
    arrays, leaves = {}, []
    for i, ((path, x), keep) in enumerate(zip(with_paths, used)):
        if not keep:
            continue
        entry = {"index": i, "path": ckpt.path_str(path)}
        if ckpt.is_key(x):  # a key the policy reads (none of ours does): its raw data and implementation
            entry["key_impl"] = ckpt.key_impl_name(x)
            x = jax.random.key_data(x)
        a = np.asarray(jax.device_get(x))
        entry.update(shape=list(a.shape[1:]), dtype=str(a.dtype))
        arrays[f"leaf_{i}"] = a
        leaves.append(entry)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_atomic(os.path.join(out, ARRAYS), buf.getvalue())
    env_kwargs = dict(meta.get("env_kwargs") or {})
    for key, name in _FILE_KWARGS.items():
        if env_kwargs.get(key):
            shutil.copyfile(env_kwargs[key], os.path.join(out, name))
            env_kwargs[key] = name
    files = {name: _sha256(os.path.join(out, name))
             for name in [ARRAYS] + [n for k, n in _FILE_KWARGS.items() if env_kwargs.get(k) == n]}
    doc = {
        "format": FORMAT, "format_version": FORMAT_VERSION,
        "algo": meta["algo"], "algo_module": meta["algo_module"], "config": meta["config"],
        "env_id": meta["env_id"], "env_kwargs": env_kwargs,
        "seeds": meta.get("seeds"), "num_seeds": int(meta["num_seeds"]), "step": int(step),
        # each row's vmapped hyperparameters (gamma, ...): config holds only their defaults
        "hparams": meta.get("hparams"),
        # what the training cost (wall time summed over resumes, compilation included)
        "env_steps": meta.get("env_steps"), "wall_time_total": meta.get("wall_time_total"),
        "num_leaves": n_leaves, "leaves": leaves, "files": files,
    }
    write_json(os.path.join(out, POLICY_JSON), doc, sort_keys=True)
    return out


def export_policy(checkpoint_dir: str, out: str, *, step: int | None = None) -> str:
    """The export of a checkpointed run (``step``: default its newest intact
    one) written into ``out``. Returns ``out``."""
    from temporl_jax.agents.runner import load_run

    loaded = load_run(checkpoint_dir, step=step)
    return write_export(out, states=loaded.states, meta=loaded.meta, trainer=loaded.trainer, env=loaded.env,
                        env_params=loaded.env_params, step=loaded.step)


def read_export(path: str) -> dict:
    """``policy.json`` of an export, checked: its format, its files'
    checksums, the algorithm (from the table or registered, never imported)
    and every name it holds; ExportError naming what is wrong."""
    from temporl_jax.agents import UnknownAlgorithmError, algorithm_of_checkpoint

    where = os.path.join(path, POLICY_JSON)
    try:
        inside(path, POLICY_JSON, what="policy export file")  # a link out of the folder is not followed
    except ValueError as e:
        raise ExportError(f"{where}: {e}") from None
    try:
        doc = read_json(where)
    except (OSError, ValueError) as e:
        raise ExportError(f"{where}: not readable JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ExportError(f"{where}: not a policy export (format {FORMAT!r} expected)")
    if doc.get("format_version") != FORMAT_VERSION:
        raise ExportError(f"{where}: format_version {doc.get('format_version')!r}, this version reads "
                          f"{FORMAT_VERSION}")
    try:
        files = doc["files"]
        if not isinstance(files, dict) or ARRAYS not in files:
            raise TypeError(f"files must name {ARRAYS}")
        for name, digest in files.items():
            file = inside(path, name, what=f"{POLICY_JSON} file")
            if not os.path.isfile(file):
                raise ExportError(f"{path}: {name} is missing")
            if _sha256(file) != digest:
                raise ExportError(f"{path}: {name} does not match its checksum in {POLICY_JSON}")
        doc["module"] = algorithm_of_checkpoint(doc["algo_module"])
        env_kwargs = dict(doc.get("env_kwargs") or {})
        for key in _FILE_KWARGS:
            if env_kwargs.get(key) is not None:
                name = env_kwargs[key]
                if name not in files:  # only files whose checksum was checked above
                    raise ExportError(f"{where}: env_kwargs {key} {name!r} is not one of its files")
                env_kwargs[key] = inside(path, plain_name(name, f"env_kwargs {key}"), what=f"env_kwargs {key}")
        doc["env_kwargs"] = env_kwargs
        if not isinstance(doc["env_id"], str) or not isinstance(doc["leaves"], list):
            raise TypeError("env_id must be a string and leaves a list")
        int(doc["num_seeds"]), int(doc["num_leaves"]), int(doc["step"])
    except (ExportError, UnknownAlgorithmError):  # named already
        raise
    except (KeyError, TypeError, ValueError) as e:
        raise ExportError(f"{where}: {type(e).__name__}: {e}") from None
    return doc


def load_export(path: str):
    """(doc, trainer, env, env_params, leaves, template): the checked
    ``policy.json``, the rebuilt trainer and evaluation env, the saved leaves
    by index (seed axis first) and the per-seed abstract TrainState they fit.
    Whatever a crafted ``policy.json`` holds is an ExportError naming the folder."""
    try:
        return _load_export(path)
    except (ExportError, UnknownAlgorithmError):
        raise
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
        raise ExportError(f"{path}: not a policy export this version reads ({type(e).__name__}: {e})") from None


def _load_export(path: str):
    from temporl_jax.agents.runner import _compiled

    doc = read_export(path)
    module = doc["module"]
    config = ckpt.config_from_dict(module.Config, doc["config"])
    compiled = _compiled(module, config, doc["env_id"], doc["env_kwargs"])
    hp = config.hparams()
    template = jax.eval_shape(compiled.trainer.init, jax.random.key(0), hp)
    flat, _ = jax.tree_util.tree_flatten_with_path(template)
    if len(flat) != int(doc["num_leaves"]):
        raise ExportError(f"{path}: the export's state has {doc['num_leaves']} leaves, this version's "
                          f"{module.__name__} state {len(flat)}: export it again from its checkpoint")
    try:
        with np.load(inside(path, ARRAYS, what="policy export file"), allow_pickle=False) as z:
            stored = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as e:  # a truncated zip, its hash matching
        raise ExportError(f"{path}: {ARRAYS} is not readable ({type(e).__name__}: {e})") from None
    n = int(doc["num_seeds"])
    leaves = {}
    for entry in doc["leaves"]:
        i = int(entry["index"])
        if not 0 <= i < len(flat):
            raise ExportError(f"{path}: leaf index {i} outside the state's {len(flat)} leaves")
        p, like = flat[i]
        a = stored.get(f"leaf_{i}")
        want_shape = (n, *like.shape)
        want = "uint32" if "key_impl" in entry else str(like.dtype)
        if "key_impl" in entry:
            want_shape = (n, *jax.eval_shape(jax.random.key_data, like).shape)
        said = (entry.get("path"), entry.get("shape"), entry.get("dtype"))
        if said != (ckpt.path_str(p), list(want_shape[1:]), want) or a is None or a.shape != want_shape \
                or str(a.dtype) != want:
            raise ExportError(f"{path}: leaf {i} ({entry.get('path')!r}) does not fit this version's state "
                              f"({ckpt.path_str(p)}, {want_shape}, {want}): export it again from its checkpoint")
        leaves[i] = ckpt.wrap_keys(a, entry["key_impl"]) if "key_impl" in entry else jnp.asarray(a)
    return doc, compiled.trainer, compiled.env, compiled.env_params, leaves, template


def export_policy_fn(path: str, seed_index: int = 0):
    """(act(obs), state-free) of one seed of an export, and what
    ``load_policy`` attaches: (act_fn, leaves of that seed, doc,
    trainer, env, env_params)."""
    doc, trainer, env, env_params, leaves, template = load_export(path)
    n = int(doc["num_seeds"])
    if isinstance(seed_index, bool) or not isinstance(seed_index, (int, np.integer)) or not -n <= seed_index < n:
        raise IndexError(f"seed_index must be an integer in [0, {n}), got {seed_index!r}")
    mine = {i: x[seed_index] for i, x in leaves.items()}
    flat, treedef = jax.tree_util.tree_flatten(template)

    def state_of(saved):
        # the leaves act does not read: zeros that XLA never materialises
        full = [saved[i] if i in saved else _zeros_like(s) for i, s in enumerate(flat)]
        return jax.tree_util.tree_unflatten(treedef, full)

    return state_of, mine, doc, trainer, env, env_params


def _zeros_like(s):
    if jax.dtypes.issubdtype(s.dtype, jax.dtypes.prng_key):
        return jax.random.key(0) if s.shape == () else jax.random.split(jax.random.key(0), s.shape)
    return jnp.zeros(s.shape, s.dtype)


def load_export_run(path: str):
    """An export as ``runner.LoadedRun`` (every seed, seed axis first), for
    studies that take checkpoint folders: the leaves the policy does not read
    are zeros, so only ``trainer.act`` on ``states`` is meaningful."""
    from temporl_jax.agents.runner import LoadedRun

    doc, trainer, env, env_params, leaves, template = load_export(path)
    n = int(doc["num_seeds"])
    flat, treedef = jax.tree_util.tree_flatten(template)
    batched = [jax.ShapeDtypeStruct((n, *s.shape), s.dtype) for s in flat]
    states = jax.tree_util.tree_unflatten(treedef, [leaves[i] if i in leaves else _zeros_like(s)
                                                    for i, s in enumerate(batched)])
    module = doc["module"]
    config = ckpt.config_from_dict(module.Config, doc["config"])
    meta = {k: v for k, v in doc.items() if k != "module"}
    return LoadedRun(states=states, meta=meta, metrics={}, trainer=trainer, config=config, module=module,
                     env=env, env_params=env_params, step=int(doc["step"]))
