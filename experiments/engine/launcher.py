"""A sweep's groups as cluster jobs: one submitit job per group.

    python -m experiments.sweep --preset paper-mdp2 --launcher slurm --partition gpu --time-min 240
    python -m experiments.sweep --preset quick --launcher local       # the same route on this machine

The submitting process writes the folder's config.json (under the folder's
sweep.lock, so a second sweep of other settings is refused as without a
launcher), submits ``python -m experiments.sweep <the same arguments> --only
GROUP --no-report`` for every unfinished group and waits; then it runs the
sweep once more in-process, every group finished, which writes summary.json
and the report exactly as a sweep without a launcher does. A job killed or
timed out is resumed by running the same command again (finished groups are
skipped, an unfinished one restarts from its checkpoint).

Locks: with ``slurm`` the jobs run side by side, each holding only its group's
lock (``sweep.<GROUP>.lock`` in the folder), never the folder's: two jobs of
one folder neither wait on each other nor train one group twice. With
``local`` (submitit's LocalExecutor: what the tests use) the jobs run one
after the other, each taking the folder's lock in turn, as a plain sweep
would: the two CPU cores of a workstation gain nothing from overlapping them.
"""

from __future__ import annotations

import argparse
import os

LAUNCHERS = ("local", "slurm")
# options of the submitting process only: a job's argv is the sweep's without them
_OWN = {"--launcher": 1, "--partition": 1, "--time-min": 1, "--gpus-per-job": 1, "--cpus-per-job": 1,
        "--cluster-logs": 1}


def add_arguments(parser):
    """The ``cluster (submitit)`` options of ``python -m experiments.sweep``."""
    from temporl_jax.runtime.arguments import positive_int

    c = parser.add_argument_group("cluster (submitit: pip install 'temporl-jax[cluster]'; docs/cluster.md)")
    c.add_argument("--launcher", choices=LAUNCHERS,
                   help="one job per group: slurm (sbatch through submitit, jobs side by side) or local "
                   "(submitit's local executor, jobs one after another); then summary and report as without it")
    c.add_argument("--partition", metavar="NAME", help="SLURM partition of the jobs (--launcher slurm)")
    c.add_argument("--time-min", metavar="MIN", type=positive_int, default=240,
                   help="wall-time limit per job in minutes (default 240; a job cut off resumes on the next call)")
    c.add_argument("--gpus-per-job", metavar="N", type=int, default=1, help="GPUs per SLURM job (default 1; 0: none)")
    c.add_argument("--cpus-per-job", metavar="N", type=positive_int, default=4, help="CPUs per job (default 4)")
    c.add_argument("--cluster-logs", metavar="DIR",
                   help="submitit's job logs and pickles (default <out>/cluster)")
    # a slurm job's: lock its group, not the folder (the jobs of one folder run side by side)
    parser.add_argument("--group-lock", action="store_true", help=argparse.SUPPRESS)


def job_argv(argv: list[str]) -> list[str]:
    """``argv`` less the submitting process's own options (``_OWN``, either
    ``--opt VALUE`` or ``--opt=VALUE``), ``--only`` and ``--no-report``."""
    out, skip = [], 0
    for i, a in enumerate(argv):
        if skip:
            skip -= 1
            continue
        name = a.split("=", 1)[0]
        if name in _OWN:
            skip = 0 if "=" in a else _OWN[name]
        elif name == "--only":  # its names run to the next option
            while i + 1 + skip < len(argv) and not argv[i + 1 + skip].startswith("-"):
                skip += 1
        elif a != "--no-report":
            out.append(a)
    return out


def run_job(argv: list[str]) -> int:
    """A job's body (pickled by submitit): the sweep for one group, a fresh
    interpreter of the job's (jax configured by the sweep itself)."""
    import subprocess
    import sys

    status = subprocess.run([sys.executable, "-m", "experiments.sweep", *argv]).returncode
    if status:
        raise RuntimeError(f"python -m experiments.sweep {' '.join(argv)} exited with status {status}")
    return status


def _executor(args, logs: str):
    try:
        import submitit
    except ImportError:
        raise ValueError("--launcher needs submitit: pip install 'temporl-jax[cluster]'") from None
    if args.launcher == "local":
        ex = submitit.LocalExecutor(folder=logs)
        ex.update_parameters(timeout_min=args.time_min)
        return ex
    ex = submitit.AutoExecutor(folder=logs, cluster="slurm")
    extra = {"slurm_partition": args.partition} if args.partition else {}
    ex.update_parameters(timeout_min=args.time_min, cpus_per_task=args.cpus_per_job,
                         gpus_per_node=args.gpus_per_job, tasks_per_node=1, nodes=1, name="temporl-sweep", **extra)
    return ex


def launch_cli(parser, args, argv, spec, out: str, take_folder, write_config) -> int:
    """``launch`` for the sweep's command line: 0, or 2 with one line where a job failed or submitit is absent."""
    import sys

    argv = sys.argv[1:] if argv is None else list(argv)

    def prepare(groups):
        lock = take_folder(out, None, print)
        try:
            write_config(spec, groups, out, True)
        finally:
            lock.release()

    try:
        launch(args, argv, spec, out, prepare)
    except (RuntimeError, ValueError) as e:
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return 2
    return 0


def launch(args, argv: list[str], spec, out: str, prepare, log=print) -> list[str]:
    """Submit a job per unfinished group of ``spec`` and wait for them all;
    returns the groups trained. ``prepare(groups)``: create ``out`` and write
    (or check) its config.json under the folder's lock, released before any
    job starts (the sweep's own functions, passed in: this module does not
    import the sweep). A failed job raises RuntimeError naming its group and
    its log, after the others finished."""
    from experiments.engine import folder
    from experiments.engine.groups import make_groups

    groups = make_groups(spec)
    prepare(groups)
    todo = [g.name for g in groups if not folder.is_finished(out, g.name)
            and (args.only is None or g.name in args.only)]
    logs = args.cluster_logs or os.path.join(out, "cluster")
    ex = _executor(args, logs)
    base = job_argv(argv) + ["--out", out, "--no-report", "--no-progress"]
    jobs, failed = [], []
    for name in todo:
        job_args = base + ["--only", name] + (["--group-lock"] if args.launcher == "slurm" else [])
        job = ex.submit(run_job, job_args)
        log(f"[sweep] {name}: submitted ({args.launcher} job {job.job_id}; logs {logs})")
        jobs.append((name, job))
        if args.launcher == "local":  # one at a time: each job takes the folder's lock in turn
            _wait(name, job, failed, log)
    if args.launcher == "slurm":
        for name, job in jobs:
            _wait(name, job, failed, log)
    if failed:
        raise RuntimeError(f"{len(failed)} job(s) failed: " + "; ".join(failed)
                           + "; run the same command again to resume them")
    return todo


def _wait(name: str, job, failed: list, log):
    try:
        job.result()
        log(f"[sweep] {name}: job {job.job_id} finished")
    except Exception as e:  # submitit re-raises the job's error with its traceback: name the group, keep going
        failed.append(f"{name} (job {job.job_id}: {str(e).strip().splitlines()[-1] if str(e).strip() else e!r};"
                      f" log {job.paths.stderr})")
