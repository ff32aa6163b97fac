"""Several processes (``jax.distributed``): how a sweep outgrows one machine.

Each process trains a contiguous slice of every group's batch on its own
devices; ``Processes`` holds this process's index and the collectives the
sweep needs (barriers, gathering results to every process, broadcasting
process 0's view of the results folder). Passed to
``agents.runner.run(..., processes=...)``, it lets the processes write one
checkpoint of the whole batch together. Single-process sweeps never touch
this module.
"""

from __future__ import annotations

import sys


class Processes:
    """The multi-process pieces: this process's slice and the collectives."""

    BARRIER_TIMEOUT_MS = 12 * 3600 * 1000  # one process may compile or train much longer

    def __init__(self):
        import jax

        self.index = jax.process_index()
        self.count = jax.process_count()
        self._barriers = 0

    def _arrive(self, name: str):
        # Meet at the coordination service first (it waits as long as we ask),
        # so that the gloo collective that follows never starts while another
        # process is still busy: the collective's own timeout is short.
        # orbax's public barrier reaches jax.distributed's client for us.
        from orbax.checkpoint import multihost

        self._barriers += 1
        multihost.get_barrier_sync_fn()(key=f"temporl-sweep-{self._barriers}-{name}",
                                        timeout_ms=self.BARRIER_TIMEOUT_MS)

    def sync(self, name: str):
        from jax.experimental import multihost_utils

        self._arrive(name)
        multihost_utils.sync_global_devices(name)

    def gather(self, tree):
        """Stack every process's ``tree`` (numpy leaves, equal shapes) along a
        new leading axis, on every process."""
        from jax.experimental import multihost_utils

        self._arrive("gather")
        return multihost_utils.process_allgather(tree, tiled=False)

    def broadcast(self, x):
        from jax.experimental import multihost_utils

        self._arrive("broadcast")
        return multihost_utils.broadcast_one_to_all(x)


def init_distributed(coordinator=None, num_processes=None, process_id=None, auto=False) -> bool:
    """Join a ``jax.distributed`` job, before anything starts jax's backend.

    ``auto``: let jax detect the cluster (SLURM, ...); otherwise all three of
    ``coordinator`` ("HOST:PORT"), ``num_processes`` and ``process_id`` go
    together. Returns False (and does nothing) when none is given."""
    given = [coordinator, num_processes, process_id]
    if not (any(x is not None for x in given) or auto):
        return False
    if not auto:
        if any(x is None for x in given):
            raise ValueError("--coordinator, --num-processes and --process-id go together")
        if not 0 <= process_id < num_processes:
            raise ValueError(f"--process-id must be in [0, {num_processes}), got {process_id}")
    import jax

    # Cross-process collectives on CPU need gloo; it must be chosen before the backend starts.
    try:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except Exception as e:  # depends on the jaxlib build
        print(f"[sweep] warning: CPU collectives (gloo) unavailable: {e!r}", file=sys.stderr)
    if auto:
        jax.distributed.initialize()
    else:
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                                   process_id=process_id)
    return True
