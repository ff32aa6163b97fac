"""Host-side training driver: chunked jit, progress bar, checkpoints, resume.

The agents train entirely on device (``jit(vmap(trainer.train))``); this
module is the thin host loop the sweep, the notebooks and the CLI use instead
when they want to watch or interrupt a run. It jits two programs once:

    states = jit(vmap(trainer.init))(keys, hparams)      # leading seed axis
    states, metrics = jit(vmap(trainer.train_chunk))(states)  # x num_chunks

and calls the second from a Python loop, one chunk (about
``config.eval_every`` environment steps per seed plus an evaluation) at a
time. Between chunks the host updates the progress bar, stores the
evaluation metrics and writes an orbax checkpoint of the *whole* train state
(params, optimiser states, replay buffer, normalisation statistics, RNG keys,
environment states). Because a chunk is a pure function of the state,
restoring the state and calling the same jitted chunk again gives
bit-identical results: a resumed run equals an uninterrupted one.

Checkpoint layout (an orbax ``CheckpointManager`` directory)::

    <dir>/<step>/state   StandardSave of the train state (typed keys as key data)
    <dir>/<step>/meta    JsonSave: algo, config, env id/overrides, seeds,
                         hparams, chunk index, metrics so far, ...
    <dir>/run.json       summary of the last call (written atomically)

``<step>`` is the number of completed chunks.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import importlib
import inspect
import json
import os
import tempfile
import time
import types
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from temporl_jax.agents import ALGORITHMS, get_algorithm

FORMAT_VERSION = 1
BUFFER_KEYWORD = "buffer"  # state sub-trees whose path contains this are the replay buffer

__all__ = [
    "RunResult",
    "LoadedRun",
    "run",
    "load_run",
    "load_policy",
    "resolve_algorithm",
    "make_env",
    "clear_cache",
    "config_to_dict",
    "config_from_dict",
]


class RunResult(NamedTuple):
    states: Any  # final TrainState pytree, leading seed axis
    metrics: dict  # name -> np.ndarray (seeds, chunks_done), restored history included
    wall_time: float  # seconds spent in this call (compilation included)
    env_steps: int  # environment steps per seed so far (metrics["env_steps"][:, -1])
    chunks_done: int
    num_chunks: int
    trainer: Any
    config: Any
    algo: str
    env: Any
    env_params: Any
    keys: jax.Array  # typed PRNG keys, one per seed
    meta: dict  # the JSON metadata of the last checkpoint (or what it would be)


class LoadedRun(NamedTuple):
    states: Any
    meta: dict
    metrics: dict
    trainer: Any
    config: Any
    module: types.ModuleType
    env: Any
    env_params: Any
    step: int


# --------------------------------------------------------------------------
# Algorithms and configs
# --------------------------------------------------------------------------


def resolve_algorithm(algo) -> tuple[types.ModuleType, str]:
    """``algo`` (a name in ALGORITHMS, a dotted module path, or a module) ->
    (module, name). The name is what the metadata records."""
    if isinstance(algo, str):
        if algo in ALGORITHMS:
            module = get_algorithm(algo)
        elif "." in algo:
            module = importlib.import_module(algo)
        else:
            get_algorithm(algo)  # raises the ValueError listing the known names
            raise AssertionError("unreachable")
    elif isinstance(algo, types.ModuleType):
        module = algo
    else:
        raise TypeError(
            f"algo must be one of {ALGORITHMS}, a module path or a module, got {algo!r}"
        )
    for attr in ("Config", "make_train"):
        if not hasattr(module, attr):
            raise TypeError(f"algorithm module {module.__name__!r} has no {attr!r} (see temporl_jax.agents)")
    short = module.__name__.rsplit(".", 1)[-1]
    name = short if module.__name__ == f"temporl_jax.agents.{short}" else module.__name__
    return module, name


def _to_json(value, where: str):
    """Plain-JSON version of a config / env-param value (tuples become lists)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (np.ndarray, jax.Array)):
        return np.asarray(value).tolist()
    if isinstance(value, (tuple, list)):
        return [_to_json(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        return {str(k): _to_json(v, f"{where}.{k}") for k, v in value.items()}
    raise TypeError(f"{where}: cannot store {type(value).__name__} {value!r} in JSON metadata")


def _tuples(value):
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: _tuples(v) for k, v in value.items()}
    return value


def config_to_dict(config) -> dict:
    """Dataclass fields of a Config as a JSON-ready dict (tuples -> lists)."""
    if not dataclasses.is_dataclass(config):
        raise TypeError(f"config must be a dataclass instance, got {type(config).__name__}")
    return {
        f.name: _to_json(getattr(config, f.name), f"config.{f.name}")
        for f in dataclasses.fields(config)
        if f.init
    }


def config_from_dict(config_cls, d: dict):
    """Inverse of config_to_dict: lists come back as tuples (network sizes);
    fields missing from ``d`` keep their defaults."""
    names = {f.name for f in dataclasses.fields(config_cls) if f.init}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{config_cls.__module__}.Config has no fields {unknown} (stored config: {d})")
    return config_cls(**{k: _tuples(v) for k, v in d.items()})


# --------------------------------------------------------------------------
# Environments
# --------------------------------------------------------------------------

_PROBE_IDS = ("PointProbe", "TimeLimitProbe")
_LARGE_DIFF = 64  # param differences with more numbers than this are not JSON metadata


def _probe_env(env_id):
    from temporl_jax.envs import probe

    env = {"PointProbe": probe.PointProbe, "TimeLimitProbe": probe.TimeLimitProbe}[env_id]()
    return env, env.default_params


@functools.lru_cache(maxsize=16)
def _make_cached(env_id: str, kwargs_json: str):
    # Laser envs precompute their pulse model on the host (seconds): build
    # each (id, kwargs) once per process. Envs and params are immutable.
    import temporl_jax

    kwargs = json.loads(kwargs_json)
    make = getattr(temporl_jax, "make", None)
    if env_id in _PROBE_IDS:
        try:
            env, params = make(env_id) if make is not None else _probe_env(env_id)
        except Exception:
            env, params = _probe_env(env_id)
        # Probes take no constructor arguments: kwargs are param fields.
        return env, _apply_overrides(params, kwargs, env_id) if kwargs else params
    if make is None:
        raise ValueError(
            f"unknown environment id {env_id!r}: temporl_jax.make is not available "
            f"and the runner only knows {_PROBE_IDS} locally"
        )
    env, params = make(env_id, **_tuples(kwargs))
    return env, params


def make_env(env_id: str, kwargs: dict | None = None, overrides: dict | None = None):
    """``temporl_jax.make(env_id, **kwargs)`` (the probe ids also work without
    it; for them ``kwargs`` are param fields), then ``overrides`` (param field
    -> value, nested dicts for nested params) applied to the params."""
    if not isinstance(env_id, str):
        raise TypeError(f"env id must be a string, got {env_id!r}")
    env, params = _make_cached(env_id, _canon(_to_json(kwargs or {}, "env_kwargs")))
    if overrides:
        params = _apply_overrides(params, overrides, "env_params")
    return env, params


def _params_diff(default, actual):
    """Fields of ``actual`` that differ from ``default`` (None when equal)."""
    if dataclasses.is_dataclass(default) and type(default) is type(actual):
        out = {}
        for f in dataclasses.fields(default):
            d = _params_diff(getattr(default, f.name), getattr(actual, f.name))
            if d is not None:
                out[f.name] = d
        return out or None
    a, b = np.asarray(default), np.asarray(actual)
    if a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"):
        return None
    return _to_json(actual, "env_params")


def _diff_size(d) -> int:
    if isinstance(d, dict):
        return sum(_diff_size(v) for v in d.values())
    return int(np.size(d)) if d is not None else 0


def _apply_overrides(params, overrides: dict, where: str):
    changes = {}
    for name, value in overrides.items():
        if not hasattr(params, name):
            raise ValueError(f"{where} has no field {name!r} (overrides: {overrides})")
        cur = getattr(params, name)
        if dataclasses.is_dataclass(cur) and isinstance(value, dict):
            changes[name] = _apply_overrides(cur, value, f"{where}.{name}")
        elif isinstance(cur, (np.ndarray, jax.Array)):
            changes[name] = jnp.asarray(value, dtype=cur.dtype)
        elif isinstance(cur, bool):
            changes[name] = bool(value)
        elif isinstance(cur, int):
            changes[name] = int(value)
        elif isinstance(cur, float):
            changes[name] = float(value)
        else:
            changes[name] = _tuples(value)
    return dataclasses.replace(params, **changes)


def _same_env_structure(env_a, params_a, env_b, params_b) -> bool:
    if type(env_a) is not type(env_b):
        return False
    try:
        for space in ("observation_space", "action_space"):
            if getattr(env_a, space)(params_a).shape != getattr(env_b, space)(params_b).shape:
                return False
        sa = jax.tree.map(lambda x: np.shape(x), params_a)
        sb = jax.tree.map(lambda x: np.shape(x), params_b)
        return jax.tree.structure(params_a) == jax.tree.structure(params_b) and sa == sb
    except Exception:
        return False


def _id_key(env_id, kwargs, overrides) -> tuple:
    return ("id", env_id, _canon(kwargs or {}), _canon(overrides or {}))


class _EnvSpec(NamedTuple):
    env: Any
    params: Any
    env_id: str | None  # None: the metadata cannot rebuild this env
    kwargs: dict | None  # for temporl_jax.make
    overrides: dict | None  # param fields that differ from make(env_id, **kwargs)
    cache_key: tuple
    note: str | None = None


def _resolve_env(spec, env_id=None) -> _EnvSpec:
    """``spec`` is an id, ``(id, make_kwargs)`` or ``(env, env_params)``.

    For the last form the id is ``env_id`` if given, else ``env.name``, kept
    only when that id rebuilds an environment of the same type and shapes;
    the overrides are then the param fields that differ from the id's
    defaults (a difference in large arrays, e.g. a custom spectrum, cannot be
    stored and leaves the id out)."""
    if isinstance(spec, str):
        env, params = make_env(spec)
        return _EnvSpec(env, params, spec, None, None, _id_key(spec, None, None))
    if isinstance(spec, (tuple, list)) and len(spec) == 2:
        first, second = spec
        if isinstance(first, str):
            if second is not None and not isinstance(second, dict):
                raise TypeError(f"env kwargs must be a dict, got {type(second).__name__}")
            kwargs = _to_json(second, "env_kwargs") if second else None
            env, params = make_env(first, kwargs)
            return _EnvSpec(env, params, first, kwargs, None, _id_key(first, kwargs, None))
        env, params = first, second
        # The trainer cache entry keeps both objects alive: their ids stay unique.
        key = ("obj", id(env), id(params))
        candidate = env_id if env_id is not None else getattr(env, "name", None)
        if not isinstance(candidate, str):
            return _EnvSpec(env, params, None, None, None, key)
        try:
            ref_env, ref_params = make_env(candidate)
        except Exception:
            if env_id is not None:
                raise
            return _EnvSpec(env, params, None, None, None, key, f"{candidate!r} is not a known id")
        if not _same_env_structure(env, params, ref_env, ref_params):
            if env_id is not None:
                raise ValueError(f"env_id {env_id!r} builds a different environment than the one passed")
            return _EnvSpec(env, params, None, None, None, key, f"{candidate!r} builds another env")
        diff = _params_diff(ref_params, params)
        if _diff_size(diff) > _LARGE_DIFF:
            return _EnvSpec(
                env, params, None, None, None, key,
                f"params differ from {candidate!r} defaults in large arrays (custom spectrum?)",
            )
        return _EnvSpec(env, params, candidate, None, diff, key)
    raise TypeError(f"env must be an id, (id, make_kwargs) or (env, env_params), got {type(spec).__name__}")


# --------------------------------------------------------------------------
# Keys, hyperparameters, pytree helpers
# --------------------------------------------------------------------------


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _as_keys(keys_or_seeds):
    """-> (typed keys (n,), list of int seeds or None).

    Accepts an int seed, a sequence / 1-D integer array of seeds, typed keys
    (``jax.random.key``) or raw uint32 keys shaped (n, 2)."""
    if _is_key(keys_or_seeds):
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


def _batch_hparams(config, hparams, n: int):
    """config.hparams() (or ``hparams``) with a leading seed axis of size n.
    Leaves without the seed axis are broadcast; dtypes are made strong."""
    base = config.hparams()
    hp = base if hparams is None else hparams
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
            f"(one value per seed), got {x.shape}"
        )

    return jax.tree_util.tree_map_with_path(batch, base, hp)


