"""A sweep that diverges, watched live: run CSVs growing chunk by chunk,
TensorBoard event files, W&B calls, and divergence marked everywhere.

One tiny PPO group (two seeds, two chunks) with a learning rate of 1e30: the
losses turn NaN in the first chunk (the policy's actions too, which the
environment refuses as invalid actions, so the evaluation metrics stay
finite).
"""

import contextlib
import io
import json
import os
import sys
import types

import numpy as np
import pytest

from experiments.engine import live_log, summary, sweep
from experiments.reports import report
from temporl_jax.agents import runner
from temporl_jax.runtime.files import write_json
from experiments.engine.folder import read_csv

TINY_PPO = [
    "--preset", "quick", "--algos", "ppo", "--seeds", "2", "--steps", "1200", "--eval-every", "600",
    "--eval-episodes", "2", "--set", "all.hidden=16,16", "--set", "ppo.n_steps=50", "--set", "ppo.batch_size=100",
    "--set", "ppo.n_epochs=2", "--set", "ppo.learning_rate=1e30", "--no-progress", "--no-report",
]
GROUP = "ppo_mdp2_c1-1"
RUNS = ("gamma0.7_seed0", "gamma0.7_seed1")


def _has_tensorboard() -> bool:
    try:
        import tensorboard.backend.event_processing.event_accumulator  # noqa: F401
        import tensorboardX  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.fixture(scope="module")
def diverged(tmp_path_factory):
    out = tmp_path_factory.mktemp("live") / "out"
    seen = []  # (chunk, rows in each run CSV on disk, text of the first CSV) right after each chunk
    real_run = runner.run

    def spy(*args, on_chunk=None, **kw):
        def hook(chunk, metrics, env_steps):
            on_chunk(chunk, metrics, env_steps)
            paths = [out / "groups" / GROUP / "runs" / f"{r}.csv" for r in RUNS]
            seen.append((chunk, [len(read_csv(str(p))["chunk"]) for p in paths], paths[0].read_text()))
        return real_run(*args, on_chunk=hook, **kw)

    backends = ["csv", "tensorboard"] if _has_tensorboard() else ["csv"]
    err, std = io.StringIO(), io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(runner, "run", spy)
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
            code = sweep.main(TINY_PPO + ["--out", str(out), "--log", *backends])
    return {"out": out, "code": code, "stderr": err.getvalue(), "stdout": std.getvalue(), "seen": seen,
            "backends": backends}


def test_csvs_grow_during_a_run(diverged):
    """#15.3: a row per chunk on disk as the run goes, and the last one is the final file."""
    assert [(c, rows) for c, rows, _ in diverged["seen"]] == [(1, [1, 1]), (2, [2, 2])]
    final = (diverged["out"] / "groups" / GROUP / "runs" / f"{RUNS[0]}.csv").read_text()
    assert diverged["seen"][-1][2] == final


def test_the_sweep_exits_non_zero_naming_the_diverged_runs(diverged):
    """#14.3: it used to exit 0 with a blank summary row."""
    assert diverged["code"] == sweep.EXIT_DIVERGED == 3
    err = diverged["stderr"]
    assert "2 run(s) diverged" in err
    for seed in (0, 1):
        assert f"{GROUP} gamma 0.7 seed {seed} (non-finite from chunk 1)" in err
    assert not (diverged["out"] / "sweep.lock").exists()  # released on the way out


def test_divergence_is_marked_in_csv_done_and_summary(diverged):
    out = diverged["out"]
    for r in RUNS:
        series = read_csv(str(out / "groups" / GROUP / "runs" / f"{r}.csv"))
        np.testing.assert_array_equal(series["diverged"], [1, 1])
        assert np.isnan(series["pg_loss"]).all()
    done = json.loads((out / "groups" / GROUP / "done.json").read_text())
    assert done["diverged_at"] == [1, 1]
    (row,) = json.loads((out / "summary.json").read_text())
    assert row["seeds"] == 2 and row["seeds_finite"] == 0
    assert row["seeds_diverged"] == [{"seed": 0, "chunk": 1}, {"seed": 1, "chunk": 1}]
    assert row["x_T_median"] is None  # no median over diverged runs


