"""This project's settings for jax on the CPU, applied by the programs that want them (the CLI, the sweep,
the benchmarks, the notebooks), never by importing the package."""

from __future__ import annotations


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
    from temporl_jax.runtime._malloc import tune_malloc
    from temporl_jax.runtime._xla_cpu import guard_multi_device_fft

    return {"malloc": dict(tune_malloc()), "xla_flag_added": guard_multi_device_fft()}
