"""The lasers the project supports, in one table: every range of xi that a
command line, a schedule, a training preset or an x* table reads is here.

xi = (B-integral rad, compressor GDD ps^2, TOD ps^3, FOD ps^4), the
``LaserParams`` fields. From the widest to the narrowest:

- ``B_RANGE_RAD`` x ``COMPRESSOR_GDD_RANGE_PS2``: the lasers a study's grid
  may ask for (``--b-grid``, ``--gdd-grid``, ``robust --b/--gdd``). Inside
  them every pulse the stretcher can make stays far inside the model's time
  window (at the worst corners, B 7 rad with the compressor at -235 or
  -300 ps^2, FWHM <= 135 ps against a quarter window of 642 ps,
  ``temporl_jax.cli.window_warnings``), so x*(xi) is the physics'.
- ``COMPRESSOR_TOD_RANGE_PS3``, ``COMPRESSOR_FOD_RANGE_PS4``: the compressor
  TOD and FOD a laser may have (absolute, not offsets from nominal).
- ``DRIFT_XI_LOW`` / ``DRIFT_XI_HIGH``: where a drifting laser is kept
  (``temporl_jax.laser.drift.Drift``: a schedule clips its path into them): B > 0,
  up to the top of ``B_RANGE_RAD`` (the drift study's x* table reaches it),
  and the compressor in the ranges above.
- ``DRIFT_X_STAR_B_GRID_RAD``: the B grid of the drift study's x* table
  (``drift.build_optimum_table``; x* is interpolated in B and clamped to the
  grid's ends outside it, so a laser's B must lie inside its span).
- ``TRAINING_B_RANGE_RAD`` x ``TRAINING_COMPRESSOR_GDD_RANGE_PS2``: the
  randomised laser the robust and drift agents trained on (issue #13, the
  follow-up work's ranges; our compressor GDD is negative), drawn uniformly
  per episode (``TRAINING_RANGES``, keywords of ``envs.make_params``).
- ``OPTIMUM_B_GRID_RAD`` x ``OPTIMUM_COMPRESSOR_GDD_GRID_PS2``: the x* table
  of ``python -m experiments.optimum_table`` (results/optimum) and the
  robust study's laser grid: the training range's corners and inner points,
  with the nominal compressor GDD among them.
"""

from __future__ import annotations

from temporl_jax.physics import constants as K

__all__ = ["B_RANGE_RAD", "COMPRESSOR_GDD_RANGE_PS2", "COMPRESSOR_TOD_RANGE_PS3", "COMPRESSOR_FOD_RANGE_PS4",
           "DRIFT_XI_LOW", "DRIFT_XI_HIGH", "DRIFT_X_STAR_B_GRID_RAD", "TRAINING_B_RANGE_RAD",
           "TRAINING_COMPRESSOR_GDD_RANGE_PS2", "TRAINING_RANGES", "OPTIMUM_B_GRID_RAD",
           "OPTIMUM_COMPRESSOR_GDD_GRID_PS2", "inside"]

B_RANGE_RAD = (0.0, 7.0)
COMPRESSOR_GDD_RANGE_PS2 = (-300.0, -235.0)
COMPRESSOR_TOD_RANGE_PS3 = (-50.0, 50.0)
COMPRESSOR_FOD_RANGE_PS4 = (-1.0, 1.0)

# B 0.1 rather than 0: a schedule's walk stops short of the linear pulse
DRIFT_XI_LOW = (0.1, COMPRESSOR_GDD_RANGE_PS2[0], COMPRESSOR_TOD_RANGE_PS3[0], COMPRESSOR_FOD_RANGE_PS4[0])
DRIFT_XI_HIGH = (B_RANGE_RAD[1], COMPRESSOR_GDD_RANGE_PS2[1], COMPRESSOR_TOD_RANGE_PS3[1], COMPRESSOR_FOD_RANGE_PS4[1])
# 0.25 .. 7 rad in steps of 0.25 (28 searches, cached per study folder); rounded as first written, so
# that the cache's keys stay the committed ones
DRIFT_X_STAR_B_GRID_RAD = tuple(round(0.25 * i, 2) for i in range(1, 29))

TRAINING_B_RANGE_RAD = (1.0, 3.5)
TRAINING_COMPRESSOR_GDD_RANGE_PS2 = (-287.0, -247.0)
TRAINING_RANGES = {"b_integral_range": TRAINING_B_RANGE_RAD,
                   "compressor_gdd_range_ps2": TRAINING_COMPRESSOR_GDD_RANGE_PS2}

OPTIMUM_B_GRID_RAD = tuple(TRAINING_B_RANGE_RAD[0] + 0.5 * i for i in range(6))  # 1, 1.5, .., 3.5
OPTIMUM_COMPRESSOR_GDD_GRID_PS2 = (TRAINING_COMPRESSOR_GDD_RANGE_PS2[0], -277.0, K.COMPRESSOR_PS[0], -257.0,
                                   TRAINING_COMPRESSOR_GDD_RANGE_PS2[1])


def inside(value: float, span) -> bool:
    """Whether ``value`` lies in the closed interval ``span`` = (low, high) (NaN does not)."""
    return bool(span[0] <= value <= span[1])
