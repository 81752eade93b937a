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
