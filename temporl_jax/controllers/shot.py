"""Controllers behind the ``Controller`` protocol: the safe baselines and trained RL policies.

``MethodController``: a ``baselines`` Method (pure ask/tell over [0, 1]^3)
driven one shot at a time exactly as ``baselines.core.run`` drives it from
one start with ``safe=True``: shot 1 measures the start, every later ask is
ramped (at most ``SAFE_LIMIT`` per knob towards the method's target), the
method is told the point the shot was really fired at (the guard may have
moved it) with ``arrived`` True only where that is its own target. Its
keys are ``core.run``'s for a batch of one start, so on the same laser
the same seed gives the same shots as the batched program.

``PolicyController``: a policy from ``agents.loading.load_policy``, observing
what it observed in training through the env's own code (``envs.laser``:
``get_obs`` of an env state holding the knobs, normalised float32, of where
the stretcher is, and its measurements put in by the env's ``_measure``:
with "measured" the last ``history`` readings (log(FWHM / FWHM_TL), x)
clipped as the env clips them, oldest first, blank before the first; with
"frog" the last FROG trace). Its action moves the knobs by the env's step
(``envs.laser.step_knobs``, float32, as in training and in
``baselines.policy``); a non-finite action is passed on as a non-finite
wish, which the guard refuses (the knobs hold). Shot k is the setting after the k-th action, as
in ``baselines.policy``; a policy trained with ``measure_at_reset`` first
measures the start.
"""

from __future__ import annotations

import functools
import types

import numpy as np

from temporl_jax.controllers.protocol import HIGH_PS, LOW_PS, Reading, as_knobs, from_unit, to_unit, tree_digest

__all__ = ["MethodController", "PolicyController", "SAFE_METHODS", "run_key"]

# the default baselines that need no model gradient (any such method of baselines.METHODS runs on a laser)
SAFE_METHODS = ("bo", "nelder_mead", "cmaes", "random", "fd_gradient")


def run_key(seed):
    """The typed key of a laser-loop run: ``key(seed)`` for an integer seed, a typed key as it is (run r of
    ``controllers.batch.run_batch(..., key=K)`` is seeded by ``fold_in(K, r)``)."""
    import jax

    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return jax.random.key(int(seed))
    if not (hasattr(seed, "dtype") and jax.dtypes.issubdtype(seed.dtype, jax.dtypes.prng_key) and np.ndim(seed) == 0):
        raise ValueError(f"seed must be an integer or one typed PRNG key, got {seed!r}")
    return seed


@functools.lru_cache(maxsize=None)
def _jitted(method):
    import jax

    return jax.jit(method.init), jax.jit(method.ask), jax.jit(method.tell)


@functools.lru_cache(maxsize=None)
def _safe_step():
    import jax

    from temporl_jax.baselines.core import safe_step

    return jax.jit(safe_step)


class MethodController:
    """A safe baseline, shot by shot (module docstring)."""

    needs_frog = False

    def __init__(self, method: str, budget: int, seed=0, **options):
        import jax

        from temporl_jax import baselines as BL

        if method not in BL.METHODS or BL.make_method(method, budget, True, **options).needs_grad:
            safe = [m for m in BL.METHODS if not BL.make_method(m, 2, True).needs_grad]
            raise ValueError(f"method must be one of {tuple(safe)} (a shot-by-shot baseline), got {method!r}")
        self.name = method
        self.method = BL.make_method(method, budget, True, **options)
        self._init, self._ask, self._tell = _jitted(self.method)
        key = jax.random.split(run_key(seed), 1)[0]  # core.run: start i gets split(key, S)[i]
        self._k_init, k_loop = jax.random.split(key)
        self._keys = jax.random.split(k_loop, budget - 1)
        self.budget = budget
        self.state = None
        self.prev = None  # normalised point of the last shot told
        self.asks = 0  # asks after the first shot (the index of the next key)
        self._pending = None  # (point, arrived, target) of the last ask

    def _unit(self, knobs_ps):
        import jax.numpy as jnp

        return jnp.clip(jnp.asarray(to_unit(knobs_ps), jnp.float32), 0.0, 1.0)

    def ask(self, current_ps) -> np.ndarray:
        current_ps = as_knobs(current_ps)
        if self.state is None:
            self._pending = None
            return current_ps.copy()  # shot 1 measures the start
        if self.asks >= self.budget - 1:
            raise RuntimeError(f"{self.name}: asked for more than its budget of {self.budget} shots")
        target = self._ask(self.state, self.prev, self._keys[self.asks])
        point, arrived, target = _safe_step()(target, self.prev)
        self._pending = (point, arrived, target)
        self.asks += 1
        return from_unit(np.asarray(point, np.float64))

    def tell(self, reading: Reading) -> None:
        import jax.numpy as jnp

        point = self._unit(reading.knobs_ps)
        value = jnp.asarray(reading.x, jnp.float32)
        grad = jnp.zeros_like(point)
        if self.state is None:
            self.state = self._init(self._k_init, point, value, grad)
        else:
            asked, arrived, target = self._pending
            # the guard may have moved the shot: the method learns where it really was
            arrived = jnp.where(jnp.all(point == asked), arrived, jnp.all(point == target))
            self.state = self._tell(self.state, point, value, grad, arrived)
        self.prev = point
        self._pending = None

    def digest(self) -> str:
        return tree_digest((self.state, self.prev, np.int64(self.asks)))


