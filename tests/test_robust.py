"""experiments/studies/robust.py and reports/robust.py: policies over the laser
grid against x*(xi) (issue #13.4).

A 2 x 2 corner of the grid whose x* the committed results/optimum table holds
(no optimum search here), 3 episodes per cell, two "seeds"; the policy is an
oracle that steers the knobs straight to the nominal laser's optimum state,
so x_T = x(nominal optimum state) in every cell: x* at the nominal cell and
below x*(xi) elsewhere. The grid evaluation itself (cell_params,
evaluate_grid: vmap over cells == a loop) is tested in test_evaluate.py.
"""

import json
import os
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import temporl_jax
from experiments.studies import robust
from experiments.studies.optimum_table import lookup
from temporl_jax import env_spec
from temporl_jax.agents import evaluate
from temporl_jax.runtime.files import read_json

ROOT = pathlib.Path(__file__).resolve().parents[1]
OPTIMUM = ROOT / "results" / "optimum" / "summary.json"
B, GDD = (1.0, 2.0), (-267.422, -247.0)
EPISODES = 3
REQUIRED = {"policy", "train_xi", "obs", "algo", "b_integral", "compressor_gdd_ps2", "x_T_median", "x_T_iqr",
            "fwhm_T_median", "x_star", "seeds", "steps"}


@pytest.fixture(scope="module")
def setting():
    optimum = read_json(str(OPTIMUM))
    env, params = temporl_jax.make("TempoRL-MDP2", init_variance=1e-6)  # starts at the cube's centre: never past 20 ps
    target = jnp.asarray(lookup(optimum, 2.0, -267.422)["state"], jnp.float32)

    def act(state, obs):  # an oracle for the nominal laser: one 10 % step per knob towards its optimum
        return jnp.clip((target - obs[:3]) / params.action_fraction + 0.0 * state, -1.0, 1.0)

    states = jnp.zeros((2,))  # two "seeds" (the oracle ignores them)
    cells, axes = evaluate.cell_params(params, B, GDD)
    metrics = evaluate.evaluate_grid(env, act, states, cells, axes, jax.random.key(0), EPISODES,
                                     metrics=robust.EVAL_METRICS)
    return dict(optimum=optimum, env=env, params=params, act=act, states=states, metrics=metrics)


def test_x_T_is_at_most_x_star_and_reaches_it_at_the_nominal_laser(setting):
    x = setting["metrics"]["x_T"][0]
    stars = np.asarray([lookup(setting["optimum"], b, g)["x_star"] for b in B for g in GDD])
    ratio = x / stars
    assert np.all(ratio <= 1.0 + 2e-3), ratio
    assert ratio[2] > 0.995, ratio  # (B 2, GDD -267.422): the oracle's own laser
    assert np.all(ratio[:2] < ratio[2])  # its knobs are not B = 1's optimum


def test_a_one_cell_grid_evaluates_as_that_cell_of_a_larger_grid(setting):
    """#28.10: `--b 2 --gdd -267.422` raised "vmap must have at least one non-None value in in_axes" (one cell:
    no env parameter differs between cells, so no leaf had the cell axis)."""
    cells, axes = robust._batched_cells(*evaluate.cell_params(setting["params"], [2.0], [-267.422]), 1)
    one = evaluate.evaluate_grid(setting["env"], setting["act"], setting["states"], cells, axes, jax.random.key(0),
                                 EPISODES, metrics=robust.EVAL_METRICS)
    for k in robust.EVAL_METRICS:
        assert one[k].shape == (2, 1)
        np.testing.assert_allclose(one[k][:, 0], setting["metrics"][k][:, 2], rtol=1e-6, err_msg=k)  # (B 2, -267.422)


