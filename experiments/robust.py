"""`python -m experiments.robust`: the robust-control study (policies over a grid of lasers) (code: experiments/studies/robust.py)."""

from experiments.studies.robust import main

if __name__ == "__main__":
    from temporl_jax.runtime.exits import run_command

    raise SystemExit(run_command(main, prog="python -m experiments.robust"))