def test_the_report_shows_diverged_runs(diverged):
    out = str(diverged["out"])
    text = open(report.write_report(out, figures=False)).read()
    assert "0 of 2 (2 diverged)" in text
    assert "## Diverged runs" in text and f"{GROUP} gamma 0.7 seed 1 (non-finite from chunk 1)" in text


def test_tensorboard_reads_the_event_files(diverged):
    """#15.3: --log tensorboard writes event files TensorBoard's own reader reads."""
    if "tensorboard" not in diverged["backends"]:
        pytest.skip("tensorboardX / tensorboard not installed (pip install 'temporl-jax[tensorboard]' tensorboard)")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = diverged["out"]
    for r in RUNS:
        acc = EventAccumulator(str(out / "tensorboard" / GROUP / r))
        acc.Reload()
        series = read_csv(str(out / "groups" / GROUP / "runs" / f"{r}.csv"))
        assert {"eval/x_T", "eval/return", "train/pg_loss", "eval/fwhm_T"} <= set(acc.Tags()["scalars"])
        assert not {t for t in acc.Tags()["scalars"] if not t.startswith(("eval/", "train/"))}
        events = acc.Scalars("eval/x_T")
        assert [e.step for e in events] == [600, 1200]
        np.testing.assert_allclose([e.value for e in events], series["x_T"], rtol=1e-6)
        assert np.isnan([e.value for e in acc.Scalars("train/pg_loss")]).all()


