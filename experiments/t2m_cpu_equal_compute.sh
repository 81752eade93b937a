#!/usr/bin/env bash
# Issue 5's table (a) at equal compute, with captioned examples cropped from the clip's start
# (lm_train.caption_crop="start", the default since 2026-12-20): the compositional model trained
# from nothing with the whole-body baseline's recipe and step count (lm_cpu_long 2,500 steps,
# then lm_cpu_caption_ft 500 steps: 3,000 steps of 8 x 384 tokens, the baseline's tokens), on the
# shipped tokenizer's codes, then scored by the evaluator of "Captioned examples from the clip's
# start" at temperatures 0.5, 0.7 and 1.0 (the baseline's rows: "Table (a) at lower
# temperatures"). About 1 h on the 2-core CPU.
#   bash experiments/t2m_cpu_equal_compute.sh [RUNS_DIR] [LIMIT]
# Each step is skipped when its output exists, and each trainer resumes when killed.
set -euo pipefail
R=${1:-runs}
LIMIT=${2:-256}
D=data/synth10k
M=hvla_jax/assets/models
K=data/tokens10k
OUT=experiments/results/t2m_cpu_equal_compute
[ -d $D ] || hvla data synth --num-clips 10000 --seed 0 --out $D
[ -d $R/evaluator_cpu/checkpoints ] || hvla eval train-evaluator --config experiments/evaluator_default.py \
  --data $D --workdir $R/evaluator_cpu --set width=128 --set batch_size=64 --set steps=1000 \
  --set learning_rate=1e-3 --set warmup_steps=50 --set eval_every=500 --no-progress
[ -f $K/info.json ] || hvla lm data --data $D --tokenizer $M/tokenizer --out $K --no-progress
hvla lm train --config experiments/lm_cpu_long.py --tokens $K --workdir $R/lm_scratch_start --no-progress
hvla lm train --config experiments/lm_cpu_caption_ft.py --tokens $K \
  --set lm_train.init=$R/lm_scratch_start --workdir $R/lm_scratch_start_ft --no-progress
mkdir -p $OUT
[ -f $OUT/gains.json ] || hvla lm eval --workdir $R/lm_scratch_start_ft --tokens $K \
  --gains caption_to_motion/plain --gain-clips 256 --out $OUT/gains.json
for T in 0.7 1.0 0.5; do
  [ -f $OUT/T$T/guidance.json ] || python experiments/t2m_guidance_sweep.py --evaluator $R/evaluator_cpu \
    --data $D --model parts_scratch=$R/lm_scratch_start_ft:$M/tokenizer --weights 1 \
    --limit "$LIMIT" --max-frames 88 --repeats 3 --temperature $T --out $OUT/T$T
done
