"""`python -m experiments.report`: the report of a sweep folder (code: experiments/reports/report.py)."""

from experiments.reports.report import main

if __name__ == "__main__":
    raise SystemExit(main())
