"""Packaging: what the wheel installs, and the console scripts that run the checkout's study code."""

import email
import importlib.util
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from temporl_jax import scripts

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
    for module in ("__init__.py", "gymnasium_env.py", "scripts.py", "agents/ppo.py", "envs/laser.py"):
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
    assert "temporl-sweep = temporl_jax.scripts:sweep" in entry_points
    assert "temporl-report = temporl_jax.scripts:report" in entry_points
    assert "temporl-jax = temporl_jax.__main__:main" in entry_points


def test_find_checkout(tmp_path, monkeypatch):
    monkeypatch.delenv("TEMPORL_CHECKOUT", raising=False)
    assert scripts.find_checkout(cwd=ROOT / "temporl_jax") == ROOT  # a parent of the cwd
    assert scripts.find_checkout(cwd=tmp_path) == ROOT  # the package's parent (editable install)
    assert scripts.find_checkout(cwd=tmp_path, package_dir=tmp_path / "site-packages" / "temporl_jax") is None
    monkeypatch.setenv("TEMPORL_CHECKOUT", str(tmp_path))
    with pytest.raises(SystemExit, match="not a temporl-jax checkout"):
        scripts.find_checkout()
    monkeypatch.setenv("TEMPORL_CHECKOUT", str(ROOT))
    assert scripts.find_checkout(cwd=tmp_path, package_dir=tmp_path) == ROOT


def test_scripts_run_the_checkout_modules(capsys):
    for module in ("sweep", "report"):
        with pytest.raises(SystemExit) as e:
            scripts.run(module, ["--help"])
        assert e.value.code == 0
        assert f"experiments.{module}" in capsys.readouterr().out


def test_scripts_outside_a_checkout(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("TEMPORL_CHECKOUT", raising=False)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(scripts, "PACKAGE_DIR", tmp_path / "site-packages" / "temporl_jax")
    monkeypatch.setattr(scripts.find_checkout, "__defaults__", (None, scripts.PACKAGE_DIR))
    assert scripts.sweep() == 2
    assert "repository checkout" in capsys.readouterr().err
