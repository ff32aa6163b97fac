"""`python -m experiments.baselines`: black-box baselines against the RL agents, in laser shots (code: experiments/studies/baselines.py)."""

from experiments.studies.baselines import main

if __name__ == "__main__":
    from temporl_jax.runtime.exits import run_command

    raise SystemExit(run_command(main, prog="python -m experiments.baselines"))
