"""The model-based controller (``baselines.model_based``) one shot at a time.

The same pure pieces as the batched driver (``model_based.drive``), each jitted
as the batch runs it: vmapped over a run axis, here of one run. The first reading
(shot 1, at the start) builds the fit's window, prior and starts
(``model_based.first``); ``ask`` fits the window, reseeds and moves safely
towards the twin's optimum (``model_based.ask``); ``tell`` puts the reading into
the window at the point the shot was really fired at (the guard may have moved
it) and folds the oldest shot into the prior (``model_based.tell``). Keys as the
batch's for a run of one start: ``seed`` an integer (``key(seed)``) or the
run's typed key itself.

Why vmapped: XLA lowers the fit's small linear algebra (the prior's inverse, the
Levenberg-Marquardt solve) differently with a batch axis than without, so the
unbatched three drifted from the batch by float rounding from the shot the
window first fills (5e-7 in the knobs), which its probe rule amplified to 8e-3
two shots later. With a run axis the per-shot programs are the scan's body: the
same knobs as the batch, bit for bit, for any number of starts there.
"""

from __future__ import annotations

import functools

import numpy as np

from temporl_jax.controllers.protocol import HIGH_PS, LOW_PS, Reading, from_unit, to_unit, tree_digest
from temporl_jax.controllers.shot import run_key

__all__ = ["ModelBasedController"]


@functools.lru_cache(maxsize=None)
def _programs(settings, backend: str):
    import jax

    from temporl_jax.baselines import model_based as MB

    options = {"xla_cpu_multi_thread_eigen": False} if backend == "cpu" else None

    def ask(twin, carry, t, key):
        _, k_seed = jax.random.split(key)  # the driver's body: (k_shot, k_seed); the shot's noise is the laser's
        state, pending, _ = MB.ask(settings, twin, carry, t, k_seed)
        return state, pending

    def one_run(f, n):  # f vmapped over a run axis of one (the twin shared), as the batch runs it
        batched = jax.jit(jax.vmap(f, in_axes=(None,) + (0,) * n), compiler_options=options)
        return lambda twin, *args: jax.tree.map(lambda a: a[0], batched(twin, *(jax.tree.map(
            lambda a: a[None], x) for x in args)))

    return (one_run(functools.partial(MB.first, settings), 2), one_run(ask, 3),
            one_run(functools.partial(MB.tell, settings), 4))


class ModelBasedController:
    """``baselines.model_based`` behind the ``Controller`` protocol (module docstring).
    ``model``: the twin's PulseModel; ``table``: its ``drift.OptimumTable``;
    ``budget``: shots of the run (its keys); ``belief``: the laser it expects."""

    def __init__(self, model, table, budget: int, *, settings=None, seed=0, belief=None):
        import jax

        from temporl_jax.baselines import model_based as MB

        settings = MB.Settings() if settings is None else settings
        if isinstance(budget, bool) or not isinstance(budget, int) or budget < 2:
            raise ValueError(f"budget must be an integer >= 2 shots, got {budget!r}")
        self.name = f"model-{settings.readings}"
        self.settings = settings
        self.needs_frog = settings.readings == "frog"
        self.twin = MB.make_twin(settings, model, table, belief=belief)
        if not (np.allclose(table.low_ps, LOW_PS, rtol=1e-6) and np.allclose(table.high_ps, HIGH_PS, rtol=1e-6)):
            raise ValueError(f"the optimum table's knob bounds {np.asarray(table.low_ps).tolist()} .. "
                             f"{np.asarray(table.high_ps).tolist()} are not the stretcher's")
        # the stretcher's float64 bounds, not the table's float32 copies: the cube <-> ps maps stay exact inverses
        self.low, self.high = LOW_PS, HIGH_PS
        self._init, self._ask, self._tell = _programs(settings, jax.default_backend())
        key = jax.random.split(run_key(seed), 1)[0]  # the driver: start i of a run gets split(key, S)[i]
        _, k_loop = jax.random.split(key)
        self._keys = jax.random.split(k_loop, budget - 1)
        self.budget = budget
        self.carry = None
        self.asks = 0
        self._pending = None

    def _raw(self, reading: Reading):
        import jax.numpy as jnp

        if self.needs_frog:
            if reading.frog is None:
                raise ValueError("the FROG model-based controller needs a FROG trace in every reading")
            return jnp.asarray(reading.frog, jnp.float32)
        return jnp.asarray([reading.x, reading.fwhm_ps if reading.fwhm_ps is not None else np.nan], jnp.float32)

    def ask(self, current_ps) -> np.ndarray:
        import jax.numpy as jnp

        if self.carry is None:
            return np.asarray(current_ps, np.float64).copy()  # shot 1 measures the start
        if self.asks >= self.budget - 1:
            raise RuntimeError(f"{self.name}: asked for more than its budget of {self.budget} shots")
        state, self._pending = self._ask(self.twin, self.carry, jnp.int32(self.asks + 1), self._keys[self.asks])
        self.asks += 1
        return from_unit(np.asarray(state, np.float64), self.low, self.high)

    def tell(self, reading: Reading) -> None:
        import jax.numpy as jnp

        point = jnp.clip(jnp.asarray(to_unit(reading.knobs_ps, self.low, self.high), jnp.float32), 0.0, 1.0)
        if self.carry is None:
            self.carry = self._init(self.twin, point, self._raw(reading))
        else:
            self.carry = self._tell(self.twin, self.carry, self._pending, point, self._raw(reading))
        self._pending = None

    def digest(self) -> str:
        return tree_digest((self.carry, np.int64(self.asks)))
