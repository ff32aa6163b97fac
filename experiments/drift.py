"""`python -m experiments.drift`: control a drifting laser, in laser shots (code: experiments/studies/drift.py)."""

from experiments.studies.drift import main

if __name__ == "__main__":
    from temporl_jax.runtime.exits import run_command

    raise SystemExit(run_command(main, prog="python -m experiments.drift"))
