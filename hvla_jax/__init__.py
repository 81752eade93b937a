"""hvla_jax: Humanoid-VLA in JAX/Flax (language + vision -> whole-body humanoid motion)."""

__version__ = "0.1.0"