def _strip_weak(tree):
    # Arrays restored from disk are never weakly typed; making live ones strong
    # too keeps the chunk's compiled program (and so its numerics) identical
    # between a fresh and a resumed run.
    return jax.tree.map(lambda x: x if _is_key(x) else x.astype(x.dtype), tree)


def _path_str(path) -> str:
    return jax.tree_util.keystr(path, simple=True, separator="/")


def _is_buffer(path) -> bool:
    return BUFFER_KEYWORD in _path_str(path).lower()


def _to_saveable(state, save_buffer: bool):
    """Typed keys -> raw key data (orbax stores plain arrays); buffer leaves ->
    None when ``save_buffer`` is False."""

    def conv(path, x):
        if not save_buffer and _is_buffer(path):
            return None
        return jax.random.key_data(x) if _is_key(x) else x

    return jax.tree_util.tree_map_with_path(conv, state)


def _from_saveable(saved, template, save_buffer: bool):
    """Inverse of _to_saveable against ``template`` (the abstract or fresh
    state): key data re-wrapped with the template's key implementation, buffer
    leaves taken from the template when they were not saved."""
    t_leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    s_leaves = jax.tree.leaves(saved, is_leaf=lambda x: x is None)
    if len(s_leaves) != len(t_leaves):
        raise ValueError(
            f"checkpoint state has {len(s_leaves)} leaves, the algorithm's state {len(t_leaves)}"
        )
    out = []
    for (path, t), s in zip(t_leaves, s_leaves):
        if not save_buffer and _is_buffer(path):
            out.append(t)
        elif _is_key(t):
            out.append(jax.random.wrap_key_data(s, impl=_key_impl_name(t)))
        else:
            out.append(s)
    return jax.tree_util.tree_unflatten(treedef, out)


