"""temporl_jax.control in-process: the guard, the shot log, the loop's resume, the adapters' parity.

One server round trip is here (it shares the module's physics); the others
are in tests/test_control_server.py (EPICS Channel Access on 127.0.0.1)."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax import baselines as BL
from temporl_jax.control import GuardSettings, LogError, ShotLog, read_log, run_control
from temporl_jax.controllers.shot import MethodController
from temporl_jax.control.guard import Guard
from temporl_jax.controllers.protocol import HIGH_PS, LOW_PS, RANGE_PS, Reading, from_unit
from temporl_jax.control.simlaser import SimLaser, SimPhysics, SimSettings
from test_control_server import Server, loopback  # noqa: F401 (loopback: a fixture)


@pytest.fixture(scope="module", autouse=True)
def fast_server(tmp_path_factory):
    """The round trip's server, started first: it builds its physics while the other tests run."""
    server = Server(tmp_path_factory.mktemp("server"), "FAST:", "--seed", "4", "--noise", "0.02", lifetime=900)
    yield server
    server.stop()


@pytest.fixture(scope="module")
def physics():
    return SimPhysics()


class Jumper:
    """A controller that always wants the far corner: what the guard is for."""

    name, needs_frog = "jumper", False

    def __init__(self, goal):
        self.goal, self.told = np.asarray(goal, float), 0

    def ask(self, current_ps):
        return self.goal.copy()

    def tell(self, reading):
        self.told += 1

    def digest(self):
        return str(self.told)


def _records(path, kind):
    return [r for r in read_log(path)[0] if r["type"] == kind]


# ----------------------------------------------------------------------------- the guard alone


def test_guard_bounds_clamps_and_holds():
    g = Guard(GuardSettings())
    cur = from_unit([0.5, 0.5, 0.5])
    d = g.propose(cur + np.array([0.3, -0.05, 2.0]) * RANGE_PS, cur)  # 30 %, 5 %, far outside
    np.testing.assert_allclose(d.set_ps - cur, [0.1 * RANGE_PS[0], -0.05 * RANGE_PS[1], 0.1 * RANGE_PS[2]], rtol=1e-12)
    assert d.clamped == (True, False, True) and d.bounded == (False, False, True) and not d.invalid_ask
    assert np.all(np.abs(d.set_ps - cur) <= 0.1 * RANGE_PS)
    d = g.propose([np.nan, 260.0, 0.1], cur)
    assert d.invalid_ask and np.array_equal(d.set_ps, cur)
    # near a bound: bounded into the region, never past it
    edge = from_unit([0.98, 0.5, 0.5])
    d = g.propose(edge + np.array([0.08, 0, 0]) * RANGE_PS, edge)
    assert d.set_ps[0] == HIGH_PS[0] and d.bounded[0] and not d.clamped[0]
    with pytest.raises(ValueError, match="readback"):
        g.propose(cur, [np.nan, 0, 0])
    with pytest.raises(ValueError, match="step_fraction must be a number in \\(0, 1\\], got 1.5"):
        GuardSettings(step_fraction=1.5)
    with pytest.raises(ValueError, match="max_invalid must be an integer >= 1, got 0"):
        GuardSettings(max_invalid=0)


def test_guard_stop_rule():
    g = Guard(GuardSettings(collapse_fraction=0.5, collapse_shots=2, max_invalid=2))
    assert g.observe("ok", 0.8) is None
    assert g.observe("ok", 0.3) is None  # one low shot
    assert g.observe("ok", 0.7) is None  # recovered: the count restarts
    assert g.observe("ok", 0.3) is None
    assert "collapsed" in g.observe("ok", 0.39)
    g.reset_stop_rule()
    assert g.observe("nan", None) is None
    assert "2 invalid shots in a row (last: missing)" in g.observe("missing", None)
    assert g.judge(None, False) == "missing"
    r = Reading(shot=1, knobs_ps=(260.0, 0.0, 0.1), fwhm_ps=1.0, x=float("nan"))
    assert g.judge(r, False) == "nan"
    r = Reading(shot=1, knobs_ps=(260.0, 0.0, 0.1), fwhm_ps=1.0, x=0.5)
    assert g.judge(r, True) == "late" and g.usable("late")
    assert g.judge(r, False, set_ps=[261.0, 0.0, 0.1]) == "stale"
    assert not Guard(GuardSettings(accept_late=False)).usable("late")


