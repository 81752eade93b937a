"""A tiny vision adapter for CPU tests and smoke runs (seconds per hundred steps).

    hvla vision train --config experiments/vision_ci_tiny.py --data DATA_VISION \
        --tokenizer TOKENIZER_DIR --lm LM_DIR --workdir runs/vision_tiny
"""

import dataclasses

from experiments.lm_ci_tiny import get_config as _lm_tiny
from hvla_jax.config import VisionConfig, VisionTrainConfig


def get_config():
    return dataclasses.replace(
        _lm_tiny(),
        vision=VisionConfig(image_size=32, patch_size=8, d_model=32, n_layers=1, n_heads=2,
                            d_ff=64, cross_every=1, cross_heads=4),
        vision_train=VisionTrainConfig(steps=20, batch_size=4, learning_rate=3e-3,
                                       warmup_ratio=0.1, log_every=10, eval_every=10,
                                       checkpoint_every=10),
    )  # fmt: skip
