"""A language-motion model small enough to pre-align on the 2-core CPU machine in minutes.

    hvla lm data --data data/synth10k --tokenizer runs/tok_cpu_small --out data/tokens10k
    hvla lm train --config experiments/lm_cpu_small.py --tokens data/tokens10k --workdir runs/lm_cpu_small

Synthetic data is the only motion available offline, so both stages read it: stage 1 every
training clip through the augmentation with 30% of captions dropped (motion without text),
stage 2 the captioned clips with the default task mixture.

Runs before 2026-12-20 (the ``lm/`` shipped until then, RESULTS.md's earlier tables) cropped
every example at a random step; add ``--set lm_train.caption_crop=random`` to repeat them.
Runs before 2026-12-21 (the shipped ``lm/`` among them) dropped the example that did not fit a
packed row; add ``--set lm_train.packing=drop`` to repeat them.
"""

import dataclasses

from experiments.tokenizer_cpu_small import get_config as _tokenizer
from hvla_jax.config import LMConfig, LMTrainConfig


def get_config():
    return dataclasses.replace(
        _tokenizer(),
        lm=LMConfig(d_model=192, n_layers=3, n_heads=4, n_kv_heads=2, d_ff=512, max_len=512,
                    tie_embeddings=True),
        lm_train=LMTrainConfig(
            low_quality_steps=500, high_quality_steps=200, high_quality=("synthetic",),
            batch_size=8, seq_len=384, learning_rate=2e-3, warmup_ratio=0.01,
            log_every=50, eval_every=350, eval_batches=4, checkpoint_every=100,
        ),
    )  # fmt: skip
