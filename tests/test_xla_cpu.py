"""The guard that keeps several forced CPU devices from deadlocking FFTs."""

import warnings

import pytest

from temporl_jax import _xla_cpu


def test_forced_cpu_devices_reads_both_spellings():
    assert _xla_cpu.forced_cpu_devices({}) == 1
    assert _xla_cpu.forced_cpu_devices({"XLA_FLAGS": "--xla_force_host_platform_device_count=4"}) == 4
    assert _xla_cpu.forced_cpu_devices({"JAX_NUM_CPU_DEVICES": "3"}) == 3
    assert _xla_cpu.forced_cpu_devices({"JAX_NUM_CPU_DEVICES": "x"}) == 1


@pytest.mark.parametrize(
    "environ, added",
    [
        ({}, False),  # one device: nothing to guard
        ({"XLA_FLAGS": "--xla_force_host_platform_device_count=1"}, False),
        ({"XLA_FLAGS": "--xla_force_host_platform_device_count=2 --xla_cpu_multi_thread_eigen=true"}, False),  # user's choice
        ({"XLA_FLAGS": "--xla_force_host_platform_device_count=2", "TEMPORL_XLA_GUARD": "0"}, False),  # opted out
        ({"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}, True),
        ({"JAX_NUM_CPU_DEVICES": "2"}, True),
    ],
)
def test_guard_adds_the_flag_only_when_needed(monkeypatch, environ, added):
    monkeypatch.setattr(_xla_cpu, "_jaxlib_version", lambda: (0, 11))
    env = dict(environ)
    before = env.get("XLA_FLAGS", "")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert _xla_cpu.guard_multi_device_fft(env) is added
    if added:
        assert env["XLA_FLAGS"].split()[-1] == "--xla_cpu_multi_thread_eigen=false"
        assert env["XLA_FLAGS"].startswith(before) and len(w) == 1 and "deadlock" in str(w[0].message)
    else:
        assert env.get("XLA_FLAGS", "") == before and not w


def test_guard_is_a_no_op_before_jaxlib_0_11(monkeypatch):
    monkeypatch.setattr(_xla_cpu, "_jaxlib_version", lambda: (0, 10))
    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    assert not _xla_cpu.guard_multi_device_fft(env)
    assert env["XLA_FLAGS"] == "--xla_force_host_platform_device_count=2"
