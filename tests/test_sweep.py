"""The sweep end to end: files, figures, resume, sharding, errors.

The tiny sweep (PPO and SAC, two seeds, 1200 steps, tiny nets) runs in this
process through ``run_sweep``, first stopped after 3 chunks (PPO's two and
SAC's first: a simulated kill), then again on the same folder; the runner
keeps the compiled programs between the two calls. The sharding check runs
the command line in a subprocess with two forced CPU devices (PPO only, to
keep compilation short), started first so that it compiles while this
process does, and compares its numbers with the single-device ones.
"""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from experiments import sweep
from experiments.sweep import read_csv

ROOT = pathlib.Path(__file__).resolve().parents[1]

# Two algorithms, two seeds, 1200 steps in two evaluation chunks, tiny nets.
TINY = [
    "--preset", "quick", "--algos", "ppo", "sac", "--seeds", "2", "--steps", "1200",
    "--eval-every", "600", "--eval-episodes", "2",
    "--set", "all.hidden=16,16",
    "--set", "ppo.n_steps=50", "--set", "ppo.batch_size=100", "--set", "ppo.n_epochs=2",
    "--set", "sac.batch_size=32", "--set", "sac.gradient_steps=1", "--set", "sac.eval_every=600",
    "--no-progress",
]
GROUPS = ("ppo_mdp2_c1-1", "sac_mdp2_c1-1")
RUNS = ("gamma0.7_seed0.csv", "gamma0.7_seed1.csv")
EVAL = ("return", "x_T", "fwhm_T", "l1_T", "length")


