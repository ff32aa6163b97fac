"""`python -m experiments.optimum_table`: the x*(xi) table over B x compressor GDD (code: experiments/studies/optimum_table.py)."""

from experiments.studies.optimum_table import main

if __name__ == "__main__":
    raise SystemExit(main())
