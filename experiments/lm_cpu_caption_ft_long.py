"""The 3,000-step caption-heavy model (``lm_cpu_caption_ft``, ``runs/lm_ft_heavy``: the shipped
``lm/`` until 2026-12-18) continued for 4,000 more caption-heavy stage-2 steps (the result,
7,000 steps in all, is the shipped ``lm/`` since 2026-12-18), so that it has seen about as many examples as the whole-body
baseline of table (a) saw in its 3,000 steps (a packed batch holds 17.4 compositional examples
against 39.7 whole-body ones): does the compositional model read captions once it has seen as
many? (RESULTS.md, "Table (a) again".) About 50 min on the 2-core CPU
(1.3 steps/s, cores otherwise free); resumes when killed.

    hvla lm train --config experiments/lm_cpu_caption_ft_long.py --tokens data/tokens10k \
        --workdir runs/lm_ft_heavy_long --set lm_train.init=runs/lm_ft_heavy
"""

import dataclasses

from experiments.lm_cpu_caption_ft import get_config as _heavy


def get_config():
    cfg = _heavy()
    return dataclasses.replace(
        cfg,
        lm_train=dataclasses.replace(cfg.lm_train, init="runs/lm_ft_heavy", high_quality_steps=4000,
                                     checkpoint_every=500, keep_checkpoints=10, eval_every=500),
    )  # fmt: skip
