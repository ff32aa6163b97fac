"""Orbax checkpoints of the runner's train states, and their JSON metadata.

Layout (an orbax ``CheckpointManager`` directory; ``<step>`` is the number of
completed chunks)::

    <dir>/<step>/state   StandardSave of the train state (typed keys as key data;
                         without the replay buffer when save_buffer is False)
    <dir>/<step>/meta    JsonSave: algo, config, env id and kwargs, keys, hparams,
                         chunk index, metrics so far, ...

With several processes (``processes``: an object with ``index``, ``count``
and ``gather(tree)``, e.g. ``experiments.multiprocess.Processes``) each
process holds a contiguous slice, in process order, of one batch. The state
is then saved as global ``jax.Array`` s over a mesh of one device per process
with the batch axis sharded, so orbax writes one checkpoint cooperatively.
Its metadata describes the whole batch (process 0 writes it), and it reads
like a single process's: any process count may resume it (each restores
its rows), and ``restore_state`` without ``processes`` reads all rows.

Integrity: once orbax has finished a step, ``<dir>/<step>/sha256.json``
(written atomically) records the SHA-256 of every file of the step.
``restore_intact`` verifies it before restoring; a step whose files differ,
or that orbax cannot read, is named in a warning and the next older one is
tried (a writer moves the broken ones aside as ``<step>.corrupt``); with
none intact it raises ``CheckpointError`` naming the folder. A step without
a manifest (written before checksums existed, or killed before it was
recorded) is restored unverified, with a note.

A step holding a link out of ``<dir>`` is broken like a changed file. The
files a run reads (``env_kwargs`` ``spectrum_path``, ``gain_path``, ``laser``)
are copied into ``<dir>/env_files/`` at each save and loaders open only
those copies (``files_inside``): a path in the metadata (kept as given, for
resuming) is never opened; without a copy it is an ``UnsafePathError``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from temporl_jax.agents import UnknownAlgorithmError
from temporl_jax.runtime.files import inside, read_json, write_atomic, write_json

FORMAT_VERSION = 1
MANIFEST = "sha256.json"  # per step folder: {"algorithm": "sha256", "files": {relative path: hex digest}}


class CheckpointError(ValueError):
    """No checkpoint in a folder can be restored (each one's problem named)."""


class DifferentRunError(ValueError):
    """A checkpoint of another run (algo, config, env, keys or hparams differ)."""


class UnsafePathError(CheckpointError):
    """Metadata naming a file outside its checkpoint folder, or a link out of it."""


ENV_FILES = "env_files"  # the copies of the measured files a run reads
FILE_KWARGS = {"spectrum_path": "spectrum.csv", "gain_path": "gain.txt", "laser": "laser.json"}  # make()'s files


class CheckpointWarning(UserWarning):
    """A checkpoint restored unverified, or skipped as broken."""
BUFFER_KEYWORD = "buffer"  # state sub-trees whose path contains this are the replay buffer
BATCH_AXIS = "batch"


# --------------------------------------------------------------------------
# JSON metadata
# --------------------------------------------------------------------------


def canon(x) -> str:
    return json.dumps(x, sort_keys=True)


def to_json(value, where: str):
    """Plain-JSON version of a config or env-kwargs value (tuples become lists)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (np.ndarray, jax.Array)):
        return np.asarray(value).tolist()
    if isinstance(value, (tuple, list)):
        return [to_json(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        return {str(k): to_json(v, f"{where}.{k}") for k, v in value.items()}
    raise TypeError(f"{where}: cannot store {type(value).__name__} {value!r} in JSON metadata")


def tuples(value):
    """Lists (from JSON) back to tuples, recursively."""
    if isinstance(value, list):
        return tuple(tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: tuples(v) for k, v in value.items()}
    return value


def config_to_dict(config) -> dict:
    """Dataclass fields of a Config as a JSON-ready dict (tuples -> lists)."""
    if not dataclasses.is_dataclass(config):
        raise TypeError(f"config must be a dataclass instance, got {type(config).__name__}")
    return {
        f.name: to_json(getattr(config, f.name), f"config.{f.name}")
        for f in dataclasses.fields(config)
        if f.init
    }


# Options removed from the Configs, with the value that meant "off": a run
# stored with the option off is the same run today, one with it on is not.
RETIRED_FIELDS = {"state_dependent_std": False, "anneal_kl": False}


def stored_config(config_cls, d: dict) -> dict:
    """A config dict as stored by an earlier version, read for ``config_cls``
    today: retired options that were off are dropped, and fields added to the
    Config since take their defaults. Raises ValueError naming any stored
    field the Config does not know (or a retired option that was on)."""
    fields = {f.name: f for f in dataclasses.fields(config_cls) if f.init}
    out = {k: v for k, v in d.items() if not (k not in fields and RETIRED_FIELDS.get(k, object()) == v)}
    unknown = sorted(set(out) - set(fields))
    if unknown:
        raise ValueError(f"{config_cls.__module__}.Config has no fields {unknown} (stored config: {d})")
    for name, f in fields.items():
        if name in out:
            continue
        if f.default is not dataclasses.MISSING:
            out[name] = to_json(f.default, f"config.{name}")
        elif f.default_factory is not dataclasses.MISSING:
            out[name] = to_json(f.default_factory(), f"config.{name}")
    return out


def config_from_dict(config_cls, d: dict):
    """Inverse of config_to_dict: lists come back as tuples (network sizes);
    see ``stored_config`` for fields added or retired since."""
    return config_cls(**{k: tuples(v) for k, v in stored_config(config_cls, d).items()})


def config_matches(stored, config) -> bool:
    """Whether a stored config (a dict) describes ``config`` (``stored_config``
    rules). A new traced hyperparameter also changes ``config.hparams()`` and
    the train state: such a run cannot resume."""
    if not isinstance(stored, dict):
        return False
    try:
        return canon(stored_config(type(config), stored)) == canon(config_to_dict(config))
    except ValueError:
        return False


def path_str(path) -> str:
    return jax.tree_util.keystr(path, simple=True, separator="/")


def tree_to_json(tree) -> dict:
    """Leaves of a pytree as ``{path: {"dtype", "value"}}``."""
    return {
        path_str(p): {"dtype": str(np.asarray(x).dtype), "value": np.asarray(x).tolist()}
        for p, x in jax.tree_util.tree_flatten_with_path(tree)[0]
    }


def tree_from_json(d: dict, like):
    """Inverse of tree_to_json, with the structure of ``like``."""
    flat, treedef = jax.tree_util.tree_flatten_with_path(like)
    leaves = [np.asarray(d[path_str(p)]["value"], d[path_str(p)]["dtype"]) for p, _ in flat]
    return jax.tree_util.tree_unflatten(treedef, leaves)


def metrics_to_json(metrics: dict) -> dict:
    """``{name: array (seeds, chunks)}`` -> JSON with dtypes (JSON floats are
    doubles: float32 values round-trip exactly)."""
    return {k: {"dtype": str(v.dtype), "value": v.tolist()} for k, v in metrics.items()}


def metrics_from_json(d: dict) -> dict:
    return {k: np.asarray(v["value"], dtype=v["dtype"]) for k, v in d.items()}


def whole_batch(tree, processes):
    """This process's rows of ``tree`` (seed axis first) as numpy -> every
    process's rows, in process order, on every process."""
    tree = jax.tree.map(np.asarray, tree)
    if processes is None:
        return tree
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), processes.gather(tree))


