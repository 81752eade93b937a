"""A tiny language-motion model for CPU tests and smoke runs (seconds per hundred steps).

hvla lm train --config experiments/lm_ci_tiny.py --tokens DATA_TOKENS --workdir runs/lm_tiny
"""

import dataclasses

from experiments.tokenizer_ci_tiny import get_config as _tokenizer_tiny
from hvla_jax.config import LMConfig, LMTrainConfig


def get_config():
    return dataclasses.replace(
        _tokenizer_tiny(),
        lm=LMConfig(d_model=64, n_layers=2, n_heads=4, n_kv_heads=2, d_ff=128, max_len=512),
        lm_train=LMTrainConfig(
            low_quality_steps=30, high_quality_steps=10, high_quality=("synthetic",),
            batch_size=4, seq_len=256, learning_rate=3e-3, warmup_ratio=0.1,
            log_every=10, eval_every=20, eval_batches=2, checkpoint_every=10,
        ),
    )  # fmt: skip
