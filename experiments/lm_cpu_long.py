"""``lm_cpu_small`` trained 3.6 times longer: 500 stage-1 + 2,000 stage-2 steps (~40 min on the
2-core CPU), a checkpoint every 250 steps for ``experiments/lm_gains_over_training.py``.

    hvla lm train --config experiments/lm_cpu_long.py --tokens data/tokens10k --workdir runs/lm_cpu_long

RESULTS.md ("Does the model read its prompt?"): held-out answer loss 1.01 against 1.86 at 700
steps; the caption's prompt-swap gain grows from 0.001 to 0.008 nats per answer token.
"""

import dataclasses

from experiments.lm_cpu_small import get_config as _small


def get_config():
    cfg = _small()
    return dataclasses.replace(
        cfg,
        lm_train=dataclasses.replace(cfg.lm_train, high_quality_steps=2000, checkpoint_every=250,
                                     keep_checkpoints=12, eval_every=500),
    )  # fmt: skip
