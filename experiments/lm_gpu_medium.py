"""A language-motion model for one GPU and one 10-minute device call: 6 layers of width 384
(12.3M parameters with the shipped tokenizer's 7,420 ids, so that its params-only export, 45.5 MB,
can come back from a call and be scored on a CPU), batch 64 x 384 tokens (8 times the CPU
models' batch), 1,000 stage-1 steps then 5,000 caption-heavy stage-2 steps (caption-to-motion
weighing half the mixture, as ``lm_cpu_caption_ft.py``), captions from the clip's start; bf16
with cuDNN attention. About 6 times the tokens the shipped ``lm/`` was trained on in all
(147M against 25M). Its batches are packed by 8 worker processes (``data_workers``; the GPU
hosts have 16 cores): one thread packs a 64 x 384 batch in 31-36 ms on a 2-core CPU machine
(BENCHMARKS.md), which I predict is slower than this model's step on an H100 (not yet
measured; the whole training loop ran at about 70-80 ms a step).

    hvla lm train --config experiments/lm_gpu_medium.py --tokens data/tokens10k --workdir runs/lm_gpu

``experiments/gpu_lm.sh ARM`` makes the tokens and trains it for one arm of issue 5's table (a)
(``parts``: the shipped tokenizer; ``whole_body``: ``tokenizer_cpu_small_whole_body.py``), the
same config and compute for both; ``--set lm.attention_impl=xla --set lm.dtype=float32`` runs
it on a CPU.
"""

import dataclasses

from experiments.lm_cpu_caption_ft import CAPTION_WEIGHT
from experiments.tokenizer_cpu_small import get_config as _tokenizer
from hvla_jax import tasks
from hvla_jax.config import LMConfig, LMTrainConfig


def get_config():
    mixture = tuple(
        (f, CAPTION_WEIGHT if f == "caption_to_motion" else w) for f, w in tasks.DEFAULT_MIXTURE
    )
    return dataclasses.replace(
        _tokenizer(),
        lm=LMConfig(d_model=384, n_layers=6, n_heads=6, n_kv_heads=2, d_ff=1024, max_len=512,
                    tie_embeddings=True, attention_impl="cudnn", dtype="bfloat16",
                    param_dtype="float32"),
        lm_train=LMTrainConfig(
            low_quality_steps=1000, high_quality_steps=5000, high_quality=("synthetic",),
            mixture=mixture, caption_crop="start", caption_blank=0.1,
            batch_size=64, seq_len=384, learning_rate=1e-3, warmup_ratio=0.01,
            log_every=100, eval_every=2000, eval_batches=4, checkpoint_every=1000,
            caption_gain_clips=128, data_workers=8,
        ),
    )  # fmt: skip
