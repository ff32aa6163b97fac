"""Packaging: what the wheel installs (the library's rooms, not the checkout's study code) and its one console script."""

import email
import importlib.util
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest


ROOT = Path(__file__).resolve().parents[1]


def _has_setuptools_77() -> bool:
    if importlib.util.find_spec("setuptools") is None:
        return False
    from importlib.metadata import version

    return int(version("setuptools").split(".")[0]) >= 77


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """A wheel built from a copy of the repository's sources (the build's
    build/ and egg-info stay out of the checkout)."""
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    for name in ("temporl_jax", "experiments"):  # experiments/ present, as in a checkout
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    out = tmp_path_factory.mktemp("wheel")
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(src)]
    if _has_setuptools_77():  # the dev extra: offline, seconds
        cmd.insert(4, "--no-build-isolation")
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    (path,) = out.glob("temporl_jax-*.whl")
    return path


def test_wheel_installs_no_top_level_experiments(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    assert "experiments" not in top, sorted(top)
    assert not any(n.startswith("experiments") for n in names)
    for module in ("__init__.py", "adapters/gymnasium_env.py", "physics/pulse.py", "laser/plant.py", "runtime/arguments.py",
                   "cli/__init__.py", "agents/ppo.py", "envs/laser.py"):
        assert f"temporl_jax/{module}" in names
    assert {t for t in top if not t.endswith(".dist-info")} == {"temporl_jax"}


def test_wheel_metadata(wheel):
    zf = zipfile.ZipFile(wheel)
    info = next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA"))
    meta = email.message_from_string(zf.read(info).decode())
    assert meta["Requires-Python"].replace(" ", "") in (">=3.11,<3.14", "<3.14,>=3.11")
    assert meta["License-Expression"] == "MIT"
    extras = set(meta.get_all("Provides-Extra"))
    assert {"dev", "notebooks", "sb3"} <= extras
    requires = meta.get_all("Requires-Dist")
    assert any(r.startswith("stable-baselines3") and 'extra == "sb3"' in r for r in requires)
    assert any(r.startswith("ipywidgets") and 'extra == "notebooks"' in r for r in requires)
    entry_points = zf.read(next(n for n in zf.namelist() if n.endswith("entry_points.txt"))).decode()
    assert "temporl-jax = temporl_jax.__main__:main" in entry_points
    assert "experiments" not in entry_points and "temporl-sweep" not in entry_points
