"""What a laser episode depends on (``LaserEnvParams``) and xi as a vector: the laser envs' parameter type, apart
from the envs (``envs.laser``) and their validated overrides (``envs.params``), which both build on it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment

from temporl_jax.physics import constants as K
from temporl_jax.physics.pulse import LaserParams, PulseModel
from temporl_jax.physics.xi import XI_NAMES, laser_vector

__all__ = ["XI_NAMES", "LaserEnvParams", "laser_vector", "xi_bounds"]


def _vec3(v):
    return jnp.asarray(v, jnp.float32)


@struct.dataclass
class LaserEnvParams(environment.EnvParams):
    """Everything an episode depends on; all leaves can be batched."""

    model: PulseModel = None  # built by the env from its spectrum
    laser: LaserParams = struct.field(default_factory=LaserParams)
    bounds_low_ps: jax.Array = struct.field(default_factory=lambda: jnp.asarray(K.BOUNDS_LOW_PS))
    bounds_high_ps: jax.Array = struct.field(default_factory=lambda: jnp.asarray(K.BOUNDS_HIGH_PS))
    c1: float = 1.0
    c2: float = 1.0
    init_mean: jax.Array = struct.field(default_factory=lambda: _vec3([0.5, 0.5, 0.5]))
    init_variance: float = 0.1  # Sigma = init_variance * I (a variance, std 0.316)
    action_fraction: float = 0.1  # max step, as a fraction of each knob's range
    l1_max: float = 500.0  # MDP-1 normalisation and termination threshold
    fwhm_max_ps: float = 20.0  # MDP-2 termination threshold
    termination_penalty: float = 20.0  # MDP-2
    max_steps_in_episode: int = struct.field(pytree_node=False, default=50)
    # Laser drift: xi uniform over [xi_low, xi_high] ((4,) each, in XI_NAMES
    # order and units); None (both): xi fixed at ``laser``, the nominal env.
    xi_low: jax.Array | None = None
    xi_high: jax.Array | None = None


def _is_number(v) -> bool:
    """A real Python or numpy number, finite or not (bools are not numbers here)."""
    import numpy as np

    return not isinstance(v, (bool, np.bool_)) and isinstance(v, (int, float, np.integer, np.floating))


def _float():
    return jnp.zeros(()).dtype  # float32, or float64 when x64 is on


def xi_bounds(params: LaserEnvParams):
    """(low, high) of the params' xi distribution, (4,) each (both
    ``params.laser`` when no range is set)."""
    if (params.xi_low is None) != (params.xi_high is None):
        raise ValueError("LaserEnvParams: give both xi_low and xi_high (or neither), not one")
    if params.xi_low is None:
        v = laser_vector(params.laser)
        return v, v
    return jnp.asarray(params.xi_low, _float()), jnp.asarray(params.xi_high, _float())
