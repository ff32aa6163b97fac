"""configure_cpu, and the guard that keeps several forced CPU devices from deadlocking FFTs."""

import os
import warnings

import pytest

from temporl_jax.runtime import _xla_cpu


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


def test_import_has_no_side_effects_and_configure_cpu_applies_them():
    """`import temporl_jax` leaves XLA_FLAGS, the allocator and jax's backend
    alone; configure_cpu() then tunes malloc and adds the guard flag."""
    import subprocess
    import sys

    code = (
        "import os, json\n"
        "import temporl_jax\n"
        "from temporl_jax.runtime import _malloc\n"
        "import jax\n"
        "before = dict(flags=os.environ['XLA_FLAGS'], malloc=dict(_malloc.applied))\n"
        "import gymnax\n"  # the lazy registration hook still registers our ids
        "gymnax.make('TempoRL-MDP2')\n"
        "done = temporl_jax.configure_cpu()\n"
        "print(json.dumps(dict(before=before, done=done, flags=os.environ['XLA_FLAGS'],"
        " devices=len(jax.devices()))))\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("TEMPORL_")}
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    import json

    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["before"] == {"flags": "--xla_force_host_platform_device_count=2", "malloc": {}}
    if _xla_cpu._jaxlib_version() >= (0, 11):
        assert r["done"]["xla_flag_added"] and r["flags"].endswith("--xla_cpu_multi_thread_eigen=false")
    if sys.platform.startswith("linux"):
        assert r["done"]["malloc"].get("M_MMAP_MAX") == 0
    assert r["devices"] == 2
