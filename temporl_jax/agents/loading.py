"""A trained policy as a function ``obs -> action``, from a checkpointed run (``agents.runner``) or from a
policy export (``agents.export``): the one loader every controller, study and notebook uses. It sits above
both formats, so neither imports the other."""

from __future__ import annotations

import functools
import os
import re
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from temporl_jax.agents import export
from temporl_jax.agents.runner import load_run

__all__ = ["load_policy", "split_seed_index"]


def split_seed_index(spec: str) -> tuple[str, int | None]:
    """(folder, seed index or None) of a policy named ``DIR[:SEED]`` on a command line: a whole number after
    the last ':' is the seed index, unless ``spec`` itself is a folder; a negative one is a ValueError naming
    it (``DIR:-1`` was once read as seed -1, the last one, or as a folder named ``DIR:-1``)."""
    path, sep, index = spec.rpartition(":")
    if not sep or not re.fullmatch(r"[+-]?[0-9]+", index) or os.path.isdir(spec):
        return spec, None
    if int(index) < 0:
        raise ValueError(f"{spec}: the seed index after ':' must be an integer >= 0, got {index} "
                         "(DIR:0 is the first seed)")
    return path, int(index)


def load_policy(path: str, seed_index: int = 0, *, step: int | None = None) -> Callable:
    """Deterministic policy ``obs -> action`` (jitted ``trainer.act``) of one
    seed of a checkpointed run. ``obs`` may carry leading batch axes. The
    returned function has ``.state`` (that seed's TrainState), ``.act``
    (``act(state, obs)``, unbatched and not jitted: what to trace with
    ``.state``), ``.meta``, ``.trainer``, ``.env`` and ``.env_params`` (the
    evaluation env).

    ``path`` may also be a policy export (``agents.export``: a folder with
    ``policy.json``, kilobytes, no replay buffer); its policy acts as the
    checkpoint's did, ``.state`` holding only the leaves the policy reads
    (by index) and ``.meta`` the export's ``policy.json``."""
    if os.path.isdir(path) and export.is_export(path):
        state_of, state, meta, trainer, env, env_params = export.export_policy_fn(path, seed_index)
        if step is not None and step != meta["step"]:
            raise FileNotFoundError(f"{path!r} is a policy export of step {meta['step']}, not {step}")
    else:
        loaded = load_run(path, step=step)
        n = loaded.meta["num_seeds"]
        if not isinstance(seed_index, (int, np.integer)) or not -n <= seed_index < n:
            raise IndexError(f"seed_index must be an integer in [0, {n}), got {seed_index!r}")
        state = jax.tree.map(lambda x: x[seed_index], loaded.states)
        meta, trainer, env, env_params = loaded.meta, loaded.trainer, loaded.env, loaded.env_params
        state_of = lambda s: s  # noqa: E731
    obs_ndim = len(env.observation_space(env_params).shape)
    trainer_act = trainer.act

    def act(saved, obs):
        return trainer_act(state_of(saved), obs)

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
    policy.__dict__.update(state=state, act=act, meta=meta, trainer=trainer, env=env, env_params=env_params)
    return policy
