#!/usr/bin/env bash
# Issue 5's table (b) at CPU scale, the augmentation ablation: the same lm_cpu_small.py model
# and compute (700 steps) trained on the low-quality stage alone (every training clip, 30% of
# captions dropped, so uncaptioned motion teaches through the self-supervised subtasks), on
# the high-quality stage alone (captioned clips), and on both (500 + 200: runs/lm_cpu_small).
#   bash experiments/t2m_cpu_ablation.sh [RUNS_DIR]   (~1 h after t2m_cpu_baseline.sh, 2-core CPU)
# What it needs from t2m_cpu_baseline.sh (the data, the evaluator, the compositional tokenizer and
# its 500 + 200 model) is made here first when missing, with the same settings; each trainer
# resumes when killed and does nothing when its run is complete.
set -euo pipefail
R=${1:-runs}
D=data/synth10k
[ -d $D ] || hvla data synth --num-clips 10000 --seed 0 --out $D
hvla eval train-evaluator --config experiments/evaluator_default.py --data $D --workdir $R/evaluator_cpu \
  --set width=128 --set batch_size=64 --set steps=1000 --set learning_rate=1e-3 \
  --set warmup_steps=50 --set eval_every=500 --no-progress
hvla tokenizer train --config experiments/tokenizer_cpu_small.py --data $D \
  --workdir $R/tok_cpu_small --set tokenizer_train.steps=4000 --no-progress
[ -f data/tokens10k/info.json ] || hvla lm data --data $D --tokenizer $R/tok_cpu_small --out data/tokens10k
hvla lm train --config experiments/lm_cpu_small.py --tokens data/tokens10k --workdir $R/lm_cpu_small --no-progress
hvla lm train --config experiments/lm_cpu_small.py --tokens data/tokens10k --workdir $R/lm_cpu_small_lq \
  --set lm_train.low_quality_steps=700 --set lm_train.high_quality_steps=0 --no-progress
hvla lm train --config experiments/lm_cpu_small.py --tokens data/tokens10k --workdir $R/lm_cpu_small_hq \
  --set lm_train.low_quality_steps=0 --set lm_train.high_quality_steps=700 --no-progress
hvla eval t2m --evaluator $R/evaluator_cpu --data $D --split test --limit 128 --max-frames 88 \
  --model low_quality=$R/lm_cpu_small_lq:$R/tok_cpu_small \
  --model high_quality=$R/lm_cpu_small_hq:$R/tok_cpu_small \
  --model both=$R/lm_cpu_small:$R/tok_cpu_small --tiers D --repeats 3 --out $R/t2m_cpu_ablation
