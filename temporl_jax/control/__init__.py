"""A controller on a laser: one safety guard, a shot log that loses nothing, a simulated laser over EPICS.

::

    controller --ask--> guard --set/fire--> laser --reading--> guard --tell--> controller
                          \\___________ shot log (intent, result) ___________/

- ``protocol``: ``Laser`` and ``Controller`` (knobs in ps^2, ps^3, ps^4),
  ``Reading`` (FWHM ps, x, peak intensity, FROG trace, shot id, times);
- ``guard``: bounds, <= 10 % of each knob's range per shot, NaN / missing /
  late readings, the stop rule, dry run;
- ``shotlog`` / ``loop``: the append-only, fsynced JSONL log and the shot
  loop that resumes from it (``run_control``);
- ``controllers`` / ``twin``: the safe baselines, RL policies and the
  model-based controller behind ``Controller``;
- ``simlaser``: the physics with drift and noise behind ``Laser``;
  ``sim``: it served over EPICS Channel Access (``python -m
  temporl_jax.control.sim``); ``epics``: the client backend;
- ``cli``: ``python -m temporl_jax control`` (docs/control.md).
"""

from temporl_jax.control.guard import Decision, Guard, GuardSettings
from temporl_jax.control.loop import RunSummary, run_control
from temporl_jax.controllers.protocol import Controller, DeviceError, Laser, LateReading, Reading
from temporl_jax.control.shotlog import LogError, ShotLog, read_log

__all__ = ["Controller", "Laser", "Reading", "DeviceError", "LateReading", "Guard", "GuardSettings", "Decision",
           "ShotLog", "LogError", "read_log", "RunSummary", "run_control"]
