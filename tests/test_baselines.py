"""temporl_jax.baselines and experiments.baselines (#12.2-3): the optimisers on
analytic functions, the 10% safety limit on every recorded step, determinism
for a key, the metrics, and the CLI's files (summary, report, figures, resume,
an RL policy end to end). Small budgets and few starts throughout."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax import baselines as BL
from temporl_jax.baselines import metrics as M

WIDTHS = jnp.array([0.3, 0.35, 0.4])
CENTRES = {"inside": (0.62, 0.31, 0.45), "face": (1.2, 0.4, 0.7)}  # the second's maximum lies on the face x0 = 1


def bump(centre, s):
    """A smooth bump; its maximum over the cube sits at clip(centre, 0, 1)."""
    return jnp.exp(-0.5 * jnp.sum(((s - centre) / WIDTHS) ** 2))


def bump_max(name):
    c = jnp.asarray(CENTRES[name])
    return float(bump(c, jnp.clip(c, 0.0, 1.0))), np.clip(CENTRES[name], 0.0, 1.0)


STARTS = jnp.array([[0.1, 0.9, 0.2], [0.9, 0.1, 0.9], [0.5, 0.5, 0.5], [0.0, 0.0, 1.0]])
# (budget, fraction of the maximum every start must reach): random search only
# gets near it, CMA-ES converges slowly onto a face (candidates clipped into the
# cube); the rest converge.
SETTINGS = {"bo": (40, 0.995), "cmaes": (300, 0.95), "nelder_mead": (180, 0.995), "random": (160, 0.75),
            "fd_gradient": (270, 0.995), "gradient": (60, 0.995)}


@pytest.fixture(scope="module")
def traces():
    out = {}
    for m, (budget, _) in SETTINGS.items():
        for safe in (False, True):
            for name in CENTRES:
                tr = BL.run_method(m, bump, jnp.asarray(CENTRES[name]), STARTS, jax.random.key(3), budget, safe=safe)
                out[m, safe, name] = jax.device_get(tr)
    return out


@pytest.mark.parametrize("method", BL.DEFAULT_METHODS)  # facility_nm holds FOD: tests/test_controllers.py
def test_each_method_finds_the_maximum_inside_and_on_a_face(method, traces):
    _, frac = SETTINGS[method]
    for safe in (False, True):
        for name in CENTRES:
            tr = traces[method, safe, name]
            vmax, argmax = bump_max(name)
            best = tr.values.max(axis=1)
            assert np.all(best >= frac * vmax), (method, safe, name, best / vmax)
            # the trace holds what was shot: values are the objective at the points
            i = np.argmax(tr.values, axis=1)
            at = tr.points[np.arange(len(i)), i]
            np.testing.assert_allclose(jax.vmap(bump, in_axes=(None, 0))(jnp.asarray(CENTRES[name]), at), best,
                                       rtol=1e-5)
            if frac > 0.99 and name == "face":
                assert np.all(at[:, 0] > 0.97), (method, safe, at)  # it found the face
    np.testing.assert_array_equal(traces[method, False, "inside"].points[:, 0], STARTS)  # shot 1: the start


@pytest.mark.parametrize("method", BL.DEFAULT_METHODS)  # facility_nm holds FOD: tests/test_controllers.py
def test_safe_variants_never_step_more_than_ten_percent(method, traces):
    for name in CENTRES:
        tr = traces[method, True, name]
        steps = np.abs(np.diff(tr.points, axis=1))
        assert steps.max() <= 0.1, (method, name, steps.max())
        assert np.all((tr.points >= 0) & (tr.points <= 1))
    if method in ("bo", "cmaes", "nelder_mead", "random"):  # these do jump when unconstrained
        assert np.abs(np.diff(traces[method, False, "inside"].points, axis=1)).max() > 0.1


def test_far_targets_are_ramped_to_in_counted_shots():
    # Nelder-Mead with a large simplex asks for far points: the safe loop ramps
    tr = jax.device_get(BL.run_method("nelder_mead", bump, jnp.asarray(CENTRES["inside"]), STARTS[:2],
                                      jax.random.key(0), 30, safe=True, size=0.45))
    assert not tr.arrived.all()
    assert np.abs(np.diff(tr.points, axis=1)).max() <= 0.1


def test_a_run_is_deterministic_for_its_key():
    c = jnp.asarray(CENTRES["inside"])
    for m in ("bo", "cmaes", "random"):
        a = jax.device_get(BL.run_method(m, bump, c, STARTS, jax.random.key(7), 40, safe=True))
        b = jax.device_get(BL.run_method(m, bump, c, STARTS, jax.random.key(7), 40, safe=True))
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.values, b.values)
        other = jax.device_get(BL.run_method(m, bump, c, STARTS, jax.random.key(8), 40, safe=True))
        assert not np.array_equal(a.points, other.points), m


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown method"):
        BL.make_method("sgd", 10)
    with pytest.raises(ValueError, match="budget"):
        BL.make_method("bo", 1)
    with pytest.raises(ValueError, match=r"\(S, 3\)"):
        BL.run_method("random", bump, jnp.zeros(3), jnp.zeros((2, 2)), jax.random.key(0), 5)


def test_metrics_on_a_handmade_trace():
    values = np.array([[0.1, 0.5, 0.3, 0.99], [0.2, 0.2, 0.2, 0.2]])
    points = np.zeros((2, 4, 3))
    points[0, :, 0] = [0.5, 0.7, 0.65, 0.6]  # steps of +20%, -5%, -5% of the range on GDD
    points[1, :, 2] = [0.1, 0.15, 0.2, 0.25]
    low, high = np.array([100.0, -1.0, 1.0]), np.array([200.0, 1.0, 2.0])
    out = M.summarise(values, points, 1.0, low, high)
    assert out["best_x"]["4"]["median"] == pytest.approx((0.99 + 0.2) / 2)
    assert out["shots_to"]["0.98"]["reached"] == 0.5
    np.testing.assert_array_equal(M.shots_to(values, 0.98), [4, np.inf])
    assert out["steps"]["over_10pct"]["gdd"] == pytest.approx(1 / 6)
    assert out["steps"]["over_10pct"]["any"] == pytest.approx(1 / 6)
    assert out["steps"]["over_10pct"]["fod"] == 0.0
    r, p = M.steps(points, low, high)
    np.testing.assert_allclose(r[0, :, 0], [20.0, -5.0, -5.0], atol=1e-9)
    np.testing.assert_allclose(p[0, 0, 0], 100 * 20.0 / 150.0)  # % of the previous GDD (150 -> 170 ps^2)
    assert sum(out["histograms"]["range"]["gdd"]) == 6
    json.dumps(M.clean(out), allow_nan=False)  # strict JSON after clean()


# ----------------------------------------------------------------------------- the CLI on the laser


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    """A PPO policy trained for a few thousand steps, checkpointed."""
    from temporl_jax.agents import runner

    d = str(tmp_path_factory.mktemp("policy") / "ckpt")
    cfg = {"total_timesteps": 2048, "num_envs": 4, "n_steps": 256, "batch_size": 256, "n_epochs": 1,
           "eval_every": 2048, "eval_episodes": 2, "hidden": (8, 8)}
    runner.run("ppo", cfg, "TempoRL-MDP2", [0, 1], progress=False, checkpoint_dir=d)
    return d


@pytest.mark.slow  # the CLI end to end with a trained policy: ~1-2 min of the fast tier's 10; each method's search runs above
def test_cli_quick_run_summary_report_resume_and_policy(tmp_path, tiny_policy, monkeypatch):
    import functools

    from experiments.studies import baselines as EB
    from temporl_jax.physics import optimum

    # a coarser optimum search than the real one (which takes ~20 s here)
    monkeypatch.setattr(optimum, "find_optimum", functools.partial(optimum.find_optimum, grid=5, starts=2, steps=60,
                                                                   learning_rate=0.02))
    out = str(tmp_path / "bl")
    argv = ["--preset", "quick", "--out", out, "--methods", "nelder_mead", "--budgets", "8", "12",
            "--starts", "3", "--no-progress", "--policies", f"{tiny_policy}:1"]
    summary = EB.study(argv)
    # every method x variant x budget x start set, and the policy at each budget
    cells = {(r["method"], r["variant"], r["budget"], r["start_set"]) for r in summary["rows"]}
    assert cells == {(m, v, b, s) for m in ("nelder_mead",) for v in ("unconstrained", "safe")
                     for b in (8, 12) for s in ("rho0", "ood")}
    assert {(r["budget"], r["start_set"]) for r in summary["rl_rows"]} == {(b, s) for b in (8, 12) for s in
                                                                             ("rho0", "ood")}
    for r in summary["rows"] + summary["rl_rows"]:
        for key in ("best_x", "current_x", "best_over_x_star", "shots_to", "steps"):
            assert key in r, key
        assert set(r["shots_to"]) == {"0.98", "0.995"}
        assert set(r["steps"]["over_10pct"]) == {"gdd", "tod", "fod", "any"}
        if r["variant"] in ("safe", "policy"):
            assert r["steps"]["max_range_pct"] <= 10.0
    assert summary["rl_rows"][0]["steps"]["max_range_pct"] <= 10.0
    assert 0.85 < summary["x_star"] < 0.88
    with open(os.path.join(out, "summary.json")) as f:
        assert json.load(f)["rows"] == json.loads(json.dumps(summary["rows"]))
    report = open(os.path.join(out, "report.md")).read()
    assert "more than half of the time" in report and "RL" in report and "## What each safe variant" in report
    figs = sorted(os.listdir(os.path.join(out, "figures")))
    assert "x_vs_shots_rho0.png" in figs and "steps_nelder_mead_unconstrained.png" in figs
    assert any(f.startswith("steps_rl_") for f in figs)
    unit = json.load(open(os.path.join(out, "runs", "rho0", os.listdir(os.path.join(out, "runs", "rho0"))[0])))
    assert unit["spec"]["n_starts"] == 3
    # a rerun (the command line's main: exit status 0) skips every stored unit (files untouched) and gives the
    # same summary
    stamps = {p: os.path.getmtime(p) for p in _unit_files(out)}
    assert EB.main(argv) == 0
    assert {p: os.path.getmtime(p) for p in _unit_files(out)} == stamps
    with open(os.path.join(out, "summary.json")) as f:
        assert json.load(f)["rows"] == json.loads(json.dumps(summary["rows"]))


def test_a_seed_index_out_of_range_is_refused_before_anything_runs(tiny_policy, capsys):
    """#28.9: `--policies DIR:5` of a two-seed checkpoint ran x* and every method, then raised IndexError."""
    from experiments.studies import baselines as EB

    with pytest.raises(SystemExit, match=r"seed index 5 is out of range: this checkpoint holds 2 seed\(s\), 0\.\.1"):
        EB.choose_policies([f"{tiny_policy}:5"])
    assert EB.choose_policies([f"{tiny_policy}:1", f"{tiny_policy}:1"])[0] == [(tiny_policy, 1)]  # given twice: once