def _tiny_spec():
    parser = sweep.build_parser()
    args = parser.parse_args(TINY)
    return sweep.resolve(args.preset, **sweep.overrides_from_args(parser, args))


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    base = tmp_path_factory.mktemp("sweep")
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS="--xla_force_host_platform_device_count=2",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    args = TINY[:4] + TINY[5:]  # --algos ppo (drop "sac")
    assert args[:6] == ["--preset", "quick", "--algos", "ppo", "--seeds", "2"]
    sharded = subprocess.Popen(
        [sys.executable, "-m", "experiments.sweep", *args, "--out", str(base / "sharded"), "--no-report"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    yield {"base": base, "sharded": sharded}
    if sharded.poll() is None:
        sharded.kill()
        sharded.communicate()


@pytest.fixture(scope="module")
def interrupted(work):
    out = work["base"] / "main"
    log = []
    with pytest.raises(sweep.SweepInterrupted, match="stopped in sac_mdp2_c1-1"):
        sweep.run_sweep(_tiny_spec(), str(out), progress=False, stop_after_chunks=3, log=log.append)
    return out, "\n".join(log)


@pytest.fixture(scope="module")
def resumed(work, interrupted):
    out, _ = interrupted
    ppo = out / "groups" / GROUPS[0]
    before = {p: p.stat().st_mtime_ns for p in [ppo / "done.json", *(ppo / "runs").iterdir()]}
    log = []
    sweep.run_sweep(_tiny_spec(), str(out), progress=False, report_episodes=8, log=log.append)
    return out, "\n".join(log), before


def test_interruption_leaves_a_consistent_folder(interrupted):
    out, log = interrupted
    assert "sac_mdp2_c1-1: training" in log, log
    assert (out / "groups" / GROUPS[0] / "done.json").exists()
    assert not (out / "groups" / GROUPS[1] / "done.json").exists()
    assert sweep._latest_checkpoint(str(out / "groups" / GROUPS[1] / "ckpt")) == 1
    rows = json.loads((out / "summary.json").read_text())
    assert [r["algo"] for r in rows] == ["ppo"]  # what finished is already summarised
    assert not list(out.rglob(".tmp-*")), "temporary files left behind"


def test_resume_skips_finished_groups_and_completes(resumed):
    out, log, before = resumed
    assert "ppo_mdp2_c1-1: finished earlier, skipped" in log, log
    assert "sac_mdp2_c1-1: resuming from chunk 1" in log, log
    for path, mtime in before.items():  # the finished group was not redone
        assert path.stat().st_mtime_ns == mtime, path
    assert sweep._latest_checkpoint(str(out / "groups" / GROUPS[1] / "ckpt")) == 2


def test_results_folder_has_every_file(resumed):
    out, _, _ = resumed
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["spec"]["algos"] == ["ppo", "sac"] and [g["name"] for g in cfg["groups"]] == list(GROUPS)
    for g in GROUPS:
        gdir = out / "groups" / g
        for f in ("group.json", "done.json", "ckpt/run.json"):
            assert (gdir / f).exists(), gdir / f
        for run in RUNS:
            series = read_csv(str(gdir / "runs" / run))
            np.testing.assert_array_equal(series["chunk"], [1, 2])
            assert series["env_steps"][-1] >= 1200 and all(k in series for k in EVAL)
    rows = json.loads((out / "summary.json").read_text())
    assert [(r["algo"], r["mdp"], r["gamma"], r["c1"], r["c2"]) for r in rows] == [
        ("ppo", 2, 0.7, 1.0, 1.0), ("sac", 2, 0.7, 1.0, 1.0)]
    required = ["algo", "mdp", "gamma", "c1", "c2", "seeds", "steps", "wall_s", "first_step_x_T_0856"] + [
        f"{m}_{s}" for m in ("fwhm_T", "x_T", "l1_T", "return") for s in ("median", "iqr")]
    for r in rows:
        assert all(k in r for k in required), sorted(set(required) - set(r))
        assert r["seeds"] == 2 and r["steps"] >= 1200 and r["wall_s"] > 0
        assert np.isfinite(r["x_T_median"]) and r["x_T_iqr"] >= 0
        # training steps the lean MDP-2 (no L1), evaluation the full env
        assert np.isfinite(r["l1_T_median"]) and np.isfinite(r["fwhm_T_median"])
        assert r["paper"]["x_T"]["median"] == pytest.approx(0.8559 if r["algo"] == "sac" else 0.5689)
    # the summary is the median over seeds of the final evaluation in the CSVs
    final = [read_csv(str(out / "groups" / GROUPS[1] / "runs" / run))["x_T"][-1] for run in RUNS]
    assert rows[1]["x_T_median"] == pytest.approx(float(np.median(final)), rel=1e-6)
    report = (out / "report.md").read_text()
    assert "MDP-2 (physics-informed)" in report and "0.8559" in report and "**" in report
    for fig in ("curves_mdp2_c1-1_gamma0.7.png", "test_time_mdp2.png"):
        png = out / "figures" / fig
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000, fig
        assert f"figures/{fig}" in report
    assert not list(out.rglob(".tmp-*")), "temporary files left behind"


def test_sharded_over_two_devices_equals_one_device(work, resumed):
    """Same sweep on two forced CPU devices, uninterrupted: the same numbers as
    the interrupted-and-resumed single-device run. Not bit for bit: XLA
    compiles a per-device batch of 1 differently from a batch of 2 (fusion and
    reduction order), so values agree to float32 rounding (~1e-7 relative on
    the evaluation metrics after 1200 steps)."""
    out, _, _ = resumed
    log, _ = work["sharded"].communicate(timeout=600)
    assert work["sharded"].returncode == 0, log
    ref = work["base"] / "sharded"
    for g in GROUPS[:1]:
        done = json.loads((ref / "groups" / g / "done.json").read_text())
        assert done["devices_per_process"] == 2 and done["state_devices"] == 2, done
        assert json.loads((out / "groups" / g / "done.json").read_text())["state_devices"] == 1
        for run in RUNS:
            a = read_csv(str(out / "groups" / g / "runs" / run))
            b = read_csv(str(ref / "groups" / g / "runs" / run))
            assert sorted(a) == sorted(b)
            for k in a:
                tol = dict(rtol=1e-4, atol=1e-6) if k in EVAL else dict(rtol=1e-2, atol=1e-4)
                np.testing.assert_allclose(a[k], b[k], err_msg=f"{g} {run} {k}", **tol)


# --------------------------------------------------------------------------
# Errors (no training)
# --------------------------------------------------------------------------


def _cli_error(capsys, argv):
    with pytest.raises(SystemExit) as e:
        sweep.main(argv)
    assert e.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--preset", "nope"], "unknown preset 'nope'; expected one of quick, paper-mdp2, paper-mdp1"),
        (["--preset", "quick", "--algos", "dqn"], "unknown algo 'dqn'; expected one of ['ppo', 'sac', 'trpo']"),
        (["--preset", "quick", "--mdp", "3"], "--mdp expects 1 or 2, got '3'"),
        (["--preset", "quick", "--gammas", "1.5"], "gamma must be a number in (0, 1], got 1.5"),
        (["--preset", "quick", "--gammas", "high"], "--gammas expects numbers in (0, 1], got 'high'"),
        (["--preset", "quick", "--coefs", "1"], "--coefs expects pairs C1,C2 like 1,1 or 0,1; got '1'"),
        (["--preset", "quick", "--seeds", "two"], "--seeds expects a count (e.g. 5) or a comma list"),
        (["--preset", "quick", "--seeds", "1,1"], "seeds must be a count (e.g. 5) or distinct non-negative"),
        (["--preset", "quick", "--steps", "0"], "--steps must be >= 1, got 0"),
        (["--preset", "quick", "--steps", "1e5"], "--steps expects an integer, got '1e5'"),
        (["--preset", "quick", "--set", "sac.nope=1"], "sac Config has no field 'nope'; its fields are:"),
        (["--preset", "quick", "--set", "sac.hidden=wide"], "sac.hidden must be integers like 64,64, got ('wide',)"),
        (["--preset", "quick", "--set", "sac.gamma=0.5"], "sac.gamma is swept: use --gammas"),
        (["--preset", "quick", "--set", "hidden=8"], "--set expects ALGO.FIELD=VALUE"),
        (["--preset", "quick", "--set", "ppo.batch_size=7"], "ppo: batch_size=7 must divide the rollout size"),
        (["--preset", "quick", "--set", "sac.learning_rate=-1"], "sac: learning_rate must be finite and > 0, got -1.0"),
        (["--preset", "quick", "--steps", "100"], "steps = 100 is less than eval_every"),
        (["--preset", "quick", "--env", "c1=2"], "set reward coefficients with --coefs"),
    ],
)
def test_bad_presets_and_overrides_are_named(capsys, argv, expected):
    err = _cli_error(capsys, argv + ["--dry-run"])
    assert expected in err, err


