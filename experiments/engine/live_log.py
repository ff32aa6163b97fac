"""Live logs of a training group, chunk by chunk (``sweep --log``).

``GroupLog`` is the ``on_chunk`` callback the sweep hands the runner
(``agents.runner.run``). After every chunk it rewrites each run's CSV
(``groups/<group>/runs/gamma<g>_seed<s>.csv``, atomically, in the final
format: a running study can be plotted, and the file written when the group
finishes is the same) and passes the chunk's metrics to the optional
backends:

- ``tensorboard``: one event-file folder per run,
  ``<out>/tensorboard/<group>/gamma<g>_seed<s>``, a scalar per metric against
  the run's env steps (``tensorboard --logdir <out>/tensorboard``), tagged
  ``eval/<metric>`` for what the chunk's evaluation measured (``eval/x_T``,
  ``eval/return``, ``eval/ood_x_T``, ...) and ``train/<metric>`` for the
  training diagnostics (``train/pg_loss``, ...): ``metric_tag``. Written
  with tensorboardX, the lightest maintained writer (numpy + protobuf; no
  torch, no TensorFlow): ``pip install 'temporl-jax[tensorboard]'``.
- ``wandb``: one Weights & Biases run per seed, as W&B's convention has it
  (project ``$WANDB_PROJECT``, default ``temporl-jax``; W&B group
  ``<sweep folder name>/<group>``, run name ``<group>/gamma<g>_seed<s>``,
  its config the group's plus ``gamma`` and ``seed``: ``wandb_run_names``),
  the same ``eval/`` and ``train/`` keys against the run's env steps. The
  runs of a group are open at once (``reinit="create_new"``, W&B >= 0.19.10);
  ``WANDB_MODE=offline`` works without an account:
  ``pip install 'temporl-jax[wandb]'``.

Both are imported only when asked for. With several processes each process
logs its own runs. On a resume the runner reports the restored chunks
first, so every log starts at chunk 1.
"""

from __future__ import annotations

import importlib
import os

import numpy as np

from temporl_jax.runtime.files import write_atomic
from experiments.engine.folder import metrics_csv, run_csv_name

BACKENDS = ("csv", "tensorboard", "wandb")
_MODULES = {"tensorboard": "tensorboardX", "wandb": "wandb"}
# several runs open in one process (wandb.init(reinit="create_new")) came with 0.19.10
WANDB_MIN_VERSION = (0, 19, 10)


def check_backends(names) -> None:
    """ValueError naming the missing package and its extra, for each backend
    in ``names`` that cannot be imported (CSV needs nothing)."""
    for name in names:
        if name not in BACKENDS:
            raise ValueError(f"unknown log backend {name!r}; expected one of {', '.join(BACKENDS)}")
        module = _MODULES.get(name)
        if module is None:
            continue
        try:
            importlib.import_module(module)
        except ImportError as e:
            raise ValueError(f"--log {name} needs the {module} package ({e}); install it with "
                             f"pip install 'temporl-jax[{name}]' (or pip install {module})") from None
        if name == "wandb":
            _check_wandb_version()


def _check_wandb_version():
    from importlib.metadata import PackageNotFoundError, version

    try:
        found = version("wandb")
    except PackageNotFoundError:  # a wandb module without its distribution's metadata (a stand-in)
        return
    parts = tuple(int(p) for p in found.split(".")[:3] if p.isdigit())
    if parts < WANDB_MIN_VERSION:
        raise ValueError(f"--log wandb needs wandb >= {'.'.join(map(str, WANDB_MIN_VERSION))} (a W&B run per seed, "
                         f"open at once), found {found}: pip install -U 'temporl-jax[wandb]'")


def run_name(gamma: float, seed: int) -> str:
    return run_csv_name(gamma, seed)[: -len(".csv")]


# What the chunk's evaluation (agents.evaluate) reports: its base keys and the
# laser's info metrics; "ood_"-prefixed twins are the same on Sigma_test.
def _eval_names() -> frozenset:
    from temporl_jax.agents.evaluate import BASE_EVAL_KEYS, LASER_INFO_METRICS

    return frozenset(BASE_EVAL_KEYS) | frozenset(LASER_INFO_METRICS.values())


def metric_tag(name: str) -> str:
    """``eval/<name>`` for an evaluation metric, ``train/<name>`` for a training diagnostic."""
    base = name[len("ood_"):] if name.startswith("ood_") else name
    return ("eval/" if base in _eval_names() else "train/") + name


def wandb_run_names(out: str, group: str, gamma: float, seed: int) -> dict:
    """W&B's ``group`` and ``name`` of one run: the sweep folder's name and
    the group (so that two sweeps' groups of one name stay apart), then the run."""
    return {"group": f"{os.path.basename(os.path.abspath(out))}/{group}", "name": f"{group}/{run_name(gamma, seed)}"}


class _TensorBoard:
    def __init__(self, out: str, group: str, runs: list):
        from tensorboardX import SummaryWriter

        self.writers = {row: SummaryWriter(logdir=os.path.join(out, "tensorboard", group, run_name(g, s)))
                        for row, g, s in runs}

    def log(self, chunk: int, metrics: dict):
        for row, w in self.writers.items():
            step = int(metrics["env_steps"][row])
            for k in sorted(metrics):
                if k != "env_steps":
                    w.add_scalar(metric_tag(k), float(metrics[k][row]), global_step=step)
            w.flush()

    def close(self):
        for w in self.writers.values():
            w.close()


class _Wandb:
    def __init__(self, out: str, group: str, runs: list, config: dict):
        import wandb

        project = os.environ.get("WANDB_PROJECT", "temporl-jax")
        self.runs = {row: wandb.init(project=project, dir=out, config=dict(config, gamma=g, seed=s),
                                     reinit="create_new", **wandb_run_names(out, group, g, s))
                     for row, g, s in runs}

    def log(self, chunk: int, metrics: dict):
        for row, run in self.runs.items():
            data = {metric_tag(k): float(metrics[k][row]) for k in sorted(metrics) if k != "env_steps"}
            run.log(dict(data, chunk=chunk), step=int(metrics["env_steps"][row]))

    def close(self):
        for run in self.runs.values():
            run.finish()


class GroupLog:
    """``on_chunk(chunk, metrics, env_steps)`` for one group's runner call.

    ``runs``: ``(row, gamma, seed)`` of the real runs among this process's
    batch rows (padding rows are not logged); ``gdir``: the group's folder;
    ``backends``: names from BACKENDS; ``config``: what W&B records."""

    def __init__(self, out: str, gdir: str, group: str, runs: list, backends=("csv",), config: dict | None = None):
        check_backends(backends)
        self.gdir, self.runs, self.history = gdir, list(runs), {}
        self.sinks = []
        if "tensorboard" in backends:
            self.sinks.append(_TensorBoard(out, group, self.runs))
        if "wandb" in backends:
            self.sinks.append(_Wandb(out, group, self.runs, config or {}))

    def __call__(self, chunk: int, metrics: dict, env_steps: int):
        for k, v in metrics.items():
            self.history.setdefault(k, []).append(np.asarray(v))
        stacked = {k: np.stack(v, axis=1) for k, v in self.history.items()}
        for row, g, s in self.runs:
            write_atomic(os.path.join(self.gdir, "runs", run_csv_name(g, s)), metrics_csv(stacked, row))
        for sink in self.sinks:
            sink.log(chunk, metrics)

    def close(self):
        for sink in self.sinks:
            sink.close()
