"""python -m experiments.bench --time-to-policy (experiments/tools/bench_policy.py, issue 38)."""

import argparse

import pytest

from experiments.tools import bench_policy as B


def _args(**kw):
    ap = argparse.ArgumentParser()
    B.add_options(ap)
    args = ap.parse_args([])
    for k, v in kw.items():
        setattr(args, k, v)
    return args


def test_time_to_policy_records_every_chunk_and_stops_at_its_limit():
    args = _args(tp_cases=["utd0.5"], tp_seeds=2, tp_max_steps=[240], tp_chunk=120, tp_episodes=1)
    seen = []
    entry = B.run_task("mdp2", args, log=lambda *a, **k: None, progress=seen.append)["time_to_policy_mdp2"]
    case = entry["cases"]["utd0.5"]
    assert entry["complete"] and len(seen) == 2 and not seen[0]["time_to_policy_mdp2"]["complete"]
    assert case["chunks"] == 2 and case["env_steps_per_seed"] == 240 and case["seeds"] == 2
    assert case["config"]["gradient_steps"] == 3 and case["config"]["eval_every"] == 120
    assert not case["reached"]  # 240 steps are far from the paper's x_T
    assert case["wall_s"] == pytest.approx(sum(r["wall_s"] for r in case["chunks_log"]))
    assert all(r["cpu_s"] > 0 and len(r["x_T"]) == 2 for r in case["chunks_log"])


def test_unknown_case_is_an_error_naming_it():
    with pytest.raises(ValueError, match=r"unknown case\(s\) \['fast'\]"):
        B.run_task("mdp2", _args(tp_cases=["fast"]))
    with pytest.raises(ValueError, match="need --encoder"):
        B.run_task("frog", _args(tp_cases=["pretrained"]))


@pytest.mark.slow  # reason: the FROG env and the drift rollout compile for about a minute on 2 shared cores
def test_drift_verdicts_of_a_policy_that_never_moves_are_ratios_and_not_met(tmp_path):
    import types

    import jax.numpy as jnp

    from temporl_jax.agents import encoder as E

    env, params = E.training_env()
    still = types.SimpleNamespace(act=lambda ts, obs: jnp.zeros(3) * ts)  # the knobs stay at the start
    v = B.drift_verdicts(still, jnp.zeros((2,)), env, params, None, B.drift_setup(str(tmp_path)), 2, 1)
    assert not v["met"] and len(v["cells"]) == 10 and sum(not c["grid"] for c in v["cells"].values()) == 1
    assert all(0.0 < c["median_20"] <= 1.05 for c in v["cells"].values())
    assert v["worst_still_20"] == min(c["median_20"] for c in v["cells"].values() if c["grid"])
