"""The whole-body baseline at the CPU scale of ``tokenizer_cpu_small.py``: one VQ-VAE, K = 5 x 1024
codes, width chosen so its convolution FLOPs per frame match the five part networks.

    hvla tokenizer train --config experiments/tokenizer_cpu_small_whole_body.py --data data/synth10k \
        --workdir runs/tok_cpu_small_wb
"""

import dataclasses

from experiments.tokenizer_cpu_small import get_config as _parts


def get_config():
    cfg = _parts()
    width = int(round(cfg.tokenizer.width * 5**0.5 / 16)) * 16
    return dataclasses.replace(
        cfg, tokenizer=dataclasses.replace(cfg.tokenizer, layout="whole_body", width=width)
    )
