"""experiments.bench's issue-27 figures (experiments/tools/bench_agents.py and
bench_physics.py): the JSON entries' structure, positive finite figures, a
split that adds up, the goals' verdicts and the command line. The fast tier
fakes the timed programs where a compile would take a minute (a conv SAC's
train chunk compiles in ~30-50 s on 2 busy cores); the slow tier runs the
real programs on tiny sizes (an image probe for the FROG trace)."""

import json
import math
import types

import pytest
from _image_probe import XiProbe

from experiments.tools import bench, bench_agents, bench_physics

FAST_COMPILE = {"xla_backend_optimization_level": 1, "xla_llvm_disable_expensive_passes": True}
TINY = {"sac": {"num_envs": 2, "batch_size": 16, "gradient_steps": 2, "hidden": (16,), "learning_starts": 8,
                "buffer_size": 200, "conv_channels": (4, 8)},
        "ppo": {"num_envs": 2, "batch_size": 8, "n_epochs": 1, "hidden": (16,), "conv_channels": (4, 8)}}


def _probe(env_id, env_kwargs):
    """A cheap stand-in for each observation's env: an image for -FROG, a vector otherwise."""
    env = XiProbe(image=(32, 32)) if env_id.endswith("-FROG") else XiProbe()
    return env, env.default_params


def _finite_positive(x):
    return isinstance(x, float) and math.isfinite(x) and x > 0


def _check_case(name, r):
    for k in ("env_steps_per_s", "env_steps_per_s_per_seed", "ms_per_env_step", "cpu_ms_per_env_step", "wall_s"):
        assert _finite_positive(float(r[k])), (name, k, r[k])
    assert r["env_steps_per_s"] == pytest.approx(r["env_steps_per_s_per_seed"] * r["seeds"])
    assert r["ms_per_env_step"] == pytest.approx(1e3 / r["env_steps_per_s"])
    for key, total in (("split_cpu_ms_per_env_step", "cpu_ms_per_env_step"), ("split_ms_per_env_step", "ms_per_env_step")):
        s = r[key]
        assert set(s) == {"env_ms", "encoder_ms", "update_rest_ms"}
        assert _finite_positive(float(s["env_ms"])) and math.isfinite(s["update_rest_ms"])
        assert s["env_ms"] + (s["encoder_ms"] or 0.0) + s["update_rest_ms"] == pytest.approx(r[total])


def test_split_arithmetic(monkeypatch):
    """Totals from the timed chunks; env and encoder from their own timings,
    the encoder's scaled by gradient steps per env step; the rest closes the sum."""
    state = types.SimpleNamespace(learner=types.SimpleNamespace(critic_params={"encoder": {}, "q": {}}))
    monkeypatch.setattr(bench_agents, "_train_timing", lambda trainer, n, chunks: (state, 120, 2.0, 1.5))
    monkeypatch.setattr(bench_agents, "env_only_ms", lambda *a, **k: bench_agents.np.array([1.0, 0.8]))
    monkeypatch.setattr(bench_agents, "encoder_ms_per_gradient_step",
                        lambda *a, **k: (bench_agents.np.array([9.0, 6.0]), bench_agents.np.array([3.0, 2.0])))
    env, params = _probe("TempoRL-MDP2-FROG", {})
    _, _, cfg = bench_agents.agent_group("robust", "sac", "frog")  # 6 gradient steps per 6 env steps
    r = bench_agents.time_agent("sac", cfg, env, params, 2)
    _check_case("sac", r)
    assert r["env_steps_per_s"] == 120.0 and r["ms_per_env_step"] == pytest.approx(2000 / 240)
    assert r["split_ms_per_env_step"]["encoder_ms"] == pytest.approx((9.0 - 3.0) / 2)  # per env step of 2 seeds
    assert r["split_cpu_ms_per_env_step"]["encoder_ms"] == pytest.approx((6.0 - 2.0) / 2)
    assert r["split_cpu_ms_per_env_step"]["update_rest_ms"] == pytest.approx(1500 / 240 - 0.8 - 2.0)
    assert sum(r["split_fraction_cpu"].values()) == pytest.approx(1.0)
    assert r["encoder_timing"]["gradient_steps_per_env_step_per_seed"] == 1.0
    monkeypatch.setattr(bench_agents, "_train_timing", lambda trainer, n, chunks: (state, 96, 1.0, 1.0))
    _, _, ppo = bench_agents.agent_group("robust", "ppo", "frog")
    p = bench_agents.time_agent("ppo", bench_agents._chunked("ppo", ppo.replace(**TINY["ppo"]), 16), env, params, 1)
    _check_case("ppo", p)
    assert p["split_cpu_ms_per_env_step"]["encoder_ms"] is None and "encoder_timing" not in p