# What a resume must agree with ("config": see config_matches). Only
# checkpoints of earlier versions hold "env_overrides" (non-null: another env).
MUST_MATCH = ("algo_module", "config", "env_id", "env_kwargs", "env_overrides", "env_class", "key_data",
              "key_impl", "hparams")


def run_meta(*, algo: str, module, config, env_id, env_kwargs, env, keys, seeds, hparams,
             save_buffer: bool, num_chunks: int, processes=None) -> dict:
    """The metadata of a run that does not change between chunks, for the
    whole batch (every process's keys, seeds and hparams)."""
    mine = {"key_data": jax.random.key_data(keys), "hp": hparams}
    if seeds is not None:
        mine["seeds"] = np.asarray(seeds, np.int64)
    whole = whole_batch(mine, processes)
    return {
        "format_version": FORMAT_VERSION,
        "algo": algo,
        "algo_module": module.__name__,
        "config": config_to_dict(config),
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "env_class": f"{type(env).__module__}.{type(env).__name__}",
        "seeds": None if seeds is None else [int(s) for s in whole["seeds"]],
        "key_data": whole["key_data"].tolist(),
        "key_impl": key_impl_name(keys),
        "num_seeds": int(whole["key_data"].shape[0]),
        "hparams": tree_to_json(whole["hp"]),
        "save_buffer": bool(save_buffer),
        "num_chunks": int(num_chunks),
        "processes": 1 if processes is None else int(processes.count),
    }


