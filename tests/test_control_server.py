"""The simulated laser as an EPICS Channel Access server in a subprocess, driven over the wire.

Loopback only: the server binds 127.0.0.1 (control.sim), the client's name
search goes to 127.0.0.1 only (``loopback_environment``: EPICS_CA_AUTO_ADDR_LIST
=NO, EPICS_CA_ADDR_LIST=127.0.0.1, free non-default ports). Every server has a
--lifetime and every wait a deadline."""

import os
import select
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from temporl_jax.control import GuardSettings, read_log, run_control
from temporl_jax.controllers.shot import MethodController
from temporl_jax.control.sim import loopback_environment
from temporl_jax.control.simlaser import SimLaser, SimPhysics, SimSettings

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``python -m temporl_jax.control.sim`` on free loopback ports, READY awaited with a deadline."""

    def __init__(self, tmp_path, prefix, *args, lifetime=300, port=None, repeater=None):
        self.port, self.repeater = port or _free_port(), repeater or _free_port()
        self.env = loopback_environment(self.port, self.repeater)
        self.err = open(tmp_path / f"server-{prefix.strip(':')}-{time.time_ns()}.err", "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "temporl_jax.control.sim", "--prefix", prefix, "--port", str(self.port),
             "--repeater-port", str(self.repeater), "--lifetime", str(lifetime), *args],
            env={**os.environ, **self.env}, stdout=subprocess.PIPE, stderr=self.err, text=True, cwd=ROOT)

    def wait_ready(self, timeout=240):
        if getattr(self, "ready", None):
            return self.ready
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.proc.stdout], [], [], max(deadline - time.monotonic(), 0))
            if not ready:
                break
            line = self.proc.stdout.readline()
            if line.startswith("READY"):
                self.ready = line
                return line
            if not line and self.proc.poll() is not None:
                break
        self.stop()
        raise AssertionError(f"the simulated laser did not start: {open(self.err.name).read()[-2000:]}")

    def kill(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(30)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.kill()
        self.err.close()


@pytest.fixture
def loopback(monkeypatch):
    """This process's Channel Access environment, loopback only, for a server started after it."""

    def use(server):
        for k, v in server.env.items():
            monkeypatch.setenv(k, v)
        from temporl_jax.control.epics import address_list

        assert address_list() == ["127.0.0.1"]

    return use


def _results(path):
    return [r for r in read_log(path)[0] if r["type"] == "result"]


# ----------------------------------------------------------------------------- slow tier


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    """A toy PPO policy on the measured observation (knobs + readings), a few hundred steps, tiny nets."""
    from temporl_jax.agents import runner

    d = str(tmp_path_factory.mktemp("policy") / "ckpt")
    cfg = {"total_timesteps": 256, "num_envs": 4, "n_steps": 64, "batch_size": 64, "n_epochs": 1,
           "eval_every": 256, "eval_episodes": 1, "hidden": (8, 8)}
    runner.run("ppo", cfg, "TempoRL-MDP2-Measured", [0], progress=False, checkpoint_dir=d)
    return d


@pytest.mark.slow
def test_each_controller_over_epics_and_a_far_ask_clamped(tmp_path, loopback, tiny_policy):
    """bo, the RL policy and the model-based controller each drive the server for a few shots (the CLI)."""
    from temporl_jax.control.cli import main

    server = Server(tmp_path, "EACH:", "--seed", "1", "--noise", "0.01")
    try:
        server.wait_ready()
        loopback(server)
        for spec, shots in (("bo", 4), (f"policy:{tiny_policy}:0", 4), ("model", 3)):
            p = str(tmp_path / f"{spec.split(':')[0]}.jsonl")
            assert main(["--controller", spec, "--laser", "epics:EACH:", "--shots", str(shots), "--log", p,
                         "--no-progress"]) == 0
            res = _results(p)
            assert len(res) == shots and all(r["status"] == "ok" and r["used"] for r in res), spec
            assert all(0 < r["reading"]["x"] <= 1 for r in res)
        from temporl_jax.control.epics import EpicsLaser
        from temporl_jax.controllers.protocol import RANGE_PS

        laser = EpicsLaser("EACH:", timeout_s=5.0)
        try:
            before = laser.knobs()

            class Far:
                name, needs_frog = "far", False
                ask = staticmethod(lambda current: current - 0.5 * RANGE_PS)
                tell = staticmethod(lambda reading: None)
                digest = staticmethod(lambda: "-")

            p = str(tmp_path / "far.jsonl")
            run_control(Far(), laser, p, 1)
            intent = [r for r in read_log(p)[0] if r["type"] == "intent"][0]
            assert intent["clamped"] == [True, True, True]
            np.testing.assert_allclose(laser.knobs(), np.maximum(before - 0.1 * RANGE_PS, [235.22, -100.3635,
                                                                                            0.04774465]), rtol=1e-9)
        finally:
            laser.close()
    finally:
        server.stop()


