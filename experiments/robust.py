"""`python -m experiments.robust`: the robust-control study (policies over a grid of lasers) (code: experiments/studies/robust.py)."""

from experiments.studies.robust import main

if __name__ == "__main__":
    raise SystemExit(main())