def test_summary_schema_report_and_figures(setting, tmp_path):
    result = {"policy": "oracle-nominal", "group": "oracle", "gamma": None, "ckpt": "-", "algo": "oracle",
              "env_id": "TempoRL-MDP2", "env_kwargs": {}, "obs": "knobs", "train_xi": "nominal",
              "seed_list": [0, 1], "steps": 0, "complete": True, "spectrum": {}, "metrics": setting["metrics"],
              "wall_s": 0.0}
    rand = dict(result, policy="oracle-randomised", train_xi="randomised",
                env_kwargs={"b_integral_range": [1.0, 3.5]})
    rows = robust.write_results(str(tmp_path), [result, rand], setting["optimum"], B, GDD, episodes=EPISODES,
                                command="python -m experiments.robust --policies X")
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved == json.loads(json.dumps(rows)) and len(saved) == 2 * len(B) * len(GDD)
    for r in saved:
        assert REQUIRED <= set(r), REQUIRED - set(r)
        assert r["train_xi"] in ("nominal", "randomised") and r["obs"] == "knobs" and r["seeds"] == 2
        np.testing.assert_allclose(r["x_T_median"], np.median(r["x_T_seeds"]))
        assert r["x_T_over_x_star"] == pytest.approx(r["x_T_median"] / r["x_star"])
    report = (tmp_path / "report.md").read_text()
    assert "**not met**" in report and "oracle-randomised" in report  # B = 1 is far below x*
    assert (tmp_path / "figures" / "heatmap_knobs.png").stat().st_size > 10_000
    assert (tmp_path / "figures" / "x_star.png").exists()
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".tmp-")]


def test_policies_are_found_per_group_and_gamma(tmp_path):
    sweep = tmp_path / "sweep"
    for name, rows in (("sac_mdp2_c1-1_nominal-knobs", [[0.7, 0], [0.7, 1]]),
                       ("sac_mdp2_c1-1_two", [[0.7, 100], [0.9, 101]])):
        (sweep / "groups" / name / "ckpt" / "3").mkdir(parents=True)
        (sweep / "groups" / name / "group.json").write_text(json.dumps({"rows": rows}))
    (sweep / "groups" / "unstarted" / "ckpt").mkdir(parents=True)
    found = robust.discover([str(sweep)])
    assert [(p.label, p.rows) for p in found] == [
        ("sac_mdp2_c1-1_nominal-knobs", [0, 1]), ("sac_mdp2_c1-1_two_gamma0.7", [0]),
        ("sac_mdp2_c1-1_two_gamma0.9", [1])]
    assert [p.seeds for p in found] == [[0, 1], [100], [101]]  # the group's training seeds, not batch positions
    assert [p.label for p in robust.discover([str(sweep / "groups" / "sac_mdp2_c1-1_two" / "ckpt")])][0].endswith(
        "gamma0.7")
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        robust.discover([str(tmp_path / "nothing")])
    assert robust.train_xi_of({"b_integral_range": [1, 3.5]}) == "randomised"
    assert robust.train_xi_of({"b_integral_range": [2, 2], "reward_coefficients": [1, 1]}) == "nominal"


def _fake_optimum(calls):
    """find_optimum's stand-in: x* = 0.5 + B / 10, recording the B of every batch it is given."""
    from temporl_jax.physics import optimum as O

    def fake(model, laser, **kw):
        b = np.asarray(laser.b_integral, np.float64)
        calls.append(b.tolist())
        full = lambda v, w=None: jnp.full(b.shape + ((w,) if w else ()), v, jnp.float32)
        return O.Optimum(jnp.asarray(0.5 + b / 10, jnp.float32), full(0.5, 3), full(1.0, 3), full(1.5), full(3.0),
                         full(2.9), full(0.4, 3))
    return fake