def _key_impl_name(keys) -> str:
    """Name of the PRNG implementation of concrete or abstract typed keys."""
    if isinstance(keys, jax.ShapeDtypeStruct):
        names = []
        jax.eval_shape(lambda k: names.append(str(jax.random.key_impl(k))), keys)
        return names[0]
    return str(jax.random.key_impl(keys))


def _tree_to_json(tree) -> dict:
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {
        _path_str(p): {"dtype": str(np.asarray(x).dtype), "value": np.asarray(x).tolist()}
        for p, x in leaves
    }


def _metrics_to_json(history: dict) -> dict:
    return {
        k: {"dtype": str(v[0].dtype), "value": np.stack(v, axis=1).tolist()} for k, v in history.items()
    }


def _metrics_from_json(d: dict) -> dict:
    # JSON floats are doubles: float32 values round-trip exactly.
    return {k: np.asarray(v["value"], dtype=v["dtype"]) for k, v in d.items()}


def _stack_metrics(history: dict, n: int) -> dict:
    return {k: np.stack(v, axis=1) if v else np.zeros((n, 0)) for k, v in history.items()}


def _env_steps(history: dict, done: int, config) -> int:
    """Env steps per seed after ``done`` chunks: the agents' own count (PPO
    rounds a chunk up to whole rollouts), else chunks * eval_every."""
    if done and history.get("env_steps"):
        return int(np.max(history["env_steps"][done - 1]))
    return done * int(config.eval_every)


