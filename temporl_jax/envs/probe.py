"""Tiny probe environments for testing agents (cheap, analytically solvable).

Both follow the same contract as the laser environments (gymnax 1.0 six-value
``step``; ``info`` carries ``fwhm_ps``, ``x`` and ``l1`` so the shared
evaluation code runs on them unchanged; here those are filled with the
quantities that make sense for a probe).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces


@struct.dataclass
class ProbeState(environment.EnvState):
    position: jax.Array  # (dim,) float32 in [0, 1]
    time: int


@struct.dataclass
class ProbeParams(environment.EnvParams):
    target: jax.Array = struct.field(default_factory=lambda: jnp.full((3,), 0.7, jnp.float32))
    step_fraction: float = 0.1
    max_steps_in_episode: int = 20
    terminate_distance: float = 10.0  # > sqrt(3): never terminates by default


def _info(pos, target, terminated):
    dist = jnp.linalg.norm(pos - target)
    zero = jnp.zeros((), jnp.float32)
    return {
        "fwhm_ps": dist.astype(jnp.float32),
        "x": (1.0 - dist).astype(jnp.float32),
        "l1": jnp.sum(jnp.abs(pos - target)).astype(jnp.float32),
        "peak_intensity": zero,
        "termination_cause": jnp.where(terminated, 1, 0).astype(jnp.int32),
    }


class PointProbe(environment.Environment[ProbeState, ProbeParams]):
    """A point in [0,1]^3 moved by +-10% per step toward a target.

    Reward = 1 - |pos - target|_2, so the optimal policy walks to the target
    and stays there; like the laser MDPs the episode only ends by a time limit
    (unless ``terminate_distance`` is set small), which makes it a probe for
    truncation handling as well as a cheap learning check.
    """

    def __init__(self, dim: int = 3):
        super().__init__()
        self.dim = dim

    @property
    def default_params(self) -> ProbeParams:
        return ProbeParams(target=jnp.full((self.dim,), 0.7, jnp.float32))

    def reset_env(self, key, params):
        pos = jax.random.uniform(key, (self.dim,), jnp.float32)
        state = ProbeState(position=pos, time=jnp.zeros((), jnp.int32))
        return pos, state

    def step_env(self, key, state, action, params):
        a = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        pos = jnp.clip(state.position + params.step_fraction * a, 0.0, 1.0)
        dist = jnp.linalg.norm(pos - params.target)
        reward = (1.0 - dist).astype(jnp.float32)
        terminated = dist > params.terminate_distance
        new = ProbeState(position=pos, time=state.time + 1)
        return pos, new, reward, terminated, _info(pos, params.target, terminated)

    def action_space(self, params=None):
        return spaces.Box(-1.0, 1.0, (self.dim,), jnp.float32)

    def observation_space(self, params=None):
        return spaces.Box(0.0, 1.0, (self.dim,), jnp.float32)

    @property
    def name(self):
        return "PointProbe"


@struct.dataclass
class ConstantState(environment.EnvState):
    time: int


@struct.dataclass
class ConstantParams(environment.EnvParams):
    max_steps_in_episode: int = 10


class TimeLimitProbe(environment.Environment[ConstantState, ConstantParams]):
    """Reward 1 every step, a constant observation, only a time limit.

    The observation carries no clock, so the true value of every state under
    infinite-horizon bootstrapping through the time limit is 1 / (1 - gamma).
    An agent that treats truncation as termination instead learns a value
    that averages over the episode positions (smaller): the gap is the bias
    that correct truncation handling removes.
    """

    @property
    def default_params(self) -> ConstantParams:
        return ConstantParams()

    def reset_env(self, key, params):
        state = ConstantState(time=jnp.zeros((), jnp.int32))
        return jnp.ones((3,), jnp.float32) * 0.5, state

    def step_env(self, key, state, action, params):
        new = ConstantState(time=state.time + 1)
        obs = jnp.ones((3,), jnp.float32) * 0.5
        terminated = jnp.zeros((), bool)
        return obs, new, jnp.ones((), jnp.float32), terminated, _info(obs, obs, terminated)

    def action_space(self, params=None):
        return spaces.Box(-1.0, 1.0, (3,), jnp.float32)

    def observation_space(self, params=None):
        return spaces.Box(0.0, 1.0, (3,), jnp.float32)

    @property
    def name(self):
        return "TimeLimitProbe"
