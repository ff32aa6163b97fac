"""A wheel that stands alone (issue 29): what it ships (LICENSE, py.typed, the x* table,
classifiers, one version), the console script's --help / --version / usage lines,
and (slow tier) the wheel installed into a fresh venv and used from outside any checkout."""

import email
import json
import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest

import temporl_jax
from temporl_jax import cli
from temporl_jax.runtime import arguments
from test_packaging import wheel  # noqa: F401  (the module-scoped wheel fixture)

ROOT = Path(__file__).resolve().parents[1]


def _metadata(whl):
    zf = zipfile.ZipFile(whl)
    info = next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA"))
    return zf, email.message_from_string(zf.read(info).decode())


def test_the_wheel_ships_license_types_and_the_x_star_table(wheel):  # noqa: F811
    zf, meta = _metadata(wheel)
    names = zf.namelist()
    assert "temporl_jax/py.typed" in names
    assert "temporl_jax/data/x_star_table.json" in names
    (lic,) = [n for n in names if n.endswith(".dist-info/licenses/LICENSE")]
    assert zf.read(lic) == (ROOT / "LICENSE").read_bytes()
    assert meta["License-File"] == "LICENSE"
    assert meta["Version"] == temporl_jax.__version__  # one source for both
    classifiers = set(meta.get_all("Classifier"))
    assert {"Topic :: Scientific/Engineering :: Physics", "Topic :: Scientific/Engineering :: Artificial Intelligence",
            "Programming Language :: Python :: 3.11", "Programming Language :: Python :: 3.12",
            "Programming Language :: Python :: 3.13", "Typing :: Typed"} <= classifiers
    notebooks = [r for r in meta.get_all("Requires-Dist") if 'extra == "notebooks"' in r]
    assert any(r.startswith("jupyterlab") for r in notebooks), notebooks


def test_license_and_citation_files():
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "Copyright (c) 2026 the temporl-jax authors" in text
    cff = (ROOT / "CITATION.cff").read_text()
    assert "cff-version: 1.2.0" in cff and f"version: {temporl_jax.__version__}" in cff
    assert "TempoRL: laser pulse temporal shape optimization with deep reinforcement learning" in cff
    assert "arXiv:2304.12187" in cff


def test_version(capsys):
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"temporl-jax {temporl_jax.__version__}"


def test_usage_lines_name_the_program_as_invoked(monkeypatch, capsys):
    from experiments.engine import sweep

    monkeypatch.setattr(sys, "argv", ["/usr/lib/python3/site-packages/temporl_jax/__main__.py"])
    assert cli.main(["--help"]) == 0
    assert capsys.readouterr().out.startswith("usage: python -m temporl_jax {pulse")
    assert sweep.build_parser().prog == "python -m experiments.sweep"
    from temporl_jax.control import cli as control_cli

    assert control_cli._parser().prog == "python -m temporl_jax control"
    monkeypatch.setattr(sys, "argv", ["/venv/bin/temporl-jax"])
    assert cli.main(["--help"]) == 0
    assert capsys.readouterr().out.startswith("usage: temporl-jax {pulse")
    assert cli._pulse_parser().prog == "temporl-jax pulse"
    from temporl_jax.control import cli as control_cli

    assert control_cli._parser().prog == "temporl-jax control"
    with pytest.raises(SystemExit) as stop:
        cli.main(["control", "--help"])
    assert stop.value.code == 0 and capsys.readouterr().out.startswith("usage: temporl-jax control ")
    monkeypatch.setattr(sys, "argv", ["/venv/bin/temporl-sweep"])  # not a script of ours (issue 35: none loads experiments/)
    assert sweep.build_parser().prog == "python -m experiments.sweep"
    assert cli._pulse_parser().prog == "python -m temporl_jax pulse"  # another program's name changes nothing
    assert arguments.prog("python -m temporl_jaxx") == "python -m temporl_jaxx"


ROLLOUT = """
import gymnasium as gym, numpy as np, temporl_jax, temporl_jax.adapters.gymnasium_env
print(temporl_jax.__file__)
env = gym.make("TempoRL-MDP2-v0", render_mode="rgb_array")
obs, _ = env.reset(seed=0)
for _ in range(3):
    obs, r, term, trunc, info = env.step(np.zeros(3, np.float32))  # knobs held: no early termination
frame = env.render()
assert frame.dtype == np.uint8 and frame.shape == (360, 640, 3), frame.shape
assert "is_success" in info and env.unwrapped.x_star > 0.8
print("rollout ok", env.unwrapped.x_star)
"""