def _canon(x) -> str:
    return json.dumps(x, sort_keys=True)


def _write_json_atomic(path: str, data: dict):
    d = os.path.dirname(path)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=1, sort_keys=True)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


# --------------------------------------------------------------------------
# Checkpoints (orbax-checkpoint 0.12 CheckpointManager + args API)
# --------------------------------------------------------------------------


def _manager(directory: str, max_to_keep: int | None, *, read_only: bool = False):
    import orbax.checkpoint as ocp

    # Loading only needs create=False (read_only=True works too but logs
    # two warnings on every load_policy).
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=not read_only)
    return ocp.CheckpointManager(os.path.abspath(directory), options=options)


def _save(mngr, step: int, state, save_buffer: bool, meta: dict):
    import orbax.checkpoint as ocp

    mngr.save(
        step,
        args=ocp.args.Composite(
            state=ocp.args.StandardSave(_to_saveable(state, save_buffer)),
            meta=ocp.args.JsonSave(meta),
        ),
    )


def _restore_meta(mngr, step: int) -> dict:
    import orbax.checkpoint as ocp

    return mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta


def _restore_state(mngr, step: int, abstract_state, template, save_buffer: bool):
    """Restore against ``jax.eval_shape`` of the vmapped init (converted like a
    saved state), then turn key data back into typed keys."""
    import orbax.checkpoint as ocp

    target = jax.eval_shape(lambda s: _to_saveable(s, save_buffer), abstract_state)
    restored = mngr.restore(
        step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target))
    ).state
    # Orbax returns arrays committed to a device; fresh ones are uncommitted,
    # and jit would compile the chunk a second time for the difference.
    restored = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)), restored)
    return _from_saveable(restored, template, save_buffer)


