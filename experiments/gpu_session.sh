#!/usr/bin/env bash
# One device call's worth of GPU work, logged to $OUT/log.txt as it goes (the log comes back
# even if the call runs out of time). Usage: bash experiments/gpu_session.sh TOKENIZER_STEPS
#   1. tokenizer: train + held-out eval of both layouts (parts, whole_body) on 20k synthetic clips
#   2. LM: the cuDNN-vs-XLA attention test, and training throughput (SmolLM2 shape, bf16)
#   3. tokenizer speed benchmark (both layouts, both stream implementations)
# STREAM_IMPL (vmap, einsum or auto; unset: the config's, see below) and TRAIN_SETS ("--set k=v
# ...") go to training.
# PROBE=1 first runs experiments/probe_xla_memory.py (the compiled programs' memory, largest
# buffers). LAYOUTS="parts" trains one layout only; LM_BENCH=0 / TOK_BENCH=0 skip steps 2 / 3; TRAIN_CAP
# (seconds) stops a layout's training, which resumes from its last checkpoint (every 1,000
# steps) in the next call on a warm machine (/tmp survives there, $OUT does not). Training runs
# no held-out eval of its own (--no-eval): on an H100 (2026-12-24) the one at its last step
# compiled a program per clip-length bucket, each asking for ~101 GiB (XLA's warnings), and
# was still at it when TRAIN_CAP stopped the call; `hvla tokenizer eval` follows instead.
set -uo pipefail
steps=${1:-6000}
out=${OUT:-experiments/results/gpu}
source experiments/gpu_preamble.sh
if [ "${EXPORT:-0}" != 0 ] && [ "$(echo ${LAYOUTS:-parts whole_body} | wc -w)" != 1 ]; then
  echo "EXPORT=1: set LAYOUTS to one layout (each export is ~4 files of the 8 a call returns)" >&2
  exit 2
fi
stamp synth
[ -f /tmp/synth/info.json ] || python3 -m hvla_jax.cli data synth --num-clips 20000 --seed 0 \
  --out /tmp/synth --workers 16 2>&1 | grep -v "writing clips:"
# EXPORT=1: after each layout's training (finished or stopped by TRAIN_CAP), `hvla export` its
# latest checkpoint (params, codebooks, feature statistics; no optimizer state: ~50 MB for
# tokenizer_default.py against the checkpoint's ~150 MB) into $OUT as a tar in 15 MiB parts
# (a call returns at most 8 files of at most 16 MiB each, log.txt one of them, so one layout
# a call). Put it back together and score it on the CPU:
#   cat tok_parts.tar.part* | tar -x -C runs/ && hvla tokenizer eval --workdir runs/export_parts ...
export_parts() {
  [ "${EXPORT:-0}" != 0 ] || return 0
  local w=/tmp/tok_$1 e=/tmp/export_$1
  [ -d "$w/checkpoints" ] || { stamp "export $1: no checkpoint"; return 0; }
  rm -rf "$e" "$out/tok_$1.tar.part"*
  if python3 -m hvla_jax.cli export --workdir "$w" --out "$e" \
    && tar -cf - -C /tmp "export_$1" | split -b 15M -d - "$out/tok_$1.tar.part"; then
    stamp "export $1: $(ls "$out"/tok_"$1".tar.part* | wc -l) parts of $(du -sh "$e" | cut -f1)"
  else
    stamp "export $1 FAILED"
  fi
}
# the returned files: at most 8 (log.txt one of them); with EXPORT=1 one layout, no benches
files_check() {
  (( $(ls "$out" | wc -l) > 8 )) && stamp "WARNING: $out holds $(ls "$out" | wc -l) files, more than the 8 a call returns"
  true
}
if [ "${PROBE:-0}" != 0 ]; then
  # what XLA allocates for the train step and the eval programs, and the largest buffers with
  # the HLO that defines each (the H100 warned of 61 GiB for the parts train step on
  # 2026-12-25 and ~101 GiB for the whole-body eval on 2026-12-24); PROBE_SETS="--set
  # tokenizer.stream_impl=einsum" tests the grouped-convolution lead (RESULTS.md)
  stamp "xla memory probe"
  read -r -a probe_sets <<< "${PROBE_SETS:-}"
  timeout "${PROBE_CAP:-400}" python3 experiments/probe_xla_memory.py --config experiments/tokenizer_default.py \
    --config experiments/tokenizer_whole_body.py --programs train,eval --dump /tmp/xla_dump \
    "${probe_sets[@]}" --out "$out/probe_xla_memory.json"
