#!/usr/bin/env bash
# Issue 5's table (a) with the longer recipe: the compositional model (the shipped tokenizer,
# tok_cpu_small at 4,000 steps; lm_cpu_long 2,500 steps then lm_cpu_caption_ft 500 steps: the
# shipped lm/ until 2026-12-18) against the whole-body-VQ GPT baseline made with the same recipe
# on its own tokens (tok_cpu_small_whole_body, 4,000 steps, same code budget), scored by the same
# frozen evaluator, without and with caption guidance. (About 1.5 h on a 2-core CPU; more when
# the compositional arm must be trained too.) The shipped lm/ since 2026-12-18 is that arm
# continued by experiments/lm_cpu_caption_ft_long.py (7,000 steps in all; RESULTS.md).
#   bash experiments/t2m_cpu_baseline_long.sh [RUNS_DIR] [LIMIT]
# Each step is skipped when its output exists, and each trainer resumes when killed.
set -euo pipefail
R=${1:-runs}
LIMIT=${2:-256}
D=data/synth10k
M=hvla_jax/assets/models
W=data/tokens10k_whole_body
K=data/tokens10k_shipped
[ -d $D ] || hvla data synth --num-clips 10000 --seed 0 --out $D
hvla eval train-evaluator --config experiments/evaluator_default.py --data $D --workdir $R/evaluator_cpu \
  --set width=128 --set batch_size=64 --set steps=1000 --set learning_rate=1e-3 \
  --set warmup_steps=50 --set eval_every=500 --no-progress
hvla tokenizer train --config experiments/tokenizer_cpu_small_whole_body.py --data $D \
  --workdir $R/tok_cpu_small_whole_body --set tokenizer_train.steps=4000 --no-progress
[ -f $W/info.json ] || hvla lm data --data $D --tokenizer $R/tok_cpu_small_whole_body --out $W --no-progress
hvla lm train --config experiments/lm_cpu_long.py --tokens $W --workdir $R/lm_cpu_long_whole_body --no-progress
hvla lm train --config experiments/lm_cpu_caption_ft.py --tokens $W \
  --set lm_train.init=$R/lm_cpu_long_whole_body --workdir $R/lm_ft_heavy_whole_body --no-progress
# the compositional arm, 3,000 steps (what lm_cpu_longer.sh trains as lm_ft_heavy)
[ -f $K/info.json ] || hvla lm data --data $D --tokenizer $M/tokenizer --out $K --no-progress
hvla lm train --config experiments/lm_cpu_long.py --tokens $K --workdir $R/lm_cpu_long --no-progress
hvla lm train --config experiments/lm_cpu_caption_ft.py --tokens $K \
  --set lm_train.init=$R/lm_cpu_long --workdir $R/lm_ft_heavy --no-progress
python experiments/t2m_guidance_sweep.py --evaluator $R/evaluator_cpu --data $D \
  --model parts=$R/lm_ft_heavy:$M/tokenizer \
  --model whole_body=$R/lm_ft_heavy_whole_body:$R/tok_cpu_small_whole_body \
  --weights 1 3 --limit "$LIMIT" --max-frames 88 --repeats 3 \
  --out experiments/results/t2m_cpu_baseline_long
