"""examples/: each answers --help anywhere; the slow tier runs each at a tiny
budget where its library is installed (skipped otherwise, saying how)."""

import importlib.util
import json
import math
import os
import subprocess
import sys

import pytest

from conftest import ROOT

EXAMPLES = ROOT / "examples"
NAMES = ["rejax_ppo_sac.py", "purejaxrl_ppo.py", "sb3_vector_env.py"]
REJAX = "rejax not installed: pip install -e \".[examples]\" (rejax 0.1.3, distrax)"
PUREJAXRL = ("no PureJaxRL checkout: git clone https://github.com/luchris429/purejaxrl, set PUREJAXRL to it, "
             "and pip install distrax (or the examples extra)")
SB3 = ("stable-baselines3 not installed: install a CPU torch first (`pip install torch --index-url "
       "https://download.pytorch.org/whl/cpu`), then `pip install -e .[sb3]`")


def _run(name, *args, cwd, timeout=900):
    return subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("name", NAMES)
def test_help_needs_no_optional_library(name, tmp_path):
    out = _run(name, "--help", cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith(f"usage: {name}") and "--steps" in out.stdout and "--plot" in out.stdout


def test_purejaxrl_without_a_checkout_says_where_to_get_one(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PUREJAXRL"}
    out = subprocess.run([sys.executable, str(EXAMPLES / "purejaxrl_ppo.py")], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120, env=env)
    assert out.returncode == 2 and "luchris429/purejaxrl" in out.stderr
    out = _run("purejaxrl_ppo.py", "--purejaxrl", str(tmp_path), cwd=tmp_path, timeout=120)
    assert out.returncode != 0 and "no ppo_continuous_action.py in" in out.stderr


def _results(tmp_path, name, *args):
    out = _run(name, *args, "--json", "out.json", "--plot", "curve.png", cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-4000:]
    assert (tmp_path / "curve.png").stat().st_size > 1000
    r = json.loads((tmp_path / "out.json").read_text())
    assert 0.8 < r["x_star"] < 0.95  # the nominal laser's x* (0.871)
    return r, out.stdout


def _x(v):
    return math.isfinite(v) and 0.0 < v <= 1.0


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("rejax") is None, reason=REJAX)
def test_rejax_example(tmp_path):
    r, stdout = _results(tmp_path, "rejax_ppo_sac.py", "--steps", "1600")
    for name in ("ppo", "sac"):
        assert _x(r[name]["x_T"]) and f"rejax {name.upper()}, 1600 steps: x_T" in stdout
        # rejax evaluates before training and after every 200 steps (steps // 8)
        assert r[name]["eval_every"] == 200 and len(r[name]["curve_x_T"]) == 9
        assert all(_x(v) for v in r[name]["curve_x_T"]) and all(math.isfinite(v) for v in r[name]["curve_return"])


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("PUREJAXRL") or importlib.util.find_spec("distrax") is None, reason=PUREJAXRL)
def test_purejaxrl_example(tmp_path):
    r, stdout = _results(tmp_path, "purejaxrl_ppo.py", "--steps", "1600")  # 2 updates of 16 envs x 50 steps
    assert r["metric_shape"] == [2, 50, 16] and "PureJaxRL PPO, 1600 steps: x_T" in stdout
    assert _x(r["x_T"])  # every env ends an episode within 50 steps: each update has some
    assert all(_x(v) for v in r["curve_x_T"]) and all(math.isfinite(v) for v in r["curve_return"])


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("stable_baselines3") is None, reason=SB3)
def test_sb3_example(tmp_path):
    r, stdout = _results(tmp_path, "sb3_vector_env.py", "--steps", "1200")
    assert r["ppo"]["num_timesteps"] == 2048  # PPO learns whole rollouts: 8 envs x 256 steps
    assert r["sac"]["num_timesteps"] == 1200  # SAC trains from step 1000
    for name in ("ppo", "sac"):
        assert _x(r[name]["x_T"]) and 0.0 <= r[name]["success_rate"] <= 1.0
        assert len(r[name]["episodes"]) >= 8 and all(_x(x) for _, x in r[name]["episodes"])
        assert f"SB3 {name.upper()}" in stdout


def test_wrapper_order_with_gymnax_log_wrapper():
    """What examples/README.md says: gymnax's LogWrapper (six values) goes inside
    LegacyStepAPIWrapper; the other way round fails as the issue saw."""
    import jax
    import jax.numpy as jnp
    from gymnax.wrappers.compat import LegacyStepAPIWrapper
    from gymnax.wrappers.purerl import LogWrapper

    import temporl_jax

    env, params = temporl_jax.make("TempoRL-MDP2", max_steps_in_episode=1)
    inside = LegacyStepAPIWrapper(LogWrapper(env))
    _, state = inside.reset(jax.random.key(0), params)
    obs, state, reward, done, info = inside.step(jax.random.key(1), state, jnp.zeros(3), params)
    assert bool(done) and float(info["returned_episode_returns"]) == float(reward)  # a 1-step episode, logged
    outside = LogWrapper(LegacyStepAPIWrapper(env))
    _, state = outside.reset(jax.random.key(0), params)
    with pytest.raises(ValueError, match=r"expected 6, got 5"):
        outside.step(jax.random.key(1), state, jnp.zeros(3), params)
