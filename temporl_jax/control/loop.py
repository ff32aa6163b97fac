"""The shot loop: controller -> guard -> laser, every step in the shot log first.

One shot: read where the stretcher is; ask the controller (or hold the
setting still pending from an invalid shot); let the guard bound it; write
the *intent* (fsynced); set the knobs and fire; re-read a late or
non-finite reading (never fire again); write the *result*; tell the
controller a usable reading; let the guard's stop rule speak. ``shots``
counts shots fired (a shot that certainly did not fire does not count).

Resume (the same log, the same controller spec and seed): the controller is
rebuilt and *replayed*: every logged ask is asked again at its logged
readback and must give the logged wish, every usable result is told again
and must give the logged state digest (anything else is another controller:
a ``LogError``). A last intent without a result (the process died between
the two) is resolved from the device, never by firing: the device's newest
reading is that shot's when its counter is one past the intent's and its
knobs are the intent's (status as judged, ``recovered``); an unchanged
counter means it never fired (``not_fired``); anything else (a restarted
device) is ``unknown`` and counts as fired. A setting whose shot gave no
usable reading is held for the next shot, bounded again by the guard
against the stretcher's readback then.

Fired means the device's counter says so: after each shot the loop reads
the counter again; one past the intent's (or more) is fired (``fired``
true), unchanged is not (false: its reading, if any, is of another shot
and is ``stale``), anything else or an unreadable counter is unknown
(null). The run stops after ``shots`` shots fired or unknown (never more
device shots than asked); ``RunSummary`` counts confirmed, unknown and
invalid shots (a reading not usable, or a wish that was not finite) apart.
"""

from __future__ import annotations

import json
import time
from typing import NamedTuple

import numpy as np

from temporl_jax.control.guard import Guard, GuardSettings
from temporl_jax.controllers.protocol import Controller, DeviceError, Laser, LateReading, Reading
from temporl_jax.control.shotlog import LogError, ShotLog

__all__ = ["RunSummary", "run_control", "LOG_VERSION"]

LOG_VERSION = 1


class RunSummary(NamedTuple):
    fired: int  # shots fired or perhaps fired (unknown), this call and the ones resumed: the budget spent
    stopped: str | None  # the stop reason, None when every shot was fired
    xs: list  # x of every usable reading, in order
    records: list  # the whole log
    confirmed: int = 0  # shots the device's counter says fired
    unknown: int = 0  # shots that may or may not have fired (counter unreadable or reset)
    invalid: int = 0  # results not usable, or whose wish was not finite (the knobs held)

    def line(self, shots: int, dry_run: bool = False) -> str:
        """What happened, in one line (the command's last)."""
        verb = "observed (dry run: nothing set)" if dry_run else "fired"
        best = f"best x {max(self.xs):.4f}" if self.xs else "no valid reading"
        parts = [f"{self.confirmed} of {shots} shots {verb}"]
        if self.unknown:
            parts[0] += f" ({self.unknown} more may have: the counter could not tell)"
        parts += [f"{self.invalid} invalid", f"{len(self.xs)} valid", best]
        return "; ".join(parts + [f"stopped: {self.stopped}" if self.stopped else "done"])


def _same(a, b) -> bool:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


def _floats(v):
    return [float(x) if np.isfinite(x) else repr(float(x)) for x in np.asarray(v, np.float64)]


def _unfloats(v):
    return np.asarray([float(x) for x in v], np.float64)


class _State:
    """What the log says so far: shots fired, the pending setting, the next shot number."""

    def __init__(self):
        self.fired = 0  # fired or unknown: the budget spent
        self.confirmed = 0
        self.unknown = 0
        self.invalid = 0
        self.shot = 0  # the next shot's number
        self.asks = 0
        self.pending = None  # (asked ps, ask index) of a setting without a usable reading
        self.xs = []
        self.open_intent = None  # an intent without its result


def _check_header(records, header):
    old = {k: v for k, v in records[0].items() if k != "t"}
    if old != header:
        diff = sorted(k for k in set(old) | set(header) if old.get(k) != header.get(k))
        raise LogError(f"the log belongs to another run: {', '.join(f'{k} {old.get(k)!r} != {header.get(k)!r}' for k in diff)}")


def _replay(records, controller: Controller, guard: Guard) -> _State:
    st = _State()
    for i, rec in enumerate(records[1:], start=2):
        try:
            _replay_one(st, rec, controller, guard)
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            if isinstance(e, LogError):
                raise
            raise LogError(f"record {i} is not a whole {rec.get('type')} record ({type(e).__name__}: {e}); "
                           "the log was edited or is not this version's") from None
    return st