def check_same_run(saved: dict, meta: dict, config, directory):
    """Raise a ValueError naming what differs unless a checkpoint's metadata
    ``saved`` is from the run ``meta`` (of ``config``) describes."""

    def same(k):
        if k == "config":
            return config_matches(saved.get(k), config)
        return canon(saved.get(k)) == canon(meta.get(k))

    bad = [k for k in MUST_MATCH if not same(k)]
    if bad:
        diffs = "; ".join(f"{k}: saved {saved.get(k)!r}, now {meta.get(k)!r}" for k in bad)
        raise DifferentRunError(f"checkpoint in {directory} is from a different run ({diffs})")


# --------------------------------------------------------------------------
# Typed keys and the replay buffer
# --------------------------------------------------------------------------


def is_key(x) -> bool:
    return hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def key_impl_name(keys) -> str:
    """Name of the PRNG implementation of concrete or abstract typed keys."""
    if isinstance(keys, jax.ShapeDtypeStruct):
        names = []
        jax.eval_shape(lambda k: names.append(str(jax.random.key_impl(k))), keys)
        return names[0]
    return str(jax.random.key_impl(keys))


def wrap_keys(key_data, impl: str):
    return jax.random.wrap_key_data(jnp.asarray(np.asarray(key_data, np.uint32)), impl=impl)


def as_keys(keys_or_seeds):
    """-> (typed keys (n,), list of int seeds or None).

    Accepts an int seed, a sequence / 1-D integer array of seeds, typed keys
    (``jax.random.key``) or raw uint32 keys shaped (n, 2)."""
    if is_key(keys_or_seeds):
        keys = keys_or_seeds[None] if keys_or_seeds.ndim == 0 else keys_or_seeds
        if keys.ndim != 1:
            raise ValueError(f"keys must have one (seed) axis, got shape {keys.shape}")
        return keys, None
    if isinstance(keys_or_seeds, (int, np.integer)) and not isinstance(keys_or_seeds, bool):
        keys_or_seeds = [int(keys_or_seeds)]
    arr = np.asarray(keys_or_seeds)
    if arr.ndim == 2 and arr.dtype == np.uint32:
        return jax.random.wrap_key_data(jnp.asarray(arr)), None
    if arr.ndim == 1 and arr.size and arr.dtype.kind in "iu":
        seeds = [int(s) for s in arr]
        data = np.stack([np.asarray(jax.random.key_data(jax.random.key(s))) for s in seeds])
        return jax.random.wrap_key_data(jnp.asarray(data)), seeds
    raise ValueError(
        "keys_or_seeds must be an int, a non-empty sequence of ints, typed keys with one axis "
        f"or raw uint32 keys shaped (n, 2); got {keys_or_seeds!r}"
    )


def _is_buffer(path) -> bool:
    return BUFFER_KEYWORD in path_str(path).lower()


def to_saveable(state, save_buffer: bool):
    """Typed keys -> raw key data (orbax stores plain arrays); buffer leaves ->
    None when ``save_buffer`` is False."""

    def conv(path, x):
        if not save_buffer and _is_buffer(path):
            return None
        return jax.random.key_data(x) if is_key(x) else x

    return jax.tree_util.tree_map_with_path(conv, state)


