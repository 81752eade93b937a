#!/usr/bin/env bash
# Does the CPU-scale model read its prompt, and what makes it read captions? (RESULTS.md,
# "Does the model read its prompt?"). Needs data/synth10k and $R/evaluator_cpu
# (experiments/t2m_cpu_prepare.sh makes both); tokenises the clips with the shipped tokenizer
# into data/tokens10k_shipped (the runs of 2026-12-17 read the same tokens as data/tokens10k).
#   bash experiments/lm_cpu_longer.sh [RUNS_DIR]      (about 1.7 h on a 2-core CPU)
set -euo pipefail
R=${1:-runs}
T=hvla_jax/assets/models/tokenizer
mkdir -p experiments/results/t2m_cpu_longer
K=data/tokens10k_shipped
[ -f $K/info.json ] || hvla lm data --data data/synth10k --tokenizer $T --out $K --no-progress
# the 700-step model these runs are compared with (lm_cpu_small on the same tokens; it was the
# shipped lm/ until 2026-12-17, when the caption-heavy model below replaced it)
hvla lm train --config experiments/lm_cpu_small.py --tokens $K --workdir $R/lm_cpu_700 --no-progress
hvla lm eval --workdir $R/lm_cpu_700 --tokens $K --batches 4 --seq-len 384 \
  --out experiments/results/t2m_cpu_longer/lm_eval_shipped_700.json
hvla lm train --config experiments/lm_cpu_long.py --tokens $K --workdir $R/lm_cpu_long --no-progress
python experiments/lm_gains_over_training.py --workdir $R/lm_cpu_long --tokens $K \
  --out experiments/results/lm_gains_long
ft() { hvla lm train --config experiments/lm_cpu_caption_ft.py --tokens $K \
  --set lm_train.init=$R/lm_cpu_long --workdir "$@" --no-progress; }
ft $R/lm_ft_heavy
ft $R/lm_ft_caption --set 'lm_train.mixture=[["caption_to_motion",1.0]]'
ft $R/lm_ft_default --set 'lm_train.mixture=[]'
for m in lm_ft_heavy lm_ft_caption lm_ft_default; do
  hvla lm eval --workdir $R/$m --tokens $K --batches 4 --seq-len 384 \
    --out experiments/results/t2m_cpu_longer/lm_eval_$m.json
done
hvla eval t2m --evaluator $R/evaluator_cpu --data data/synth10k --split test --limit 128 --max-frames 88 \
  --model shipped_700=$R/lm_cpu_700:$T --model long_2500=$R/lm_cpu_long:$T \
  --model default_ft_3000=$R/lm_ft_default:$T --model caption_ft_3000=$R/lm_ft_caption:$T \
  --model heavy_ft_3000=$R/lm_ft_heavy:$T --tiers D --repeats 3 --out experiments/results/t2m_cpu_longer
