"""xi, the laser's four parameters, as names and as a vector: (B-integral rad, compressor GDD ps^2, TOD ps^3,
FOD ps^4), the ``LaserParams`` fields in that order. One home for the order, read by the x* tables
(``physics.optimum``), the drift schedules (``laser.drift``) and the envs' xi ranges (``envs``)."""

from __future__ import annotations

import jax.numpy as jnp

from temporl_jax.physics.pulse import LaserParams

__all__ = ["XI_NAMES", "laser_vector", "vector_laser"]

XI_NAMES = ("b_integral", "compressor_gdd_ps2", "compressor_tod_ps3", "compressor_fod_ps4")


def _float():
    return jnp.zeros(()).dtype  # float32, or float64 when x64 is on


def laser_vector(laser: LaserParams):
    """xi as a vector (..., 4), in ``XI_NAMES`` order; leaves of different shapes are broadcast together."""
    leaves = [jnp.asarray(getattr(laser, k), _float()) for k in XI_NAMES]
    shape = jnp.broadcast_shapes(*[v.shape for v in leaves])
    return jnp.stack([jnp.broadcast_to(v, shape) for v in leaves], -1)


def vector_laser(xi) -> LaserParams:
    """The LaserParams of a vector xi (..., 4) (``laser_vector``'s inverse)."""
    xi = jnp.asarray(xi, _float())
    return LaserParams(**{k: xi[..., i] for i, k in enumerate(XI_NAMES)})