# --------------------------------------------------------------------------
# The driver
# --------------------------------------------------------------------------


class _Compiled(NamedTuple):
    trainer: Any
    init: Callable  # jit(vmap(init)): (keys, hparams) -> states
    chunk: Callable  # jit(vmap(train_chunk)): states -> (states, metrics)
    env: Any
    env_params: Any


_CACHE: "collections.OrderedDict[tuple, _Compiled]" = collections.OrderedDict()
_CACHE_SIZE = 8


def clear_cache():
    """Forget the trainers (and their compiled chunks) kept between calls."""
    _CACHE.clear()


def _make_trainer(module, config, env, env_params):
    """``module.make_train``, stepping the env's lean twin in training when it
    has one (``env.lean()``: the laser MDPs then skip the metric their reward
    does not need, ~15 % of a step) and evaluating on ``env`` itself, so the
    reported metrics are complete. Algorithms without ``eval_env`` get ``env``."""
    lean = getattr(env, "lean", None)
    if lean is not None and "eval_env" in inspect.signature(module.make_train).parameters:
        train_env = lean()
        if train_env is not env:
            return module.make_train(config, train_env, env_params, eval_env=env)
    return module.make_train(config, env, env_params)


def _compiled(module, config, env, env_params, env_key) -> _Compiled:
    """The trainer and its jitted programs for (algo, config, env).

    jax caches compilations per Python function, and ``make_train`` returns
    new closures every time; keeping the trainer lets repeated calls with the
    same setup (resume, notebooks, load_policy after run) skip recompiling."""
    key = (module.__name__, _canon(config_to_dict(config)), env_key)
    hit = _CACHE.get(key)
    if hit is not None:
        _CACHE.move_to_end(key)
        return hit
    trainer = _make_trainer(module, config, env, env_params)
    entry = _Compiled(
        trainer=trainer,
        init=jax.jit(lambda k, h: _strip_weak(jax.vmap(trainer.init)(k, h))),
        chunk=jax.jit(lambda s: _strip_weak(jax.vmap(trainer.train_chunk)(s))),
        env=env,
        env_params=env_params,
    )
    _CACHE[key] = entry
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return entry


def _static_meta(algo_name, module, config, spec: _EnvSpec, keys, seeds, hp, save_buffer, num_chunks):
    return {
        "format_version": FORMAT_VERSION,
        "algo": algo_name,
        "algo_module": module.__name__,
        "config": config_to_dict(config),
        "env_id": spec.env_id,
        "env_kwargs": spec.kwargs,
        "env_overrides": spec.overrides,
        "env_class": f"{type(spec.env).__module__}.{type(spec.env).__name__}",
        "env_note": spec.note,
        "seeds": seeds,
        "key_data": np.asarray(jax.random.key_data(keys)).tolist(),
        "key_impl": _key_impl_name(keys),
        "num_seeds": int(keys.shape[0]),
        "hparams": _tree_to_json(hp),
        "save_buffer": bool(save_buffer),
        "num_chunks": int(num_chunks),
        "eval_every": int(config.eval_every),
    }


