"""The simulated laser is as strict as the environments (issue 34, item 3):
the laser's values by the environments' rules, ports checked, a port in use
refused before anything is bound, READY only once every socket is."""

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from temporl_jax.control import sim
from temporl_jax.control.simlaser import SimSettings

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("argv, words", [
    (["--b-integral", "-1"], "--b-integral: b_integral must be >= 0 (radians), got -1.0"),
    (["--b-integral", "1e39"], "--b-integral: b_integral must be in [0, 100] rad"),
    (["--b-integral", "nan"], "--b-integral: b_integral must be finite"),
    (["--noise", "inf"], "--noise: noise_rel (the readings' relative std) must be a finite number >= 0 and <= 1"),
    (["--noise", "-0.1"], "--noise: noise_rel"),
    (["--drift", "ramp", "--drift-scale", "0", "nan", "0", "0"], "--drift-scale: drift_scale"),
    (["--drift", "random_walk", "--b-integral", "50"], "a drifting laser is kept in B, GDD, TOD, FOD"),
    (["--peak-counts", "inf"], "--peak-counts: peak_counts"),
    (["--seed", str(2**64)], "--seed: seed must be a 64-bit integer"),
    (["--max-shots", "1000000000000"], "--max-shots: max_shots must be an integer in [1, 100000000]"),
    (["--rate", "-5"], "--rate must be 0 (fire on FIRE) or a finite number of shots per second > 0, got -5.0"),
    (["--rate", "nan"], "--rate must be 0"),
    (["--lifetime", "inf"], "--lifetime must be a finite number of seconds > 0"),
    (["--port", "80"], "--port must be a port in 1024..65535 (or 0: a free one), got 80"),
    (["--port", "70000"], "--port must be a port in 1024..65535"),
    (["--port", "5600", "--repeater-port", "5600"], "--repeater-port must differ from --port (both 5600)"),
    (["--port", "6001", "--repeater-port", "99"], "--repeater-port must be a port in 1024..65535"),
])
def test_bad_values_are_one_line_exit_2(argv, words, capsys, monkeypatch):
    before = dict(os.environ)
    port = ["--port", str(_free_port())] if "--port" not in argv else []
    assert sim.main(port + argv + ["--lifetime", "1"] * ("--lifetime" not in argv)) == 2
    err = capsys.readouterr().err
    assert words in err and err.startswith("error: ") and err.count("\n") == 1, err
    assert dict(os.environ) == before  # nothing set up


@pytest.mark.parametrize("kind", [socket.SOCK_STREAM, socket.SOCK_DGRAM])
def test_a_port_in_use_is_refused_before_anything_is_bound(kind, capsys):
    with socket.socket(socket.AF_INET, kind) as held:
        if kind == socket.SOCK_DGRAM:  # as caproto binds its UDP socket: shared with any other doing the same
            held.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            held.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        held.bind(("127.0.0.1", 0))
        if kind == socket.SOCK_STREAM:
            held.listen()
        port = held.getsockname()[1]
        assert sim.main(["--port", str(port), "--lifetime", "1"]) == 2
    err = capsys.readouterr().err
    name = "TCP" if kind == socket.SOCK_STREAM else "UDP"
    assert f"--port {port}: {name} port {port} on 127.0.0.1 is in use" in err and err.count("\n") == 1, err


def test_the_settings_take_what_the_environments_take():
    SimSettings(b_integral=0.0)
    from temporl_jax.physics import constants as K

    gdd, tod, fod = (float(v) for v in K.COMPRESSOR_MAX_PS)
    SimSettings(b_integral=K.B_INTEGRAL_MAX_RAD, compressor_ps=(-gdd, tod, -fod))  # the environments' bounds
    SimSettings(drift="ramp", drift_scale=(0.5, 1.0, 0.0, 0.0), noise_rel=1.0)
    for bad in ({"compressor_ps": (-1e4, 0, 0)}, {"compressor_ps": (1, 2)}, {"drift_scale": (0, 0, 0)},
                {"noise_rel": True}, {"seed": 1.5}, {"max_shots": 0}):
        with pytest.raises(ValueError):
            SimSettings(**bad)


@pytest.mark.slow  # two simulator processes (JAX import and the shot's compilation: ~15 s)
def test_a_second_simulator_on_a_port_in_use_is_refused_and_signals_exit_130_and_143(tmp_path):
    port, rep = _free_port(), _free_port()
    cmd = [sys.executable, "-m", "temporl_jax.control.sim", "--port", str(port), "--repeater-port", str(rep),
           "--lifetime", "120"]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert first.stdout.readline().startswith(f"READY TEMPORL: port={port}")
        second = subprocess.run(cmd[:-4] + ["--repeater-port", str(_free_port()), "--lifetime", "5"],
                                capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert second.returncode == 2 and "READY" not in second.stdout
        assert f"TCP port {port} on 127.0.0.1 is in use" in second.stderr and "Traceback" not in second.stderr
        first.send_signal(signal.SIGTERM)
        assert first.wait(30) == 143 and "served 0 shots" in first.stderr.read()
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    third = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert third.stdout.readline().startswith("READY")  # the port is free again at once
        time.sleep(0.2)
        third.send_signal(signal.SIGINT)
        assert third.wait(30) == 130
    finally:
        if third.poll() is None:
            third.kill()
            third.wait()
