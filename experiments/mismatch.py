"""`python -m experiments.mismatch`: controllers on a laser that is not the model (code: experiments/studies/mismatch.py)."""

from experiments.studies.mismatch import main

if __name__ == "__main__":
    from temporl_jax.runtime.exits import run_command

    raise SystemExit(run_command(main, prog="python -m experiments.mismatch"))