_MUST_MATCH = (
    "algo_module", "config", "env_id", "env_kwargs", "env_overrides", "env_class",
    "key_data", "key_impl", "hparams",
)


def run(
    algo,
    config,
    env,
    keys_or_seeds,
    *,
    hparams=None,
    progress: bool = True,
    checkpoint_dir: str | None = None,
    checkpoint_every: int = 1,
    resume: bool = True,
    save_buffer: bool = True,
    max_to_keep: int | None = 2,
    max_chunks: int | None = None,
    env_id: str | None = None,
) -> RunResult:
    """Train ``algo`` on several seeds at once, one jitted chunk at a time.

    Args:
      algo: a name in ``temporl_jax.agents.ALGORITHMS``, a dotted module path
        or a module following the agent contract.
      config: the algorithm's ``Config`` (None: its defaults; a dict: fields).
      env: an id for ``temporl_jax.make`` (probe ids "PointProbe" and
        "TimeLimitProbe" always work), ``(id, make_kwargs)`` such as
        ``("TempoRL-MDP2", {"b_integral": 1.0})``, or ``(env, env_params)``
        objects (the id is then ``env_id`` or ``env.name`` when that id
        rebuilds the same env, and the param fields that differ from its
        defaults are recorded; without an id the checkpoint cannot rebuild
        the environment and ``load_run`` needs ``env=``).
      keys_or_seeds: an int seed, a sequence of int seeds, typed keys with one
        axis or raw uint32 keys shaped (n, 2); n is the seed axis.
      hparams: None (``config.hparams()`` for every seed) or a pytree of that
        structure whose leaves are scalars (broadcast) or carry the seed axis
        (a grid: pair each grid point with its key).
      progress: tqdm bar with ETA, env steps/s over all seeds and the median
        over seeds of the latest ``x_T`` / ``fwhm_T``.
      checkpoint_dir: orbax directory; a checkpoint every ``checkpoint_every``
        chunks and after the last one (and on KeyboardInterrupt).
      resume: continue from the latest checkpoint in ``checkpoint_dir``; its
        metadata must match this call (algo, config, env, keys, hparams).
        With resume=False an existing checkpoint is an error.
      save_buffer: False leaves the replay buffer (state sub-trees whose path
        contains "buffer") out of checkpoints; a resume then starts from a
        freshly initialised (empty) buffer, so it is NOT identical to an
        uninterrupted run. On resume the checkpoint's setting wins.
      max_to_keep: checkpoints kept on disk (None: all).
      max_chunks: stop once this many chunks are done in total (restored ones
        included); the next call with the same directory resumes.
      env_id: id to record for an ``(env, env_params)`` pair.

    Returns a RunResult; ``metrics`` maps each metric of ``train_chunk`` to an
    array shaped (seeds, chunks_done).
    """
    module, algo_name = resolve_algorithm(algo)
    if config is None:
        config = module.Config()
    elif isinstance(config, dict):
        config = config_from_dict(module.Config, config)
    elif not isinstance(config, module.Config):
        raise TypeError(f"config must be a {module.__name__}.Config, got {type(config).__name__}")
    if not isinstance(checkpoint_every, int) or checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be an integer >= 1, got {checkpoint_every!r}")
    if max_chunks is not None and (not isinstance(max_chunks, int) or max_chunks < 0):
        raise ValueError(f"max_chunks must be None or an integer >= 0, got {max_chunks!r}")

    spec = _resolve_env(env, env_id)
    compiled = _compiled(module, config, spec.env, spec.params, spec.cache_key)
    trainer, init_fn, chunk_fn = compiled.trainer, compiled.init, compiled.chunk
    env, env_params = compiled.env, compiled.env_params
    keys, seeds = _as_keys(keys_or_seeds)
    n = int(keys.shape[0])
    hp = _batch_hparams(config, hparams, n)
    num_chunks = int(trainer.num_chunks)
    static = _static_meta(
        algo_name, module, config, spec, keys, seeds, hp, save_buffer, num_chunks
    )

    t_start = time.perf_counter()
    states, start, history, prior_wall = None, 0, {}, 0.0
    mngr = _manager(checkpoint_dir, max_to_keep) if checkpoint_dir is not None else None
    try:
        if mngr is not None and mngr.latest_step() is not None:
            step = mngr.latest_step()
            if not resume:
                raise FileExistsError(
                    f"{checkpoint_dir} already holds a checkpoint (chunk {step}); pass resume=True "
                    "to continue it or use another directory"
                )
            saved = _restore_meta(mngr, step)
            bad = [k for k in _MUST_MATCH if _canon(saved.get(k)) != _canon(static[k])]
            if bad:
                diffs = "; ".join(f"{k}: saved {saved.get(k)!r}, now {static[k]!r}" for k in bad)
                raise ValueError(f"checkpoint in {checkpoint_dir} is from a different run ({diffs})")
            save_buffer = bool(saved["save_buffer"])
            static["save_buffer"] = save_buffer
            abstract = jax.eval_shape(jax.vmap(trainer.init), keys, hp)
            template = abstract if save_buffer else init_fn(keys, hp)
            states = _restore_state(mngr, step, abstract, template, save_buffer)
            start = int(saved["chunk"])
            history = {k: list(v.T) for k, v in _metrics_from_json(saved["metrics"]).items()}
            prior_wall = float(saved.get("wall_time_total", 0.0))
        if states is None:
            states = init_fn(keys, hp)

        stop = num_chunks if max_chunks is None else min(num_chunks, max(max_chunks, start))
        done, saved_at = start, start
        steps_at_start = _env_steps(history, start, config)

        def meta_now():
            return dict(
                static,
                chunk=done,
                env_steps=_env_steps(history, done, config),
                metrics=_metrics_to_json(history),
                wall_time_total=prior_wall + time.perf_counter() - t_start,
            )

        bar = tqdm(
            total=num_chunks, initial=start, unit="chunk", desc=algo_name,
            disable=not progress, dynamic_ncols=True,
        )
        t_loop = time.perf_counter()
        try:
            for _ in range(start, stop):
                new_states, m = chunk_fn(states)
                m = jax.device_get(m)  # the per-chunk host sync
                states = new_states
                for k, v in m.items():
                    history.setdefault(k, []).append(np.asarray(v))
                done += 1
                if mngr is not None and (done % checkpoint_every == 0 or done == stop):
                    _save(mngr, done, states, save_buffer, meta_now())
                    saved_at = done
                if progress:
                    steps = _env_steps(history, done, config) - steps_at_start
                    sps = n * steps / max(time.perf_counter() - t_loop, 1e-9)
                    post = f"{sps:,.0f} env-steps/s"
                    for k, fmt in (("x_T", "{:.3f}"), ("fwhm_T", "{:.3f}")):
                        if k in m:
                            post += f" {k} " + fmt.format(float(np.median(m[k])))
                    bar.set_postfix_str(post)
                bar.update(1)
        except KeyboardInterrupt:
            if mngr is not None and saved_at != done:
                _save(mngr, done, states, save_buffer, meta_now())
            raise
        finally:
            bar.close()
        meta = meta_now()
        if mngr is not None:
            mngr.wait_until_finished()
            _write_json_atomic(
                os.path.join(os.path.abspath(checkpoint_dir), "run.json"),
                dict({k: v for k, v in meta.items() if k != "metrics"},
                     complete=done == num_chunks, latest_step=mngr.latest_step()),
            )
    finally:
        if mngr is not None:
            mngr.wait_until_finished()
            mngr.close()

    return RunResult(
        states=states,
        metrics=_stack_metrics(history, n),
        wall_time=time.perf_counter() - t_start,
        env_steps=_env_steps(history, done, config),
        chunks_done=done,
        num_chunks=num_chunks,
        trainer=trainer,
        config=config,
        algo=algo_name,
        env=env,
        env_params=env_params,
        keys=keys,
        meta=meta,
    )


