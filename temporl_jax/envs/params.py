"""Validated overrides of the laser envs' parameters (``make_params``).

Every number the env computes with is float32, so a value finite in float64
can still overflow (B = 1e39 became inf and every pulse NaN). Beyond the
rules of each field, the physical values are bounded by what the model
resolves (``constants``: B, the compressor phase, the reward scale), and
each message names the value, its unit and the bound.
"""

from __future__ import annotations

import jax.numpy as jnp

from temporl_jax.physics import constants as K
from temporl_jax.envs.laser_params import XI_NAMES, LaserEnvParams, _float, _is_number, _vec3, laser_vector, xi_bounds

_PARAM_FIELDS = {
    "c1",
    "c2",
    "init_variance",
    "action_fraction",
    "l1_max",
    "fwhm_max_ps",
    "termination_penalty",
    "max_steps_in_episode",
}
_LASER_FIELDS = set(XI_NAMES)
# the range keyword of each xi coordinate, and its unit for messages
_RANGE_FIELDS = {
    "b_integral_range": ("b_integral", "rad"),
    "compressor_gdd_range_ps2": ("compressor_gdd_ps2", "ps^2"),
    "compressor_tod_range_ps3": ("compressor_tod_ps3", "ps^3"),
    "compressor_fod_range_ps4": ("compressor_fod_ps4", "ps^4"),
}


# (low, high, unit, why) of each bounded number; low/high None: no bound that side
PARAM_LIMITS = {
    "b_integral": (0.0, K.B_INTEGRAL_MAX_RAD, "rad", "beyond, self-phase modulation broadens the spectrum out of "
                   "the model's frequency window"),
    **{name: (-hi, hi, unit, "beyond, the compressor phase at the spectrum window's edge exceeds "
              f"{K.COMPRESSOR_PHASE_MAX_RAD:g} rad: the pulse no longer fits the time window")
       for name, hi, unit in zip(XI_NAMES[1:], K.COMPRESSOR_MAX_PS, ("ps^2", "ps^3", "ps^4"))},
    **{name: (-K.REWARD_SCALE_MAX, K.REWARD_SCALE_MAX, "", "rewards stay finite in float32")
       for name in ("c1", "c2", "termination_penalty")},
    "l1_max": (K.L1_MAX_MIN, K.FLOAT32_MAX, "", "MDP-1's reward divides by it, in float32"),
    "fwhm_max_ps": (None, K.FLOAT32_MAX, "ps", "the env computes in float32"),
    "init_variance": (None, K.FLOAT32_MAX, "", "the env computes in float32"),
}
_POSITIVE = ("init_variance", "action_fraction", "l1_max", "fwhm_max_ps")
MAX_STEPS_LIMIT = 2**31 - 1  # the step counter is int32


def _check_number(name, value):
    """Raise ValueError unless ``value`` is a number ``name`` may take."""
    import numpy as np

    if not _is_number(value):
        raise ValueError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if name in _POSITIVE and value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    if name == "action_fraction" and value > 1:
        raise ValueError(f"action_fraction must be in (0, 1], got {value!r}")
    if name == "b_integral" and value < 0:
        raise ValueError(f"b_integral must be >= 0 (radians), got {value!r}")
    if name in PARAM_LIMITS:
        lo, hi, unit, why = PARAM_LIMITS[name]
        if (lo is not None and value < lo) or value > hi:
            span = f"<= {hi:.4g}" if lo is None else f"in [{lo:.4g}, {hi:.4g}]"
            raise ValueError(f"{name} must be {span}{' ' + unit if unit else ''} ({why}), got {value!r}")


def _parse_range(name, value):
    import numpy as np

    unit = _RANGE_FIELDS[name][1]
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be two numbers (low, high) in {unit}, got {value!r}") from None
    if not all(_is_number(v) for v in (lo, hi)):
        raise ValueError(f"{name} must be two numbers (low, high) in {unit}, got {value!r}")
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if lo > hi:
        raise ValueError(f"{name} must have low <= high, got low={lo!r} > high={hi!r}")
    if name == "b_integral_range" and lo < 0:
        raise ValueError(f"b_integral_range must be >= 0 (radians), got {value!r}")
    try:
        for v in (lo, hi):
            _check_number(_RANGE_FIELDS[name][0], v)
    except ValueError as e:  # the coordinate's bound, named by the range keyword
        raise ValueError(f"{name}: {e}") from None
    return float(lo), float(hi)