# ----------------------------------------------------------------------------- the log alone


def test_log_torn_line_is_cut_and_a_foreign_log_refused(tmp_path):
    p = str(tmp_path / "a.jsonl")
    with ShotLog(p) as log:
        log.append({"type": "header", "version": 1})
        log.append({"type": "event", "event": "start"})
    with open(p, "ab") as f:
        f.write(b'{"type":"intent","sh')  # a write cut short by a crash
    records, torn = read_log(p)
    assert torn and [r["type"] for r in records] == ["header", "event"]
    with ShotLog(p) as log:
        assert log.torn
        log.append({"type": "event", "event": "resume"})
    records, torn = read_log(p)
    assert not torn and [r.get("event") for r in records[1:]] == ["start", "resume"]
    with open(p, "ab") as f:
        f.write(b"not json\n{}\n")
    with pytest.raises(LogError, match="line 4 is not JSON"):
        read_log(p)
    q = str(tmp_path / "b.jsonl")
    laser = SimLaser.__new__(SimLaser)  # never reached: the header check comes first
    with ShotLog(q) as log:
        log.append({"type": "header", "version": 1, "controller": "bo", "shots": 5,
                    "guard": GuardSettings().to_json()})
    with pytest.raises(LogError, match="another run: controller 'bo' != 'jumper'"):
        run_control(Jumper([0, 0, 0]), laser, q, 5, spec={"controller": "jumper"})


def test_reading_json_round_trip_is_exact():
    trace = np.random.default_rng(0).random((4, 5)).astype(np.float32)
    r = Reading(shot=3, knobs_ps=(260.1, -1.5, 0.0712), fwhm_ps=float("nan"), x=0.1234567, peak_intensity=1e13,
                frog=trace, t_device=1.5, t_read=2.5)
    back = Reading.from_json(json.loads(json.dumps(r.to_json(), allow_nan=False)))
    assert back.x == r.x and back.knobs_ps == r.knobs_ps and np.isnan(back.fwhm_ps)
    assert np.array_equal(back.frog, trace) and back.frog.dtype == np.float32


# ----------------------------------------------------------------------------- the loop on the simulator


@pytest.mark.slow
def test_method_shot_by_shot_equals_the_batched_program(physics, tmp_path):
    """Nelder-Mead through the guard, one shot at a time, gives core.run's safe trace (same seed)."""
    laser = SimLaser(SimSettings(), physics)
    out = run_control(MethodController("nelder_mead", 8, seed=3), laser, str(tmp_path / "nm.jsonl"), 8)
    start = jnp.asarray([[0.5, 0.5, 0.5]], jnp.float32)
    tr = BL.run(BL.make_method("nelder_mead", 8, True), BL.laser_x, BL.laser_problem(physics.model), start,
                jax.random.key(3), 8, safe=True)
    assert out.fired == 8 and out.stopped is None and laser.shot_count() == 8
    np.testing.assert_allclose(out.xs, np.asarray(tr.values[0]), rtol=1e-5)
    sets = np.array([r["set"] for r in _records(str(tmp_path / "nm.jsonl"), "intent")])
    np.testing.assert_allclose(sets, from_unit(np.asarray(tr.points[0], np.float64)), rtol=1e-6)
    assert not any(any(r["clamped"]) for r in _records(str(tmp_path / "nm.jsonl"), "intent"))


def test_far_asks_are_clamped_and_logged(physics, tmp_path):
    laser = SimLaser(SimSettings(), physics)
    p = str(tmp_path / "jump.jsonl")
    out = run_control(Jumper(HIGH_PS + 50.0), laser, p, 4)
    intents = _records(p, "intent")
    assert out.fired == 4 and all(r["clamped"] == [True, True, True] and all(r["bounded"]) for r in intents[:4])
    start = (LOW_PS + HIGH_PS) / 2
    np.testing.assert_allclose(laser.knobs() - start, np.minimum(4 * 0.1, 0.5) * RANGE_PS, rtol=1e-9)
    for r in intents:
        assert np.all(np.abs(np.array(r["set"]) - np.array(r["current"])) <= 0.1 * RANGE_PS)