# --------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------


def load_run(path: str, *, step: int | None = None, env=None) -> LoadedRun:
    """Restore the train states (seed axis included) and metadata of a run.

    The trainer is rebuilt from the metadata (algo module, Config, env id and
    overrides); pass ``env=(env, env_params)`` for runs recorded without an id.
    ``step`` (completed chunks) defaults to the latest checkpoint."""
    if not os.path.isdir(path):
        raise FileNotFoundError(f"no checkpoint directory at {path!r}")
    mngr = _manager(path, None, read_only=True)
    try:
        steps = mngr.all_steps()
        if not steps:
            raise FileNotFoundError(f"{path!r} holds no checkpoint")
        if step is None:
            step = mngr.latest_step()
        elif step not in steps:
            raise FileNotFoundError(f"{path!r} has no checkpoint for step {step}; it has {sorted(steps)}")
        meta = _restore_meta(mngr, step)
        module = importlib.import_module(meta["algo_module"])
        config = config_from_dict(module.Config, meta["config"])
        if env is not None:
            spec = _resolve_env(env)
            env_obj, env_params, env_key = spec.env, spec.params, spec.cache_key
        elif meta["env_id"] is None:
            note = f" ({meta['env_note']})" if meta.get("env_note") else ""
            raise ValueError(
                f"the run in {path!r} was recorded without an environment id{note}; "
                "pass env=(env, env_params)"
            )
        else:
            env_obj, env_params = make_env(meta["env_id"], meta["env_kwargs"], meta["env_overrides"])
            env_key = _id_key(meta["env_id"], meta["env_kwargs"], meta["env_overrides"])
        compiled = _compiled(module, config, env_obj, env_params, env_key)
        trainer, env_obj, env_params = compiled.trainer, compiled.env, compiled.env_params
        keys = jax.random.wrap_key_data(
            jnp.asarray(np.asarray(meta["key_data"], np.uint32)), impl=meta["key_impl"]
        )
        base = config.hparams()
        treedef = jax.tree.structure(base)
        paths = [_path_str(p) for p, _ in jax.tree_util.tree_flatten_with_path(base)[0]]
        hp = jax.tree_util.tree_unflatten(
            treedef,
            [np.asarray(meta["hparams"][p]["value"], meta["hparams"][p]["dtype"]) for p in paths],
        )
        save_buffer = bool(meta["save_buffer"])
        abstract = jax.eval_shape(jax.vmap(trainer.init), keys, hp)
        template = abstract if save_buffer else compiled.init(keys, hp)
        states = _restore_state(mngr, step, abstract, template, save_buffer)
    finally:
        mngr.close()
    return LoadedRun(
        states=states,
        meta=meta,
        metrics=_metrics_from_json(meta["metrics"]),
        trainer=trainer,
        config=config,
        module=module,
        env=env_obj,
        env_params=env_params,
        step=int(step),
    )


