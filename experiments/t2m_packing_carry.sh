#!/usr/bin/env bash
# Issue 5: the shipped lm/ (packed rows drop the example that does not fit) against the same
# 7,000-step model continued with lm_train.packing="carry" (experiments/lm_cpu_packing_carry.py):
# prompt-swap gains of every condition kind, held-out answer loss, and tier D at temperature
# 0.7 and 1 by the evaluator of "Captioned examples from the clip's start". About 30 minutes on the
# 2-core CPU.
#   bash experiments/t2m_packing_carry.sh [RUNS_DIR] [LIMIT]
set -euo pipefail
R=${1:-runs}
LIMIT=${2:-256}
D=data/synth10k
M=hvla_jax/assets/models
OUT=experiments/results/lm_packing_carry
mkdir -p $OUT
# what it needs, each skipped or resumed when done: the 7,000-step model it starts from, the
# carry arm, and the evaluator of the earlier tables
[ -f $R/lm7000/config.json ] || { mkdir -p $R/lm7000 && git archive ac31a7f hvla_jax/assets/models/lm | tar -x -C $R/lm7000 --strip-components=4; }
hvla lm train --config experiments/lm_cpu_packing_carry.py --tokens data/tokens10k \
  --set lm_train.init=$R/lm7000 --workdir $R/lm_packing_carry --no-progress
hvla eval train-evaluator --config experiments/evaluator_default.py --data $D --workdir $R/evaluator_cpu \
  --set width=128 --set batch_size=64 --set steps=1000 --set learning_rate=1e-3 \
  --set warmup_steps=50 --set eval_every=500 --no-progress
for arm in shipped carry; do
  w=$M/lm
  [ $arm = carry ] && w=$R/lm_packing_carry
  [ -f $OUT/gains_$arm.json ] || hvla lm eval --workdir $w --tokens data/tokens10k \
    --gains default --gain-clips 256 --caption-crop start --packing carry --out $OUT/gains_$arm.json
done
# the shipped row (same clips, captions and seeds) is that of "Captioned examples from the
# clip's start", reproduced to the last digit, so only the new arm is scored
[ -f $OUT/T0.7/guidance.json ] || python experiments/t2m_guidance_sweep.py \
  --evaluator $R/evaluator_cpu --data $D --model carry=$R/lm_packing_carry:$M/tokenizer --weights 1 \
  --limit "$LIMIT" --max-frames 88 --repeats 3 --temperature 0.7 --out $OUT/T0.7
# and at temperature 1 (the shipped row: "Captioned examples from the clip's start")
[ -f $OUT/T1.0/guidance.json ] || python experiments/t2m_guidance_sweep.py \
  --evaluator $R/evaluator_cpu --data $D --model carry=$R/lm_packing_carry:$M/tokenizer --weights 1 \
  --limit "$LIMIT" --max-frames 88 --repeats 3 --temperature 1.0 --out $OUT/T1.0