def test_nan_and_late_readings_are_reread_held_and_never_refired(physics, tmp_path):
    laser = SimLaser(SimSettings(seed=1, noise_rel=0.01), physics)
    p = str(tmp_path / "faults.jsonl")
    settings = GuardSettings(timeout_s=0.05, retries=3, retry_wait_s=0.05, max_invalid=3)
    run_control(MethodController("nelder_mead", 6, seed=0), laser, p, 2, settings=settings)
    laser.inject(nan_shots=1)  # the next shot reads NaN
    q = str(tmp_path / "faults2.jsonl")
    out = run_control(MethodController("nelder_mead", 6, seed=0), laser, q, 3, settings=settings)
    res, intents = _records(q, "result"), _records(q, "intent")
    assert [r["status"] for r in res] == ["nan", "ok", "ok"]
    assert res[0]["retries"] == 3 and not res[0]["used"]
    assert intents[1]["ask"] is None and intents[1]["asked"] == intents[0]["asked"]  # held
    assert laser.shot_count() == 2 + 3  # re-reads fired nothing
    laser.inject(delay_s=0.12)  # every reading posted 0.12 s after its shot: past the 0.05 s deadline
    r = str(tmp_path / "late.jsonl")
    run_control(MethodController("nelder_mead", 6, seed=0), laser, r, 2, settings=settings)
    assert [x["status"] for x in _records(r, "result")] == ["late", "late"] and laser.shot_count() == 7
    laser.inject(delay_s=10.0)  # never on time, not even on a re-read: missing, then the stop rule
    s = str(tmp_path / "missing.jsonl")
    out = run_control(MethodController("nelder_mead", 6, seed=0), laser, s, 6, settings=settings)
    assert out.stopped.startswith("3 invalid shots in a row (last: missing)")
    assert [x["status"] for x in _records(s, "result")] == ["missing"] * 3


class KilledAfterFiring:
    """The real simulator; the process 'dies' right after shot ``at`` fired, before its result is logged."""

    def __init__(self, inner, at):
        self.inner, self.at, self.needs_trigger = inner, at, True

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def fire(self, timeout_s):
        r = self.inner.fire(timeout_s)
        if self.inner.shot_count() == self.at:
            raise KeyboardInterrupt("killed")
        return r


def test_crash_between_fire_and_result_resumes_without_refiring(physics, tmp_path):
    p = str(tmp_path / "crash.jsonl")
    laser = SimLaser(SimSettings(seed=2, noise_rel=0.02), physics)
    with pytest.raises(KeyboardInterrupt):
        run_control(MethodController("nelder_mead", 6, seed=5), KilledAfterFiring(laser, 4), p, 6)
    assert _records(p, "intent")[-1]["shot"] == 3 and len(_records(p, "result")) == 3  # an open intent
    out = run_control(MethodController("nelder_mead", 6, seed=5), laser, p, 6)  # a new process would do the same
    assert laser.shot_count() == 6 and out.fired == 6  # shot 4 was recovered, not fired again
    recovered = [r for r in _records(p, "result") if r.get("recovered")]
    assert len(recovered) == 1 and recovered[0]["shot"] == 3 and recovered[0]["status"] == "ok"
    whole = run_control(MethodController("nelder_mead", 6, seed=5), SimLaser(SimSettings(seed=2, noise_rel=0.02),
                        physics), str(tmp_path / "whole.jsonl"), 6)
    assert out.xs == whole.xs  # the interrupted run is the uninterrupted one, shot for shot
    again = run_control(MethodController("nelder_mead", 6, seed=5), laser, p, 6)
    assert again.fired == 6 and laser.shot_count() == 6  # a finished log fires nothing more
    with pytest.raises(LogError, match="another controller"):
        run_control(MethodController("nelder_mead", 6, seed=5, size=0.03), laser, p, 6)  # another simplex


def test_dry_run_writes_nothing_and_logs_what_would_be_set(physics, tmp_path):
    laser = SimLaser(SimSettings(), physics)
    start = laser.knobs()
    p = str(tmp_path / "dry.jsonl")
    out = run_control(Jumper(HIGH_PS), laser, p, 3, settings=GuardSettings(dry_run=True))
    assert np.array_equal(laser.knobs(), start) and out.fired == 3
    intents = _records(p, "intent")
    assert all(r["dry_run"] and r["clamped"] == [True, True, True] for r in intents)
    np.testing.assert_allclose(np.array(intents[0]["set"]) - start, 0.1 * RANGE_PS, rtol=1e-9)  # what it would set
    assert all(r["reading"]["knobs_ps"] == list(start) for r in _records(p, "result"))  # read where it really is