def _replay_one(st: _State, rec: dict, controller: Controller, guard: Guard):
    kind = rec["type"]
    if kind == "intent":
        if rec["ask"] is not None:
            asked = controller.ask(_unfloats(rec["current"]))
            if not _same(asked, _unfloats(rec["asked"])) or controller.digest() != rec["digest"]:
                raise LogError(f"replaying shot {rec['shot']}: the controller asks {asked.tolist()} (digest "
                               f"{controller.digest()}), the log {rec['asked']} ({rec['digest']}): another controller")
            st.pending = (asked, rec["ask"])
            st.asks = rec["ask"] + 1
        st.open_intent = rec
        st.shot = rec["shot"] + 1
    elif kind == "result":
        st.open_intent = None
        _account(st, rec, controller, guard, replay=True)


def _account(st: _State, rec: dict, controller: Controller, guard: Guard, replay: bool):
    """Apply one result to the controller (if usable), the counts and the stop rule; the stop reason."""
    if rec["fired"] is not False:
        st.fired += 1
    st.confirmed += rec["fired"] is True
    st.unknown += rec["fired"] is None
    invalid_ask = bool(rec.get("invalid_ask", False))
    st.invalid += (not rec["used"]) or invalid_ask
    x = None
    if rec["used"]:
        reading = Reading.from_json(rec["reading"])
        controller.tell(reading)
        if replay and controller.digest() != rec["digest"]:
            raise LogError(f"replaying shot {rec['shot']}: the controller's digest {controller.digest()} differs "
                           f"from the log's {rec['digest']}: another controller")
        st.pending = None
        x = reading.x
        st.xs.append(x)
    return guard.observe(rec["status"], x, invalid_ask=invalid_ask)


def _recover(log: ShotLog, st: _State, laser: Laser, controller: Controller, guard: Guard):
    """Resolve an intent without a result from the device (module docstring); never fires."""
    intent = st.open_intent
    before, set_ps = intent["device_shot"], _unfloats(intent["set"])
    r = laser.latest()
    if intent["dry_run"] or (r is None and before == 0) or (r is not None and r.shot == before):
        status, fired, r = "not_fired", False, None
    elif r is not None and r.shot == before + 1 and np.allclose(r.knobs_ps, set_ps, rtol=1e-9, atol=1e-9):
        status, fired = guard.judge(r, late=False, set_ps=set_ps, needs_frog=controller.needs_frog), True
    else:
        status, fired, r = "unknown", None, None
    used = guard.usable(status)
    rec = {"type": "result", "shot": intent["shot"], "status": status, "fired": fired, "used": used,
           "reading": None if r is None else r.to_json(), "retries": 0, "recovered": True,
           "invalid_ask": bool(intent.get("invalid_ask", False))}
    st.open_intent = None
    stop = _account(st, {**rec, "digest": None}, controller, guard, replay=False)
    log.append({**rec, "digest": controller.digest()})
    log.append({"type": "event", "event": "recovered", "shot": intent["shot"], "status": status})
    return stop


def _read_shot(laser: Laser, guard: Guard, device_shot: int, set_ps, needs_frog: bool, dry_run: bool):
    """Fire (or, dry, wait for the laser's own shot) and re-read until usable or out of retries.
    Returns (reading or None, status, retries)."""
    s = guard.settings
    late, r = False, None
    try:
        r = laser.wait_shot(device_shot, s.timeout_s) if dry_run else laser.fire(s.timeout_s)
    except LateReading:
        late = True
    retries = 0
    while True:
        status = guard.judge(r, late, None if dry_run else set_ps, needs_frog)
        if guard.usable(status) or retries >= s.retries:
            return r, status, retries
        retries += 1
        time.sleep(s.retry_wait_s)
        newest = laser.latest()
        if newest is not None and newest.shot > device_shot:
            r = newest


def _header(spec: dict, shots: int, settings: GuardSettings) -> dict:
    header = {"type": "header", "version": LOG_VERSION, **spec, "shots": int(shots), "guard": settings.to_json()}
    return json.loads(json.dumps(header))  # as it reads back from the log (tuples are lists there)


def _progress(total, initial, enabled):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc="shots", unit="shot", dynamic_ncols=True)


