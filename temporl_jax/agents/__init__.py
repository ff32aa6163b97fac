"""Hand-written on-device RL agents: PPO, SAC, TRPO.

Contract shared by every algorithm module ``temporl_jax.agents.<algo>``
(``ppo``, ``sac``, ``trpo``), written once in ``agents.common``; the runner,
the sweep and the notebooks rely on it and nothing else:

- ``Config``: a ``flax.struct.dataclass`` inheriting ``common.AgentConfig``.
  Fields that fix shapes or loop lengths (total_timesteps, num_envs,
  eval_every, eval_episodes, network sizes, batch sizes, buffer size, ...)
  are ``common.static_field``; numeric hyperparameters that may be vmapped
  (gamma, learning_rate, tau, ...) are ordinary pytree leaves.
    * ``validate()`` checks every field once (types included) and raises
      ``ValueError`` naming the field, the bad value and what was expected;
      ``make_train`` calls it.
    * ``hparams()``: the traced hyperparameters (the non-static fields).
    * ``steps_per_chunk``: env steps per seed of one ``train_chunk`` (the
      fewest whole iterations covering ``eval_every``: a rollout for PPO and
      TRPO, ``num_envs * train_freq`` steps for SAC); ``num_chunks``:
      ``ceil(total_timesteps / steps_per_chunk)``.
- ``make_train(config, env, env_params, *, eval_env=None) -> common.Trainer``
  (a NamedTuple); ``eval_env`` (default ``env``) evaluates on another env
  object with the same ``env_params`` (the full-info twin of ``env.lean()``).
    * ``init(key, hparams=None) -> TrainState``: pure. ``key`` is a typed or
      raw key; ``hparams`` (default ``config.hparams()``, partial dicts
      allowed) is stored in the TrainState as float32 and every update reads
      it from there, so ``vmap`` over (key, hparams) trains a grid of seeds x
      hyperparameters in one jit.
    * ``train_chunk(state) -> (state, metrics)``: pure; advances
      ``config.steps_per_chunk`` environment steps per seed (all parallel
      envs together), then evaluates ``config.eval_episodes`` deterministic
      episodes with ``agents.evaluate.evaluate``. ``metrics`` is a flat dict of
      scalars: the ``EVAL_KEYS`` of agents.evaluate, ``ood_<key>`` for the
      same from Sigma_test = 50 Sigma when ``config.eval_ood``, ``env_steps``
      (cumulative per seed) and a few training diagnostics.
    * ``num_chunks``: ``config.num_chunks``.
    * ``train(key, hparams=None) -> (state, metrics)``: ``init`` then
      ``lax.scan`` of ``train_chunk`` over ``num_chunks``; metrics carry a
      leading chunk axis. ``jax.jit(jax.vmap(trainer.train))(keys)`` trains
      several seeds at once.
    * ``act(state, obs) -> action``: the deterministic policy (mean action,
      squashed to [-1, 1]) of a TrainState, for evaluation and checkpoints.
"""

import importlib
import types

# The one table of algorithms: a new agent is its module plus one line here.
# Checkpoints name their algorithm; loading one looks the name up in this
# table (or among modules registered in code), never imports a name read
# from a file.
ALGORITHM_MODULES = {
    "ppo": "temporl_jax.agents.ppo",
    "sac": "temporl_jax.agents.sac",
    "trpo": "temporl_jax.agents.trpo",
}
ALGORITHMS = tuple(ALGORITHM_MODULES)

# Modules outside the table that the caller's own code handed to the runner
# (``runner.run(module, ...)`` or ``register_algorithm``), by module name.
_REGISTERED: dict[str, types.ModuleType] = {}


class UnknownAlgorithmError(ValueError):
    """A checkpoint names an algorithm module that is neither in the table nor registered."""


def get_algorithm(name: str):
    """Return the module implementing ``name`` (one of ALGORITHMS)."""
    if not isinstance(name, str) or name not in ALGORITHM_MODULES:
        raise ValueError(f"unknown algorithm {name!r}; expected one of {ALGORITHMS}")
    return importlib.import_module(ALGORITHM_MODULES[name])


def register_algorithm(module: types.ModuleType) -> types.ModuleType:
    """Let checkpoints of ``module`` (an algorithm module outside the table,
    e.g. a test's toy agent) be loaded in this process."""
    if not isinstance(module, types.ModuleType):
        raise TypeError(f"register_algorithm takes a module, got {type(module).__name__}")
    _REGISTERED[module.__name__] = module
    return module


def algorithm_of_checkpoint(module_name) -> types.ModuleType:
    """The module a checkpoint's ``algo_module`` names: one of the table's or
    a registered one. Anything else is refused: the name comes from a file."""
    for name, path in ALGORITHM_MODULES.items():
        if module_name == path:
            return get_algorithm(name)
    if isinstance(module_name, str) and module_name in _REGISTERED:
        return _REGISTERED[module_name]
    raise UnknownAlgorithmError(
        f"the checkpoint names algorithm module {module_name!r}, which is neither one of "
        f"{sorted(ALGORITHM_MODULES.values())} nor registered in this process; a name read from a file is "
        "never imported: import the module yourself and pass it to "
        "temporl_jax.agents.register_algorithm(module) first")
