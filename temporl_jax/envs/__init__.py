"""Environments: the two TempoRL MDPs and small probe environments.

Laser drift (xi ranges in the params, ``state.xi``, ``privileged_xi``) and
the observation variants ("knobs", "measured", "frog") are described in
``envs.laser``'s docstring.
"""

# Each name is imported from its module when first used: importing temporl_jax.envs.ids (the package re-exports
# the registry at import) must not load jax and gymnax.
_FROM_LASER = ("FWHM_LIMIT", "INVALID_ACTION", "L1_LIMIT", "NOT_TERMINATED", "OBSERVATIONS", "XI_NAMES",
               "LaserEnvParams", "LaserEnvState", "PhysicsInformedEnv", "ShapeMatchingEnv", "episode_laser",
               "ood_params", "peak_intensity_bonus", "privileged_xi", "sample_xi", "xi_bounds")


def __getattr__(name):
    if name in _FROM_LASER:
        from temporl_jax.envs import laser

        return getattr(laser, name)
    if name == "make_params":
        from temporl_jax.envs.params import make_params

        return make_params
    if name in ("PointProbe", "TimeLimitProbe"):
        from temporl_jax.envs import probe

        return getattr(probe, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