@pytest.mark.slow
def test_model_based_shot_by_shot_follows_its_scan(physics, tmp_path):
    """The model-based adapter, told the readings baselines.model_based computes itself (noiseless, fixed laser),
    fires run's shots bit for bit: its first / ask / tell run vmapped over one run, the scan's own programs
    (unbatched, they parted from it once the window had filled)."""
    from temporl_jax.baselines import model_based as MB
    from temporl_jax.control.cli import _model_table
    from temporl_jax.controllers.protocol import to_unit
    from temporl_jax.controllers.shot_model import ModelBasedController
    from temporl_jax.laser.drift import linear_ramp
    from temporl_jax.physics.pulse import LaserParams

    table = _model_table(physics.model, os.path.join(os.path.dirname(__file__), "..", "results", "optimum",
                                                     "summary.json"), str(tmp_path / "log"))
    shots, start = 9, jnp.asarray([[0.45, 0.55, 0.5]], jnp.float32)
    tr = MB.run(MB.Settings(), physics.model, table, linear_ramp(LaserParams(), jnp.zeros(4), shots), start,
                jax.random.key(7))
    # the laser an argument, as in the batch (a laser folded into the program as a constant rounds otherwise)
    reading = jax.jit(lambda laser, s: MB.reading(physics.model, laser, s, table.low_ps, table.high_ps, "scalar")[0])
    shoot = lambda s: reading(LaserParams(), s)
    ctl, current, points, xs = ModelBasedController(physics.model, table, shots, seed=7), from_unit(
        np.asarray(start[0], np.float64)), [], []
    for k in range(shots):
        knobs = ctl.ask(current)
        s = jnp.asarray(to_unit(knobs), jnp.float32)
        y = np.asarray(shoot(s))
        ctl.tell(Reading(shot=k + 1, knobs_ps=tuple(knobs), x=float(y[0]), fwhm_ps=float(y[1])))
        points.append(np.asarray(s))
        xs.append(float(y[0]))
        current = knobs
    np.testing.assert_array_equal(np.array(points), np.asarray(tr.points[0]))
    np.testing.assert_array_equal(np.asarray(xs, np.float32), np.asarray(tr.values[0]))
    assert min(xs[2:]) > 0.8 and np.max(np.abs(np.array(points[1:]) - np.array(points[:-1]))) <= 0.1


def test_cli_dispatch_and_bad_input(tmp_path, capsys):
    from temporl_jax.cli import main as top
    from temporl_jax.control.cli import main

    with pytest.raises(SystemExit) as e:
        top(["control", "--help"])
    assert e.value.code == 0 and "at most 10 % of each knob's range" in capsys.readouterr().out
    log = str(tmp_path / "x.jsonl")
    base = ["--laser", "epics:NONE:", "--shots", "3", "--log", log]
    for argv, message in [
            (["--controller", "foo", *base], "--controller 'foo': expected one of bo, nelder-mead"),
            (["--controller", "policy:/no/such/dir:1", *base], "no checkpoint folder '/no/such/dir'"),
            (["--controller", "bo", "--laser", "sim", "--shots", "0", "--log", log], "--shots must be an integer in [1, 2147483647], got 0"),
            (["--controller", "bo", "--laser", "xyz", "--shots", "3", "--log", log],
             "--laser 'xyz': expected sim or epics:PREFIX"),
            (["--controller", "bo", "--collapse-fraction", "2", *base],
             "collapse_fraction must be a number in (0, 1], got 2.0")]:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and err.startswith("error: ") and err.count("\n") == 1, err
    assert not os.path.exists(log)


class NanAsker(Jumper):
    """A policy that outputs only NaN."""

    def ask(self, current_ps):
        return np.full(3, np.nan)