def make_params(params: LaserEnvParams, **overrides) -> LaserEnvParams:
    """Validated overrides of env params; bad names or values raise clearly.

    Accepts the LaserEnvParams fields above, the LaserParams fields
    (b_integral, compressor_*: the laser fixed at that value), ``init_mean``
    (3 values in [0, 1]), ``reward_coefficients`` = (c1, c2), and the laser
    drift ranges ``b_integral_range`` (rad), ``compressor_gdd_range_ps2``,
    ``compressor_tod_range_ps3``, ``compressor_fod_range_ps4`` = (low, high):
    xi uniform over them per episode (low == high: fixed). A coordinate
    without a range stays fixed at ``params.laser``; a single value given
    with ranges elsewhere fixes that coordinate (low = high = value). Once
    any range is set, ``xi_low`` / ``xi_high`` hold the whole distribution.
    Numbers are bounded by what the float32 model supports (``PARAM_LIMITS``,
    from ``constants``): B in [0, 100] rad, each compressor coefficient's
    phase at the spectrum window's edge within 1e5 rad, |c1|, |c2| and the
    termination penalty <= 1e6, l1_max >= 1e-3, max_steps_in_episode < 2^31.
    """
    import numpy as np

    laser = {}
    fields = {}
    ranges = {}
    for name, value in overrides.items():
        if name == "reward_coefficients":
            try:
                c1, c2 = value
            except (TypeError, ValueError):
                raise ValueError(f"reward_coefficients must be two numbers (c1, c2), got {value!r}") from None
            if not all(_is_number(c) and np.isfinite(c) for c in (c1, c2)):
                raise ValueError(f"reward_coefficients must be two finite numbers (c1, c2), got {value!r}")
            if not all(abs(c) <= K.REWARD_SCALE_MAX for c in (c1, c2)):
                raise ValueError(f"reward_coefficients must be two numbers in [-{K.REWARD_SCALE_MAX:g}, "
                                 f"{K.REWARD_SCALE_MAX:g}] (rewards stay finite in float32), got {value!r}")
            fields.update(c1=float(c1), c2=float(c2))
            continue
        if name == "init_mean":
            v = np.asarray(value, dtype=float)
            if v.shape != (3,) or not np.all((v >= 0) & (v <= 1)):
                raise ValueError(f"init_mean must be 3 numbers in [0, 1], got {value!r}")
            fields[name] = _vec3(v)
            continue
        if name in _RANGE_FIELDS:
            coord = _RANGE_FIELDS[name][0]
            if coord in overrides:
                raise ValueError(f"give {coord} (fixed) or {name} (a range), not both")
            ranges[coord] = _parse_range(name, value)
            continue
        if name not in _PARAM_FIELDS | _LASER_FIELDS:
            known = ", ".join(sorted(_PARAM_FIELDS | _LASER_FIELDS | set(_RANGE_FIELDS)
                                     | {"reward_coefficients", "init_mean"}))
            raise ValueError(f"unknown environment parameter {name!r}; expected one of: {known}")
        if name == "max_steps_in_episode":
            if not _is_number(value) or not np.isfinite(value) or int(value) != value or not (
                    1 <= value <= MAX_STEPS_LIMIT):
                raise ValueError(f"max_steps_in_episode must be a positive integer <= {MAX_STEPS_LIMIT} (the step "
                                 f"counter is int32), got {value!r}")
            value = int(value)
        else:
            _check_number(name, value)
        (laser if name in _LASER_FIELDS else fields)[name] = value
    if laser:
        fields["laser"] = params.laser.replace(**laser)
    if ranges or (laser and params.xi_low is not None):
        new_laser = fields.get("laser", params.laser)
        if params.xi_low is None and params.xi_high is None:  # from the fixed laser
            low = high = np.asarray(laser_vector(new_laser))
        else:
            low, high = (np.asarray(v) for v in xi_bounds(params))
        low, high = np.array(low, copy=True), np.array(high, copy=True)
        if low.shape != (4,):
            raise ValueError(f"make_params: xi ranges need unbatched params (xi_low of shape (4,)), got {low.shape}")
        for i, coord in enumerate(XI_NAMES):
            if coord in ranges:
                low[i], high[i] = ranges[coord]
            elif coord in laser:
                low[i] = high[i] = laser[coord]
        fields["xi_low"] = jnp.asarray(low, _float())
        fields["xi_high"] = jnp.asarray(high, _float())
    return params.replace(**fields)
