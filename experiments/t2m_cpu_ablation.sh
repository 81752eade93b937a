#!/usr/bin/env bash
# Issue 5's table (b) at CPU scale, the augmentation ablation: the same lm_cpu_small.py model
# and compute (700 steps) trained on the low-quality stage alone (every training clip, 30% of
# captions dropped, so uncaptioned motion teaches through the self-supervised subtasks), on
# the high-quality stage alone (captioned clips), and on both (500 + 200: runs/lm_cpu_small).
#   bash experiments/t2m_cpu_ablation.sh [RUNS_DIR]   (~1 h after t2m_cpu_baseline.sh, 2-core CPU)
# What it shares with t2m_cpu_baseline.sh (the data, the evaluator, the compositional tokenizer
# and its 500 + 200 model) is made first by t2m_cpu_prepare.sh when missing.
set -euo pipefail
R=${1:-runs}
D=data/synth10k
bash experiments/t2m_cpu_prepare.sh $R parts
hvla lm train --config experiments/lm_cpu_small.py --tokens data/tokens10k --workdir $R/lm_cpu_small_lq \
  --set lm_train.low_quality_steps=700 --set lm_train.high_quality_steps=0 --no-progress
hvla lm train --config experiments/lm_cpu_small.py --tokens data/tokens10k --workdir $R/lm_cpu_small_hq \
  --set lm_train.low_quality_steps=0 --set lm_train.high_quality_steps=700 --no-progress
hvla eval t2m --evaluator $R/evaluator_cpu --data $D --split test --limit 128 --max-frames 88 \
  --model low_quality=$R/lm_cpu_small_lq:$R/tok_cpu_small \
  --model high_quality=$R/lm_cpu_small_hq:$R/tok_cpu_small \
  --model both=$R/lm_cpu_small:$R/tok_cpu_small --tiers D --repeats 3 --out $R/t2m_cpu_ablation