def _unit_files(out):
    return [os.path.join(dp, f) for dp, _, fs in os.walk(os.path.join(out, "runs")) for f in fs]


def test_policy_rollout_matches_the_env(tiny_policy):
    import temporl_jax
    from temporl_jax.agents.loading import load_policy
    from temporl_jax.baselines.policy import rollout

    env, params = temporl_jax.make("TempoRL-MDP2")
    pol = load_policy(tiny_policy, 0)
    starts = jnp.array([[0.3, 0.6, 0.5], [0.9, 0.2, 0.1]], jnp.float32)
    tr = jax.device_get(rollout(pol, BL.laser_problem(params.model, params.laser), starts, 3))
    from temporl_jax.envs.laser import LaserEnvState

    s = starts
    step = jax.jit(jax.vmap(env.step_env, in_axes=(None, 0, 0, None)))
    for k in range(3):
        state = LaserEnvState(state=s, time=jnp.full((2,), k, jnp.int32))
        s, _, _, _, info = step(jax.random.key(0), state, pol(s), params)
        np.testing.assert_allclose(tr.points[:, k], s, atol=1e-6)
        np.testing.assert_allclose(tr.values[:, k], info["x"], rtol=1e-5)


def test_policy_rollout_reads_an_export_as_the_checkpoint(tiny_policy, tmp_path):
    """A committed policy export (kilobytes, .state only the leaves act reads) rolls out as its checkpoint."""
    import temporl_jax
    from temporl_jax.agents import export
    from temporl_jax.agents.loading import load_policy
    from temporl_jax.baselines.policy import rollout

    _, params = temporl_jax.make("TempoRL-MDP2")
    problem = BL.laser_problem(params.model, params.laser)
    out = export.export_policy(tiny_policy, str(tmp_path / "policy"))
    starts = jnp.array([[0.3, 0.6, 0.5], [0.9, 0.2, 0.1]], jnp.float32)
    for seed in (0, 1):
        a = jax.device_get(rollout(load_policy(tiny_policy, seed), problem, starts, 4))
        b = jax.device_get(rollout(load_policy(out, seed), problem, starts, 4))
        np.testing.assert_array_equal(b.points, a.points)
        np.testing.assert_array_equal(b.values, a.values)


