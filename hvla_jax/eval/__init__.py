"""Evaluation: the text-motion evaluator (:mod:`.evaluator`, :mod:`.evaluator_runner`) and the
text-to-motion and conditional-task metrics over its embeddings (:mod:`.t2m`).

Submodules are imported on use (``from hvla_jax.eval import t2m``), so importing the package
loads neither Flax models nor the MiniLM checkpoint.
"""
