"""A tiny tokenizer for CPU tests and smoke runs (seconds per hundred steps on 2 cores).

hvla tokenizer train --config experiments/tokenizer_ci_tiny.py --data DATA --workdir runs/tiny
"""

from hvla_jax.config import Config, SynthConfig, TokenizerConfig, TokenizerTrainConfig


def get_config() -> Config:
    return Config(
        synth=SynthConfig(num_clips=40, seed=0, workers=1),
        tokenizer=TokenizerConfig(num_codes=32, code_dim=16, width=32, depth=1),
        tokenizer_train=TokenizerTrainConfig(
            steps=60, batch_size=8, window=32, learning_rate=2e-3, warmup_steps=5,
            log_every=20, eval_every=60, checkpoint_every=20,
        ),
    )  # fmt: skip