fi
# STREAM_IMPL: unset, each config's own tokenizer.stream_impl (tokenizer_default.py: einsum,
# tokenizer_whole_body.py: vmap); vmap or einsum, that one for every layout; auto, both timed
# on the first layout (a short bench_tokenizer.py, ~1 min), the faster for that layout only
# (the same network either way: a resumed run may switch, the config check leaves it out)
first=$(echo ${LAYOUTS:-parts whole_body} | cut -d' ' -f1)
impl=${STREAM_IMPL:-}
if [ "$impl" = auto ]; then
  stamp "stream impl bench ($first)"
  timeout 240 python3 experiments/bench_tokenizer.py --data /tmp/synth --layouts "$first" \
    --steps 10 --blocks 3 --encode-batches 2 --out "$out/bench_tokenizer_$first.json"
  impl=$(python3 -c "import json,sys; r=json.load(open(sys.argv[1]))['rows']; print(min(r, key=lambda x: x['step_ms'])['stream_impl'])" \
    "$out/bench_tokenizer_$first.json" 2>/dev/null || echo "")
  stamp "stream_impl for $first: ${impl:-as configured}"
fi
# TRAIN_SETS: "--set k=v --set k=v" (split on spaces: write lists without them, [1.0,3.0])
read -r -a train_sets <<< "${TRAIN_SETS:-}"
for layout in ${LAYOUTS:-parts whole_body}; do
  stamp "train $layout"
  cfg=experiments/tokenizer_default.py
  [ "$layout" = whole_body ] && cfg=experiments/tokenizer_whole_body.py
  impl_sets=()
  if [ -n "$impl" ] && { [ "${STREAM_IMPL:-}" != auto ] || [ "$layout" = "$first" ]; }; then
    impl_sets=(--set tokenizer.stream_impl="$impl")
  fi
  timeout --signal=INT --kill-after=20 "${TRAIN_CAP:-100000}" \
    python3 -m hvla_jax.cli tokenizer train --config "$cfg" --data /tmp/synth --workdir "/tmp/tok_$layout" \
    --no-progress --no-eval --set tokenizer_train.steps="$steps" \
    --set tokenizer_train.log_every=1000 --set tokenizer_train.warmup_steps=$((steps / 40)) \
    "${impl_sets[@]}" "${train_sets[@]}" \
    || { stamp "train $layout stopped ($?): it resumes next call"; export_parts "$layout"; continue; }
  export_parts "$layout"
  # (a split_param evaluation needs a tokenizer trained with tokenizer_train.split_key=split_param:
  # this one trained on split_random's train clips, most of split_param's test clips among them)
  for split in split_random; do
    stamp "eval $layout $split"
    python3 -m hvla_jax.cli tokenizer eval --workdir "/tmp/tok_$layout" --data /tmp/synth \
      --split test --split-key "$split" --limit 500 --out "$out/eval_${layout}_${split}.json"
  done
done
if [ "${LM_BENCH:-1}" != 0 ]; then
stamp "lm cudnn test"
JAX_PLATFORMS=cuda timeout 120 python3 -m pytest -q -p no:cacheprovider tests/test_lm_model.py -m gpu 2>&1 | tail -5
stamp "lm bench 135M"
timeout 150 python3 experiments/bench_lm.py --shape smollm2 --batch-size 32 --seq-len 512 --decode --out "$out/bench_lm.json"
stamp "lm bench 360M"
timeout 100 python3 experiments/bench_lm.py --shape smollm2_360m --batch-size 32 --seq-len 512 --out "$out/bench_lm_360m.json"
fi
if [ "${TOK_BENCH:-1}" != 0 ]; then
stamp "tokenizer bench"
python3 experiments/bench_tokenizer.py --data /tmp/synth --steps 10 --blocks 3 --out "$out/bench_tokenizer.json"
fi
files_check
stamp done
