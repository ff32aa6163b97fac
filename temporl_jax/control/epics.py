"""A laser behind EPICS Channel Access: the client backend (caproto's threading client).

``EpicsLaser(prefix)`` drives the process variables ``PV_NAMES`` under
``prefix`` (the simulator's, ``control.sim``); a facility's stretcher and
diagnostics have names of their own: pass ``pv_map`` (``{role: full PV
name}``, the roles below; see docs/control.md), e.g. from a JSON file.
Roles: ``gdd_sp tod_sp fod_sp`` (setpoints, ps^n), ``gdd_rbv tod_rbv
fod_rbv`` (readbacks), ``shot`` (a counter that moves once per shot, after
its reading is posted), ``fwhm x peak frog`` (diagnostics; any may be
absent but x or peak: x is then peak / ``pi_tl``), ``shot_knobs``,
``shot_time`` (optional) and ``fire`` (optional: without it the laser is
free-running and ``fire`` waits for its next shot).

Where Channel Access looks is the EPICS environment's
(EPICS_CA_ADDR_LIST ...); ``control.sim.loopback_environment`` keeps it
on 127.0.0.1. Every call is bounded by ``timeout_s``; a PV that does not
answer raises ``DeviceError`` naming it, a shot not posted by the
deadline ``LateReading``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from temporl_jax.controllers.protocol import DeviceError, LateReading, Reading, as_knobs

__all__ = ["PV_NAMES", "ROLES", "REQUIRED", "EpicsLaser", "address_list"]

PV_NAMES = {
    "gdd_sp": "GDD_SP", "tod_sp": "TOD_SP", "fod_sp": "FOD_SP",
    "gdd_rbv": "GDD_RBV", "tod_rbv": "TOD_RBV", "fod_rbv": "FOD_RBV",
    "fire": "FIRE", "shot": "SHOT", "fwhm": "FWHM", "x": "X", "peak": "PEAK", "frog": "FROG",
    "shot_knobs": "SHOT_KNOBS", "shot_time": "SHOT_TIME",
}
ROLES = tuple(PV_NAMES)
REQUIRED = ("gdd_sp", "tod_sp", "fod_sp", "gdd_rbv", "tod_rbv", "fod_rbv", "shot")


def address_list() -> list:
    """Where this process's Channel Access name searches go (from the EPICS environment)."""
    import caproto as ca

    return sorted(ca.get_address_list())