def from_saveable(saved, template, save_buffer: bool):
    """Inverse of to_saveable against ``template`` (the abstract or fresh
    state): key data re-wrapped with the template's key implementation, buffer
    leaves taken from the template when they were not saved. Fields that
    are None in the template (e.g. a laser env state's unused ``history``)
    are None in the checkpoint too, and stay None."""
    is_none = lambda x: x is None
    t_leaves, treedef = jax.tree_util.tree_flatten_with_path(template, is_leaf=is_none)
    s_leaves = jax.tree.leaves(saved, is_leaf=is_none)
    if len(s_leaves) != len(t_leaves):
        raise ValueError(
            f"checkpoint state has {len(s_leaves)} leaves, the algorithm's state {len(t_leaves)}"
        )
    out = []
    for (path, t), s in zip(t_leaves, s_leaves):
        if t is None:
            out.append(None)
        elif not save_buffer and _is_buffer(path):
            out.append(t)
        elif is_key(t):
            out.append(jax.random.wrap_key_data(s, impl=key_impl_name(t)))
        else:
            out.append(s)
    return jax.tree_util.tree_unflatten(treedef, out)


# --------------------------------------------------------------------------
# Orbax (orbax-checkpoint 0.12 CheckpointManager + args API)
# --------------------------------------------------------------------------


def manager(directory: str, max_to_keep: int | None, *, read_only: bool = False, processes=None):
    """A CheckpointManager for ``directory``. Without ``processes`` it involves
    this process alone, also inside a multi-process job (e.g. ``load_run`` on
    process 0); with ``processes`` every process must make the same calls."""
    import orbax.checkpoint as ocp

    directory = os.path.abspath(directory)
    create, extra = not read_only, {}
    if processes is None and jax.process_count() > 1:
        me = jax.process_index()
        extra["multiprocessing_options"] = ocp.options.MultiprocessingOptions(
            primary_host=me, active_processes={me})
        if create:  # orbax creates folders only with every process taking part
            os.makedirs(directory, exist_ok=True)
            create = False
    # Loading only needs create=False (read_only=True works too but logs two
    # warnings on every load_policy). A kill can leave a half-written step
    # behind: a writer removes it.
    options = ocp.CheckpointManagerOptions(
        max_to_keep=max_to_keep, create=create, cleanup_tmp_directories=not read_only, **extra)
    return ocp.CheckpointManager(directory, options=options)


def _process_mesh(processes):
    """One device per process, in process order: its rows of the batch."""
    from jax.sharding import Mesh

    devices = [
        min((d for d in jax.devices() if d.process_index == p), key=lambda d: d.id)
        for p in range(processes.count)
    ]
    return Mesh(np.asarray(devices), (BATCH_AXIS,))


def save(mngr, step: int, state, save_buffer: bool, meta: dict, processes=None):
    """Save ``step`` and, once orbax has finished it, record its checksums
    (process 0). The save is complete when this returns."""
    import orbax.checkpoint as ocp

    tree = to_saveable(state, save_buffer)
    if processes is not None:
        from jax.experimental import multihost_utils
        from jax.sharding import PartitionSpec

        tree = multihost_utils.host_local_array_to_global_array(
            jax.device_get(tree), _process_mesh(processes), PartitionSpec(BATCH_AXIS)
        )
    mngr.save(
        step,
        args=ocp.args.Composite(state=ocp.args.StandardSave(tree), meta=ocp.args.JsonSave(meta)),
    )
    mngr.wait_until_finished()
    if processes is None or processes.index == 0:
        keep_env_files(os.fspath(mngr.directory), meta.get("env_kwargs"))
        record_checksums(os.fspath(mngr.directory), step)


def keep_env_files(directory: str, env_kwargs):
    """Copy the files ``env_kwargs`` names (FILE_KWARGS) into ``<directory>/env_files/``
    where they are not there already, byte for byte (module docstring)."""
    for key, name in FILE_KWARGS.items():
        src = (env_kwargs or {}).get(key)
        if not src:
            continue
        data, dst = _bytes(src), os.path.join(directory, ENV_FILES, name)
        if os.path.islink(dst) or not os.path.isfile(dst) or _bytes(dst) != data:
            write_atomic(dst, data)


def _bytes(path: str) -> bytes:
    with open(path, "rb") as f:
        return f.read()