@pytest.mark.slow
def test_the_wheel_installed_in_a_fresh_venv_works_outside_a_checkout(wheel, tmp_path):  # noqa: F811
    # A fresh venv holding only the wheel; its dependencies come from this
    # environment through a .pth file (offline: no index is asked). A path
    # added by a .pth has its own .pth files left unread, so this
    # environment's editable install of the checkout stays out.
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-index",
                        str(wheel)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                          capture_output=True, text=True, check=True).stdout.strip()
    Path(site, "_dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("TEMPORL_CHECKOUT", "PYTHONPATH")}

    def run(*cmd, rc=0):
        out = subprocess.run([str(c) for c in cmd], cwd=elsewhere, env=env, capture_output=True, text=True,
                             timeout=300)
        assert out.returncode == rc, (cmd, out.returncode, out.stdout, out.stderr)
        return out.stdout + out.stderr

    bin_ = venv / "bin"
    version = temporl_jax.__version__
    assert run(bin_ / "temporl-jax", "--version").strip() == f"temporl-jax {version}"
    assert run(py, "-m", "temporl_jax", "--version").strip() == f"temporl-jax {version}"
    assert run(bin_ / "temporl-jax", "--help").startswith("usage: temporl-jax {pulse")
    assert run(bin_ / "temporl-jax", "pulse", "--help").startswith("usage: temporl-jax pulse")
    assert run(py, "-m", "temporl_jax", "--help").startswith("usage: python -m temporl_jax {pulse")
    assert sorted(p.name for p in bin_.glob("temporl-*")) == ["temporl-jax"]  # no script runs a checkout's experiments/
    out = run(py, "-c", ROLLOUT)
    assert out.splitlines()[0].startswith(site), out  # the wheel's package, not the checkout's
    assert "rollout ok" in out
    # a policy export loads from the wheel alone, acting as it does here
    policy_dir, expected = _a_policy_export(tmp_path / "policy")
    loaded = run(py, "-c", LOAD_POLICY.format(path=str(policy_dir)))
    np.testing.assert_array_equal(np.array(json.loads(loaded.splitlines()[-1])), expected)
    # and a committed one: the paper study's SAC that the notebooks show
    from temporl_jax.agents import runner

    committed = Path(__file__).resolve().parents[1] / "results" / "paper-mdp2" / "policies" / "sac_mdp2_c1-1_gamma0.7"
    loaded = run(py, "-c", LOAD_POLICY.format(path=str(committed)).replace("seed_index=1", "seed_index=0"))
    obs = np.linspace(0, 1, 6, dtype=np.float32).reshape(2, 3)
    here = np.asarray(load_policy(str(committed), seed_index=0)(obs))
    np.testing.assert_array_equal(np.array(json.loads(loaded.splitlines()[-1]), np.float32), here)


LOAD_POLICY = """
import json, numpy as np
from temporl_jax.agents import runner
from temporl_jax.agents.loading import load_policy
policy = load_policy({path!r}, seed_index=1)
obs = np.linspace(0, 1, 6, dtype=np.float32).reshape(2, 3)
print(json.dumps(np.asarray(policy(obs)).tolist()))
"""


def _a_policy_export(out):
    """An export of freshly initialised PPO states on PointProbe (what load_policy reads needs no
    training), and the actions of its seed 1 on LOAD_POLICY's observations, loaded here."""
    import jax

    from temporl_jax.agents import export, ppo, runner

    cfg = ppo.Config(total_timesteps=200, num_envs=2, n_steps=50, batch_size=50, eval_every=100, hidden=(8,),
                     normalize_obs=True)
    env, params = runner.make_env("PointProbe")
    trainer = runner.build_trainer(ppo, cfg, env, params)
    states = jax.vmap(trainer.init)(jax.random.split(jax.random.key(0), 2))
    meta = {"algo": "ppo", "algo_module": ppo.__name__, "config": runner.config_to_dict(cfg), "env_id": "PointProbe",
            "env_kwargs": {}, "seeds": [0, 1], "num_seeds": 2}
    export.write_export(str(out), states=states, meta=meta, trainer=trainer, env=env, env_params=params, step=0)
    obs = np.linspace(0, 1, 6, dtype=np.float32).reshape(2, 3)
    state1 = jax.tree.map(lambda x: x[1], states)
    here = np.asarray(load_policy(str(out), seed_index=1)(obs))
    # eager trainer.act against the jitted policy: XLA may round 1 ulp apart
    np.testing.assert_allclose(here, np.asarray(jax.vmap(trainer.act, in_axes=(None, 0))(state1, obs)),
                               rtol=0, atol=1e-6)
    return out, here  # the same program in another process: the same bits
