"""Packing that keeps the example a row had no room for (``lm_train.packing="carry"``).

Until 2026-12-21 a packed row discarded the example that did not fit its remaining space, and
the next row drew afresh. A long example is more often the one that does not fit, so long
examples were under-sampled: on the shipped model's stage-2 data 85% of the drawn examples
under 64 tokens were kept, 55% of those of 192 tokens or more. ``"carry"`` opens the next row
with it (a batch discards at most its last row's leftover). This arm is
``lm_cpu_caption_crop`` (the shipped ``lm/``: the 7,000-step model continued for 1,000
caption-heavy steps with ``"drop"``) with ``"carry"``, from the same 7,000-step model; the
shipped ``lm/`` is its control:

    mkdir -p runs/lm7000 && git archive ac31a7f hvla_jax/assets/models/lm | tar -x -C runs/lm7000 --strip-components=4
    hvla lm train --config experiments/lm_cpu_packing_carry.py --tokens data/tokens10k \\
        --workdir runs/lm_packing_carry

About 15 minutes on the 2-core CPU with the cores free; resumes when killed.
"""

import dataclasses

from experiments.lm_cpu_caption_crop import get_config as _crop


def get_config():
    cfg = _crop()
    return dataclasses.replace(
        cfg, lm_train=dataclasses.replace(cfg.lm_train, init="runs/lm7000", packing="carry")
    )
