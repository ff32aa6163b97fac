"""The paper's study in one command: a grid of training runs, evaluated and reported.

    python -m experiments.sweep --preset quick                  # a few minutes on a laptop CPU (into runs/quick)
    python -m experiments.sweep --preset paper-mdp2             # PPO, TRPO, SAC x gamma 0.7/0.8/0.9 x 5 seeds x 700k
    python -m experiments.sweep --preset paper-mdp1             # the same on MDP-1, c = (1, 1)
    python -m experiments.sweep --preset robust --out runs/robust   # robust control (#13); then experiments.robust
    python -m experiments.sweep --help                          # presets and every override

The grid is algorithm x MDP x reward coefficients (c1, c2) x gamma x seed, plus an
optional variant axis (``robust``: training laser x observation; ``--variants``); presets
live in ``experiments/engine/presets.py``. One group (algorithm, MDP, c, variant; ``experiments/engine/groups.py``)
is ONE jitted program whose batch holds every (gamma, seed) pair (``--group-by-gamma``: the
seeds of one gamma, groups that finish sooner on a CPU), sharded over the local devices (and
over processes: ``--coordinator HOST:PORT --num-processes N --process-id I``, see
``experiments/engine/multiprocess.py``); the host loop, checkpoints and resume are the runner's.

Results folder (``--out``, default ``results/<preset>``, ``runs/quick`` for
the quick preset), every file written atomically (``temporl_jax.runtime.files``)::

    sweep.lock, config.json       the running sweep's pid and host; the resolved sweep and versions
    summary.json, report.md       one row per (algo, mdp, c, gamma): median / IQR over seeds; tables
    figures/*.png, tensorboard/   curves and test-time profiles; --log tensorboard's event files
    groups/<algo>_mdp<m>_c<c1>-<c2>/
        group.json                batch layout: (gamma, seed) of every batch row, padding
        ckpt/                     orbax checkpoints of the whole batch (the runner's layout)
        runs/gamma<g>_seed<s>.csv per-run metrics, a row per evaluation (rewritten every chunk)
        done.json                 final metrics of every run, where it trained; marks the group finished

Rerunning on the same ``--out`` resumes unfinished groups bit for bit; a run whose
metrics turn non-finite is marked diverged and the sweep exits 3 naming it.
``--only GROUP ...`` trains just those groups of the grid, so that several processes,
each with its own ``--out``, can share one grid; ``python -m experiments.merge`` then
brings their finished groups into one folder (``experiments/tools/device_grid.sh``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

import temporl_jax
from experiments.engine import folder, interrupt, launcher, live_log, multiprocess, summary
from experiments.engine.groups import Group, describe, group_name, make_groups  # noqa: F401 (group_name: the sweep's API)
from experiments.engine.folder import FolderLock, FolderLocked, diverged_at, metrics_csv, run_csv_name
from experiments.engine.limits import INT32_MAX, check_memory
from experiments.engine.overrides import parse_pair, parse_seeds, text_overrides
from experiments.engine.presets import ALGOS, MDP_IDS, PRESETS, Spec, default_out, resolve
from temporl_jax.runtime.arguments import ArgumentParser
from temporl_jax.runtime.files import json_default, read_json, remove_temporaries, write_atomic, write_json
from temporl_jax.runtime.arguments import prog

__all__ = ["Group", "Spec", "make_groups", "resolve", "run_sweep", "train_group", "main"]

EXIT_DIVERGED = 3  # the sweep's exit status when a run diverged


# --- Training one group ---


def _largest_divisor_at_most(n: int, k: int) -> int:
    return max(d for d in range(1, min(n, k) + 1) if n % d == 0)


def _batch_layout(group: Group, gdir: str, n_shards: int, is_main: bool, multi) -> dict:
    """The (gamma, seed) of every batch row, padded to a multiple of the
    number of shards; fixed at the group's first run (group.json) so that a
    resume with another device count keeps the checkpoint's batch."""
    path = os.path.join(gdir, folder.LAYOUT)
    rows = [list(r) for r in group.rows]
    if multi is not None:
        # Every process looks for group.json before process 0 may write it;
        # otherwise a process that finds the fresh file would skip the sync
        # below while process 0 waits in it forever.
        multi.sync(f"layout check {group.name}")
    if os.path.exists(path):
        layout = read_json(path)
        if layout["rows"] != rows:
            raise ValueError(f"{path} lists other runs than this sweep: {layout['rows']} != {rows}")
    else:
        batch = -(-len(rows) // n_shards) * n_shards
        layout = {"name": group.name, "rows": rows,  # real runs, then the batch with padding copies
                  "batch": [rows[min(i, len(rows) - 1)] for i in range(batch)],
                  "padding": batch - len(rows), "shards": n_shards}
        if is_main:
            write_json(path, layout)
    if multi is not None:  # the same number of meetings on every path
        multi.sync(f"layout {group.name}")
    return layout


def _group_result(group: Group, layout: dict, res, metrics: dict, wall: float, n_dev: int, n_proc: int) -> dict:
    import jax

    return {
        "name": group.name, "algo": group.algo, "mdp": group.mdp, "c1": group.c1, "c2": group.c2,
        "env_id": group.env_id, "env_kwargs": group.env_kwargs, **group.describe_variant(),
        "rows": layout["rows"], "batch": len(layout["batch"]), "padding": layout["padding"],
        "env_steps": int(res.env_steps), "chunks": int(res.num_chunks), "wall_s": wall,
        "devices_per_process": n_dev, "processes": n_proc,
        "state_devices": len(jax.tree.leaves(res.states)[0].sharding.device_set),
        # where this group trained: a folder's groups may come from different machines (a GPU's
        # beside the CPU's), and its wall time means nothing without it
        "machine": _machine_info(),
        "checkpoint": folder.CKPT,
        "final": {k: metrics[k][: len(layout["rows"]), -1].tolist() for k in sorted(metrics)},
        "diverged_at": diverged_at(metrics)[: len(layout["rows"])],  # chunk of the first non-finite metric
        "notes": group.notes,
    }


def train_group(group: Group, gdir: str, *, devices=None, progress: bool = True, checkpoint_every: int = 1,
                multi: multiprocess.Processes | None = None, live=("csv",)) -> dict:
    """Train every run of ``group`` in one jit (sharded over ``devices``),
    resuming from its checkpoint, its run CSVs (and ``live`` log backends,
    experiments/engine/live_log.py) written after every chunk; returns what
    done.json holds."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from temporl_jax.agents import runner
    from temporl_jax.agents.hparams import batch_hparams

    local = list(jax.local_devices()) if devices is None else list(devices)
    n_proc = 1 if multi is None else multi.count
    is_main = multi is None or multi.index == 0
    layout = _batch_layout(group, gdir, len(local) * n_proc, is_main, multi)
    batch = layout["batch"]
    per_proc = len(batch) // n_proc
    # A resume on another device count keeps the batch: use as many devices as divide it.
    n_dev = _largest_divisor_at_most(per_proc, len(local))
    lo = 0 if multi is None else multi.index * per_proc
    mine = batch[lo: lo + per_proc]

    mesh = Mesh(np.asarray(local[:n_dev]), ("batch",))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    keys = jax.random.wrap_key_data(np.stack([np.asarray(jax.random.key_data(jax.random.key(s))) for _, s in mine]))
    hp = batch_hparams(group.config, {"gamma": [g for g, _ in mine]})  # a row per (gamma, seed)
    if n_dev > 1:
        # Sharded inputs: the runner's jit(vmap(init)) and jit(vmap(train_chunk))
        # follow their inputs' sharding, so each device trains its slice of runs.
        # (On one device the arrays stay uncommitted, like the ones the runner
        # restores from a checkpoint, so a resume reuses the compiled chunk.)
        keys = jax.device_put(keys, sharding)
        hp = jax.device_put(hp, sharding)

    rows = layout["rows"]
    chunk_log = live_log.GroupLog(
        os.path.dirname(os.path.dirname(gdir)), gdir, group.name,
        [(j, *rows[lo + j]) for j in range(per_proc) if lo + j < len(rows)], live,
        config={"group": group.name, "algo": group.algo, "env_id": group.env_id, "env_kwargs": group.env_kwargs,
                "config": group.stored_config(), "rows": rows})

    def on_chunk(chunk, metrics, env_steps):
        chunk_log(chunk, metrics, env_steps)
        interrupt.STOP.check()  # a signal's stop, right after this chunk's checkpoint

    try:
        res = runner.run(
            group.algo, group.config, (group.env_id, group.env_kwargs), keys, hparams=hp, progress=progress,
            checkpoint_dir=os.path.join(gdir, folder.CKPT), checkpoint_every=checkpoint_every, processes=multi,
            on_chunk=on_chunk,
        )
    finally:
        chunk_log.close()
    metrics = {k: np.asarray(v) for k, v in res.metrics.items()}
    wall = float(res.meta.get("wall_time_total", res.wall_time))
    if multi is not None:
        gathered = multi.gather({"metrics": metrics, "wall": np.float64(wall)})
        metrics = {k: v.reshape((-1,) + v.shape[2:]) for k, v in gathered["metrics"].items()}
        wall = float(np.max(gathered["wall"]))
    result = _group_result(group, layout, res, metrics, wall, n_dev, n_proc)
    if is_main:
        # the policy export before done.json: a rerun skips a finished group,
        # so a group is finished only with its export written
        folder.write_policy_export(gdir, res, multi)
        for i, (g, s) in enumerate(layout["rows"]):
            write_atomic(os.path.join(gdir, folder.RUNS, run_csv_name(g, s)), metrics_csv(metrics, i))
        folder.write_done(gdir, result)
    if multi is not None:
        multi.sync(f"done {group.name}")
    return result


# --- The sweep ---


def _environment_info() -> dict:
    import jax

    return {
        "python": platform.python_version(), "jax": jax.__version__, "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
        "backend": jax.default_backend(), "local_devices": [str(d) for d in jax.local_devices()],
        "process_count": jax.process_count(),
    }


def _machine_info() -> dict:
    import jax

    dev = jax.local_devices()[0]
    return {"backend": jax.default_backend(), "device_kind": dev.device_kind, "local_devices": jax.local_device_count(),
            "processes": jax.process_count(), "cpu_count": os.cpu_count(), "jax": jax.__version__}


def _resolved(spec: Spec, groups: list[Group]) -> dict:
    """What config.json must agree on for a rerun to continue the folder (as JSON)."""
    groups = [{"name": g.name, "algo": g.algo, "mdp": g.mdp, "c1": g.c1, "c2": g.c2, "env_id": g.env_id,
               **g.describe_variant(), "env_kwargs": g.env_kwargs, "config": g.stored_config(),
               "rows": [list(r) for r in g.rows], "notes": g.notes} for g in groups]
    return json.loads(json.dumps({"spec": spec.to_json(), "groups": groups}, default=json_default))


def _check_or_write_config(spec: Spec, groups: list[Group], out: str, is_main: bool):
    resolved = _resolved(spec, groups)
    if os.path.exists(os.path.join(out, folder.CONFIG)):
        old = folder.read_config(out)
        diff = folder.config_differences(old, resolved)
        if diff:
            raise ValueError(
                f"{out} holds a different sweep (preset {(old.get('spec') or {}).get('preset')!r}, "
                f"differing in {diff}); use another --out or delete the folder"
            )
        return old
    data = dict(resolved, format_version=folder.FORMAT_VERSION, created=time.strftime("%Y-%m-%dT%H:%M:%S"),
                environment=_environment_info())
    if is_main:
        folder.write_config(out, data)
    return data


def _finished(groups: list[Group], out: str, multi) -> dict:
    done = {g.name: folder.is_finished(out, g.name) for g in groups}
    if multi is not None:  # process 0's view of the folder decides (no shared FS needed to agree)
        flags = multi.broadcast(np.asarray([done[g.name] for g in groups], np.int32))
        done = {g.name: bool(f) for g, f in zip(groups, flags)}
    return done


def _train_all(groups, done, out, local, multi, progress, checkpoint_every, log, live, only=None) -> dict:
    """Train the unfinished groups in order (of ``only``'s names, where given);
    the summary is rewritten after each."""
    from tqdm import tqdm

    is_main = multi is None or multi.index == 0
    total_runs = sum(len(g.rows) for g in groups)
    runs_done = sum(len(g.rows) for g in groups if done[g.name])
    bar = tqdm(
        total=sum(len(g.rows) * g.budget for g in groups),
        initial=sum(len(g.rows) * g.budget for g in groups if done[g.name]),
        unit="step", unit_scale=True, dynamic_ncols=True, smoothing=0.0,
        desc=f"sweep {runs_done}/{total_runs} configs", disable=not (progress and is_main),
    )
    results = {}
    try:
        for g in groups:
            gdir = folder.group_dir(out, g.name)
            if done[g.name]:
                if is_main:
                    results[g.name] = folder.read_done(gdir)
                    log(f"[sweep] {g.name}: finished earlier, skipped")
                continue
            if only is not None and g.name not in only:
                if is_main:
                    log(f"[sweep] {g.name}: not in --only, left for another run")
                continue
            interrupt.STOP.check()
            if is_main:
                start = folder.resume_step(os.path.join(gdir, folder.CKPT))  # the step the runner restores
                what = f"resuming from chunk {start}" if start else "training"
                log(f"[sweep] {g.name}: {what} ({len(g.rows)} runs x {g.budget:,} steps)")
            results[g.name] = train_group(g, gdir, devices=local, progress=progress and is_main,
                                          checkpoint_every=checkpoint_every, multi=multi, live=live)
            runs_done += len(g.rows)
            bar.update(len(g.rows) * g.budget)
            bar.set_description(f"sweep {runs_done}/{total_runs} configs")
            if is_main:
                summary.write_summary(out, groups, results)
    finally:
        bar.close()
    return results


def _take_folder(out: str, multi, log, group: str | None = None) -> FolderLock | None:
    """Create ``out`` and lock it (process 0 alone; ``group``: only that group's
    lock, a cluster job's); every process raises ValueError with one line if that fails."""
    lock, error = None, None
    if multi is None or multi.index == 0:
        try:
            if os.path.exists(out) and not os.path.isdir(out):
                raise ValueError(f"--out {out} is not a folder")
            os.makedirs(out, exist_ok=True)
            lock = FolderLock(out, *([f"sweep.{group}.lock"] if group else []))
            note = lock.acquire()
            if note:
                log(f"[sweep] {note}")
            if group is None and remove_temporaries(out):  # of writes a kill interrupted (not beside other jobs)
                log("[sweep] removed temporary files of writes an earlier kill interrupted")
        except (FolderLocked, ValueError) as e:
            error = e
        except OSError as e:
            error = ValueError(f"cannot write the results folder --out {out}: {e.strerror or e}")
    if multi is not None:  # every process learns whether process 0 holds the folder
        if not int(multi.broadcast(np.asarray(error is None, np.int32))) and error is None:
            error = ValueError(f"process 0 could not take the results folder {out} (see its message)")
    if error is not None:
        raise error
    return lock


def check_only(only, groups: list[Group]) -> frozenset | None:
    """``--only``'s group names, each one of the grid's (else ValueError naming it and the grid's)."""
    if only is None:
        return None
    names = [g.name for g in groups]
    unknown = [n for n in only if n not in names]
    if unknown or not only:
        raise ValueError(f"--only: {unknown or 'no names'} not a group of this grid; its groups are {names}")
    return frozenset(only)


def run_sweep(spec: Spec, out: str, *, devices: int | None = None, progress: bool = True, report: bool = True,
              checkpoint_every: int = 1, report_episodes: int = 64, log=print, live=("csv",),
              only=None, group_lock: bool = False) -> list[dict]:
    """Train every group of ``spec`` into ``out`` (skipping finished ones,
    resuming unfinished ones; ``out`` locked meanwhile), write summary.json
    and, unless report=False, the report. ``live``: log backends
    (experiments/engine/live_log.py); ``only``: group names, to train just these
    (several processes, each its own ``out``, can then share a grid: a GPU
    running groups side by side; experiments/tools/device_grid.sh). Returns the
    summary rows."""
    import jax

    multi = multiprocess.Processes() if jax.process_count() > 1 else None
    is_main = multi is None or multi.index == 0
    local = list(jax.local_devices())
    if devices is not None:
        if not 1 <= devices <= len(local):
            raise ValueError(f"devices must be in [1, {len(local)}] (local devices), got {devices}")
        local = local[:devices]
    groups = make_groups(spec)
    only = check_only(only, groups)
    live_log.check_backends(live)
    lock = _take_folder(out, multi, log, group=min(only) if group_lock and only else None)
    try:
        _check_or_write_config(spec, groups, out, is_main)
        done = _finished(groups, out, multi)
        if multi is not None and multi.index == 0:
            log(f"process 0 of {multi.count}: {len(local)} local device(s) each")
        results = _train_all(groups, done, out, local, multi, progress, checkpoint_every, log, live, only)
        rows = summary.write_summary(out, groups, results) if is_main else []
        interrupt.STOP.check()
        if report and is_main:
            from experiments.reports import report as report_mod

            path = report_mod.write_report(out, episodes=report_episodes, log=log)
            log(f"[sweep] report: {path}")
    finally:
        if lock is not None:
            lock.release()
    return rows


# --- Command line: argparse gives every argument its shape; resolve() checks values ---


def _arg(parse):
    """An argparse type from a parser of presets.py (its ValueError names the value)."""
    def typed(text):
        try:
            return parse(text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    return typed


def _int32(text: str) -> int:
    """An integer the programs can count to (int32: env and agent step counters); argparse's own
    "invalid int value" for a non-integer, its sign left to resolve() (which names the field)."""
    v = int(text)  # ValueError: argparse says "invalid int value"
    if v > INT32_MAX:
        raise argparse.ArgumentTypeError(f"expected an integer <= {INT32_MAX:,} (the programs count in int32), "
                                         f"got {text!r}")
    return v


_int32.__name__ = "int"  # argparse names the type in its message


def _seeds(text: str):
    """--seeds: parse_seeds' count or list, the count and every seed within int32, at most MAX_SEEDS runs."""
    seeds = parse_seeds(text)
    n = seeds if isinstance(seeds, int) else len(seeds)
    if n > MAX_SEEDS or (not isinstance(seeds, int) and max(seeds, default=0) > INT32_MAX):
        raise ValueError(f"at most {MAX_SEEDS:,} seeds, each <= {INT32_MAX:,}; got {text!r}")
    return seeds


MAX_SEEDS = 10_000  # runs of one group side by side, each its own envs: beyond, memory (see check_group_memory)


def check_group_memory(groups: list[Group]):
    """ValueError with the figure where a group's runs x environments, stepped side by side, would not fit
    in memory (``engine.limits``: one pulse evaluation per environment)."""
    for g in groups:
        envs = max(int(getattr(g.config, "num_envs", 1)), int(getattr(g.config, "eval_episodes", 1)))
        check_memory(f"group {g.name}: {len(g.rows)} runs x {envs} environments (--seeds, --num-envs, "
                     "--eval-episodes)", len(g.rows) * envs)


def _positive(text: str) -> int:
    if not text.strip().isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return int(text)


def _preset_help() -> str:
    lines = ["presets:"]
    for name, p in PRESETS.items():
        lines.append(f"  {name:<11} {p['doc']}")
    lines += [
        "",
        "overrides replace one field of the preset, e.g.",
        "  --algos sac ppo --mdp 2 --gammas 0.7 0.9 --coefs 1,1 0,1 --seeds 5 --steps 700000",
        "  --set sac.hidden=64,64 --set ppo.n_steps=512 --set all.learning_rate=1e-3",
        "  --env b_integral=1.5      (environment parameters, see temporl_jax.envs.make_params)",
        "",
        "results: --out DIR (default results/<preset>; runs/quick, ignored by git, for quick):",
        "config.json, summary.json, report.md, figures/, groups/<group>/{group.json,ckpt/,runs/*.csv,done.json};",
        "rerun the same command to resume.",
    ]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog=prog("python -m experiments.sweep"),
        description="Train a grid of TempoRL agents (algorithm x MDP x c x gamma x seed), "
        "evaluate them as the paper does, and write tables, figures and checkpoints.",
        epilog=_preset_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--preset", required=True, metavar="NAME", choices=list(PRESETS),
                   help=f"one of: {', '.join(PRESETS)}")
    p.add_argument("--out", metavar="DIR",
                   help="results folder (default results/<preset>, runs/quick for quick); rerun to resume")
    g = p.add_argument_group("grid overrides")
    g.add_argument("--algos", nargs="+", metavar="ALGO", type=str.lower, choices=ALGOS,
                   help=f"algorithms, from {', '.join(ALGOS)}")
    g.add_argument("--mdp", nargs="+", metavar="M", type=int, choices=tuple(MDP_IDS),
                   help="MDPs: 1 (shape matching), 2 (physics-informed)")
    g.add_argument("--gammas", nargs="+", metavar="G", type=float, help="discount factors in (0, 1]")
    g.add_argument("--coefs", nargs="+", metavar="C1,C2", type=_arg(parse_pair),
                   help="reward coefficient pairs, e.g. 1,1 0,1")
    g.add_argument("--seeds", metavar="N|S,S,..", type=_arg(_seeds),
                   help="a count N >= 1 (seeds 0..N-1) or a comma list of seeds (0,3,7; one seed alone: 5,)")
    g.add_argument("--steps", metavar="N", type=_int32, help="environment steps per run (per seed)")
    g.add_argument("--eval-every", metavar="N", type=_int32,
                   help="environment steps between evaluations (SAC: rounded down to its vector step)")
    g.add_argument("--eval-episodes", metavar="N", type=_int32, help="deterministic episodes per evaluation")
    g.add_argument("--num-envs", metavar="N", type=_int32, help="parallel environments per run")
    g.add_argument("--set", action="append", default=[], metavar="ALGO.FIELD=VALUE",
                   help="an agent Config field (ALGO may be 'all'); repeatable")
    g.add_argument("--env", action="append", default=[], metavar="FIELD=VALUE",
                   help="an environment parameter (b_integral, init_variance, ...) or keyword of the measured "
                   "observations (history=4, measure_at_reset=true); repeatable")
    g.add_argument("--group-by-gamma", action="store_true",
                   help="one jitted program per gamma, not one for all: the same runs in groups that each "
                   "finish sooner (a CPU landing the paper grid a group at a time); part of the folder's config")
    g.add_argument("--variants", nargs="+", metavar="NAME",
                   help="only these variants of a preset with a variant axis (robust: nominal-knobs, "
                   "randomised-knobs, ..., see --dry-run)")
    r = p.add_argument_group("running")
    r.add_argument("--devices", metavar="N", type=_positive, help="use the first N local devices (default: all)")
    r.add_argument("--only", nargs="+", metavar="GROUP",
                   help="train only these groups of the grid (names as --dry-run lists them); the others are "
                   "left as they are, for another run")
    r.add_argument("--checkpoint-every", metavar="N", type=_positive, default=1,
                   help="chunks between checkpoints (default 1)")
    r.add_argument("--no-progress", action="store_true", help="no progress bars")
    r.add_argument("--log", nargs="+", metavar="BACKEND", choices=live_log.BACKENDS, default=["csv"],
                   help="live logs after every chunk: csv (the run CSVs, always written), tensorboard "
                   "(<out>/tensorboard; pip install 'temporl-jax[tensorboard]'), wandb (pip install "
                   "'temporl-jax[wandb]')")
    r.add_argument("--no-report", action="store_true", help="skip experiments.report at the end")
    r.add_argument("--report-episodes", metavar="N", type=_positive, default=64,
                   help="episodes of the report's test-time figure (default 64)")
    r.add_argument("--dry-run", action="store_true", help="print the resolved grid and exit")
    m = p.add_argument_group("several processes (jax.distributed)")
    m.add_argument("--coordinator", metavar="HOST:PORT", help="coordinator address of process 0")
    m.add_argument("--num-processes", metavar="N", type=int, help="number of processes")
    m.add_argument("--process-id", metavar="I", type=int, help="this process's index")
    m.add_argument("--distributed", action="store_true",
                   help="call jax.distributed.initialize() with auto-detection (SLURM, ...)")
    launcher.add_arguments(p)
    return p


def overrides_from_args(args) -> dict:
    """The resolve() overrides of parsed arguments; ValueError names a bad --set or --env."""
    algos = tuple(args.algos) if args.algos else PRESETS[args.preset]["algos"]
    agent, env = text_overrides(args.set, args.env, algos)
    return dict(algos=tuple(args.algos) if args.algos else None, mdps=tuple(args.mdp) if args.mdp else None,
                gammas=tuple(args.gammas) if args.gammas else None, coefs=tuple(args.coefs) if args.coefs else None,
                seeds=args.seeds, steps=args.steps, eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                num_envs=args.num_envs, agent=agent or None, env=env or None,
                variants=tuple(args.variants) if args.variants else None,
                group_by_gamma=True if args.group_by_gamma else None)


def _run_from_cli(parser, args, spec: Spec, out: str, keep_handlers: bool = False):
    """``run_sweep`` for the command line: (rows, None), or (None, exit status)
    where it stopped. The first SIGINT / SIGTERM stops it after the current
    chunk's checkpoint, a second at once; either way it waits for the
    checkpoint writers, releases the folder and exits 130 / 143
    (``engine.interrupt``; ``keep_handlers``: signals stay ignored until the
    process exits). A full or read-only disk is one line, exit 2."""
    interrupt.QuietStorageErrors.install()  # orbax's traceback per thread and array of a full disk
    single = not args.distributed and (args.num_processes or 1) == 1  # (several: stopped together or not at all)
    if single:
        interrupt.STOP.install(log=lambda msg: print(msg, file=sys.stderr, flush=True))
    try:
        return run_sweep(spec, out, devices=args.devices, progress=not args.no_progress, report=not args.no_report,
                         checkpoint_every=args.checkpoint_every, report_episodes=args.report_episodes, live=args.log,
                         only=args.only, group_lock=args.group_lock), None
    except KeyboardInterrupt as e:
        still = interrupt.wait_for_threads()
        how = f"stopped by {e}" if isinstance(e, interrupt.Stopped) else "interrupted"
        print(f"\n[sweep] {how}; run the same command again (--out {out}) to resume"
              + (f" (threads still running: {still})" if still else ""), file=sys.stderr)
        return None, e.exit_status if isinstance(e, interrupt.Stopped) else 130
    except (OSError, ValueError) as e:
        problem = interrupt.storage_problem(e)
        if problem is None and not isinstance(e, OSError):
            parser.error(str(e))
        print(f"{parser.prog}: error: " + (f"{problem}: free space (or make {out} writable) and run the same "
                                           "command again to resume" if problem else f"{e}"), file=sys.stderr)
        return None, 2
    finally:
        if single and not keep_handlers:
            interrupt.STOP.uninstall()
        elif single:
            interrupt.STOP.ignore()  # from here to the process's exit, its interpreter's shutdown included


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    temporl_jax.configure_cpu()  # before jax.distributed and anything that starts jax's backend
    if not args.dry_run:
        try:
            multiprocess.init_distributed(args.coordinator, args.num_processes, args.process_id, args.distributed)
        except ValueError as e:
            parser.error(str(e))
    try:
        spec = resolve(args.preset, **overrides_from_args(args))
        check_only(args.only, make_groups(spec))
        check_group_memory(make_groups(spec))
    except ValueError as e:
        parser.error(str(e))
    if not args.process_id:
        print(describe(spec))
    if args.dry_run:
        return 0
    try:
        live_log.check_backends(args.log)
    except ValueError as e:
        parser.error(str(e))
    out = args.out or default_out(args.preset)
    t0 = time.perf_counter()
    if args.launcher and launcher.launch_cli(parser, args, argv, spec, out, _take_folder, _check_or_write_config):
        return 2  # else the jobs trained every group: the run below writes summary and report
    rows, status = _run_from_cli(parser, args, spec, out, keep_handlers=argv is None)
    if status is not None:
        return status
    import jax

    if jax.process_index() != 0:
        print(f"[sweep] process {jax.process_index()}: done ({time.perf_counter() - t0:.0f} s); "
              f"process 0 wrote {out}")
        return 0
    summary.print_rows(rows, out, time.perf_counter() - t0)
    diverged = summary.diverged_runs(rows)
    if diverged:
        print(f"[sweep] error: {len(diverged)} run(s) diverged (NaN or infinite metrics; left out of the medians):\n  "
              + "\n  ".join(diverged), file=sys.stderr)
        return EXIT_DIVERGED
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