class EpicsLaser:
    """The ``Laser`` protocol over Channel Access (module docstring)."""

    def __init__(self, prefix: str = "", *, pv_map: dict | None = None, frog: bool = False, pi_tl: float | None = None,
                 timeout_s: float = 2.0, poll_s: float = 0.01):
        from caproto.threading.client import Context

        if pi_tl is not None and (isinstance(pi_tl, bool) or not isinstance(pi_tl, (int, float))
                                  or not math.isfinite(pi_tl) or pi_tl <= 0):
            raise ValueError(f"pi_tl (the transform-limited peak, W/m^2) must be a finite number > 0, got {pi_tl!r}")
        if pv_map is None:
            names = {role: prefix + n for role, n in PV_NAMES.items() if frog or role != "frog"}
        else:
            unknown = sorted(set(pv_map) - set(ROLES))
            if unknown:
                raise ValueError(f"pv_map: unknown roles {unknown}; expected some of {list(ROLES)}")
            names = {role: prefix + n for role, n in pv_map.items()}
        missing = [r for r in REQUIRED if r not in names]
        if missing or not ("x" in names or ("peak" in names and pi_tl)):
            raise ValueError(f"pv_map needs the roles {list(REQUIRED)} and x (or peak with pi_tl); missing "
                             f"{missing + ([] if 'x' in names or ('peak' in names and pi_tl) else ['x'])}")
        self.names, self.timeout_s, self.poll_s, self.pi_tl = names, float(timeout_s), float(poll_s), pi_tl
        self.needs_trigger = "fire" in names
        self._ctx = Context()
        pvs = self._ctx.get_pvs(*names.values(), timeout=self.timeout_s)
        self.pvs = dict(zip(names, pvs))
        deadline = time.monotonic() + self.timeout_s
        for role, pv in self.pvs.items():
            try:
                pv.wait_for_connection(timeout=max(deadline - time.monotonic(), 0.05))
            except TimeoutError:
                self.close()
                raise DeviceError(f"PV {names[role]} ({role}) did not connect within {self.timeout_s:g} s; "
                                  f"Channel Access searched {address_list()}") from None

    def _read(self, role, timeout_s=None):
        try:
            return self.pvs[role].read(timeout=self.timeout_s if timeout_s is None else timeout_s).data
        except Exception as e:  # caproto raises its own timeout and error types
            raise DeviceError(f"reading {self.names[role]} failed: {type(e).__name__}: {e}") from None

    def _write(self, role, value, timeout_s=None):
        try:
            self.pvs[role].write(value, wait=True, timeout=self.timeout_s if timeout_s is None else timeout_s)
        except TimeoutError:
            raise
        except Exception as e:
            raise DeviceError(f"writing {value!r} to {self.names[role]} failed: {type(e).__name__}: {e}") from None

    def knobs(self) -> np.ndarray:
        return np.asarray([float(self._read(r)[0]) for r in ("gdd_rbv", "tod_rbv", "fod_rbv")], np.float64)

    def set_knobs(self, knobs_ps) -> None:
        for role, v in zip(("gdd_sp", "tod_sp", "fod_sp"), as_knobs(knobs_ps)):
            try:
                self._write(role, [float(v)])
            except TimeoutError:
                raise DeviceError(f"the put of {v!r} to {self.names[role]} did not complete in {self.timeout_s:g} s")

    def shot_count(self) -> int:
        return int(self._read("shot")[0])

    def _scalar(self, role):
        return float(self._read(role)[0]) if role in self.pvs else None

    def latest(self) -> Reading | None:
        """The newest posted shot, read consistently: the counter is read before and after (bounded retries)."""
        for _ in range(3):
            n = self.shot_count()
            if n == 0:
                return None
            fwhm, x, peak = self._scalar("fwhm"), self._scalar("x"), self._scalar("peak")
            if x is None and peak is not None:
                x = peak / self.pi_tl
            frog = None
            if "frog" in self.pvs:
                frog = np.asarray(self._read("frog"), np.float32)
                side = int(round(np.sqrt(frog.size)))
                frog = frog.reshape(side, side) if side * side == frog.size else frog
            knobs = (self._read("shot_knobs") if "shot_knobs" in self.pvs else self.knobs())
            t_dev = self._scalar("shot_time")
            if self.shot_count() == n:
                return Reading(shot=n, knobs_ps=tuple(float(v) for v in knobs), fwhm_ps=fwhm, x=x, peak_intensity=peak,
                               frog=frog, t_device=t_dev, t_read=time.time())
        raise DeviceError(f"{self.names['shot']} kept moving while its shot was read (3 tries)")

    def wait_shot(self, after: int, timeout_s: float) -> Reading:
        deadline = time.monotonic() + timeout_s
        while True:
            if self.shot_count() > after:
                r = self.latest()
                if r is not None and r.shot > after:
                    return r
            if time.monotonic() >= deadline:
                raise LateReading(f"{self.names['shot']} did not move past {after} within {timeout_s:g} s")
            time.sleep(self.poll_s)

    def fire(self, timeout_s: float) -> Reading:
        before = self.shot_count()
        if not self.needs_trigger:
            return self.wait_shot(before, timeout_s)
        t0 = time.monotonic()
        try:
            self._write("fire", [1], timeout_s=timeout_s)
        except TimeoutError:
            raise LateReading(f"the put to {self.names['fire']} did not complete in {timeout_s:g} s") from None
        return self.wait_shot(before, max(timeout_s - (time.monotonic() - t0), 0.0))

    def close(self) -> None:
        ctx, self._ctx = getattr(self, "_ctx", None), None
        if ctx is not None:
            try:
                ctx.disconnect()
            except Exception:  # a context whose server is gone may fail to say goodbye
                pass
