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

__version__ = "0.1.0"


def configure_cpu() -> dict:
    """This project's settings for jax on the CPU; call it before jax runs anything.

    - glibc allocator tuning (``_malloc.py``): no per-call mmap and page
      faults for XLA's temporaries, ~45 % more env steps/s here;
      ``TEMPORL_MALLOC_TUNING=0`` opts out.
    - with several forced CPU devices on jaxlib >= 0.11, adds
      ``--xla_cpu_multi_thread_eigen=false`` to ``XLA_FLAGS`` (``_xla_cpu.py``:
      otherwise FFTs can deadlock); ``TEMPORL_XLA_GUARD=0`` opts out. XLA
      reads its flags when jax creates its CPU backend, so this part only
      takes effect if nothing has run on jax yet.

    Returns what was applied: ``{"malloc": {...}, "xla_flag_added": bool}``.
    Calling it again does nothing more.
    """
    from ._malloc import tune_malloc
    from ._xla_cpu import guard_multi_device_fft

    return {"malloc": dict(tune_malloc()), "xla_flag_added": guard_multi_device_fft()}


# The environment registry lives in envs/ (ids.py, registry.py); these are its public names.
from .envs.ids import ENV_IDS, MDP_IDS, OBSERVATION_SUFFIX, env_id, env_spec
from .envs.registry import check_make_args, install_gymnax_hook, make

install_gymnax_hook()