def test_help_lists_presets_and_overrides(capsys):
    with pytest.raises(SystemExit) as e:
        sweep.main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for word in ("quick", "paper-mdp2", "paper-mdp1", "--algos", "--gammas", "--seeds", "--steps", "--set", "--out"):
        assert word in text, word


def test_presets_resolve_to_the_paper_grid():
    spec = sweep.resolve("paper-mdp2")
    groups = sweep.make_groups(spec)
    assert [g.name for g in groups] == ["ppo_mdp2_c1-1", "trpo_mdp2_c1-1", "sac_mdp2_c1-1"]
    assert all(len(g.rows) == 15 and g.config.total_timesteps == 700_000 for g in groups)
    assert {g.config.eval_episodes for g in groups} == {25}
    mdp1 = sweep.make_groups(sweep.resolve("paper-mdp1"))
    assert {(g.c1, g.c2) for g in mdp1} == {(1.0, 1.0), (0.0, 1.0)} and len(mdp1) == 6
    quick = sweep.resolve("quick", algos=("sac",), seeds=3, gammas=(0.7, 0.9))
    (g,) = sweep.make_groups(quick)
    assert g.rows == [(0.7, 0), (0.7, 1), (0.7, 2), (0.9, 0), (0.9, 1), (0.9, 2)]
    hp = sweep._hparams_for(g.config, [r[0] for r in g.rows])
    np.testing.assert_allclose(hp["gamma"], [0.7, 0.7, 0.7, 0.9, 0.9, 0.9], rtol=1e-6)
    assert hp["learning_rate"].shape == (6,)


def test_another_sweep_in_the_same_folder_is_refused(tmp_path):
    a = sweep.resolve("quick")
    sweep._check_or_write_config(a, sweep.make_groups(a), str(tmp_path), True)
    sweep._check_or_write_config(a, sweep.make_groups(a), str(tmp_path), True)  # same sweep: fine
    b = sweep.resolve("quick", gammas=(0.9,))
    with pytest.raises(ValueError, match=r"holds a different sweep .*differing in \['gammas'\]"):
        sweep._check_or_write_config(b, sweep.make_groups(b), str(tmp_path), True)
