"""Host-side adapters: Gymnasium environments and a Stable-Baselines3 vector env over the JAX environments."""
