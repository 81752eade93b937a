"""Do a crop's tracks in the crop's own axes teach the model to follow a <Track>?

Before 2026-12-24 ``tasks.crop`` left a cropped clip's tracks in the whole clip's first-frame
axes, while the crop's tokens decode facing +x: every track example of a crop after a turn
was rotated against its motion. This continues the shipped ``lm/`` (its own recipe,
``lm_cpu_caption_crop``: ``seq_len`` 384, captions from the clip's start, "drop" packing) for
500 stage-2 steps with the four track families weighing most of the mixture. The two arms
differ only in the token dataset: one built with ``headings.npy`` (crops turned into their own
axes), one the same folder without it (the old crops):

    hvla lm data --data data/synth10k --tokenizer hvla_jax/assets/models/tokenizer --out data/tokens10k
    cp -r data/tokens10k data/tokens10k_old && rm data/tokens10k_old/headings.npy
    hvla lm train --config experiments/lm_cpu_track_crop.py --tokens data/tokens10k \
        --workdir runs/lm_track_new
    hvla lm train --config experiments/lm_cpu_track_crop.py --tokens data/tokens10k_old \
        --workdir runs/lm_track_old

Scored by ``hvla eval t2m --tiers D,Tr,D+Tr`` (RESULTS.md, "Tracks of cropped clips"). About
4 minutes each on the 2-core CPU with the cores free (252 and 257 s on 2026-12-24); resumes
when killed.
"""

import dataclasses

from experiments.lm_cpu_caption_crop import get_config as _shipped
from hvla_jax import tasks

TRACK_FAMILIES = ("track_to_motion", "motion_to_track", "track_caption_to_motion",
                  "state_track_caption_to_motion")  # fmt: skip
TRACK_WEIGHT = 8.0


def get_config():
    cfg = _shipped()
    mixture = tuple(
        (f, TRACK_WEIGHT if f in TRACK_FAMILIES else w) for f, w in tasks.DEFAULT_MIXTURE
    )
    return dataclasses.replace(
        cfg,
        lm_train=dataclasses.replace(cfg.lm_train, init="hvla_jax/assets/models/lm",
                                     low_quality_steps=0, high_quality_steps=500,
                                     mixture=mixture, checkpoint_every=250, eval_every=500),
    )  # fmt: skip
