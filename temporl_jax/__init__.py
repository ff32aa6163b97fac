"""temporl-jax: laser pulse temporal shaping with deep RL, in JAX."""

__version__ = "0.1.0"
