"""What the library's own commands (``pulse``, ``optimum``, ``predict`` ...) check of the laser they are given:
the laser values as the environments take them, and the warning when a pulse outgrows the time window."""

from __future__ import annotations

from temporl_jax.runtime.arguments import UsageError
from temporl_jax.physics.xi import XI_NAMES

__all__ = ["WINDOW_FRACTION", "window_warnings", "check_laser"]


# A pulse is measured only while it fits well inside the model's time window
# (35000 samples, +-1285 ps): its wings wrap around the FFT's period beyond
# that, and the FWHM, x and L1 printed are capped by the window, not physical
# (B = 1e6 rad gave "FWHM 2541.6 ps" of a 2570 ps window, exit 0).
WINDOW_FRACTION = 0.25


def window_warnings(time_ps, fwhm_ps, settings) -> list[str]:
    """A warning line per pulse whose FWHM is NaN or above ``WINDOW_FRACTION``
    of the time window ``time_ps`` spans; ``settings``: a text per pulse
    naming the laser and knobs that gave it."""
    import numpy as np

    t = np.asarray(time_ps, np.float64)
    window = float(t[-1] - t[0])
    limit = WINDOW_FRACTION * window
    lines = []
    for f, what in zip(np.asarray(fwhm_ps, np.float64).reshape(-1), settings):
        if not np.isfinite(f) or f > limit:
            got = "a non-finite FWHM (the values overflow float32)" if not np.isfinite(f) else f"FWHM {f:.1f} ps"
            lines.append(f"warning: {what}: {got}, beyond what the model resolves: it holds pulses up to "
                         f"FWHM {limit:.0f} ps ({WINDOW_FRACTION:g} of its {window:.0f} ps time window); FWHM, x "
                         "and L1 there are capped by the window, not physical. Keep B and the compressor near "
                         "the defaults (B 2 rad, compressor GDD -267.422 ps^2).")
    return lines


def check_laser(b_integral=None, compressor=None, what="") -> None:
    """The laser values as the environments take them (``envs.make_params``:
    finite, B >= 0, and whatever range it supports); UsageError naming the
    option otherwise."""
    from temporl_jax.envs import LaserEnvParams, make_params

    values = {} if b_integral is None else {"b_integral": b_integral}
    if compressor is not None:
        values.update(zip(XI_NAMES[1:], compressor))
    try:
        make_params(LaserEnvParams(), **values)
    except ValueError as e:
        raise UsageError(f"{what}{e}") from None
