"""The model-based controller (``baselines.model_based``) one shot at a time.

The same pure pieces as the batched scan of ``model_based.run``, jitted one
by one: the first reading (shot 1, at the start) builds the fit's window,
prior and starts (``model_based.first``); ``ask`` fits the window, reseeds
and moves safely towards the twin's optimum (``model_based.ask``); ``tell``
puts the reading into the window at the point the shot was really fired at
(the guard may have moved it) and folds the oldest shot into the prior
(``model_based.tell``). Keys as ``run`` for a batch of one start.
"""

from __future__ import annotations

import functools

import numpy as np

from temporl_jax.controllers.protocol import HIGH_PS, LOW_PS, Reading, from_unit, to_unit, tree_digest

__all__ = ["ModelBasedController"]


@functools.lru_cache(maxsize=None)
def _programs(settings, backend: str):
    import jax

    from temporl_jax.baselines import model_based as MB

    options = {"xla_cpu_multi_thread_eigen": False} if backend == "cpu" else None

    def ask(twin, carry, t, key):
        _, k_seed = jax.random.split(key)  # run's body: (k_shot, k_seed); the shot's noise is the laser's
        state, pending, _ = MB.ask(settings, twin, carry, t, k_seed)
        return state, pending

    jit = functools.partial(jax.jit, compiler_options=options)
    return (jit(functools.partial(MB.first, settings)), jit(ask), jit(functools.partial(MB.tell, settings)))


class ModelBasedController:
    """``baselines.model_based`` behind the ``Controller`` protocol (module docstring).
    ``model``: the twin's PulseModel; ``table``: its ``drift.OptimumTable``;
    ``budget``: shots of the run (its keys); ``belief``: the laser it expects."""

    def __init__(self, model, table, budget: int, *, settings=None, seed: int = 0, belief=None):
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
        key = jax.random.split(jax.random.key(seed), 1)[0]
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
