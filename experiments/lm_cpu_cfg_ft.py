"""The caption-heavy fine-tune of ``lm_cpu_caption_ft`` (the shipped lm/) with a tenth of the
captioned prompts' captions emptied (``lm_train.caption_blank = 0.1``), so that the prompt with
its caption emptied, which classifier-free caption guidance extrapolates from, is a prompt
the model was trained on.

    hvla lm train --config experiments/lm_cpu_cfg_ft.py --tokens data/tokens10k \
        --workdir runs/lm_cpu_cfg_ft --set lm_train.init=runs/lm_cpu_long
    hvla eval t2m ... --model cfg=runs/lm_cpu_cfg_ft:TOKENIZER --guidance 2

RESULTS.md ("Caption guidance") compares it with the shipped model at several guidance weights.
"""

import dataclasses

from experiments.lm_cpu_caption_ft import get_config as _heavy

CAPTION_BLANK = 0.1


def get_config():
    cfg = _heavy()
    return dataclasses.replace(
        cfg, lm_train=dataclasses.replace(cfg.lm_train, caption_blank=CAPTION_BLANK)
    )
