"""`python -m experiments.bench`: the benchmarks (code: experiments/tools/bench.py)."""

from experiments.tools.bench import main

if __name__ == "__main__":
    main()  # exit status 0; main returns the figures (SystemExit(figures) printed them all and exited 1)