def files_inside(meta: dict, directory: str) -> dict:
    """``meta`` with each file of its ``env_kwargs`` (FILE_KWARGS) replaced by
    its copy in ``<directory>/env_files/``, links resolved inside the folder;
    UnsafePathError naming the key and the path (never opened) where there is
    no such copy."""
    env_kwargs = dict(meta.get("env_kwargs") or {})
    for key, name in FILE_KWARGS.items():
        given = env_kwargs.get(key)
        if given is None:
            continue
        copy = os.path.join(directory, ENV_FILES, name)
        if not isinstance(given, str) or not os.path.lexists(copy):
            raise UnsafePathError(
                f"checkpoint {directory}: env_kwargs {key} {given!r} names a file outside the checkpoint folder "
                f"and the folder holds no copy of it ({ENV_FILES}/{name}); a checkpoint opens only files inside "
                f"its folder (if that file is the run's, copy it to {copy})")
        try:
            env_kwargs[key] = inside(directory, ENV_FILES, name, what=f"checkpoint {directory}: env_kwargs {key}")
        except ValueError as e:
            raise UnsafePathError(str(e)) from None
        if not os.path.isfile(env_kwargs[key]):
            raise UnsafePathError(f"checkpoint {directory}: {ENV_FILES}/{name} is not a file")
    return {**meta, "env_kwargs": env_kwargs}


def links_out(folder: str, root: str) -> list:
    """Paths below ``folder`` (itself included) that are links leading out of ``root``."""
    real_root = os.path.realpath(root)
    paths = [folder] + [os.path.join(here, n) for here, dirs, names in os.walk(folder) for n in dirs + names]
    return [os.path.relpath(p, root) for p in paths
            if os.path.islink(p) and os.path.commonpath([real_root, os.path.realpath(p)]) != real_root]


def restore_meta(mngr, step: int) -> dict:
    import orbax.checkpoint as ocp

    return mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta


def restore_state(mngr, step: int, abstract_state, template, save_buffer: bool, processes=None):
    """Restore against ``jax.eval_shape`` of the vmapped init (this process's
    rows), then turn key data back into typed keys."""
    import orbax.checkpoint as ocp
    from jax.experimental import multihost_utils
    from jax.sharding import NamedSharding, PartitionSpec, SingleDeviceSharding

    if processes is None:  # this process alone, whatever devices or processes wrote the checkpoint
        rows, sharding = 1, SingleDeviceSharding(jax.local_devices()[0])
    else:
        mesh, spec = _process_mesh(processes), PartitionSpec(BATCH_AXIS)
        rows, sharding = processes.count, NamedSharding(mesh, spec)
    target = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct((x.shape[0] * rows,) + x.shape[1:], x.dtype, sharding=sharding),
        jax.eval_shape(lambda s: to_saveable(s, save_buffer), abstract_state),
    )
    restored = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target))).state
    if processes is not None:
        restored = multihost_utils.global_array_to_host_local_array(restored, mesh, spec)
    # Orbax returns arrays committed to a device; fresh ones are uncommitted,
    # and jit would compile the chunk a second time for the difference.
    restored = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)), restored)
    return from_saveable(restored, template, save_buffer)


# --------------------------------------------------------------------------
# Checksums, and restoring the newest intact checkpoint
# --------------------------------------------------------------------------

UNRECORDED = "no checksums recorded"


def _digests(folder: str) -> dict:
    out = {}
    for root, dirs, files in os.walk(folder):
        dirs.sort()
        for name in sorted(files):
            path = os.path.join(root, name)
            rel = os.path.relpath(path, folder).replace(os.sep, "/")
            if rel == MANIFEST:
                continue
            h = hashlib.sha256()
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
            out[rel] = h.hexdigest()
    return out


def record_checksums(directory: str, step: int):
    folder = os.path.join(os.path.abspath(directory), str(step))
    write_json(os.path.join(folder, MANIFEST), {"algorithm": "sha256", "files": _digests(folder)}, sort_keys=True)


