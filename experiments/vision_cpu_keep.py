"""``vision_cpu_objects`` made to keep what its language model does: gates from 0, answers slower.

    hvla vision train --config experiments/vision_cpu_keep.py --data data/vision \
        --tokenizer hvla_jax/assets/models/tokenizer --workdir runs/vision_keep
    hvla eval vision --workdir runs/vision_keep --data data/vision \
        --tokenizer hvla_jax/assets/models/tokenizer --out experiments/results/vision_keep

At CPU scale the frozen language model alone (``hvla eval vision``'s ``language_model``
column) succeeds about twice as often as the ``vision_cpu_objects`` adapter made from it
(RESULTS.md, "The adapter takes away from its language model"). This recipe starts the
adapted model as exactly that model (``vision.gate_init`` 0: every cross-attention and its
feed-forward add nothing at step 0) and moves it less: 400 answer steps of 8 at a peak of
3e-4 (``vision_train.answer_learning_rate``) instead of 800 at 1e-3. The position
pretraining (1,500 steps of 64 images at 1e-3) is unchanged, so the encoder sees as well as
before. The language model is the shipped one (``hvla_jax/assets/models/lm``). About 25 min on
the 2-core CPU, most of it the pretraining (`experiments/cpu_vision_keep.sh` runs it with its twin and evaluates both).
"""

import dataclasses

from experiments.vision_cpu_objects import get_config as _objects


def get_config():
    cfg = _objects()
    return dataclasses.replace(
        cfg,
        vision=dataclasses.replace(cfg.vision, gate_init=0.0),
        vision_train=dataclasses.replace(cfg.vision_train, steps=1900, answer_learning_rate=3e-4,
                                         eval_every=1900),
    )  # fmt: skip