def test_x_star_of_the_grid_from_the_table_then_the_cache(tmp_path, monkeypatch):
    """optimum_on_grid (temporl_jax.physics.optimum.x_star_lookup): the committed table
    itself where it has every cell; the cells it lacks computed in one call and
    kept in the cache, which answers the next call."""
    from temporl_jax.physics import optimum as O

    table = read_json(str(OPTIMUM))
    assert robust.optimum_on_grid(B, GDD, committed=str(OPTIMUM)) == dict(table, source=str(OPTIMUM))
    calls = []
    monkeypatch.setattr(O, "find_optimum", _fake_optimum(calls))
    cache = str(tmp_path / "x_star.json")
    b_grid = (1.0, 1.25)  # B = 1.25 is not on the table
    mixed = robust.optimum_on_grid(b_grid, GDD, committed=str(OPTIMUM), cache=cache, log=lambda m: None)
    assert calls == [[1.25, 1.25]] and mixed["source"].startswith(str(OPTIMUM))
    rows = {(r["b_integral"], r["compressor_gdd_ps2"]): r for r in mixed["rows"]}
    assert rows[(1.0, -247.0)]["x_star"] == lookup(table, 1.0, -247.0)["x_star"]
    assert rows[(1.25, -247.0)]["x_star"] == pytest.approx(0.625) and rows[(1.25, -247.0)]["state"] == [0.5] * 3
    again = robust.optimum_on_grid(b_grid, GDD, committed=str(OPTIMUM), cache=cache, log=lambda m: None)
    assert len(calls) == 1 and again["rows"] == mixed["rows"]
    computed = robust.optimum_on_grid(b_grid, GDD, committed=None, log=lambda m: None)  # --optimum none
    assert calls[-1] == [1.0, 1.0, 1.25, 1.25] and "source" not in computed
    assert [r["x_star"] for r in computed["rows"]] == pytest.approx([0.6, 0.6, 0.625, 0.625])


def test_policies_of_other_spectra_are_refused():
    assert robust.common_spectrum([{"spectrum": {"spectrum_path": None, "gain_path": None, "parity": True}}]) is None
    measured = {"spectrum_path": "s.csv", "gain_path": "g.txt", "parity": True}
    assert robust.common_spectrum([{"spectrum": measured}]) == {"gain_path": "g.txt", "spectrum_path": "s.csv"}
    with pytest.raises(ValueError, match="different spectra"):
        robust.common_spectrum([{"spectrum": measured}, {"spectrum": {}}])


def test_cli_help_names_the_inputs(capsys):
    with pytest.raises(SystemExit) as e:
        robust.main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for flag in ("--policies", "--out", "--episodes", "--optimum", "summary.json", "heatmap_"):
        assert flag in out


def test_robust_presets_resolve_to_their_groups():
    from experiments.engine import presets, sweep

    groups = sweep.make_groups(presets.resolve("robust"))
    by = {g.variant: g for g in groups}
    assert list(by) == ["nominal-knobs", "randomised-knobs", "nominal-measured", "randomised-measured",
                        "randomised-measured-asym", "randomised-measured-gamma0.9", "nominal-frog",
                        "randomised-frog"]
    assert {g.env_id for g in groups} == {"TempoRL-MDP2", "TempoRL-MDP2-Measured", "TempoRL-MDP2-FROG"}
    for g in groups:
        gamma = 0.9 if g.variant.endswith("-gamma0.9") else 0.7  # a variant's own gammas
        assert g.algo == "sac" and g.rows == [(gamma, s) for s in range(5)] and g.name == f"sac_mdp2_c1-1_{g.variant}"
        assert g.config.hidden == (64, 64) and g.config.gradient_steps == 6 and g.config.batch_size == 128
        randomised = g.variant.startswith("randomised")
        assert robust.train_xi_of(g.env_kwargs) == ("randomised" if randomised else "nominal")
        assert env_spec(g.env_id) == (2, g.obs)
        assert g.config.asymmetric_critic == g.variant.endswith("-asym")
        assert g.budget == (200_040 if g.obs == "frog" else 700_140)
    assert by["nominal-frog"].config.buffer_size == 30_000
    assert by["randomised-knobs"].env_kwargs == {"b_integral_range": (1.0, 3.5),
                                                 "compressor_gdd_range_ps2": (-287.0, -247.0),
                                                 "reward_coefficients": [1.0, 1.0]}
    # the same groups minus one variant, and --steps replaces every variant's budget
    few = sweep.make_groups(presets.resolve("robust-quick", variants=("nominal-knobs", "randomised-frog"),
                                            steps=1_200))
    assert [g.variant for g in few] == ["nominal-knobs", "randomised-frog"] and {g.budget for g in few} == {1_200}
    # --gammas replaces a variant's own gammas, as --steps its budget; with --group-by-gamma the group names its gamma
    (g9,) = sweep.make_groups(presets.resolve("robust", variants=("randomised-measured-gamma0.9",), gammas=(0.7, 0.8)))
    assert g9.rows == [(g, s) for g in (0.7, 0.8) for s in range(5)]
    (g9,) = sweep.make_groups(presets.resolve("robust", variants=("randomised-measured-gamma0.9",), group_by_gamma=True))
    assert g9.name == "sac_mdp2_c1-1_randomised-measured-gamma0.9_gamma0.9" and g9.rows[0] == (0.9, 0)
    for bad, match in (((0.9, 0.9), "duplicates"), ((1.5,), "gamma"), ("x", "gammas")):
        presets.PRESETS["robust-bad"] = dict(presets.PRESETS["robust"], variants=(
            {"name": "v", "obs": "knobs", "gammas": bad},))
        try:
            with pytest.raises(ValueError, match=match):
                presets.resolve("robust-bad")
        finally:
            del presets.PRESETS["robust-bad"]
    with pytest.raises(ValueError, match="unknown variants"):
        presets.resolve("robust", variants=("nope",))
    with pytest.raises(ValueError, match="has no variants"):
        presets.resolve("quick", variants=("nominal-knobs",))
    # presets without variants keep their spec and group files as before
    spec = presets.resolve("paper-mdp2")
    assert "variants" not in spec.to_json()
    (g,) = [g for g in sweep.make_groups(spec) if g.algo == "sac"]
    assert g.name == "sac_mdp2_c1-1" and g.env_id == "TempoRL-MDP2" and g.describe_variant() == {}
    assert "variant" not in sweep._resolved(spec, sweep.make_groups(spec))["groups"][0]