def _fake_case(algo, cfg, env, params, n_seeds, **kw):
    image = len(env.observation_space(params).shape) > 1
    ms = (4.0 if image else 1.0) * (3.0 if getattr(cfg, "image_pool", 4) == 1 else 1.0) * (2.0 if algo == "ppo" else 1.0)
    return {"algo": algo, "seeds": n_seeds, "env_steps_per_s": 1e3 / ms, "env_steps_per_s_per_seed": 1e3 / ms / n_seeds,
            "steps_timed_per_seed": 60, "wall_s": 1.0, "cpu_s": 1.0, "ms_per_env_step": ms, "cpu_ms_per_env_step": ms}


def test_assembly_ratios_goals_and_json(monkeypatch):
    monkeypatch.setattr(bench_agents, "make_env", _probe)
    monkeypatch.setattr(bench_agents, "time_agent", _fake_case)
    out = bench_agents.bench_image_agents(("ppo",), ("frog", "measured"), (1, 5), quiet=True)["image_agents_ppo_frog_measured"]
    cases = out["cases"]
    expect = {f"{a}_{o}_{n}" for a in ("sac", "ppo") for o in ("knobs", "frog", "measured") for n in ("1seed", "5seeds")}
    assert set(cases) == expect | {"sac_frog_legacy_conv_1seed", "sac_frog_legacy_conv_5seeds"}  # SAC and knobs added
    assert cases["sac_knobs_5seeds"]["time_per_step_over_knob_sac"] == 1.0
    assert cases["sac_frog_5seeds"]["time_per_step_over_knob_sac"] == 4.0
    assert cases["ppo_frog_1seed"]["time_per_step_over_knob_same_algo"] == 4.0
    assert cases["sac_frog_legacy_conv_5seeds"]["config_fields"]["image_pool"] == 1
    assert cases["sac_frog_5seeds"]["config_fields"]["image_pool"] == 4  # the robust preset's own
    assert cases["sac_frog_5seeds"]["env_id"] == "TempoRL-MDP2-FROG" and cases["ppo_measured_1seed"]["obs"] == "measured"
    g = out["goals"]
    speed, ratio = g["frog_sac_5seeds_per_seed_env_steps_per_s"], g["frog_sac_over_knob_sac_time_per_step_5seeds"]
    assert speed["value"] == 50.0 and speed["met"] is False and speed["before_legacy_conv"] == pytest.approx(50 / 3)
    assert ratio["value"] == 4.0 and ratio["met"] is False and ratio["before_legacy_conv"] == 12.0
    assert json.loads(json.dumps(out))["preset"] == "robust" and "split" in out["timing"]
    assert len(out["load_average_before"]) == 3
    assert bench_agents.goals({}) == {}


def test_chunks_and_the_preset_groups():
    env_id, kw, cfg = bench_agents.agent_group("robust", "sac", "frog")
    assert env_id == "TempoRL-MDP2-FROG" and cfg.gamma == 0.7 and cfg.buffer_size == 30_000
    assert (cfg.hidden, cfg.gradient_steps, cfg.batch_size) == ((64, 64), 6, 128)
    assert bench_agents.agent_group("robust", "sac", "measured")[0] == "TempoRL-MDP2-Measured"
    c = bench_agents._chunked("sac", cfg, 1000)
    assert c.eval_every == 996 and c.total_timesteps == 3 * 996 and c.eval_episodes == 1
    _, _, ppo = bench_agents.agent_group("robust", "ppo", "frog")
    p = bench_agents._chunked("ppo", ppo, 1536)
    assert (p.n_steps, p.eval_every, p.normalize_obs) == (256, 1536, True)
    assert bench_agents._chunked("ppo", ppo, 100).n_steps * 6 % 64 == 0  # a whole number of minibatches


