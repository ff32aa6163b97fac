"""`python -m experiments.bench`: the benchmarks (code: experiments/tools/bench.py)."""

from experiments.tools.bench import main

if __name__ == "__main__":
    from temporl_jax.runtime.exits import run_command

    # exit status 0: main returns the figures (SystemExit(figures) printed them all and exited 1)
    raise SystemExit(run_command(main, prog="python -m experiments.bench"))