def test_evaluations_are_kept_for_later_reports(setting, tmp_path):
    """A policy's evaluation outlives its checkpoint: stored per policy, read
    back only on the same grid, episodes and seed."""
    result = {"policy": "oracle", "group": "oracle", "gamma": 0.7, "ckpt": "-", "algo": "oracle",
              "env_id": "TempoRL-MDP2", "env_kwargs": {}, "obs": "knobs", "train_xi": "nominal",
              "seed_list": [0, 1], "steps": 0, "complete": True, "spectrum": {}, "wall_s": 0.0,
              "metrics": {k: np.asarray(v) for k, v in setting["metrics"].items()}, "command": "python -m x"}
    grid = {"b_integral": list(B), "compressor_gdd_ps2": list(GDD), "episodes": EPISODES, "seed": 0}
    robust.store_result(str(tmp_path), result, grid)
    (back,) = robust.stored_results(str(tmp_path), grid)
    for k, v in result["metrics"].items():
        np.testing.assert_array_equal(back["metrics"][k], v)
    assert {k: back[k] for k in result if k != "metrics"} == {k: result[k] for k in result if k != "metrics"}
    assert robust.stored_results(str(tmp_path), dict(grid, episodes=EPISODES + 1)) == []
    assert robust.stored_results(str(tmp_path / "none"), grid) == []
    rows = robust.summary_rows(back, B, GDD, setting["optimum"])
    assert rows == robust.summary_rows(result, B, GDD, setting["optimum"])


