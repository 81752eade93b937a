"""``vision_cpu_objects`` without the gated feed-forwards: the cross-attention alone.

    hvla vision train --config experiments/vision_cpu_xattn_only.py --data data/vision \
        --tokenizer hvla_jax/assets/models/tokenizer --workdir runs/vision_xattn_only
    hvla eval vision --workdir runs/vision_xattn_only --data data/vision \
        --tokenizer hvla_jax/assets/models/tokenizer --out experiments/results/vision_xattn_only

The adapters of ``vision_cpu_objects`` and ``vision_cpu_keep`` lower the held-out answer loss
through their feed-forwards, which read only the sequence (their cross-attention gates stay
near 0 or the image gain does), and in doing so retrain the frozen model's text-to-motion
mapping: they succeed about half as often as the model alone (RESULTS.md, "An adapter that
starts as its language model"). Here ``vision.cross_mlp`` is false: whatever the adapter
changes is read from the six per-kind position tokens (attention over tokens that vary
little between scenes can still act as a transform of the text). Gates start at 0.5 (from 0 the
attention gates never open), the rest as ``vision_cpu_objects``. About 30 min on the 2-core
CPU (40 with the cores shared).
"""

import dataclasses

from experiments.vision_cpu_objects import get_config as _objects


def get_config():
    cfg = _objects()
    return dataclasses.replace(cfg, vision=dataclasses.replace(cfg.vision, cross_mlp=False))
