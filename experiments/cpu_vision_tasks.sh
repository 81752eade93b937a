#!/usr/bin/env bash
# Pre-align the language model on the vision tasks' motions too (text only), then fit the
# vision adapter on it and evaluate both (RESULTS.md, "The vision tasks' motions in
# pre-alignment, and the frozen model alone": no change in success, a worse FID).
#
# The vision adapter trains cross-attention over a frozen language model. If that model has
# never seen "kick the ball" with a kick, the adapter alone must teach it the kick as well as
# where the ball is, and at CPU scale it learnt neither. So the training scenes' scripted
# motions, with their instructions as captions and no image, join the synthetic clips in the
# language model's caption-heavy stage; the held-out scenes stay out. The text alone cannot
# say where the object is: the image is still needed for that.
#
#   bash experiments/cpu_vision_tasks.sh          # about 45 min on the 2-core CPU; resumes
#
# Needs data/synth10k (hvla data synth --num-clips 10000 --seed 0 --out data/synth10k) and,
# for the text-to-motion table, the evaluator runs/evaluator_cpu (RESULTS.md, "Table (a) at
# lower temperatures"). Each step is skipped when its output exists.
set -euo pipefail
tok=hvla_jax/assets/models/tokenizer
lm=runs/lm_vision_tasks
adapter=runs/vision_vision_tasks
out=experiments/results/vision_tasks_pretrain
mkdir -p "$out"
[ -d data/vision/test ] || hvla vision data --out data/vision --train-scenes 250 --test-scenes 25
[ -f data/tokens10k_vision/info.json ] || hvla lm data --data data/synth10k \
  --data data/vision/train/motions --tokenizer $tok --out data/tokens10k_vision
# the 7,000-step lm/ continued for 1,000 caption-heavy steps, captions from the start (the
# config's init is the shipped lm/, which is that model only up to commit ac31a7f's tree: see
# experiments/lm_cpu_start_weight.py)
hvla lm train --config experiments/lm_cpu_caption_crop.py --tokens data/tokens10k_vision \
  --workdir $lm --no-progress
hvla vision train --config experiments/vision_cpu_objects.py --data data/vision --tokenizer $tok \
  --workdir $adapter --set vision_train.lm=$lm --no-progress
[ -f "$out/vision.json" ] || hvla eval vision --workdir $adapter --data data/vision \
  --tokenizer $tok --out "$out" --no-progress
if [ -d runs/evaluator_cpu ]; then
  for t in 0.7 1.0; do
    [ -f "$out/t2m_T$t/guidance.json" ] || python experiments/t2m_guidance_sweep.py \
      --evaluator runs/evaluator_cpu --data data/synth10k --model "vision_tasks=$lm:$tok" \
      --weights 1 --limit 256 --max-frames 88 --repeats 3 --temperature $t --out "$out/t2m_T$t"
  done
fi
