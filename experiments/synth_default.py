"""The embedded default dataset: procedural synthetic motion, 2,000 clips at 20 fps.

hvla quickstart --config experiments/synth_default.py --out out/quickstart
hvla quickstart --config experiments/synth_default.py --set synth.num_clips=10000
"""

from hvla_jax.config import Config, DataConfig, SynthConfig


def get_config() -> Config:
    return Config(data=DataConfig(fps=20.0), synth=SynthConfig(num_clips=2000, seed=0, workers=2))
