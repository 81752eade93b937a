"""A tiny CPU configuration of the default data, for tests and smoke runs.

hvla quickstart --config experiments/synth_ci_tiny.py --out /tmp/tiny
"""

from hvla_jax.config import Config, DataConfig, SynthConfig


def get_config() -> Config:
    return Config(data=DataConfig(fps=20.0), synth=SynthConfig(num_clips=40, seed=0, workers=1))