def _measurement(reading: Reading, tl_fwhm_ps):
    """The env's ``measurement`` of a reading: (log(FWHM / FWHM_TL), x), clipped, float32."""
    import jax.numpy as jnp

    from temporl_jax.envs.laser import measurement

    m = types.SimpleNamespace(fwhm_ps=jnp.asarray(reading.fwhm_ps, jnp.float32), x=jnp.asarray(reading.x, jnp.float32))
    return measurement(m, types.SimpleNamespace(tl_fwhm_ps=tl_fwhm_ps))


@functools.lru_cache(maxsize=8)
def _env_programs(env):
    """The env's own observation, step and measurement, jitted: what the policy saw in training."""
    import jax

    from temporl_jax.envs.laser import step_knobs

    def observe(state, knobs):
        return env.get_obs(state.replace(state=knobs))

    return jax.jit(observe), jax.jit(step_knobs), jax.jit(env._measure)


class PolicyController:
    """A trained RL policy (module docstring)."""

    def __init__(self, policy, name: str = "policy"):
        import jax.numpy as jnp

        from temporl_jax.envs.laser import LaserEnvState

        env, params = policy.env, policy.env_params
        self.name = name
        self.policy = policy
        self.observation = getattr(env, "observation", "knobs")
        self.needs_frog = self.observation == "frog"
        self.fraction = jnp.float32(params.action_fraction)
        self.tl_fwhm_ps = jnp.asarray(params.model.tl_fwhm_ps, jnp.float32)
        self.measure_first = bool(getattr(env, "measure_at_reset", False)) and self.observation != "knobs"
        low, high = np.asarray(params.bounds_low_ps, np.float64), np.asarray(params.bounds_high_ps, np.float64)
        if not (np.allclose(low, LOW_PS) and np.allclose(high, HIGH_PS)):
            raise ValueError(f"the policy was trained on knob bounds {low.tolist()} .. {high.tolist()}, "
                             f"not the stretcher's {LOW_PS.tolist()} .. {HIGH_PS.tolist()}")
        # the env's state as drift_rollout keeps it: the knobs and the blank measurements of its observation
        self._env_state = env.complete_state(LaserEnvState(state=jnp.full((3,), 0.5, jnp.float32),
                                                           time=jnp.int32(0)), params)
        self._observe, self._step, self._measure = _env_programs(env)
        self._shape = env.observation_space(params).shape
        self.told = 0
        self._identity = tree_digest(policy.state)

    def _knobs(self, current_ps):
        import jax.numpy as jnp

        return jnp.asarray(np.clip(to_unit(current_ps), 0.0, 1.0), jnp.float32)

    def observe(self, current_ps) -> np.ndarray:
        """The observation at the stretcher's ``current_ps``: the env's ``get_obs``."""
        return np.asarray(self._observe(self._env_state, self._knobs(current_ps)))

    def ask(self, current_ps) -> np.ndarray:
        current_ps = as_knobs(current_ps)
        if self.measure_first and self.told == 0:
            return current_ps.copy()
        knobs = self._knobs(current_ps)
        a = np.asarray(self.policy(self._observe(self._env_state, knobs)), np.float64).reshape(-1)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            return np.full(3, np.nan)  # the guard holds the knobs
        moved, _ = self._step(knobs, a.astype(np.float32), self.fraction)  # the env's step, float32
        return from_unit(np.asarray(moved, np.float64))

    def tell(self, reading: Reading) -> None:
        import jax.numpy as jnp

        if self.observation == "measured":
            self._env_state = self._measure(self._env_state, _measurement(reading, self.tl_fwhm_ps))
        elif self.observation == "frog":
            if reading.frog is None or tuple(np.shape(reading.frog)) != tuple(self._shape):
                raise ValueError(f"a FROG policy needs a FROG trace {tuple(self._shape)} in every reading, got "
                                 f"{None if reading.frog is None else np.shape(reading.frog)}")
            self._env_state = self._measure(self._env_state, jnp.asarray(reading.frog, jnp.float32))
        self.told += 1

    def digest(self) -> str:
        st = self._env_state
        history = np.zeros((1, 2), np.float32) if st.history is None else np.asarray(st.history)
        trace = np.zeros((1, 1), np.float32) if st.trace is None else np.asarray(st.trace)
        return tree_digest((self._identity.encode(), history, trace, np.int64(self.told)))
