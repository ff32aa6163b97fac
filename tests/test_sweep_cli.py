"""The sweep's command line without surprises (issue 29): --seeds as a count or a
list, unambiguously; --steps below the evaluation interval fits it and says so;
the steps trained are stated where they differ from those asked; committed
sweep folders still resume (their config.json is what this sweep would write)."""

import json

import pytest

from conftest import ROOT
from experiments.engine import folder, presets, sweep
from experiments.engine.overrides import parse_seeds


@pytest.mark.parametrize("text, seeds", [("3", 3), ("0,", (0,)), ("5,", (5,)), ("0,3,7", (0, 3, 7)),
                                         (" 2 ", 2), ("1,,2", (1, 2))])
def test_seed_spellings(text, seeds):
    assert parse_seeds(text) == seeds


def test_a_count_means_seeds_from_zero():
    assert presets.resolve("quick", seeds=parse_seeds("3")).seeds == (0, 1, 2)
    assert presets.resolve("quick", seeds=parse_seeds("5,")).seeds == (5,)


@pytest.mark.parametrize("text, words", [
    ("0", "'0' is a count of seeds, and a count must be >= 1; for seed 0 alone write --seeds 0,"),
    ("-2", "a count of seeds must be >= 1, got '-2'"),
    (",", "one seed alone: 5,); got ','"),
    ("1,-3", "comma list of non-negative seeds"),
    ("two", "expected a count (e.g. 5) or a comma list"),
])
def test_bad_seeds_are_named_with_the_spelling_to_use(text, words, capsys):
    with pytest.raises(ValueError) as e:
        parse_seeds(text)
    assert words in str(e.value)
    with pytest.raises(SystemExit) as e:
        sweep.build_parser().parse_args(["--preset", "quick", "--seeds", text])
    assert e.value.code == 2 and words in capsys.readouterr().err


def test_steps_below_the_evaluation_interval_fit_it_and_say_so(capsys):
    # quick evaluates every 3000 steps: --steps 2000 was refused ("total_timesteps must be >= eval_every")
    assert sweep.main(["--preset", "quick", "--steps", "2000", "--dry-run"]) == 0
    out = capsys.readouterr().out
    sac_line, ppo_line = [ln for ln in out.splitlines() if ln.startswith("  sac_") or ln.startswith("  ppo_")]
    assert "eval_every 3,000 -> 1,002 (to fit the run's 2,000 steps)" in sac_line
    assert "2,000 steps asked, 2,004 trained (whole chunks of 1,002)" in sac_line
    assert "2,000 steps asked, 3,072 trained (whole chunks of 1,536)" in ppo_line  # PPO rollouts are 1536 steps
    sac, ppo = sweep.make_groups(presets.resolve("quick", steps=2000))
    # SAC trains the fewest whole iterations of 6 covering 2000: 334 of them, 2 chunks of 167
    assert (sac.config.eval_every, sac.budget, sac.config.num_chunks) == (1002, 2004, 2)
    assert (ppo.config.eval_every, ppo.budget) == (1536, 3072)


@pytest.mark.parametrize("steps, per_iteration, fitted", [(2000, 6, 1002), (2004, 6, 2004), (1000, 6, 504),
                                                          (2000, 1536, 1536), (1000, 1536, 1000), (7, 6, 6)])
def test_the_fitted_interval_is_the_fewest_chunks_that_fit(steps, per_iteration, fitted):
    got = presets._fit_eval_every(steps, per_iteration)
    assert got == fitted and got <= steps
    if steps >= per_iteration:  # whole iterations, in the fewest chunks (each ends in an evaluation)
        iterations = -(-steps // per_iteration)
        assert got % per_iteration == 0 and -(-steps // got) * got >= steps
        for fewer in range(1, -(-steps // got)):
            assert -(-iterations // fewer) * per_iteration > steps


def test_an_explicit_interval_keeps_its_rounding_and_the_trained_steps_are_stated(capsys):
    assert sweep.main(["--preset", "quick", "--steps", "2000", "--eval-every", "1000", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "2,000 steps asked, 2,988 trained (whole chunks of 996)" in out  # the 2,988, now said
    assert sweep.main(["--preset", "quick", "--dry-run"]) == 0
    sac_line = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("  sac_")][0]
    assert "asked" not in sac_line and "->" not in sac_line  # 30,000 in chunks of 3,000: nothing to say


def test_a_budget_below_one_iteration_is_refused_by_name(capsys):
    with pytest.raises(SystemExit) as e:
        sweep.main(["--preset", "quick", "--steps", "5", "--dry-run"])
    assert e.value.code == 2
    assert "sac: 5 steps are fewer than one training iteration of 6 env steps" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["paper-mdp2", "paper-mdp1"])
def test_committed_sweep_folders_would_resume(name):
    # the budget line is said by describe() only: group notes (in config.json,
    # compared on every rerun) change only where a run used to be refused
    old = json.loads((ROOT / "results" / name / "config.json").read_text())
    sp = old["spec"]
    kw = {k: sp[k] for k in ("algos", "mdps", "gammas", "seeds", "steps", "eval_every", "eval_episodes", "num_envs")}
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in kw.items()}
    spec = presets.resolve(sp["preset"], coefs=tuple(tuple(c) for c in sp["coefs"]), agent=sp["agent"], env=sp["env"],
                           group_by_gamma=sp.get("group_by_gamma", False), **kw)
    assert folder.config_differences(old, sweep._resolved(spec, sweep.make_groups(spec))) == []


def test_wandb_offline_writes_a_run_per_seed(tmp_path, monkeypatch):
    """With the real W&B package (where installed), offline: one run per seed, grouped."""
    pytest.importorskip("wandb")
    import glob

    import numpy as np

    from experiments.engine import live_log

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    out = str(tmp_path / "sweepX")
    live_log.check_backends(["wandb"])  # >= 0.19.10
    log = live_log.GroupLog(out, out + "/groups/g", "g", [(0, 0.7, 0), (1, 0.7, 1)], ["csv", "wandb"],
                            config={"algo": "ppo"})
    for chunk in (1, 2):
        log(chunk, {"env_steps": np.array([600 * chunk] * 2, np.int32), "x_T": np.array([0.1, 0.2], np.float32),
                    "pg_loss": np.array([1.0, 2.0], np.float32)}, 600 * chunk)
    log.close()
    runs = sorted(glob.glob(out + "/wandb/offline-run-*/run-*.wandb"))
    assert len(runs) == 2
    records = [open(r, "rb").read() for r in runs]
    for seed, data in zip((0, 1), sorted(records, key=lambda d: b"seed1" in d)):
        assert b"sweepX/g" in data and f"g/gamma0.7_seed{seed}".encode() in data
        assert b"eval/x_T" in data and b"train/pg_loss" in data
