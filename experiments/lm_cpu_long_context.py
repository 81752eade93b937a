"""``lm_cpu_caption_crop`` with a context long enough for the vision tasks' whole motions.

A training row of ``seq_len`` tokens holds at most ``(seq_len - 96) / (2P + 3)`` token steps
of answer: 22 steps (4.4 s) at the CPU recipe's 384 for the compositional model (P = 5). The
vision tasks' scripted motions last up to 8 s (40 steps), and the part that makes a kick a
kick (the swing at the ball, after the walk to it) comes last. With captions cropped from
the clip's start, a model trained at 384 never sees it, and it ends every answer by 22 steps.
At 640 a row holds 41 steps (8.2 s), so the whole of every vision motion fits:

    hvla lm train --config experiments/lm_cpu_long_context.py --tokens data/tokens10k_vision \
        --workdir runs/lm_long_context

(``data/tokens10k_vision``: ``experiments/cpu_vision_tasks.sh``.) The 7,000-step ``lm/``
(``lm_cpu_start_weight``'s note on ``init``) continued for 1,000 caption-heavy steps, as
``runs/lm_vision_tasks`` but for the context; 8 rows of 640 tokens a step, 1.7 times the
tokens of 384. About 70 minutes on the 2-core CPU with the cores shared (2026-12-20); resumes
when killed. RESULTS.md, "A context that holds a whole vision motion".
"""

import dataclasses

from experiments.lm_cpu_caption_crop import get_config as _crop

SEQ_LEN = 640


def get_config():
    cfg = _crop()
    return dataclasses.replace(cfg, lm_train=dataclasses.replace(cfg.lm_train, seq_len=SEQ_LEN))
