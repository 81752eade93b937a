#!/usr/bin/env bash
# What the CPU-scale t2m tables share: the 10,000 synthetic clips, the frozen evaluator, and for
# each arm its tokenizer (4,000 steps), its tokens and its lm_cpu_small.py model (500 + 200).
#   bash experiments/t2m_cpu_prepare.sh RUNS_DIR ARM...   (ARM: parts | whole_body)
# Used by t2m_cpu_baseline.sh (both arms) and t2m_cpu_ablation.sh (parts). Each step is
# skipped when its output exists, and each trainer resumes when killed and does nothing when
# its run is complete.
set -euo pipefail
R=${1:?usage: t2m_cpu_prepare.sh RUNS_DIR ARM... (ARM: parts | whole_body)}
shift
for arm in "$@"; do  # before any training, so a misspelt arm costs nothing
  [[ $arm == parts || $arm == whole_body ]] ||
    { echo "t2m_cpu_prepare.sh: unknown arm '$arm' (expected parts or whole_body)" >&2; exit 2; }
done
D=data/synth10k
[ -d $D ] || hvla data synth --num-clips 10000 --seed 0 --out $D
hvla eval train-evaluator --config experiments/evaluator_default.py --data $D --workdir $R/evaluator_cpu \
  --set width=128 --set batch_size=64 --set steps=1000 --set learning_rate=1e-3 \
  --set warmup_steps=50 --set eval_every=500 --no-progress
for arm in "$@"; do
  if [[ $arm == whole_body ]]; then v=_whole_body; else v=""; fi
  hvla tokenizer train --config experiments/tokenizer_cpu_small$v.py --data $D \
    --workdir $R/tok_cpu_small$v --set tokenizer_train.steps=4000 --no-progress
  [ -f data/tokens10k$v/info.json ] || hvla lm data --data $D --tokenizer $R/tok_cpu_small$v --out data/tokens10k$v
  hvla lm train --config experiments/lm_cpu_small.py --tokens data/tokens10k$v \
    --workdir $R/lm_cpu_small$v --no-progress
done