def test_training_wall_time_comes_from_the_group_and_reaches_the_report(setting, tmp_path):
    group = tmp_path / "groups" / "sac_mdp2_c1-1_nominal-knobs"
    (group / "ckpt").mkdir(parents=True)
    from experiments.engine import folder

    assert folder.training_of(str(group / "ckpt"), 0.7, [0, 1]) == (None, None)  # unfinished: no done.json yet
    (group / "done.json").write_text(json.dumps({"wall_s": 1234.5, "format_version": folder.FORMAT_VERSION}))
    assert folder.training_of(str(group / "ckpt") + "/", 0.7, [0, 1]) == (1234.5, None)  # no run CSVs
    (group / "runs").mkdir()
    for seed, xs in ((0, (0.1, 0.5, 0.8)), (1, (0.2, 0.4, 0.6))):
        rows = "".join(f"{i + 1},{10 * (i + 1)},{x},{2.0 - x}\n" for i, x in enumerate(xs))
        (group / "runs" / f"gamma0.7_seed{seed}.csv").write_text("chunk,env_steps,x_T,fwhm_T\n" + rows)
    wall, curves = folder.training_of(str(group / "ckpt"), 0.7, [0, 1])
    assert wall == 1234.5 and curves["env_steps"] == [10, 20, 30] and curves["x_T"] == [[0.1, 0.5, 0.8], [0.2, 0.4, 0.6]]
    np.testing.assert_allclose(curves["fwhm_T"][1], [1.8, 1.6, 1.4])
    assert folder.training_of(str(group / "ckpt"), 0.7, [0, 2])[1] is None  # a seed without its CSV
    (group / "done.json").write_text(json.dumps({"wall_s": 1234.5}))  # an older folder: refused, named
    with pytest.raises(folder.FormatError, match=r"done.json: format_version None, this code reads"):
        folder.training_of(str(group / "ckpt"), 0.7, [0, 1])
    result = {"policy": "oracle", "group": "oracle", "gamma": 0.7, "ckpt": str(group / "ckpt"), "algo": "oracle",
              "env_id": "TempoRL-MDP2", "env_kwargs": {}, "obs": "knobs", "train_xi": "nominal",
              "seed_list": [0, 1], "steps": 0, "complete": True, "spectrum": {}, "wall_s": 0.0,
              "train_wall_s": wall, "training": curves,
              "metrics": {k: np.asarray(v) for k, v in setting["metrics"].items()}}
    grid = {"b_integral": list(B), "compressor_gdd_ps2": list(GDD), "episodes": EPISODES, "seed": 0}
    robust.store_result(str(tmp_path / "out"), result, grid)
    (back,) = robust.stored_results(str(tmp_path / "out"), grid)
    assert back["train_wall_s"] == 1234.5 and back["training"] == curves
    robust.write_results(str(tmp_path / "out"), [back], setting["optimum"], B, GDD, episodes=EPISODES,
                         command="python -m experiments.robust")
    assert "| 0.700 | 1,234 | 0.0 |" in (tmp_path / "out" / "report.md").read_text()  # median of 0.8, 0.6
    assert (tmp_path / "out" / "figures" / "training.png").stat().st_size > 10_000


def test_the_laser_envs_own_keywords_pass_through_the_sweep():
    """--env history=..., measure_at_reset=... reach the environment's constructor
    (they are not parameters), bad values and a stray observation are refused."""
    import temporl_jax
    from experiments.engine import presets, sweep

    spec = presets.resolve("robust", variants=("randomised-measured",), env={"measure_at_reset": True, "history": 2})
    (g,) = sweep.make_groups(spec)
    assert g.env_kwargs["measure_at_reset"] is True and g.env_kwargs["history"] == 2
    env, _ = temporl_jax.make(g.env_id, **g.env_kwargs)
    assert env.measure_at_reset and env.history == 2 and env.observation == "measured"
    for bad, match in (({"measure_at_reset": "yes"}, "measure_at_reset must be true or false"),
                       ({"history": 0}, "history must be a positive integer"),
                       ({"observation": "frog"}, "comes with the environment id"),
                       ({"histroy": 2}, "histroy")):
        with pytest.raises(ValueError, match=match):
            presets.resolve("robust", variants=("randomised-measured",), env=bad)


def test_drift_preset_trains_without_termination_from_a_first_reading():
    """The drift study's policies (issue #26): the randomised laser, nothing
    terminates in training, the first observation holds a reading, the critic
    sees xi; the envs built from the groups do what the preset says."""
    import temporl_jax
    from experiments.engine import presets, sweep

    groups = {g.variant: g for g in sweep.make_groups(presets.resolve("drift"))}
    assert list(groups) == ["adaptive-measured", "adaptive-frog"]
    for g in groups.values():
        assert g.algo == "sac" and g.rows == [(0.9, s) for s in range(5)] and g.config.asymmetric_critic
        assert robust.train_xi_of(g.env_kwargs) == "randomised"
        env, params = temporl_jax.make(g.env_id, **g.env_kwargs)
        assert env.measure_at_reset and float(params.fwhm_max_ps) >= 1e4
    assert groups["adaptive-measured"].budget == 700_140 and groups["adaptive-frog"].budget == 200_040
    assert temporl_jax.make(groups["adaptive-measured"].env_id, **groups["adaptive-measured"].env_kwargs)[0].history == 8
    assert groups["adaptive-frog"].config.buffer_size == 30_000
