"""Keep several forced CPU devices from deadlocking jaxlib >= 0.11's FFTs.

jaxlib 0.11 lets an FFT that runs on a worker of XLA's CPU thread pool fan out
into that same pool (openxla/xla#46345: before, such FFTs ran on one thread,
which made the MDP step ~25 % slower here). The FFT then blocks until its
pieces finish. With several CPU devices in one process
(``--xla_force_host_platform_device_count=N`` or ``JAX_NUM_CPU_DEVICES=N``)
the devices' programs share that pool, and when every worker is an FFT
waiting for a free worker, the process hangs (seen here: the two-device
sweep test never finished). Turning off XLA's multi-threaded Eigen runtime
for such processes gives each FFT one thread and removes the wait; the
devices themselves still run in parallel. Applied only when the flag is not
set already, and only before jax creates its CPU backend (``configure_cpu()``
called first, as the entry points do).
"""

from __future__ import annotations

import os
import re
import warnings

_FLAG = "--xla_cpu_multi_thread_eigen=false"


def _jaxlib_version() -> tuple[int, ...]:
    try:
        from importlib.metadata import version

        return tuple(int(x) for x in re.findall(r"\d+", version("jaxlib"))[:2])
    except Exception:
        return (0, 0)


def forced_cpu_devices(environ=os.environ) -> int:
    """CPU devices per process asked for through the environment (1 if none)."""
    m = re.search(r"--xla_force_host_platform_device_count=(\d+)", environ.get("XLA_FLAGS", ""))
    n = int(m.group(1)) if m else 1
    try:
        n = max(n, int(environ.get("JAX_NUM_CPU_DEVICES", "1")))
    except ValueError:
        pass
    return n


def guard_multi_device_fft(environ=os.environ) -> bool:
    """Add ``--xla_cpu_multi_thread_eigen=false`` to XLA_FLAGS when several
    CPU devices are forced on jaxlib >= 0.11; True when it did."""
    flags = environ.get("XLA_FLAGS", "")
    if environ.get("TEMPORL_XLA_GUARD", "1") == "0" or "xla_cpu_multi_thread_eigen" in flags:
        return False
    n = forced_cpu_devices(environ)
    if n <= 1 or _jaxlib_version() < (0, 11):
        return False
    environ["XLA_FLAGS"] = (flags + " " + _FLAG).strip()
    warnings.warn(
        f"temporl_jax: {n} CPU devices per process on jaxlib "
        f">= 0.11: added {_FLAG} to XLA_FLAGS (otherwise FFTs on the shared thread pool "
        "can deadlock; see temporl_jax/runtime/_xla_cpu.py; TEMPORL_XLA_GUARD=0 turns this off)",
        RuntimeWarning,
        stacklevel=2,
    )
    return True
