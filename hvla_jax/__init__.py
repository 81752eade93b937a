"""hvla_jax: a JAX/Flax implementation of Humanoid-VLA (language + vision -> whole-body humanoid motion)."""

__version__ = "0.1.0"
