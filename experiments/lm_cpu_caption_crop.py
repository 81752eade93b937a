"""Crop captioned examples from the clip's start (``lm_train.caption_crop="start"``).

The compositional model's context holds 22 token steps of answer (``seq_len`` 384), so two
thirds of the synthetic clips (up to 50 steps) are cropped, at a random step, and the crop
keeps the whole clip's caption: most caption-to-motion examples pair a caption with a motion
that starts mid-caption. The whole-body baseline (1 id per step) holds 57 steps and is never
cropped, and ``hvla eval t2m`` scores every model on the clips' first 88 frames. This arm
continues the 7,000-step ``lm/`` like ``lm_cpu_start_weight`` (see its note on ``init``) for
1,000 caption-heavy stage-2 steps, with captioned examples made from the clip's first steps;
that run's weight-1 arm is the control:

    hvla lm train --config experiments/lm_cpu_caption_crop.py --tokens data/tokens10k \
        --workdir runs/lm_caption_crop

About 13 minutes on the 2-core CPU with the cores free; resumes when killed. Its run is the
shipped ``lm/`` since 2026-12-20.
"""

import dataclasses

from experiments.lm_cpu_start_weight import get_config as _start


def get_config():
    cfg = _start()
    return dataclasses.replace(
        cfg,
        # packing="drop": as the shipped run was packed (before lm_train.packing existed)
        lm_train=dataclasses.replace(
            cfg.lm_train, start_weight=1.0, caption_crop="start", packing="drop"
        ),  # fmt: skip
    )
