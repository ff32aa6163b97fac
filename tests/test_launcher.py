"""experiments/engine/launcher.py: a sweep's groups as submitit jobs (--launcher local here; no SLURM)."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

from experiments.engine import launcher

ROOT = pathlib.Path(__file__).resolve().parents[1]
# two groups (PPO and TRPO, the quickest to compile), one seed, one evaluation chunk, tiny nets
TINY = ["--preset", "quick", "--algos", "ppo", "trpo", "--gammas", "0.9", "--seeds", "1", "--steps", "600",
        "--eval-every", "600", "--eval-episodes", "2", "--set", "all.hidden=8,8", "--set", "ppo.n_steps=50",
        "--set", "ppo.batch_size=100", "--set", "ppo.n_epochs=1", "--no-progress", "--no-report"]
TIMINGS = {"wall_s", "env_steps_per_s", "machine"}


def test_job_argv_drops_the_submitters_options():
    argv = ["--preset", "quick", "--launcher", "slurm", "--partition=gpu", "--time-min", "30", "--only", "a", "b",
            "--no-report", "--steps", "600"]
    assert launcher.job_argv(argv) == ["--preset", "quick", "--steps", "600"]


def _sweep(args, out):
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-m", "experiments.sweep", *TINY, *args, "--out", str(out)], cwd=ROOT,
                       env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    return p.stdout + p.stderr


def _untimed(out):
    rows = json.loads((out / "summary.json").read_text())
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in rows]


@pytest.mark.slow  # two sweeps of two tiny groups, each job a fresh interpreter that compiles its agent: ~2 min
def test_local_launcher_gives_the_plain_sweeps_summary(tmp_path):
    pytest.importorskip("submitit", reason="the cluster extra (pip install 'temporl-jax[cluster]') is not installed")
    log = _sweep(["--launcher", "local"], tmp_path / "jobs")
    assert log.count("submitted (local job") == 2 and log.count("finished earlier, skipped") == 2
    _sweep([], tmp_path / "plain")
    assert _untimed(tmp_path / "jobs") == _untimed(tmp_path / "plain")
    # again: every group finished, no job submitted (resumable as without a launcher)
    again = _sweep(["--launcher", "local"], tmp_path / "jobs")
    assert "submitted" not in again and _untimed(tmp_path / "jobs") == _untimed(tmp_path / "plain")