def verify_checksums(directory: str, step: int) -> str | None:
    """None if every file of the step matches its manifest, ``UNRECORDED``
    if it has none, else what is wrong."""
    folder = os.path.join(os.path.abspath(directory), str(step))
    path = os.path.join(folder, MANIFEST)
    out = links_out(folder, directory)
    if out:
        return f"{out[0]} is a link out of the checkpoint folder" + (f" ({len(out)} such links)" if len(out) > 1 else "")
    if not os.path.exists(path):
        return UNRECORDED
    try:
        recorded = read_json(path)["files"]
        assert isinstance(recorded, dict)
    except (OSError, ValueError, KeyError, TypeError, AssertionError) as e:
        return f"its checksum file {MANIFEST} is unreadable ({type(e).__name__})"
    found = _digests(folder)
    bad = sorted(k for k in set(recorded) | set(found) if recorded.get(k) != found.get(k))
    if not bad:
        return None
    what = [f"{k} ({'missing' if k not in found else 'not recorded' if k not in recorded else 'changed'})"
            for k in bad[:3]]
    return "checksum mismatch: " + ", ".join(what) + (f" and {len(bad) - 3} more" if len(bad) > 3 else "")


def _short(e: Exception) -> str:
    lines = str(e).strip().splitlines()
    return f"{type(e).__name__}: {lines[0][:200] if lines else ''}".rstrip(": ")


def _set_aside(mngr, directory: str, steps, processes):
    """Rename broken steps to ``<step>.corrupt`` so that training can write them again."""
    if processes is None or processes.index == 0:
        for s in steps:
            src = os.path.join(directory, str(s))
            dst, i = src + ".corrupt", 1
            while os.path.exists(dst):
                dst, i = f"{src}.corrupt{i}", i + 1
            if os.path.isdir(src):
                os.rename(src, dst)
    if processes is not None:
        processes.gather(np.zeros((), np.int32))  # every process after the renames
    mngr.reload()


def restore_intact(mngr, directory: str, restore, *, step: int | None = None, writer: bool = False,
                   processes=None):
    """``(step, restore(step))`` for the newest step (or just ``step``) whose
    checksums match and that restores; broken ones are named in a
    CheckpointWarning and, with ``writer``, set aside. With ``processes``
    the processes restore collectively: process 0's checksum verdict
    decides, and a step orbax cannot read raises instead of falling back.
    Raises CheckpointError naming the folder when no step is intact;
    DifferentRunError from ``restore`` propagates."""
    directory = os.path.abspath(directory)
    steps = [step] if step is not None else sorted(mngr.all_steps(), reverse=True)
    problems, broken = [], []
    for s in steps:
        problem = verify_checksums(directory, s)
        if processes is not None:  # process 0's verdict, on every process
            code = 0 if problem is None else 1 if problem == UNRECORDED else 2
            code = int(np.asarray(processes.gather(np.asarray(code, np.int32))).reshape(-1)[0])
            problem = (None, UNRECORDED, problem or "checksum mismatch (seen by process 0)")[code]
        if problem in (None, UNRECORDED):
            try:
                result = restore(s)
            except (DifferentRunError, UnknownAlgorithmError, UnsafePathError):  # not a broken step: in every step
                raise
            except Exception as e:
                if processes is not None:
                    raise CheckpointError(f"checkpoint {directory}/{s} is unreadable ({_short(e)})") from e
                problem = f"unreadable ({_short(e)})"
            else:
                if problem == UNRECORDED:
                    warnings.warn(f"checkpoint {directory}/{s} has no {MANIFEST} (written before checksums were "
                                  "recorded, or stopped before it was): restored without verification",
                                  CheckpointWarning, stacklevel=2)
                if problems:
                    warnings.warn(f"restored checkpoint {directory}/{s} instead of the newer, broken "
                                  + "; ".join(problems), CheckpointWarning, stacklevel=2)
                    if writer:
                        _set_aside(mngr, directory, broken, processes)
                return s, result
        problems.append(f"{directory}/{s}: {problem}")
        broken.append(s)
    raise CheckpointError(f"no intact checkpoint in {directory}: " + "; ".join(problems)
                          + ". Delete the broken step folders (or the whole folder) to start afresh.")