@pytest.mark.slow
def test_server_killed_mid_run_stops_safely_and_a_rerun_resumes(tmp_path, loopback):
    from temporl_jax.control.epics import EpicsLaser

    first = Server(tmp_path, "KILL:", "--seed", "2")
    first.wait_ready()
    loopback(first)
    p = str(tmp_path / "kill.jsonl")
    settings = GuardSettings(timeout_s=2.0, retries=1, retry_wait_s=0.1)
    laser = EpicsLaser("KILL:", timeout_s=2.0)

    class KillBeforeShot:  # the real client; the server dies as shot 4's setpoints are written
        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def set_knobs(self, knobs_ps):
            if self.inner.shot_count() == 3:
                first.kill()
            return self.inner.set_knobs(knobs_ps)

    try:
        out = run_control(MethodController("bo", 8, seed=0), KillBeforeShot(laser), p, 8, settings=settings)
    finally:
        laser.close()
        first.stop()
    assert out.stopped.startswith("device unreachable at shot 3")
    records, torn = read_log(p)  # intact: every line whole, the last result says what happened
    assert not torn and records[-1]["event"] == "stop" and records[-2]["status"] == "device_error"
    fired_first = sum(r["fired"] is True for r in records if r["type"] == "result")
    assert fired_first == 3
    second = Server(tmp_path, "KILL:", "--seed", "2", port=first.port, repeater=first.repeater)
    second.wait_ready()
    laser = EpicsLaser("KILL:", timeout_s=5.0)
    try:
        again = run_control(MethodController("bo", 8, seed=0), laser, p, 8, settings=settings)
        assert again.stopped is None and again.fired == 8
        # 3 shots on the first server, the unknown 4th counted as fired, 4 on the second: nothing fired twice
        assert laser.shot_count() == 4
    finally:
        laser.close()
        second.stop()
    records, _ = read_log(p)
    assert [r["event"] for r in records if r["type"] == "event"] == ["start", "stop", "resume", "done"]
    shots = [r["shot"] for r in records if r["type"] == "result"]
    assert shots == list(range(len(shots)))


@pytest.mark.slow
def test_nan_and_late_readings_over_epics(tmp_path, loopback):
    from temporl_jax.control.epics import EpicsLaser

    server = Server(tmp_path, "FAULT:", "--seed", "3")
    try:
        server.wait_ready()
        loopback(server)
        laser = EpicsLaser("FAULT:", timeout_s=5.0)
        try:
            settings = GuardSettings(timeout_s=0.3, retries=4, retry_wait_s=0.3)
            laser.pvs  # noqa: B018
            from caproto.threading.client import Context

            ctx = Context()
            nan, delay = ctx.get_pvs("FAULT:SIM:NAN", "FAULT:SIM:DELAY", timeout=5)
            nan.write([1], wait=True, timeout=5)
            p = str(tmp_path / "nan.jsonl")
            run_control(MethodController("nelder_mead", 6, seed=0), laser, p, 2, settings=settings)
            assert [r["status"] for r in _results(p)] == ["nan", "ok"] and laser.shot_count() == 2
            delay.write([0.6], wait=True, timeout=5)  # each reading 0.6 s late: past 0.3 s, in time for a re-read
            q = str(tmp_path / "late.jsonl")
            run_control(MethodController("nelder_mead", 6, seed=0), laser, q, 2, settings=settings)
            res = _results(q)
            assert [r["status"] for r in res] == ["late", "late"] and laser.shot_count() == 4
            assert all(r["used"] and r["retries"] >= 1 for r in res)
            ctx.disconnect()
        finally:
            laser.close()
    finally:
        server.stop()


@pytest.mark.slow
def test_policy_through_the_loop_follows_its_env(tiny_policy, tmp_path):
    """The RL adapter (measured observation) on a noiseless fixed laser makes the env's moves: drift_rollout's x."""
    import jax
    import jax.numpy as jnp

    from temporl_jax.agents.loading import load_policy
    from temporl_jax.baselines.policy import drift_rollout
    from temporl_jax.controllers.shot import PolicyController
    from temporl_jax.controllers.protocol import from_unit, to_unit
    from temporl_jax.laser.drift import linear_ramp
    from temporl_jax.physics.pulse import LaserParams

    pol = load_policy(tiny_policy, 0)
    start = np.array([0.3, 0.6, 0.5])
    laser = SimLaser(SimSettings(start_ps=tuple(from_unit(start))), SimPhysics(pol.env_params.model))
    p = str(tmp_path / "policy.jsonl")
    out = run_control(PolicyController(pol), laser, p, 5)
    knobs, x, _, _ = drift_rollout(pol.env, pol.env_params, pol.trainer.act, pol.state,
                                   linear_ramp(LaserParams(), jnp.zeros(4), 5), jnp.asarray(start, jnp.float32),
                                   jax.random.key(0))
    sets = np.array([to_unit(r["reading"]["knobs_ps"]) for r in _results(p)])
    np.testing.assert_allclose(sets, np.asarray(knobs), atol=1e-5)
    np.testing.assert_allclose(out.xs, np.asarray(x), rtol=1e-4)