def run_control(controller: Controller, laser: Laser, log_path, shots: int, *, spec: dict | None = None,
                settings: GuardSettings = GuardSettings(), progress: bool = False) -> RunSummary:
    """``shots`` shots of ``controller`` on ``laser`` through the guard, logged to
    ``log_path`` (module docstring; resumes when the log exists), a path or a
    ``ShotLog`` already open (and locked) by the caller, closed at the end.
    ``spec``: what identifies the run in the header (controller, seed,
    laser), checked on resume."""
    if isinstance(shots, bool) or not isinstance(shots, int) or shots < 1:
        raise ValueError(f"shots must be an integer >= 1, got {shots!r}")
    guard = Guard(settings)
    header = _header(spec or {"controller": controller.name}, shots, settings)
    with (log_path if isinstance(log_path, ShotLog) else ShotLog(log_path)) as log:
        if log.records:
            _check_header(log.records, header)
            st = _replay(log.records, controller, guard)
            if log.torn:
                log.append({"type": "event", "event": "torn", "note": "an incomplete last line was cut"})
            stop = _recover(log, st, laser, controller, guard) if st.open_intent else None
            if st.fired >= shots:
                if not any(r.get("event") == "done" for r in log.records):
                    log.append({"type": "event", "event": "done", "fired": st.fired})
                return _summary(st, None, log)
            log.append({"type": "event", "event": "resume", "shot": st.shot, "fired": st.fired,
                        "after_stop": stop})
            guard.reset_stop_rule()
        else:
            log.append(header)
            log.append({"type": "event", "event": "start"})
            st = _State()
        bar = _progress(shots, st.fired, progress)
        try:
            stopped = _shots(log, st, controller, laser, guard, shots, bar)
        except KeyboardInterrupt as e:  # Ctrl-C, or SIGTERM raised as one (control.cli): say so in the log
            _stop(log, getattr(e, "reason", "interrupted (SIGINT, Ctrl-C)"), st.shot)
            raise
        finally:
            if bar is not None:
                bar.close()
        return _summary(st, stopped, log)


def _summary(st: _State, stopped, log) -> RunSummary:
    return RunSummary(st.fired, stopped, st.xs, log.records, st.confirmed, st.unknown, st.invalid)


def _fired(laser: Laser, before: int):
    """Whether the shot fired, by the device's counter: True, False, or None (unknown)."""
    try:
        now = int(laser.shot_count())
    except (DeviceError, TypeError, ValueError):
        return None
    return True if now > before else False if now == before else None


def _stop(log: ShotLog, reason: str, shot: int) -> str:
    log.append({"type": "event", "event": "stop", "shot": shot, "reason": reason})
    return reason


def _shots(log: ShotLog, st: _State, controller, laser, guard: Guard, shots: int, bar):
    dry = guard.settings.dry_run
    while st.fired < shots:
        try:
            current = laser.knobs()
            device_shot = laser.shot_count()
        except DeviceError as e:
            return _stop(log, f"device unreachable before shot {st.shot}: {e}", st.shot)
        if st.pending is None:
            st.pending = (controller.ask(current), st.asks)
            ask, st.asks = st.asks, st.asks + 1
        else:
            ask = None  # a held setting
        asked = st.pending[0]
        try:
            decision = guard.propose(asked, current)
        except ValueError as e:
            return _stop(log, str(e), st.shot)
        intent = {"type": "intent", "shot": st.shot, "ask": ask, "asked": _floats(asked), "current": _floats(current),
                  **decision.to_json(), "device_shot": int(device_shot), "dry_run": dry, "digest": controller.digest()}
        log.append(intent)
        try:
            if not dry:
                laser.set_knobs(decision.set_ps)
            r, status, retries = _read_shot(laser, guard, device_shot, decision.set_ps, controller.needs_frog, dry)
        except DeviceError as e:
            rec = {"type": "result", "shot": st.shot, "status": "device_error", "fired": None, "used": False,
                   "reading": None, "retries": 0, "error": str(e), "invalid_ask": decision.invalid_ask}
            _account(st, rec, controller, guard, replay=False)
            log.append({**rec, "digest": controller.digest()})
            return _stop(log, f"device unreachable at shot {st.shot}: {e}", st.shot)
        fired = _fired(laser, device_shot)
        if fired is False and guard.usable(status):
            status = "stale"  # the counter did not move: that reading is of another shot
        rec = {"type": "result", "shot": st.shot, "status": status, "fired": fired, "used": guard.usable(status),
               "reading": None if r is None else r.to_json(), "retries": retries,
               "invalid_ask": decision.invalid_ask}
        st.shot += 1
        stop = _account(st, rec, controller, guard, replay=False)
        log.append({**rec, "digest": controller.digest()})
        if bar is not None:
            bar.update(1)
            shown = {"x": f"{r.x:.4f}" if r is not None and r.x is not None else "-", "status": status}
            shown.update({k: f"{v:.3f}" for k, v in zip(("gdd", "tod", "fod"), decision.set_ps)})
            bar.set_postfix(shown, refresh=False)
        if stop:
            return _stop(log, stop, st.shot - 1)
    log.append({"type": "event", "event": "done", "fired": st.fired})
    return None
