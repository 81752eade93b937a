"""Captioned examples from the whole clip when they fit (``lm_train.caption_crop="fit"``).

``caption_crop="start"`` crops every clip longer than 22 token steps (``seq_len`` 384 holds 22
steps of the longest subtask, an occluded motion in and the motion out) to its first steps, so
the later clauses of a long clip's caption ("runs ahead, then crouches down") describe motion
the example no longer has: 22% of the synthetic training clips lose a whole captioned segment
this way. A caption-to-motion example of a whole clip (up to 50 steps) is at most about 290
tokens, so it fits. This arm is ``lm_cpu_caption_crop`` (the shipped ``lm/``: the 7,000-step
model continued for 1,000 caption-heavy steps with ``"start"``) with ``"fit"`` instead, from the
same 7,000-step model; the shipped ``lm/`` is its control:

    mkdir -p runs/lm7000 && git archive ac31a7f hvla_jax/assets/models/lm | tar -x -C runs/lm7000 --strip-components=4
    hvla lm train --config experiments/lm_cpu_caption_fit.py --tokens data/tokens10k \
        --workdir runs/lm_caption_fit

About 15 minutes on the 2-core CPU with the cores free; resumes when killed.
"""

import dataclasses

from experiments.lm_cpu_caption_crop import get_config as _crop


def get_config():
    cfg = _crop()
    return dataclasses.replace(
        cfg, lm_train=dataclasses.replace(cfg.lm_train, init="runs/lm7000", caption_crop="fit")
    )