def test_floor_is_interleaved():
    floor = bench_physics.bench_floor(batch=2, repeats=2, mdps=(2,), variants=("_fast_trig",), quiet=True)["floor_b2"]
    assert floor["fft_floor"]["ratio_cpu"] == 1.0 and "interleaved" in floor["timing"]
    r = floor["mdp2_fast_trig"]
    assert _finite_positive(r["steps_per_s"]) and _finite_positive(r["ratio_cpu"])
    assert r["within_goal"] == (r["ratio_cpu"] <= 1.4)
    json.loads(json.dumps(floor))


def test_command_line_routes_the_new_options(monkeypatch, tmp_path):
    calls = {}
    monkeypatch.setattr(bench_agents, "bench_image_agents",
                        lambda *a, **k: calls.setdefault("agents", (a, k)) and {"image_agents": {"x": 1}})
    monkeypatch.setattr(bench_physics, "bench_floor", lambda **k: calls.setdefault("floor", k) and {"floor_b64": {}})
    monkeypatch.setattr(bench_physics, "bench_reset", lambda **k: calls.setdefault("reset", 1) and {"reset_cost_b64": {}})
    out = tmp_path / "bench.json"
    out.write_text(json.dumps({"keep": 1}))
    bench.main(["--no-env", "--agents", "--obs", "frog", "--algos", "sac", "--seeds", "1", "--agent-steps", "60",
                "--floor", "--reset", "--json", str(out)])
    (algos, obs, seeds), kw = calls["agents"]
    assert algos == ["sac"] and obs == ["frog"] and seeds == (1,)
    assert kw["preset"] == "robust" and kw["steps"] == {"sac": 60} and kw["legacy"] is True
    data = json.loads(out.read_text())
    assert data["keep"] == 1 and {"image_agents", "floor_b64", "reset_cost_b64"} <= set(data)


@pytest.mark.slow
def test_real_programs_on_the_image_probe(monkeypatch):
    """The whole SAC bench on tiny sizes (knobs, FROG, the legacy conv; 2 seeds):
    every program compiled and timed for real (~4 min on 2 busy cores)."""
    monkeypatch.setattr(bench_agents, "make_env", _probe)
    monkeypatch.setattr(bench_agents, "COMPILER_OPTIONS", FAST_COMPILE)
    short = bench_agents.env_only_ms
    monkeypatch.setattr(bench_agents, "env_only_ms", lambda env, p, ne, ns, n, repeats=5: short(env, p, ne, ns, 4, 2))
    out = bench_agents.bench_image_agents(("sac",), ("frog",), (2,), steps={"sac": 24}, timed_chunks=1,
                                          overrides=TINY, quiet=True)["image_agents_sac_frog"]
    cases = out["cases"]
    assert set(cases) == {"sac_knobs_2seeds", "sac_frog_2seeds", "sac_frog_legacy_conv_2seeds"}
    for name, r in cases.items():
        _check_case(name, r)
        assert r["steps_timed_per_seed"] == 24 and _finite_positive(r["time_per_step_over_knob_sac"])
    for name in ("sac_frog_2seeds", "sac_frog_legacy_conv_2seeds"):
        t = cases[name]["encoder_timing"]
        assert all(_finite_positive(float(v)) for v in t.values())
        assert t["gradient_steps_per_env_step_per_seed"] == 1.0  # 2 gradient steps per 2 envs
    assert cases["sac_knobs_2seeds"]["split_ms_per_env_step"]["encoder_ms"] == 0.0


@pytest.mark.slow
def test_reset_cost_on_a_scanned_run():
    reset = bench_physics.bench_reset(batch=2, steps=60, repeats=2, observations=("measured",),
                                      quiet=True)["reset_cost_b2"]
    r = reset["measured"]
    assert _finite_positive(r["steps_per_s"]) and _finite_positive(r["steps_per_s_at_reset"])
    assert 0 < r["episode_end_fraction"] <= 1 and math.isfinite(r["cost_at_reset_cpu"])
    assert r["within_goal"] == (r["cost_at_reset_cpu"] <= 0.15)
    json.loads(json.dumps(reset))