def test_a_missing_log_extra_is_a_clear_error(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(live_log, "_MODULES", {"tensorboard": "no_such_module_for_temporl", "wandb": "wandb"})
    with pytest.raises(SystemExit) as e:
        sweep.main(TINY_PPO + ["--out", str(tmp_path / "o"), "--log", "tensorboard"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--log tensorboard needs the no_such_module_for_temporl package" in err
    assert "pip install 'temporl-jax[tensorboard]'" in err
    assert not (tmp_path / "o").exists()


def test_wandb_backend_logs_a_run_per_seed(monkeypatch, tmp_path):
    """The W&B calls, against a stand-in module (the real one needs an account
    or offline mode): one run per seed, grouped by sweep folder and group."""
    calls = {"init": [], "log": {}, "finish": []}

    class Run:
        def __init__(self, name):
            self.name = name

        def log(self, data, step=None):
            calls["log"].setdefault(self.name, []).append((data, step))

        def finish(self):
            calls["finish"].append(self.name)

    fake = types.ModuleType("wandb")
    fake.init = lambda **kw: calls["init"].append(kw) or Run(kw["name"])
    monkeypatch.setitem(sys.modules, "wandb", fake)
    gdir = tmp_path / "out" / "groups" / "g"
    log = live_log.GroupLog(str(tmp_path / "out"), str(gdir), "g", [(0, 0.7, 0), (1, 0.7, 1)], ["csv", "wandb"],
                            config={"algo": "ppo"})
    for chunk in (1, 2):
        log(chunk, {"env_steps": np.array([600 * chunk, 600 * chunk + 6], np.int32),
                    "x_T": np.array([0.1, 0.2], np.float32), "pg_loss": np.array([1.0, 2.0], np.float32)},
            600 * chunk)
    log.close()
    assert [(i["group"], i["name"]) for i in calls["init"]] == [("out/g", "g/gamma0.7_seed0"),
                                                                 ("out/g", "g/gamma0.7_seed1")]
    assert [i["config"] for i in calls["init"]] == [{"algo": "ppo", "gamma": 0.7, "seed": 0},
                                                    {"algo": "ppo", "gamma": 0.7, "seed": 1}]
    assert all(i["reinit"] == "create_new" for i in calls["init"])  # both open at once
    seed1 = calls["log"]["g/gamma0.7_seed1"]
    assert [step for _, step in seed1] == [606, 1206]  # each run against its own env steps
    assert seed1[0][0] == {"eval/x_T": pytest.approx(0.2), "train/pg_loss": 2.0, "chunk": 1}
    assert sorted(calls["finish"]) == ["g/gamma0.7_seed0", "g/gamma0.7_seed1"]
    assert len(read_csv(str(gdir / "runs" / "gamma0.7_seed1.csv"))["chunk"]) == 2


def test_metric_tags_split_evaluation_from_training():
    tag = live_log.metric_tag
    assert [tag(k) for k in ("x_T", "return", "length", "l1_T", "fwhm_T", "terminated", "truncated")] == \
        ["eval/x_T", "eval/return", "eval/length", "eval/l1_T", "eval/fwhm_T", "eval/terminated", "eval/truncated"]
    assert tag("ood_x_T") == "eval/ood_x_T"
    assert [tag(k) for k in ("pg_loss", "train_reward", "alpha", "ood_pg_loss")] == \
        ["train/pg_loss", "train/train_reward", "train/alpha", "train/ood_pg_loss"]


def test_an_old_wandb_is_refused_by_name(monkeypatch):
    import importlib.metadata

    monkeypatch.setitem(sys.modules, "wandb", types.ModuleType("wandb"))
    monkeypatch.setattr(importlib.metadata, "version", lambda name: "0.17.5" if name == "wandb" else "1")
    with pytest.raises(ValueError, match=r"--log wandb needs wandb >= 0\.19\.10 .* found 0\.17\.5"):
        live_log.check_backends(["wandb"])
    monkeypatch.setattr(importlib.metadata, "version", lambda name: "0.21.0")
    live_log.check_backends(["wandb"])


def test_partly_diverged_group_medians_over_the_finite_seeds(tmp_path):
    """#14.3: medians used to be over the finite values while `seeds` counted
    every seed (an IQR of 0 over one seed); now the diverged seed is named
    and left out, and `seeds_finite` says how many the medians are over."""
    gdir = tmp_path / "groups" / "sac_mdp2_c1-1"
    rows = [[0.7, 0], [0.7, 1], [0.7, 2]]
    x = np.array([[0.5, 0.86], [0.6, np.nan], [0.7, 0.9]], np.float32)
    for i, (g, s) in enumerate(rows):
        os.makedirs(gdir / "runs", exist_ok=True)
        lines = ["chunk,env_steps,return,x_T"] + [f"{t + 1},{600 * (t + 1)},1.0,{float(x[i, t])!r}" for t in range(2)]
        (gdir / "runs" / f"gamma{g}_seed{s}.csv").write_text("\n".join(lines) + "\n")
    result = {"name": "sac_mdp2_c1-1", "algo": "sac", "mdp": 2, "c1": 1.0, "c2": 1.0, "rows": rows,
              "env_steps": 1200, "wall_s": 1.0, "final": {"x_T": x[:, -1].tolist(), "return": [1.0, 1.0, 1.0]},
              "machine": {"backend": "cpu"}}
    # (done.json without diverged_at, read from the CSVs, went with format version 2: folders were migrated)
    (row,) = summary.summarize_group(dict(result, diverged_at=[None, 2, None]), str(gdir))
    assert row["seeds"] == 3 and row["seeds_finite"] == 2 and row["seeds_diverged"] == [{"seed": 1, "chunk": 2}]
    assert row["x_T_median"] == pytest.approx(0.88) and row["x_T_iqr"] == pytest.approx(0.02)
    assert row["first_step_x_T_0856"] == 1200
    write_json(str(tmp_path / "summary.json"), [row])
    assert summary.diverged_runs([row]) == ["sac_mdp2_c1-1 gamma 0.7 seed 1 (non-finite from chunk 2)"]
    assert "| 2 of 3 (1 diverged) |" in report.table_markdown([row], 2)