def test_policy_specs_and_missing_policies(tmp_path, capsys):
    """--policies DIR[:SEED]: a sweep, group or checkpoint folder means its checkpoints (engine.folder)."""
    from experiments.studies import baselines as EB

    sweep = tmp_path / "sweep"
    (sweep / "groups" / "a" / "ckpt" / "3").mkdir(parents=True)
    (sweep / "groups" / "b" / "ckpt").mkdir(parents=True)  # not started: no step, not a policy
    ckpt = str(sweep / "groups" / "a" / "ckpt")
    assert EB.parse_policy_specs([str(sweep / "groups" / "a") + ":2", ckpt + "/", str(sweep)]) == [
        (ckpt, 2), (ckpt, None), (ckpt, None)]
    assert EB.discover_policies(str(sweep)) == [(ckpt, None)]
    assert EB.discover_policies(str(tmp_path / "nothing")) == []
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        EB.parse_policy_specs([str(sweep / "groups" / "b")])
    with pytest.raises(SystemExit, match=f"experiments.baselines: {tmp_path / 'x'}: no checkpoint"):
        EB.choose_policies([str(tmp_path / "x")])
    assert EB.choose_policies([]) == ([], "RL policies switched off (--policies given without folders).")
    with pytest.raises(SystemExit):
        EB.parse_args(["--starts", "0"])
    assert "argument --starts: expected a positive integer, got '0'" in capsys.readouterr().err


