"""`python -m experiments.baselines`: black-box baselines against the RL agents, in laser shots (code: experiments/studies/baselines.py)."""

from experiments.studies.baselines import main

if __name__ == "__main__":
    raise SystemExit(main())
