"""``vision_cpu_small`` that sees where every object is: per-kind position tokens, pretrained.

    hvla vision data --out data/vision --train-scenes 250 --test-scenes 25
    hvla vision train --config experiments/vision_cpu_objects.py --data data/vision \
        --tokenizer hvla_jax/assets/models/tokenizer --workdir runs/vision_cpu_objects
    hvla eval vision --workdir runs/vision_cpu_objects --data data/vision \
        --tokenizer hvla_jax/assets/models/tokenizer --out experiments/results/vision_cpu_objects

The same ViT as ``vision_cpu_small`` (96 px images, 12 px patches, width 128, 4 layers) with a
soft arg-max position head per object kind (presence and where: ``vision.position_objects``),
first trained alone for 1,500 steps of 64 mirrored-or-not images
(``vision_train.position_pretrain_steps``), then 800 answer steps of 8 examples as
``vision_cpu_small``. The cross-attention reads only the 6 per-kind position tokens (a
bottleneck: the image reaches the frozen language model as where each kind of object is), and
learns on tokens made from the recorded positions (teacher forcing 1.0); held-out evaluation
and generation make them from the head's prediction (``hvla eval vision``'s
``true_position`` column makes them from the recorded positions instead). Gates start at 0.5.
The language model is the shipped one (``hvla_jax/assets/models/lm``).
"""

import dataclasses

from experiments.vision_cpu_small import get_config as _small


def get_config():
    cfg = _small()
    return dataclasses.replace(
        cfg,
        vision=dataclasses.replace(cfg.vision, gate_init=0.5, position_head=True,
                                   position_objects=True, position_tokens=1,
                                   position_pool="attention", patch_tokens=False),
        vision_train=dataclasses.replace(cfg.vision_train, lm="hvla_jax/assets/models/lm",
                                         steps=2300, position_pretrain_steps=1500,
                                         position_pretrain_batch_size=64,
                                         position_teacher_p=1.0, eval_every=2300,
                                         checkpoint_every=250),
    )  # fmt: skip
