"""The vision adapter over ``lm_cpu_small``'s model, small enough to fine-tune on the 2-core CPU.

    hvla vision data --out data/vision --train-scenes 200 --test-scenes 20
    hvla vision train --config experiments/vision_cpu_small.py --data data/vision \
        --tokenizer runs/tok_cpu_small --lm runs/lm_cpu_small --workdir runs/vision_cpu_small
    hvla eval vision --workdir runs/vision_cpu_small --data data/vision \
        --tokenizer runs/tok_cpu_small --out experiments/results/vision_cpu_small

A 4-layer ViT (96 px images in 12 px patches: 64 visual tokens, width 128) and one gated
cross-attention layer before each of the language model's 3 layers; the language model is
frozen. 800 steps of 8 examples (about 1 s a step on the 2-core CPU).
"""

import dataclasses

from experiments.lm_cpu_small import get_config as _lm
from hvla_jax.config import VisionConfig, VisionTrainConfig


def get_config():
    return dataclasses.replace(
        _lm(),
        vision=VisionConfig(image_size=96, patch_size=12, d_model=128, n_layers=4, n_heads=4,
                            d_ff=384, cross_every=1, cross_heads=4),
        vision_train=VisionTrainConfig(lm="runs/lm_cpu_small", steps=800, batch_size=8,
                                       learning_rate=1e-3, warmup_ratio=0.05,
                                       weight_decay=0.01, log_every=50, eval_every=400,
                                       checkpoint_every=200),
    )  # fmt: skip
