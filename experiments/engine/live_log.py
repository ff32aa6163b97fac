"""Live logs of a training group, chunk by chunk (``sweep --log``).

``GroupLog`` is the ``on_chunk`` callback the sweep hands the runner
(``agents.runner.run``). After every chunk it rewrites each run's CSV
(``groups/<group>/runs/gamma<g>_seed<s>.csv``, atomically, in the final
format: a running study can be plotted, and the file written when the group
finishes is the same) and passes the chunk's metrics to the optional
backends:

- ``tensorboard``: one event-file folder per run,
  ``<out>/tensorboard/<group>/gamma<g>_seed<s>``, a scalar per metric against
  the run's env steps (``tensorboard --logdir <out>/tensorboard``). Written
  with tensorboardX, the lightest maintained writer (numpy + protobuf; no
  torch, no TensorFlow): ``pip install 'temporl-jax[tensorboard]'``.
- ``wandb``: one Weights & Biases run per group (project ``$WANDB_PROJECT``,
  default ``temporl-jax``; W&B group: the sweep folder's name), metrics as
  ``gamma<g>_seed<s>/<metric>`` against env steps; ``WANDB_MODE=offline``
  works without an account: ``pip install 'temporl-jax[wandb]'``.

Both are imported only when asked for. With several processes each process
logs its own runs. On a resume the runner reports the restored chunks
first, so every log starts at chunk 1.
"""

from __future__ import annotations

import importlib
import os

import numpy as np

from temporl_jax.files import write_atomic
from experiments.engine.folder import metrics_csv, run_csv_name

BACKENDS = ("csv", "tensorboard", "wandb")
_MODULES = {"tensorboard": "tensorboardX", "wandb": "wandb"}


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


def run_name(gamma: float, seed: int) -> str:
    return run_csv_name(gamma, seed)[: -len(".csv")]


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
                    w.add_scalar(k, float(metrics[k][row]), global_step=step)
            w.flush()

    def close(self):
        for w in self.writers.values():
            w.close()


class _Wandb:
    def __init__(self, out: str, group: str, runs: list, config: dict):
        import wandb

        self.names = {row: run_name(g, s) for row, g, s in runs}
        self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", "temporl-jax"),
                              group=os.path.basename(os.path.abspath(out)), name=group, dir=out, config=config)

    def log(self, chunk: int, metrics: dict):
        data = {f"{name}/{k}": float(metrics[k][row]) for row, name in self.names.items()
                for k in sorted(metrics) if k != "env_steps"}
        self.run.log(dict(data, chunk=chunk), step=int(np.max(metrics["env_steps"])))

    def close(self):
        self.run.finish()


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
