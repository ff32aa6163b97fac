"""`python -m experiments.merge`: bring finished groups of other sweep folders into one (code: experiments/engine/merge.py)."""

from experiments.engine.merge import main

if __name__ == "__main__":
    raise SystemExit(main())
