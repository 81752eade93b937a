"""A compositional tokenizer small enough to train on the 2-core CPU machine in minutes
(K = 1024 codes per part as the default; narrower networks, smaller batches).

    hvla data synth --num-clips 10000 --out data/synth10k
    hvla tokenizer train --config experiments/tokenizer_cpu_small.py --data data/synth10k \
        --workdir runs/tok_cpu_small
"""

import dataclasses

from experiments.tokenizer_default import get_config as _default


def get_config():
    cfg = _default()
    return dataclasses.replace(
        cfg,
        # vmap: 79 ms a step against einsum's 86 on the 2-core CPU (2026-12-25, BENCHMARKS.md)
        tokenizer=dataclasses.replace(
            cfg.tokenizer, width=48, depth=2, code_dim=32, stream_impl="vmap"
        ),
        tokenizer_train=dataclasses.replace(
            cfg.tokenizer_train, steps=4000, batch_size=32, warmup_steps=100, learning_rate=5e-4,
            log_every=100, eval_every=2000, checkpoint_every=500,
        ),
    )  # fmt: skip
