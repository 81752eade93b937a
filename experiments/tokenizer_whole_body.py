"""The whole-body baseline (T2M-GPT style): one VQ-VAE over all 93 features, with the same
total code budget as the compositional tokenizer (5 x 1024 = 5120 codes), the same
downsampling, training schedule and data.

    hvla tokenizer train --config experiments/tokenizer_whole_body.py --data data/synth \
        --workdir runs/tokenizer_whole_body
"""

import dataclasses

from experiments.tokenizer_default import get_config as _compositional


def get_config():
    cfg = _compositional()
    # Convolution FLOPs per frame grow with width squared: one stream sqrt(5) times as wide
    # as a part stream costs what the five part streams cost together.
    width = int(round(cfg.tokenizer.width * 5**0.5 / 16)) * 16
    return dataclasses.replace(
        cfg,
        # one stream: vmap lowers to plain convolutions, the implementation its GPU rows ran
        # (einsum, the compositional default, is untimed for this layout)
        tokenizer=dataclasses.replace(
            cfg.tokenizer, layout="whole_body", width=width, stream_impl="vmap"
        ),
    )
