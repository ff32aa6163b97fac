"""`python -m experiments.sweep`: the sweep engine (grids of trainings into one results folder) (code: experiments/engine/sweep.py)."""

from experiments.engine.sweep import main

if __name__ == "__main__":
    from temporl_jax.runtime.exits import run_command

    raise SystemExit(run_command(main, prog="python -m experiments.sweep"))
