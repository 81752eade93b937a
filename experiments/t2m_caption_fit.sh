#!/usr/bin/env bash
# Issue 5, tier D: the shipped lm/ (captions cropped from the clip's start) against the same
# 7,000-step model continued with captions whole when they fit (experiments/lm_cpu_caption_fit.py),
# by the evaluator of "Captioned examples from the clip's start", at temperature 0.7: on the
# held-out clips' first 88 frames (the protocol of the earlier tables) and on whole clips (up
# to 200 frames, so that a caption's later clauses count). About 25 minutes on the 2-core CPU.
#   bash experiments/t2m_caption_fit.sh [RUNS_DIR] [LIMIT]
set -euo pipefail
R=${1:-runs}
LIMIT=${2:-256}
D=data/synth10k
M=hvla_jax/assets/models
OUT=experiments/results/lm_caption_fit
mkdir -p $OUT
[ -f $OUT/gains.json ] || hvla lm eval --workdir $R/lm_caption_fit --tokens data/tokens10k \
  --gains caption_to_motion/plain --gain-clips 256 --caption-crop fit --out $OUT/gains.json
# first 88 frames: the shipped row of "Captioned examples from the clip's start" (the same
# clips, captions and seeds) reproduces to the last digit, so only the new arm is scored
[ -f $OUT/frames88/guidance.json ] || python experiments/t2m_guidance_sweep.py \
  --evaluator $R/evaluator_cpu --data $D --model fit=$R/lm_caption_fit:$M/tokenizer --weights 1 \
  --limit "$LIMIT" --max-frames 88 --repeats 3 --temperature 0.7 --out $OUT/frames88
[ -f $OUT/frames200/guidance.json ] || python experiments/t2m_guidance_sweep.py \
  --evaluator $R/evaluator_cpu --data $D --model shipped=$M/lm:$M/tokenizer \
  --model fit=$R/lm_caption_fit:$M/tokenizer --weights 1 --limit "$LIMIT" --max-frames 200 \
  --repeats 3 --temperature 0.7 --out $OUT/frames200
