"""A tiny evaluator for CPU tests and smoke runs (about a minute on 2 cores).

    hvla eval train-evaluator --config experiments/evaluator_ci_tiny.py --data DATA \
        --workdir runs/evaluator_tiny
"""

from hvla_jax.eval.evaluator import EvaluatorConfig


def get_config() -> EvaluatorConfig:
    return EvaluatorConfig(
        embed_dim=64, max_frames=200, length_buckets=(100, 200),
        width=64, down=2, layers=1, heads=2, text_encoder="auto", text_width=128,
        steps=300, batch_size=32, learning_rate=2e-3, warmup_steps=30, weight_decay=1e-2,
        log_every=50, eval_every=300, checkpoint_every=100,
    )  # fmt: skip
