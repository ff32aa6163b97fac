"""The model-based controller (``baselines.model_based``) one shot at a time.

``baselines.model_based.run`` is one ``lax.scan`` over shots that fires its
own (simulated) shots inside the scan, so it cannot be handed a real
laser's readings. This adapter takes the scan's body apart at the shot, from
that module's own pieces (``fit_window``, ``_reseed``, ``_move``,
``_update_prior``, ``_dynamics``, ...), without changing them:

- the first reading (shot 1, at the start) builds the fit's window, prior
  and first-shot grid of hypotheses, as ``_initial_carry`` does with its
  simulated shot;
- ``ask``: fit the window (Levenberg-Marquardt from every hypothesis),
  reseed, move safely towards the twin's optimum (with a probe where the
  target is uncertain): the body up to its ``_shoot``;
- ``tell``: the reading enters the window at the point the shot was really
  fired at (the guard may have moved it), the oldest shot is folded into
  the prior: the body after ``_shoot``.

Keys as ``run`` for a batch of one start, so on a noiseless fixed laser the
shots equal ``run``'s (tests/test_control.py). It depends on private names
of ``baselines.model_based``; a change of its body must be mirrored here.
"""

from __future__ import annotations

import functools

import numpy as np

from .protocol import HIGH_PS, LOW_PS, Reading, from_unit, to_unit, tree_digest

__all__ = ["ModelBasedController"]


@functools.lru_cache(maxsize=None)
def _programs(settings, backend: str):
    import jax
    import jax.numpy as jnp

    from ..baselines import model_based as MB

    options = {"xla_cpu_multi_thread_eigen": False} if backend == "cpu" else None
    idx = MB._fit_index(settings)

    def init(twin, x0, raw0):
        predict = MB.predictor(settings, twin.model, twin.table.low_ps, twin.table.high_ps)
        y0, s0 = MB._fitted(settings, raw0), MB._sigma(settings, raw0)
        w, dtype = settings.window, x0.dtype
        window = MB.Window(jnp.zeros((w, 3), dtype).at[0].set(x0), jnp.zeros((w,) + y0.shape, dtype).at[0].set(y0),
                           jnp.ones((w,) + y0.shape, dtype).at[0].set(s0), jnp.arange(w) == 0)
        prior = MB._initial_prior(settings, idx, dtype)
        grid = MB._grid_starts(settings, idx, dtype)
        losses = jax.vmap(lambda th: MB._loss_only(predict, th, window, prior, twin.base, twin.scale, idx,
                                                   settings.drift, settings.robust))(grid)
        return MB._Carry(x0, window, prior, grid[jnp.argsort(losses)[: settings.hypotheses]])

    def ask(twin, carry, t, key):
        predict = MB.predictor(settings, twin.model, twin.table.low_ps, twin.table.high_ps)
        _, k_seed = jax.random.split(key)
        prior0 = MB._initial_prior(settings, idx, carry.state.dtype)
        fit = MB.fit_window(predict, carry.hyps, carry.window, carry.prior, twin.base, twin.scale, idx, settings.drift,
                            settings.iterations, settings.trust, settings.robust, MB._box(settings, twin, idx))
        hyps, i = MB._reseed(settings, twin, idx, fit, carry.state, prior0, k_seed, t)
        n_read = jnp.sum(carry.window.valid) * fit.residuals.shape[-1]
        state, _, _ = MB._move(settings, twin, idx, carry.state, fit.theta[i], jnp.linalg.inv(fit.hess[i]),
                               fit.loss[i] / n_read, t)
        return state, (fit, i, hyps)

    def tell(twin, carry, pending, point, raw):
        fit, i, hyps = pending
        f, q = MB._dynamics(settings, idx, point.dtype)
        prior0 = MB._initial_prior(settings, idx, point.dtype)
        y, sig = MB._fitted(settings, raw), MB._sigma(settings, raw)
        n_read = jnp.sum(carry.window.valid) * fit.residuals.shape[-1]
        prior = MB._update_prior(settings, carry.prior, fit, i, carry.window.valid[-1], fit.loss[i] / n_read, prior0)
        prior = MB.Prior(f @ prior.mean, f @ prior.cov @ f.T + q)
        shift = lambda a, new: jnp.concatenate([new[None], a[:-1]])
        window = MB.Window(shift(carry.window.states, point), shift(carry.window.readings, y),
                           shift(carry.window.sigmas, sig), shift(carry.window.valid, jnp.asarray(True)))
        return MB._Carry(point, window, prior, hyps @ f.T)

    jit = functools.partial(jax.jit, compiler_options=options)
    return jit(init), jit(ask), jit(tell)


class ModelBasedController:
    """``baselines.model_based`` behind the ``Controller`` protocol (module docstring).
    ``model``: the twin's PulseModel; ``table``: its ``drift.OptimumTable``;
    ``budget``: shots of the run (its keys); ``belief``: the laser it expects."""

    def __init__(self, model, table, budget: int, *, settings=None, seed: int = 0, belief=None):
        import jax
        import jax.numpy as jnp

        from ..baselines import model_based as MB
        from ..drift import laser_vector
        from ..physics import LaserParams

        settings = MB.Settings() if settings is None else settings
        MB._check(settings)
        if isinstance(budget, bool) or not isinstance(budget, int) or budget < 2:
            raise ValueError(f"budget must be an integer >= 2 shots, got {budget!r}")
        self.name = f"model-{settings.readings}"
        self.settings = settings
        self.needs_frog = settings.readings == "frog"
        base = laser_vector(LaserParams() if belief is None else belief)
        scale = jnp.asarray(np.asarray(settings.prior_std, np.float64)[MB._fit_index(settings)], base.dtype)
        self.twin = MB._Twin(model, table, base, scale, MB.Sensor(*(jnp.asarray(v, base.dtype) for v in MB.Sensor())))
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
