"""`python -m experiments.bench`: the benchmarks (code: experiments/tools/bench.py)."""

from experiments.tools.bench import main

if __name__ == "__main__":
    raise SystemExit(main())