def test_report_only_quotes_the_sweeps_x_T_over_x_star(tmp_path, monkeypatch):
    """--report-only: the committed study's report rebuilt from its summary and
    figures, quoting the committed sweep's x_T / x* (nothing runs)."""
    import pathlib
    import shutil

    from experiments.studies import baselines as EB

    root = pathlib.Path(__file__).resolve().parents[1]
    out = tmp_path / "bl"
    shutil.copytree(root / "results" / "baselines", out, ignore=shutil.ignore_patterns("runs"))
    monkeypatch.chdir(root)  # the sweep quote is read from results/paper-mdp2/summary.json
    EB.main(["--preset", "full", "--out", str(out), "--report-only"])
    report = (out / "report.md").read_text()
    sweep = json.loads((root / "results" / "paper-mdp2" / "summary.json").read_text())
    for r in sweep:
        assert f"{r['algo'].upper()} (gamma {r['gamma']:g}, {r['seeds']} seeds): x_T {r['x_T_median']:.4f}" in report
        assert f"x_T / x* = {r['x_T_median'] / r['x_star']:.3f}" in report
    # every figure the study made is linked, as in the committed report
    committed = (root / "results" / "baselines" / "report.md").read_text()
    links = lambda md: [line for line in md.splitlines() if line.startswith("![")]
    assert links(report) == links(committed) and len(links(report)) >= 14
