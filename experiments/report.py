"""`python -m experiments.report`: the report of a sweep folder (code: experiments/reports/report.py)."""

from experiments.reports.report import main

if __name__ == "__main__":
    from temporl_jax.runtime.exits import run_command

    raise SystemExit(run_command(main, prog="python -m experiments.report"))
