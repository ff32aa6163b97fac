from .cli import main as _main


def main(argv=None) -> int:
    """``python -m temporl_jax`` and the ``temporl-jax`` script: the expected errors in one line (``exits``)."""
    from .exits import run_command

    return run_command(_main, argv)


if __name__ == "__main__":
    raise SystemExit(main())
