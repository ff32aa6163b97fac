"""The sweep on two processes on this machine, as on two hosts.

    python -m experiments.tools.multihost_demo                       # tiny PPO sweep, 2 processes
    python -m experiments.tools.multihost_demo --compare             # ... and the same sweep in one process
    python -m experiments.tools.multihost_demo --out /tmp/mh -- --algos sac ppo --steps 3000

Starts ``python -m experiments.sweep ... --coordinator localhost:PORT
--num-processes 2 --process-id I`` twice. Each process calls
``jax.distributed.initialize`` with CPU collectives (gloo), sees the other's
device in ``jax.devices()``, trains its half of every group's batch on its
own device, and the halves meet on process 0 through
``multihost_utils.process_allgather``; process 0 writes the results folder.
On real hosts run the same command on each host with its own --process-id
and a --coordinator every host can reach, and --out on a filesystem all
hosts share (process 0 writes the results, every process its part of the
checkpoints; which groups are finished is process 0's view, broadcast).

Checkpoints work as in one process: every process hands its half of the
batch to ``agents.runner.run(..., processes=...)``, which saves the halves
as one global ``jax.Array`` per leaf (one device per process, the batch
axis sharded), so orbax writes one checkpoint of the whole batch together
(process 0 its metadata). A killed sweep, run again with the same command,
resumes every unfinished group from its checkpoint, bit for bit.

``--compare`` also runs the sweep in a single process (one device) and
checks that every metric agrees to float32 rounding.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import numpy as np

from temporl_jax.runtime.arguments import ArgumentParser

TINY = [
    "--preset", "quick", "--algos", "ppo", "--seeds", "2", "--steps", "1200", "--eval-every", "600",
    "--eval-episodes", "2", "--set", "ppo.hidden=16,16", "--set", "ppo.n_steps=50",
    "--set", "ppo.batch_size=100", "--set", "ppo.n_epochs=2", "--no-progress",
]
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _env():
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)  # one CPU device per process
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def start_two_processes(sweep_args, out, *, port=None) -> list[subprocess.Popen]:
    """Both processes of the sweep, process 0 first, their output piped."""
    port = port or free_port()
    procs = []
    for i in range(2):
        cmd = [sys.executable, "-m", "experiments.sweep", *sweep_args, "--out", out,
               "--coordinator", f"localhost:{port}", "--num-processes", "2", "--process-id", str(i)]
        procs.append(subprocess.Popen(cmd, cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True))
    return procs


def wait_all(procs, timeout=900):
    """Every process's (returncode, output); None for one that ran past
    ``timeout`` (then all are killed)."""
    results = []
    deadline = time.monotonic() + timeout
    for p in procs:
        try:
            out_text, _ = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            for q in procs:
                if q.poll() is None:
                    q.kill()
            out_text, _ = p.communicate()
            results.append((None, out_text))
            continue
        results.append((p.returncode, out_text))
    return results


def run_two_processes(sweep_args, out, *, port=None, timeout=900):
    """Both processes' (returncode, output), process 0 first."""
    return wait_all(start_two_processes(sweep_args, out, port=port), timeout)


def compare(out_a, out_b, rtol=1e-4, atol=1e-6):
    """Max relative difference per metric between two sweep folders' run CSVs."""
    import glob

    from experiments.engine.folder import read_csv

    worst = {}
    for path in sorted(glob.glob(os.path.join(out_a, "groups", "*", "runs", "*.csv"))):
        a = read_csv(path)
        b = read_csv(os.path.join(out_b, os.path.relpath(path, out_a)))
        for k in a:
            d = float(np.max(np.abs(a[k] - b[k]) / (np.abs(b[k]) + atol / rtol)))
            worst[k] = max(worst.get(k, 0.0), d)
    return worst


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m experiments.tools.multihost_demo", description=__doc__.split("\n\n")[0],
                       epilog="arguments after -- go to experiments.sweep (default: a tiny PPO sweep)")
    p.add_argument("--out", default=os.path.join("results", "multihost-demo"), help="results folder")
    p.add_argument("--port", type=int, help="coordinator port (default: a free one)")
    p.add_argument("--compare", action="store_true", help="also run in one process and compare")
    argv = sys.argv[1:] if argv is None else list(argv)
    extra = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    args = p.parse_args(argv)
    sweep_args = TINY + extra
    t0 = time.perf_counter()
    results = run_two_processes(sweep_args, args.out, port=args.port)
    wall = time.perf_counter() - t0
    for i, (code, text) in enumerate(results):
        print(f"===== process {i}: exit code {code}")
        print("\n".join(l for l in text.splitlines() if "warn" not in l.lower()))
    if any(code != 0 for code, _ in results):
        print("multi-process sweep FAILED (see the outputs above)")
        return 1
    print(f"two processes: {wall:.0f} s; results in {args.out}")
    if args.compare:
        single = args.out.rstrip("/") + "-single"
        code = subprocess.call([sys.executable, "-m", "experiments.sweep", *sweep_args, "--out", single,
                                "--no-report"], cwd=ROOT, env=_env())
        if code != 0:
            return code
        worst = compare(args.out, single)
        print("max relative difference, two processes vs one, per metric:")
        for k, v in sorted(worst.items()):
            print(f"  {k:<20} {v:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
