#!/usr/bin/env bash
# Issue 5's table (a) at CPU scale: the compositional model against the whole-body-VQ GPT
# baseline, same data (data/synth10k), same LM recipe (lm_cpu_small.py), same tokenizer budget
# (tokenizer_cpu_small*.py, 4,000 steps each), scored by one frozen evaluator.
#   bash experiments/t2m_cpu_baseline.sh [RUNS_DIR]      (about 1.5 h on a 2-core CPU)
# Each step is skipped when its output exists, and each trainer resumes when killed.
set -euo pipefail
R=${1:-runs}
D=data/synth10k
bash experiments/t2m_cpu_prepare.sh $R parts whole_body
hvla eval t2m --evaluator $R/evaluator_cpu --data $D --split test --limit 128 --max-frames 88 \
  --model parts=$R/lm_cpu_small:$R/tok_cpu_small \
  --model whole_body=$R/lm_cpu_small_whole_body:$R/tok_cpu_small_whole_body \
  --tiers D,T,S_n,D+T,D+S1SN --repeats 3 --out $R/t2m_cpu_baseline
