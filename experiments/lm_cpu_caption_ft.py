"""Continue ``lm_cpu_long`` for 500 stage-2 steps with caption-to-motion weighing half the
mixture (weight 20 against the default 4; every other family as the default), so that the
model learns to read its captions without forgetting the other conditions.

    hvla lm train --config experiments/lm_cpu_caption_ft.py --tokens data/tokens10k \
        --workdir runs/lm_cpu_caption_ft --set lm_train.init=runs/lm_cpu_long

The arms of RESULTS.md ("Does the model read its prompt?") differ only in the mixture:
``--set 'lm_train.mixture=[["caption_to_motion",1.0]]'`` (captions only) or
``--set 'lm_train.mixture=[]'`` (the default mixture).
"""

import dataclasses

from experiments.lm_cpu_small import get_config as _small
from hvla_jax import tasks

CAPTION_WEIGHT = 20.0


def get_config():
    cfg = _small()
    mixture = tuple(
        (f, CAPTION_WEIGHT if f == "caption_to_motion" else w) for f, w in tasks.DEFAULT_MIXTURE
    )
    return dataclasses.replace(
        cfg,
        lm_train=dataclasses.replace(cfg.lm_train, init="runs/lm_cpu_long", low_quality_steps=0,
                                     high_quality_steps=500, mixture=mixture,
                                     checkpoint_every=250, eval_every=250),
    )  # fmt: skip
