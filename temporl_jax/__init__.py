"""temporl-jax: laser pulse temporal shaping with deep RL, in JAX.

    env, params = temporl_jax.make("TempoRL-MDP2")
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

Importing the package has no side effect on the process: programs that want
this project's CPU speed settings call ``temporl_jax.configure_cpu()`` first,
before any jax computation (the CLI, the sweep, the benchmarks and the
notebooks do).
"""

from __future__ import annotations

# one source for the version (pyproject.toml reads it there); configure_cpu lives with the rest of the
# process plumbing. Both are public names of the package.
from temporl_jax.runtime.cpu import configure_cpu
from temporl_jax.runtime.version import __version__


# The environment registry lives in envs/ (ids.py, registry.py); these are its public names.
from temporl_jax.envs.ids import ENV_IDS, MDP_IDS, OBSERVATION_SUFFIX, env_id, env_spec
from temporl_jax.envs.registry import check_make_args, install_gymnax_hook, make

install_gymnax_hook()
