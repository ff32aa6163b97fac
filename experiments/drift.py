"""`python -m experiments.drift`: control a drifting laser, in laser shots (code: experiments/studies/drift.py)."""

from experiments.studies.drift import main

if __name__ == "__main__":
    raise SystemExit(main())
