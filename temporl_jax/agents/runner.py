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
environment states; see ``agents.checkpoint``). Because a chunk is a pure
function of the state, restoring the state and calling the same jitted chunk
again gives bit-identical results: a resumed run equals an uninterrupted one.
``<dir>/run.json`` (written atomically) summarises the last call.

Several processes (``jax.distributed``): pass ``processes``, an object with
``index``, ``count`` and ``gather(tree)`` (every process's numpy ``tree``
stacked along a new leading axis, on every process), e.g.
``experiments.multiprocess.Processes``. Every process calls ``run`` alike
with its own contiguous slice, in process order, of one batch (equal
slices); the processes share one checkpoint of the whole batch, ``meta``
describes the whole batch, and states, keys and metrics are this process's
rows. ``load_run`` reads such a checkpoint in any one process.
"""

from __future__ import annotations

import collections
import functools
import importlib
import json
import os
import time
import types
from typing import Any, Callable, NamedTuple

import jax
import numpy as np
from tqdm import tqdm

from temporl_jax.agents import ALGORITHMS, algorithm_of_checkpoint, get_algorithm, register_algorithm
from temporl_jax.agents import checkpoint as ckpt
from temporl_jax.agents.checkpoint import config_from_dict, config_to_dict
from temporl_jax.agents.hparams import batch_hparams
from temporl_jax.runtime.files import write_json

__all__ = ["RunResult", "LoadedRun", "run", "load_run", "resolve_algorithm", "make_env",
           "clear_cache", "config_to_dict", "config_from_dict"]


class RunResult(NamedTuple):
    states: Any  # final TrainState pytree, leading seed axis (this process's rows)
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
# Algorithms, environments, hyperparameters
# --------------------------------------------------------------------------


def resolve_algorithm(algo) -> tuple[types.ModuleType, str]:
    """``algo`` (a name in ALGORITHMS, a dotted module path, or a module) ->
    (module, name). The name is what the metadata records."""
    if isinstance(algo, str):
        module = importlib.import_module(algo) if "." in algo else get_algorithm(algo)
    elif isinstance(algo, types.ModuleType):
        module = algo
    else:
        raise TypeError(f"algo must be one of {ALGORITHMS}, a module path or a module, got {algo!r}")
    for attr in ("Config", "make_train"):
        if not hasattr(module, attr):
            raise TypeError(f"algorithm module {module.__name__!r} has no {attr!r} (see temporl_jax.agents)")
    register_algorithm(module)  # the caller's code chose it: its checkpoints may be loaded back
    short = module.__name__.rsplit(".", 1)[-1]
    name = short if module.__name__ == f"temporl_jax.agents.{short}" else module.__name__
    return module, name


def _as_config(module, config):
    if config is None:
        return module.Config()
    if isinstance(config, dict):
        return config_from_dict(module.Config, config)
    if not isinstance(config, module.Config):
        raise TypeError(f"config must be a {module.__name__}.Config, got {type(config).__name__}")
    return config


@functools.lru_cache(maxsize=16)
def _make_cached(env_id: str, kwargs_json: str):
    # Laser envs precompute their pulse model on the host (seconds): build
    # each (id, kwargs) once per process. Envs and params are immutable.
    from temporl_jax.envs.registry import make

    return make(env_id, **ckpt.tuples(json.loads(kwargs_json)))


def make_env(env_id: str, kwargs: dict | None = None):
    """``temporl_jax.make(env_id, **kwargs)``, built once per process."""
    if not isinstance(env_id, str):
        raise TypeError(f"env id must be a string, got {env_id!r}")
    return _make_cached(env_id, ckpt.canon(ckpt.to_json(kwargs or {}, "env_kwargs")))


def _env_spec(env) -> tuple[str, dict | None]:
    """``env`` (an id or ``(id, make_kwargs)``) -> (id, JSON kwargs or None)."""
    if isinstance(env, str):
        return env, None
    if isinstance(env, (tuple, list)) and len(env) == 2 and isinstance(env[0], str):
        if env[1] is not None and not isinstance(env[1], dict):
            raise TypeError(f"env kwargs must be a dict, got {type(env[1]).__name__}")
        return env[0], ckpt.to_json(env[1], "env_kwargs") if env[1] else None
    raise TypeError(f"env must be an id or (id, make_kwargs), got {env!r}")


def _strip_weak(tree):
    # Arrays restored from disk are never weakly typed; making live ones strong
    # too keeps the chunk's compiled program (and so its numerics) identical
    # between a fresh and a resumed run.
    return jax.tree.map(lambda x: x if ckpt.is_key(x) else x.astype(x.dtype), tree)


def _stack_metrics(history: dict, n: int) -> dict:
    return {k: np.stack(v, axis=1) if v else np.zeros((n, 0)) for k, v in history.items()}


def _env_steps(history: dict, done: int) -> int:
    """Env steps per seed after ``done`` chunks: the agents' own count (PPO
    rounds a chunk up to whole rollouts)."""
    return int(np.max(history["env_steps"][done - 1])) if done else 0


# --------------------------------------------------------------------------
# Trainers (cached with their jitted programs)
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


def build_trainer(module, config, env, env_params):
    """``module.make_train``, stepping the env's lean twin in training when it
    has one (``env.lean()``: the laser MDPs then skip the metric their reward
    does not need, ~15 % of a step) and evaluating on ``env`` itself, so the
    reported metrics are complete."""
    train_env = env.lean() if hasattr(env, "lean") else env
    return module.make_train(config, train_env, env_params, eval_env=env)


def _compiled(module, config, env_id: str, env_kwargs) -> _Compiled:
    """The trainer and its jitted programs for (algo, config, env).

    jax caches compilations per Python function, and ``make_train`` returns
    new closures every time; keeping the trainer lets repeated calls with the
    same setup (resume, notebooks, load_policy after run) skip recompiling."""
    key = (module.__name__, ckpt.canon(config_to_dict(config)), env_id, ckpt.canon(env_kwargs or {}))
    hit = _CACHE.get(key)
    if hit is not None:
        _CACHE.move_to_end(key)
        return hit
    env, env_params = make_env(env_id, env_kwargs)
    trainer = build_trainer(module, config, env, env_params)
    entry = _Compiled(
        trainer, jax.jit(lambda k, h: _strip_weak(jax.vmap(trainer.init)(k, h))),
        jax.jit(lambda s: _strip_weak(jax.vmap(trainer.train_chunk)(s))), env, env_params,
    )
    _CACHE[key] = entry
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return entry


# --------------------------------------------------------------------------
# The driver
# --------------------------------------------------------------------------


class _Start(NamedTuple):
    states: Any
    chunk: int  # chunks done before this call
    history: dict  # metric name -> list of (seeds,) arrays, one per chunk done
    wall: float  # wall time of earlier calls
    save_buffer: bool


def _restore_states(mngr, step, compiled, keys, hp, save_buffer, processes=None):
    abstract = jax.eval_shape(jax.vmap(compiled.trainer.init), keys, hp)
    template = abstract if save_buffer else compiled.init(keys, hp)  # the fresh buffer
    return ckpt.restore_state(mngr, step, abstract, template, save_buffer, processes)


def _restore_or_init(mngr, compiled, keys, hp, static, config, *, resume, directory, processes):
    """The latest checkpoint in ``mngr`` (after checking it is this run), or
    freshly initialised states."""
    step = None if mngr is None else mngr.latest_step()
    if step is None:
        return _Start(compiled.init(keys, hp), 0, {}, 0.0, static["save_buffer"])
    if not resume:
        raise FileExistsError(f"{directory} already holds a checkpoint (chunk {step}); pass resume=True "
                              "to continue it or use another directory")

    def restore(step):
        saved = ckpt.restore_meta(mngr, step)
        ckpt.check_same_run(saved, static, config, directory)
        return saved, _restore_states(mngr, step, compiled, keys, hp, bool(saved["save_buffer"]), processes)

    _, (saved, states) = ckpt.restore_intact(mngr, directory, restore, writer=True, processes=processes)
    n = int(keys.shape[0])
    lo = 0 if processes is None else processes.index * n
    metrics = ckpt.metrics_from_json(saved["metrics"])
    history = {k: list(v[lo: lo + n].T) for k, v in metrics.items()}
    return _Start(states, int(saved["chunk"]), history, float(saved.get("wall_time_total", 0.0)),
                  bool(saved["save_buffer"]))


def _report_chunks(on_chunk, history: dict, first: int, last: int):
    """``on_chunk(chunk, metrics of that chunk, env steps)`` for chunks first+1 .. last."""
    for c in range(first, last):
        on_chunk(c + 1, {k: v[c] for k, v in history.items()}, _env_steps(history, c + 1))


def _train_loop(compiled, start: _Start, stop: int, *, mngr, checkpoint_every, meta_now, progress,
                desc, num_chunks, processes, on_chunk):
    """Chunks ``start.chunk`` .. ``stop``, a checkpoint every
    ``checkpoint_every`` and after the last (and on KeyboardInterrupt, in a
    single process), then ``on_chunk``. Returns (states, chunks done);
    ``start.history`` grows."""
    states, history, done = start.states, start.history, start.chunk
    n = int(jax.tree.leaves(states)[0].shape[0])
    saved_at = done
    bar = tqdm(total=num_chunks, initial=done, unit="chunk", desc=desc, disable=not progress,
               dynamic_ncols=True)
    t_loop = time.perf_counter()
    try:
        for _ in range(start.chunk, stop):
            new_states, m = compiled.chunk(states)
            m = jax.device_get(m)  # the per-chunk host sync
            states = new_states
            for k, v in m.items():
                history.setdefault(k, []).append(np.asarray(v))
            done += 1
            if mngr is not None and (done % checkpoint_every == 0 or done == stop):
                ckpt.save(mngr, done, states, start.save_buffer, meta_now(done), processes)
                saved_at = done
            if on_chunk is not None:
                _report_chunks(on_chunk, history, done - 1, done)
            if progress:
                steps = _env_steps(history, done) - _env_steps(history, start.chunk)
                post = f"{n * steps / max(time.perf_counter() - t_loop, 1e-9):,.0f} env-steps/s"
                for k in ("x_T", "fwhm_T"):
                    if k in m:
                        post += f" {k} {float(np.median(m[k])):.3f}"
                bar.set_postfix_str(post)
            bar.update(1)
    except KeyboardInterrupt:
        # With several processes a save needs all of them: only a single one saves here.
        if mngr is not None and saved_at != done and processes is None:
            ckpt.save(mngr, done, states, start.save_buffer, meta_now(done), processes)
        raise
    finally:
        bar.close()
    return states, done


def _check_run_args(checkpoint_every, max_chunks):
    if not isinstance(checkpoint_every, int) or checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be an integer >= 1, got {checkpoint_every!r}")
    if max_chunks is not None and (not isinstance(max_chunks, int) or max_chunks < 0):
        raise ValueError(f"max_chunks must be None or an integer >= 0, got {max_chunks!r}")


class _Setup(NamedTuple):
    config: Any
    compiled: _Compiled
    keys: jax.Array
    hparams: dict  # leading seed axis
    static: dict  # ckpt.run_meta: the metadata that does not change between chunks


def _setup(algo, config, env, keys_or_seeds, hparams, save_buffer, processes) -> _Setup:
    """The algorithm, config, compiled trainer, keys, batched hparams and
    static metadata of a ``run`` call."""
    module, algo_name = resolve_algorithm(algo)
    config = _as_config(module, config)
    env_id, env_kwargs = _env_spec(env)
    compiled = _compiled(module, config, env_id, env_kwargs)
    keys, seeds = ckpt.as_keys(keys_or_seeds)
    hp = batch_hparams(config, hparams, int(keys.shape[0]))
    static = ckpt.run_meta(
        algo=algo_name, module=module, config=config, env_id=env_id, env_kwargs=env_kwargs,
        env=compiled.env, keys=keys, seeds=seeds, hparams=hp, save_buffer=save_buffer,
        num_chunks=int(compiled.trainer.num_chunks), processes=processes,
    )
    return _Setup(config, compiled, keys, hp, static)


def _meta_after(static: dict, history: dict, n: int, processes, wall_offset: float) -> Callable:
    """``meta_now(done)``: a checkpoint's metadata after ``done`` chunks:
    ``static``, the metrics so far (``history``, the whole batch) and the
    total wall time (``wall_offset`` + now: earlier calls' time included)."""

    def meta_now(done):
        metrics = ckpt.whole_batch(_stack_metrics(history, n), processes)
        return dict(static, chunk=done, env_steps=_env_steps(history, done), metrics=ckpt.metrics_to_json(metrics),
                    wall_time_total=wall_offset + time.perf_counter())

    return meta_now


def _write_summary(mngr, checkpoint_dir: str, meta: dict, complete: bool, processes):
    """``<dir>/run.json``: the last checkpoint's metadata without the metrics
    (process 0 only), once its writes are finished."""
    mngr.wait_until_finished()
    if processes is None or processes.index == 0:
        summary = dict(meta, complete=complete, latest_step=mngr.latest_step())
        del summary["metrics"]
        write_json(os.path.join(os.path.abspath(checkpoint_dir), "run.json"), summary, sort_keys=True)


def run(algo, config, env, keys_or_seeds, *, hparams=None, progress: bool = True,
        checkpoint_dir: str | None = None, checkpoint_every: int = 1, resume: bool = True,
        save_buffer: bool = True, max_to_keep: int | None = 2, max_chunks: int | None = None,
        processes=None, on_chunk: Callable | None = None) -> RunResult:
    """Train ``algo`` on several seeds at once, one jitted chunk at a time.

    Args:
      algo: a name in ``temporl_jax.agents.ALGORITHMS``, a dotted module path
        or a module following the agent contract.
      config: the algorithm's ``Config`` (None: its defaults; a dict: fields).
      env: an id for ``temporl_jax.make`` or ``(id, make_kwargs)`` such as
        ``("TempoRL-MDP2", {"b_integral": 1.0})``.
      keys_or_seeds: an int seed, a sequence of int seeds, typed keys with one
        axis or raw uint32 keys shaped (n, 2); n is the seed axis.
      hparams: None (``config.hparams()`` for every seed) or a dict of some
        of its names whose values are scalars (broadcast) or carry the seed
        axis (a grid: pair each grid point with its key); the others are the
        config's (``agents.hparams.batch_hparams``).
      progress: tqdm bar with ETA, env steps/s over all seeds and the median
        over seeds of the latest ``x_T`` / ``fwhm_T``.
      checkpoint_dir: orbax directory; a checkpoint every ``checkpoint_every``
        chunks and after the last one (and on KeyboardInterrupt), each with
        its checksums; a resume restores the newest intact one (see
        ``agents.checkpoint``).
      resume: continue from the latest checkpoint in ``checkpoint_dir``; its
        metadata must match this call (algo, config, env, keys, hparams; a
        config field the checkpoint lacks matches when it holds its default).
        With resume=False an existing checkpoint is an error.
      save_buffer: False leaves the replay buffer (state sub-trees whose path
        contains "buffer") out of checkpoints; a resume then starts from a
        freshly initialised (empty) buffer, so it is NOT identical to an
        uninterrupted run. On resume the checkpoint's setting wins.
      max_to_keep: checkpoints kept on disk (None: all).
      max_chunks: stop once this many chunks are done in total (restored ones
        included); the next call with the same directory resumes.
      processes: None, or in a multi-process job an object with ``index``,
        ``count`` and ``gather`` (see "Several processes" above).
      on_chunk: called as ``on_chunk(chunk, metrics, env_steps)`` after each
        chunk (and its checkpoint): the chunk's 1-based index, ``{name:
        (seeds,) array}`` of that chunk (this process's rows) and the env
        steps per seed so far. A resumed call first reports the restored
        chunks, in order, so a callback always sees the whole history.

    Returns a RunResult; ``metrics`` maps each metric of ``train_chunk`` to an
    array shaped (seeds, chunks_done).
    """
    _check_run_args(checkpoint_every, max_chunks)
    setup = _setup(algo, config, env, keys_or_seeds, hparams, save_buffer, processes)
    config, compiled, keys, hp, static = setup.config, setup.compiled, setup.keys, setup.hparams, setup.static
    algo_name, n, num_chunks = static["algo"], int(keys.shape[0]), static["num_chunks"]
    t_start = time.perf_counter()
    mngr = None if checkpoint_dir is None else ckpt.manager(checkpoint_dir, max_to_keep, processes=processes)
    try:
        start = _restore_or_init(mngr, compiled, keys, hp, static, config, resume=resume,
                                 directory=checkpoint_dir, processes=processes)
        static["save_buffer"] = start.save_buffer
        history = start.history
        meta_now = _meta_after(static, history, n, processes, start.wall - t_start)
        stop = num_chunks if max_chunks is None else min(num_chunks, max(max_chunks, start.chunk))
        if on_chunk is not None:
            _report_chunks(on_chunk, history, 0, start.chunk)
        states, done = _train_loop(
            compiled, start, stop, mngr=mngr, checkpoint_every=checkpoint_every, meta_now=meta_now,
            progress=progress, desc=algo_name, num_chunks=num_chunks, processes=processes, on_chunk=on_chunk,
        )
        meta = meta_now(done)
        if mngr is not None:
            _write_summary(mngr, checkpoint_dir, meta, done == num_chunks, processes)
    finally:
        if mngr is not None:
            mngr.wait_until_finished()
            mngr.close()
    return RunResult(
        states=states, metrics=_stack_metrics(history, n), wall_time=time.perf_counter() - t_start,
        env_steps=_env_steps(history, done), chunks_done=done, num_chunks=num_chunks,
        trainer=compiled.trainer, config=config, algo=algo_name, env=compiled.env,
        env_params=compiled.env_params, keys=keys, meta=meta,
    )


# --------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------


def load_run(path: str, *, step: int | None = None) -> LoadedRun:
    """Restore the train states (seed axis included: the whole batch, also of
    a multi-process run) and metadata of a run, in this process alone.

    The trainer is rebuilt from the metadata (algo module, Config, env id and
    kwargs). ``step`` (completed chunks) defaults to the newest intact
    checkpoint (checksums verified; a broken newer one is named in a
    warning); a given ``step`` that is broken raises CheckpointError."""
    if not os.path.isdir(path):
        raise FileNotFoundError(f"no checkpoint directory at {path!r}")
    mngr = ckpt.manager(path, None, read_only=True)

    def restore(step):
        meta = ckpt.files_inside(ckpt.restore_meta(mngr, step), os.path.abspath(path))  # no path outside opened
        module = algorithm_of_checkpoint(meta["algo_module"])
        config = config_from_dict(module.Config, meta["config"])
        compiled = _compiled(module, config, meta["env_id"], meta["env_kwargs"])
        keys = ckpt.wrap_keys(meta["key_data"], meta["key_impl"])
        hp = ckpt.tree_from_json(meta["hparams"], config.hparams())
        states = _restore_states(mngr, step, compiled, keys, hp, bool(meta["save_buffer"]))
        return LoadedRun(states=states, meta=meta, metrics=ckpt.metrics_from_json(meta["metrics"]),
                         trainer=compiled.trainer, config=config, module=module, env=compiled.env,
                         env_params=compiled.env_params, step=int(step))

    try:
        steps = mngr.all_steps()
        if not steps:
            raise FileNotFoundError(f"{path!r} holds no checkpoint")
        if step is not None and step not in steps:
            raise FileNotFoundError(f"{path!r} has no checkpoint for step {step}; it has {sorted(steps)}")
        return ckpt.restore_intact(mngr, path, restore, step=step)[1]
    finally:
        mngr.close()
