"""The vision adapter over ``lm_gpu_medium``'s language model, for one GPU call.

    bash experiments/gpu_vision.sh     # the language model, this adapter and its evaluation

``vision_cpu_objects``'s recipe, which at CPU scale came nearest to using the image (RESULTS.md,
"Vision tasks at CPU scale"): the ViT of ``vision_cpu_small`` (96 px images in 12 px patches,
width 128, 4 layers) with a soft arg-max position head per object kind, trained alone first
(``position_pretrain_steps``), the cross-attention reading the 6 per-kind position tokens, on
recorded positions while training (teacher forcing 1.0), gates starting at 0.5. What changes is
the scale: the frozen model is ``lm_gpu_medium``'s (6 layers of width 384; a cross-attention
layer before every 2nd), bf16 with cuDNN attention, batch 32 (4 times the CPU runs') for 3,000
answer steps after 1,500 position steps of 64 images, on ``gpu_vision.sh``'s 1,000 training
scenes a task (four times the CPU data's 250). ``vision_train.lm`` is set by the script.
"""

import dataclasses

from experiments.lm_gpu_medium import get_config as _lm
from experiments.vision_cpu_objects import get_config as _objects


def get_config():
    objects = _objects()
    return dataclasses.replace(
        _lm(),
        vision=dataclasses.replace(objects.vision, cross_every=2),
        vision_train=dataclasses.replace(objects.vision_train, lm="", steps=4500,
                                         position_pretrain_steps=1500, batch_size=32,
                                         eval_every=4500, checkpoint_every=500,
                                         log_every=100),
    )  # fmt: skip
