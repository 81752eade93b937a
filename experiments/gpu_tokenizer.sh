#!/usr/bin/env bash
# The tokenizer's GPU runs (data, speed benchmark, training of both layouts, held-out eval),
# as sent to the device machine. Usage: bash experiments/gpu_tokenizer.sh STEPS [LAYOUTS]
# Results land in $OUT (or experiments/results/gpu when $OUT is unset).
set -euo pipefail
steps=${1:-2000}
layouts=${2:-parts}
out=${OUT:-experiments/results/gpu}
source experiments/gpu_preamble.sh
python3 -c "import flax, optax; print('flax', flax.__version__, 'optax', optax.__version__)"
stamp synth
[ -f /tmp/synth/info.json ] || python3 -m hvla_jax.cli data synth --num-clips 20000 --seed 0 \
  --out /tmp/synth --workers 16 2>&1 | grep -v "writing clips:"
stamp bench
python3 experiments/bench_tokenizer.py --data /tmp/synth --steps 10 --blocks 3 \
  --out "$out/bench_tokenizer.json"
for layout in ${layouts//,/ }; do
  stamp "train $layout"
  cfg=experiments/tokenizer_default.py
  [ "$layout" = whole_body ] && cfg=experiments/tokenizer_whole_body.py
  python3 -m hvla_jax.cli tokenizer train --config "$cfg" --data /tmp/synth --workdir "/tmp/tok${steps}_$layout" \
    --no-progress --set tokenizer_train.steps="$steps" --set tokenizer_train.eval_every="$steps" \
    --set tokenizer_train.log_every=500 --set tokenizer_train.warmup_steps=$((steps / 40))
  # (a split_param evaluation needs a tokenizer trained with tokenizer_train.split_key=split_param:
  # this one trained on split_random's train clips, most of split_param's test clips among them)
  for split in split_random; do
    stamp "eval $layout $split"
    python3 -m hvla_jax.cli tokenizer eval --workdir "/tmp/tok${steps}_$layout" --data /tmp/synth \
      --split test --split-key "$split" --limit 500 --out "$out/eval_${layout}_${split}.json"
  done
done
stamp done