def test_nothing_valid_is_said_and_counted(physics, tmp_path):
    """Issue 34, item 2: a NaN-only controller is stopped, NaN-only readings are invalid, the line says so."""
    laser = SimLaser(SimSettings(seed=1), physics)
    out = run_control(NanAsker(HIGH_PS), laser, str(tmp_path / "nan-asks.jsonl"), 6)
    assert out.stopped == "3 invalid shots in a row (last: a wish that is not finite)"
    assert (out.confirmed, out.invalid, out.fired) == (3, 3, 3) and laser.shot_count() == 3
    assert out.line(6).startswith("3 of 6 shots fired; 3 invalid; 3 valid;")
    laser.inject(nan_shots=100)
    settings = GuardSettings(retries=0, max_invalid=3)
    out = run_control(MethodController("random", 2, seed=0), laser, str(tmp_path / "nan.jsonl"), 2, settings=settings)
    assert out.stopped is None and out.xs == [] and (out.confirmed, out.invalid) == (2, 2)
    assert out.line(2) == "2 of 2 shots fired; 2 invalid; 0 valid; no valid reading; done"
    dry = run_control(MethodController("random", 2, seed=0), laser, str(tmp_path / "dry.jsonl"), 2,
                      settings=GuardSettings(retries=0, dry_run=True))
    assert dry.line(2, dry_run=True).startswith("2 of 2 shots observed (dry run: nothing set); 2 invalid")


def test_shots_that_never_fire_over_epics_count_none_and_exit_non_zero(fast_server, loopback, tmp_path, capsys):
    """A PV map without the trigger on a laser that fires only when triggered: the counter never moves."""
    from temporl_jax.control.cli import main
    from temporl_jax.control.epics import PV_NAMES, EpicsLaser

    fast_server.wait_ready()
    loopback(fast_server)
    pv_map = tmp_path / "map.json"
    pv_map.write_text(json.dumps({r: n for r, n in PV_NAMES.items() if r not in ("fire", "frog")}))
    log = str(tmp_path / "never.jsonl")
    argv = ["--controller", "random", "--laser", "epics:FAST:", "--pv-map", str(pv_map), "--shots", "2",
            "--log", log, "--timeout", "0.2", "--retries", "0", "--no-progress"]
    for bad in ("-1", "0", "inf", "nan"):
        assert main(argv + ["--pi-tl", bad]) == 2
        assert "--pi-tl (the transform-limited peak, W/m^2) must be a finite number > 0" in capsys.readouterr().err
    assert main(argv) == 3
    out, err = capsys.readouterr()
    assert out.startswith("0 of 2 shots fired; 3 invalid; 0 valid; no valid reading; stopped: 3 invalid shots in a "
                          "row (last: missing)"), out
    assert "no valid reading in the whole run" in err
    assert [(r["fired"], r["status"]) for r in _records(log, "result")] == [(False, "missing")] * 3
    laser = EpicsLaser("FAST:", timeout_s=5.0)
    try:
        assert laser.shot_count() == 0
    finally:
        laser.close()


def test_over_epics_equals_in_process(physics, tmp_path, loopback, fast_server):
    """One round trip in the fast tier: nelder_mead over Channel Access gives the in-process shots, bit for bit."""
    server = fast_server
    try:
        local = run_control(MethodController("nelder_mead", 6, seed=1), SimLaser(SimSettings(seed=4, noise_rel=0.02),
                            physics), str(tmp_path / "local.jsonl"), 6)
        server.wait_ready()
        loopback(server)
        from temporl_jax.control.epics import EpicsLaser

        laser = EpicsLaser("FAST:", timeout_s=5.0)
        try:
            p = str(tmp_path / "wire.jsonl")
            wire = run_control(MethodController("nelder_mead", 6, seed=1), laser, p, 6)
            assert laser.shot_count() == 6
            assert float(laser.pvs["gdd_rbv"].read(timeout=5).data[0]) == laser.knobs()[0]
        finally:
            laser.close()
    finally:
        server.stop()
    assert wire.fired == 6 and wire.xs == local.xs  # same seed, same x per shot, over the wire as in-process
    assert [r["reading"]["knobs_ps"] for r in _records(p, "result")] == [r["reading"]["knobs_ps"] for r in
                                                                _records(str(tmp_path / "local.jsonl"), "result")]
    assert all(r["reading"]["t_device"] <= r["reading"]["t_read"] for r in _records(p, "result"))
