#!/usr/bin/env bash
# Does an adapter that starts as its language model keep what that model does, and does the
# image then add to it? (RESULTS.md, "An adapter that starts as its language model".)
#
#   bash experiments/cpu_vision_keep.sh     # about 75 min on the 2-core CPU; resumes
#
# Two adapters over the shipped lm/, each scored by `hvla eval vision` on the 200 held-out
# scenes (temperature 1, seed 0) beside the language model alone:
#   keep:        experiments/vision_cpu_keep.py (gates from 0, 400 answer steps at 3e-4)
#   keep_gate0:  vision_cpu_objects.py with gates from 0 only (800 answer steps at 1e-3)
# Needs data/vision (hvla vision data --out data/vision --train-scenes 250 --test-scenes 25).
set -euo pipefail
tok=hvla_jax/assets/models/tokenizer
[ -d data/vision/test ] || hvla vision data --out data/vision --train-scenes 250 --test-scenes 25
train_eval() {  # name, config, extra --set flags...
  local name=$1 config=$2; shift 2
  hvla vision train --config "$config" --data data/vision --tokenizer $tok \
    --workdir "runs/vision_$name" --no-progress "$@"
  local out=experiments/results/vision_$name
  [ -f "$out/vision.json" ] || hvla eval vision --workdir "runs/vision_$name" \
    --data data/vision --tokenizer $tok --out "$out" --no-progress
}
train_eval keep experiments/vision_cpu_keep.py
train_eval keep_gate0 experiments/vision_cpu_objects.py --set vision.gate_init=0.0