def load_policy(path: str, seed_index: int = 0, *, step: int | None = None, env=None) -> Callable:
    """Deterministic policy ``obs -> action`` (jitted ``trainer.act``) of one
    seed of a checkpointed run. ``obs`` may carry leading batch axes. The
    returned function has ``.state`` (that seed's TrainState) and ``.meta``."""
    loaded = load_run(path, step=step, env=env)
    n = loaded.meta["num_seeds"]
    if not isinstance(seed_index, (int, np.integer)) or not -n <= seed_index < n:
        raise IndexError(f"seed_index must be an integer in [0, {n}), got {seed_index!r}")
    state = jax.tree.map(lambda x: x[seed_index], loaded.states)
    obs_ndim = len(loaded.env.observation_space(loaded.env_params).shape)
    act = loaded.trainer.act

    @jax.jit
    def policy_fn(state, obs):
        obs = jnp.asarray(obs, jnp.float32)
        if obs.ndim == obs_ndim:
            return act(state, obs)
        batch = obs.shape[: obs.ndim - obs_ndim]
        flat = obs.reshape((-1,) + obs.shape[obs.ndim - obs_ndim:])
        actions = jax.vmap(act, in_axes=(None, 0))(state, flat)
        return actions.reshape(batch + actions.shape[1:])

    policy = functools.partial(policy_fn, state)

    def call(obs):
        return policy(obs)

    call.state = state
    call.meta = loaded.meta
    call.trainer = loaded.trainer
    return call
