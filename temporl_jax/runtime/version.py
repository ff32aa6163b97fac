"""The package's version: one source (pyproject.toml reads it; ``temporl_jax.__version__`` and every
``--version`` print it)."""

__version__ = "0.1.0"
