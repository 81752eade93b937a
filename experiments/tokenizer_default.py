"""The compositional tokenizer: five body-part VQ-VAEs, K = 1024 codes each, 4 frames a token.

    hvla data synth --num-clips 20000 --out data/synth
    hvla tokenizer train --config experiments/tokenizer_default.py --data data/synth \
        --workdir runs/tokenizer
"""

from hvla_jax.config import Config, DataConfig, TokenizerConfig, TokenizerTrainConfig


def get_config() -> Config:
    return Config(
        data=DataConfig(fps=20.0),
        tokenizer=TokenizerConfig(
            layout="parts", num_codes=1024, code_dim=64, width=192, down_t=2, depth=3,
            # the drift-penalising position term: 16% lower global MPJPE in the CPU-scale
            # comparison of RESULTS.md
            position_weight=1.0,
            # the integrated heading error: at CPU scale (RESULTS.md, 2026-12-24, two seeds) it
            # cut the held-out global MPJPE from 95-100 mm to 55-56 mm. The GPU rows of RESULTS
            # made before it trained without (--set tokenizer.heading_weight=0 repeats them).
            heading_weight=1.0,
            # the root-relative joint error: at CPU scale (RESULTS.md, 2026-12-25, two seeds)
            # -17% root-relative MPJPE and -11% PA-MPJPE, the parts' edits still exact. The GPU
            # rows made before it trained without (--set tokenizer.root_relative_weight=0)
            root_relative_weight=1.0,
            # the same network as "vmap", 2.6x faster a train step on an H200 (BENCHMARKS.md,
            # 2026-12-25); a run started with vmap resumes with it
            stream_impl="einsum",
        ),
        tokenizer_train=TokenizerTrainConfig(
            steps=20000, batch_size=256, window=64, learning_rate=2e-4, warmup_steps=500,
            log_every=200, eval_every=5000, checkpoint_every=1000,
        ),
    )  # fmt: skip
