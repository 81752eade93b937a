"""Does weighing the answer's first token steps make the model read its caption more?

The prompt-swap probe finds that the compositional model reads its caption almost only in an
answer's first two token steps (RESULTS.md, "Where in the answer the prompt is read"), which
are 10 of its ~130 answer tokens. ``lm_train.start_weight`` gives those steps a larger share
of the gradient. This continues the shipped ``lm/`` (the 7,000-step one: see below) for 1,000
caption-heavy stage-2 steps (the mixture of ``lm_cpu_caption_ft``) with the first 2 token steps
weighed ``START_WEIGHT`` times; the control arm is the same run at weight 1:

    hvla lm train --config experiments/lm_cpu_start_weight.py --tokens data/tokens10k \
        --workdir runs/lm_start_w4
    hvla lm train --config experiments/lm_cpu_start_weight.py --tokens data/tokens10k \
        --workdir runs/lm_start_w1 --set lm_train.start_weight=1.0

About 13 minutes each on the 2-core CPU with the cores free; resumes when killed.

``lm_train.init`` names the shipped ``lm/``. The runs in RESULTS.md started from the 7,000-step
model shipped until 2026-12-20 (``hvla_jax/assets/models/lm`` at commit ``ac31a7f``); since then
the shipped ``lm/`` is ``lm_cpu_caption_crop``'s run, so to repeat them check that folder out
from that commit and pass it with ``--set lm_train.init=DIR``.
"""

import dataclasses

from experiments.lm_cpu_caption_ft import get_config as _heavy

START_WEIGHT = 4.0


def get_config():
    cfg = _heavy()
    return dataclasses.replace(
        cfg,
        lm_train=dataclasses.replace(cfg.lm_train, init="hvla_jax/assets/models/lm",
                                     high_quality_steps=1000, start_weight=START_WEIGHT,
                                     caption_crop="random",  # as the 7,000-step lm/ was trained
                                     start_steps=2, checkpoint_every=250, keep_checkpoints=4,
                                     eval_every=500, caption_gain_clips=128),
    )  # fmt: skip
