"""The sweep's command line, spec and folder rules (split from test_sweep.py,
which trains): bad presets and overrides named, presets resolved, the folder
lock, unusable output folders. Nothing here trains a group."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from experiments.engine import folder, presets, sweep

ROOT = pathlib.Path(__file__).resolve().parents[1]

# --------------------------------------------------------------------------
# Errors and resolution (no training)
# --------------------------------------------------------------------------


def _cli_error(capsys, argv):
    with pytest.raises(SystemExit) as e:
        sweep.main(argv)
    assert e.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--preset", "nope"], "argument --preset: invalid choice: 'nope' (choose from 'quick', 'paper-mdp2'"),
        (["--preset", "quick", "--algos", "dqn"], "argument --algos: invalid choice: 'dqn' (choose from 'ppo'"),
        (["--preset", "quick", "--mdp", "3"], "argument --mdp: invalid choice: 3 (choose from 1, 2)"),
        (["--preset", "quick", "--gammas", "1.5"], "gamma must be in (0, 1], got 1.5 (--gammas)"),
        (["--preset", "quick", "--gammas", "high"], "argument --gammas: invalid float value: 'high'"),
        (["--preset", "quick", "--coefs", "1"], "--coefs: expected pairs C1,C2 like 1,1 or 0,1; got '1'"),
        (["--preset", "quick", "--seeds", "two"], "--seeds: expected a count (e.g. 5) or a comma list"),
        (["--preset", "quick", "--seeds", "1,1"], "seeds has duplicates: [1, 1]"),
        (["--preset", "quick", "--only", "nope"], "--only: ['nope'] not a group of this grid; its groups are"),
        (["--preset", "quick", "--steps", "0"], "sac: total_timesteps must be finite and > 0, got 0 (--steps)"),
        (["--preset", "quick", "--steps", "1e5"], "argument --steps: invalid int value: '1e5'"),
        # --steps below eval_every now lowers it (tests/test_sweep_cli.py); below one iteration it cannot
        (["--preset", "quick", "--steps", "5"], "sac: 5 steps are fewer than one training iteration of 6 env steps"),
        (["--preset", "quick", "--set", "sac.nope=1"], "sac Config has no field 'nope'; its fields are:"),
        (["--preset", "quick", "--set", "sac.hidden=wide"], "sac.hidden expects integers like 64,64, got 'wide'"),
        (["--preset", "quick", "--set", "sac.gamma=0.5"], "sac.gamma is swept: use --gammas"),
        (["--preset", "quick", "--set", "hidden=8"], "--set expects ALGO.FIELD=VALUE"),
        (["--preset", "quick", "--set", "all.nope=3"], "no algorithm in ['sac', 'ppo'] has a field 'nope'"),
        (["--preset", "quick", "--set", "ppo.batch_size=7"], "ppo: batch_size=7 must divide the rollout size"),
        (["--preset", "quick", "--set", "sac.learning_rate=-1"], "sac: learning_rate must be finite and > 0, got -1.0"),
        (["--preset", "quick", "--env", "c1=2"], "set reward coefficients with --coefs"),
        (["--preset", "quick", "--env", "b_integral=-1"], "b_integral must be >= 0 (radians), got -1"),
        (["--preset", "quick", "--env", "nope=1"], "unknown environment parameter 'nope'; expected one of:"),
        (["--preset", "quick", "--env", "parity=maybe"], "env.parity must be true or false, got 'maybe'"),
        (["--preset", "quick", "--devices", "0"], "argument --devices: expected a positive integer, got '0'"),
    ],
)
def test_bad_presets_and_overrides_are_named(capsys, argv, expected):
    err = _cli_error(capsys, argv + ["--dry-run"])
    assert expected in err, err


def test_bad_values_are_refused_before_the_folder_is_written(capsys, tmp_path):
    """A corrected command must not find a config.json of the bad one."""
    out = tmp_path / "out"
    for bad in (["--env", "b_integral=-1"], ["--env", "nope=1"], ["--set", "sac.tau=2"],
                # finite in float64, beyond the model: NaN physics were trained, then the corrected command refused
                ["--env", "b_integral=1e39"], ["--env", "max_steps_in_episode=3000000000"],
                ["--env", "b_integral_range=0,1e39"]):
        err = _cli_error(capsys, ["--preset", "quick", "--out", str(out), "--no-progress", *bad])
        assert "error:" in err
        assert not out.exists(), bad


def test_help_lists_presets_and_overrides(capsys):
    with pytest.raises(SystemExit) as e:
        sweep.main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for word in ("quick", "paper-mdp2", "paper-mdp1", "--algos", "--gammas", "--seeds", "--steps", "--set", "--out",
                 "runs/quick"):
        assert word in text, word


def test_presets_resolve_to_the_paper_grid():
    spec = presets.resolve("paper-mdp2")
    groups = sweep.make_groups(spec)
    assert [g.name for g in groups] == ["ppo_mdp2_c1-1", "trpo_mdp2_c1-1", "sac_mdp2_c1-1"]
    assert all(len(g.rows) == 15 and g.config.total_timesteps == 700_000 for g in groups)
    assert {g.config.eval_episodes for g in groups} == {25}
    mdp1 = sweep.make_groups(presets.resolve("paper-mdp1"))
    assert {(g.c1, g.c2) for g in mdp1[:3]} == {(1.0, 1.0)}  # what the published runs used
    assert [g.config for g in mdp1[:3]] == [g.config for g in groups]  # the same agents as paper-mdp2
    written = mdp1[3:]  # and the coefficients as the paper writes them
    assert [(g.algo, g.c1, g.c2, g.rows[0][0]) for g in written] == [("sac", 0.1, 1.0, 0.7), ("sac", 0.0, 1.0, 0.7)]
    quick = presets.resolve("quick", algos=("sac",), seeds=3, gammas=(0.7, 0.9))
    (g,) = sweep.make_groups(quick)
    assert g.rows == [(0.7, 0), (0.7, 1), (0.7, 2), (0.9, 0), (0.9, 1), (0.9, 2)]
    from temporl_jax.agents.hparams import batch_hparams

    hp = batch_hparams(g.config, {"gamma": [r[0] for r in g.rows]})  # the sweep's batch (train_group)
    np.testing.assert_allclose(hp["gamma"], [0.7, 0.7, 0.7, 0.9, 0.9, 0.9], rtol=1e-6)
    assert hp["learning_rate"].shape == (6,)
    assert presets.default_out("quick") == "runs/quick" and presets.default_out("paper-mdp2") == "results/paper-mdp2"


def test_eval_every_is_honoured_for_every_algorithm():
    (sac, ppo) = sweep.make_groups(presets.resolve("quick", eval_every=600))
    assert sac.config.eval_every == 600 and sac.config.steps_per_chunk == 600 and not sac.notes
    assert ppo.config.eval_every == 600
    (sac, _) = sweep.make_groups(presets.resolve("quick", eval_every=1000))  # SAC: whole vector steps of 6
    assert sac.config.eval_every == 996 and sac.notes == ["eval_every 1000 -> 996 (a multiple of num_envs * "
                                                          "train_freq = 6)"]


def test_set_values_are_read_as_the_field_type():
    args = sweep.build_parser().parse_args(
        ["--preset", "quick", "--set", "sac.hidden=32", "--set", "sac.learning_rate=1", "--set",
         "sac.target_entropy=-2", "--set", "ppo.normalize_obs=true", "--set", "ppo.n_steps=1e2"])
    agent = sweep.overrides_from_args(args)["agent"]
    assert agent["sac"] == {"hidden": (32,), "learning_rate": 1.0, "target_entropy": -2.0}
    assert agent["ppo"] == {"normalize_obs": True, "n_steps": 100}
    assert isinstance(agent["sac"]["learning_rate"], float)


def test_another_sweep_in_the_same_folder_is_refused(tmp_path):
    a = presets.resolve("quick")
    sweep._check_or_write_config(a, sweep.make_groups(a), str(tmp_path), True)
    sweep._check_or_write_config(a, sweep.make_groups(a), str(tmp_path), True)  # same sweep: fine
    b = presets.resolve("quick", gammas=(0.9,))
    with pytest.raises(ValueError, match=r"holds a different sweep .*differing in \['gammas'\]"):
        sweep._check_or_write_config(b, sweep.make_groups(b), str(tmp_path), True)


def test_a_config_field_added_since_the_study_started_at_its_default_resumes(tmp_path):
    spec = presets.resolve("quick")
    groups = sweep.make_groups(spec)
    sweep._check_or_write_config(spec, groups, str(tmp_path), True)
    path = tmp_path / "config.json"
    stored = json.loads(path.read_text())
    sac = stored["groups"][0]
    assert sac["name"] == "sac_mdp2_c1-1" and sac["config"]["eval_ood"] is False  # the default
    del sac["config"]["eval_ood"]  # as written before the field existed
    path.write_text(json.dumps(stored))
    sweep._check_or_write_config(spec, groups, str(tmp_path), True)  # the same sweep
    del sac["config"]["hidden"]  # (64, 64) in the preset, not the default (256, 256)
    path.write_text(json.dumps(stored))
    with pytest.raises(ValueError, match=r"differing in \['sac_mdp2_c1-1\.config\.hidden'\]"):
        sweep._check_or_write_config(spec, groups, str(tmp_path), True)


# --------------------------------------------------------------------------
# The results folder: a lock against a second sweep, one-line errors (#14)
# --------------------------------------------------------------------------


def test_a_second_sweep_on_the_same_out_is_refused(capsys, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    code = ("import sys, time; from experiments.engine.folder import FolderLock; FolderLock(sys.argv[1]).acquire(); "
            "print('locked', flush=True); time.sleep(120)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True,
                              cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        assert holder.stdout.readline().strip() == "locked"
        err = _cli_error(capsys, ["--preset", "quick", "--out", str(out), "--no-progress"])
        assert f"{out} is in use by another sweep (pid {holder.pid} on " in err, err
        assert "wait for it or use another --out" in err
        assert not (out / "config.json").exists()  # nothing trained, nothing written
    finally:
        holder.kill()
        holder.wait()


@pytest.mark.parametrize("case", ["a file", "below a file", "unwritable"])
def test_an_unusable_out_is_a_one_line_error(capsys, tmp_path, monkeypatch, case):
    """#14: a raw traceback before."""
    (tmp_path / "f").write_text("x")
    out = {"a file": tmp_path / "f", "below a file": tmp_path / "f" / "out", "unwritable": tmp_path / "ro"}[case]
    if case == "unwritable":  # (root writes anywhere: stand in for a read-only folder)
        def refuse(self):
            raise PermissionError(13, "Permission denied", self.path)
        monkeypatch.setattr(sweep.FolderLock, "acquire", refuse)
    err = _cli_error(capsys, ["--preset", "quick", "--out", str(out), "--no-progress"])
    expected = {"a file": f"--out {out} is not a folder",
                "below a file": f"cannot write the results folder --out {out}: Not a directory",
                "unwritable": f"cannot write the results folder --out {out}: Permission denied"}[case]
    assert f"error: {expected}" in err and "Traceback" not in err, err


class FakeProcesses:
    def __init__(self, index, zero_ok=True):
        self.index, self.count, self.zero_ok, self.sent = index, 2, zero_ok, []

    def broadcast(self, x):
        self.sent.append(int(x))
        return np.asarray(x) if self.index == 0 else np.asarray(int(self.zero_ok), np.int32)


def test_only_process_0_locks_and_every_process_learns_the_outcome(tmp_path):
    out = str(tmp_path / "out")
    p1 = FakeProcesses(1)
    assert sweep._take_folder(out, p1, print) is None and p1.sent == [1]
    assert not os.path.exists(out)  # process 1 touches nothing
    p0 = FakeProcesses(0)
    lock = sweep._take_folder(out, p0, print)
    assert p0.sent == [1] and os.path.exists(os.path.join(out, "sweep.lock"))
    again = FakeProcesses(0)
    with pytest.raises(sweep.FolderLocked, match="in use by another sweep"):
        sweep._take_folder(out, again, print)
    assert again.sent == [0]  # the others are told before process 0 raises
    with pytest.raises(ValueError, match="process 0 could not take the results folder"):
        sweep._take_folder(out, FakeProcesses(1, zero_ok=False), print)
    lock.release()
