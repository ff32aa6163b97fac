"""Environments: the two TempoRL MDPs and small probe environments.

Laser drift (xi ranges in the params, ``state.xi``, ``privileged_xi``) and
the observation variants ("knobs", "measured", "frog") are described in
``envs.laser``'s docstring.
"""

from .laser import (
    FWHM_LIMIT,
    INVALID_ACTION,
    L1_LIMIT,
    NOT_TERMINATED,
    OBSERVATIONS,
    XI_NAMES,
    LaserEnvParams,
    LaserEnvState,
    PhysicsInformedEnv,
    ShapeMatchingEnv,
    episode_laser,
    ood_params,
    peak_intensity_bonus,
    privileged_xi,
    sample_xi,
    xi_bounds,
)
from .params import make_params
from .probe import PointProbe, TimeLimitProbe

__all__ = [
    "FWHM_LIMIT",
    "INVALID_ACTION",
    "L1_LIMIT",
    "NOT_TERMINATED",
    "OBSERVATIONS",
    "XI_NAMES",
    "LaserEnvParams",
    "LaserEnvState",
    "PhysicsInformedEnv",
    "ShapeMatchingEnv",
    "PointProbe",
    "TimeLimitProbe",
    "episode_laser",
    "make_params",
    "ood_params",
    "peak_intensity_bonus",
    "privileged_xi",
    "sample_xi",
    "xi_bounds",
]
