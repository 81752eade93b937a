#!/usr/bin/env bash
# One arm of issue 5's table (a) at GPU scale, in one device call: the tokens, the language model
# (experiments/lm_gpu_medium.py, the same config and steps for both arms) and its params-only
# export in 15 MiB tar parts under $OUT, to be scored on a CPU with the evaluator of the CPU
# tables. Logged to $OUT/log.txt as it goes.
#   bash experiments/gpu_lm.sh ARM        (ARM: parts | whole_body)
#   parts: the shipped tokenizer (hvla_jax/assets/models/tokenizer)
#   whole_body: tokenizer_cpu_small_whole_body.py trained here for 4,000 steps (as the CPU
#     baseline's), exported beside the model; its training comes on top of the data's
#     (134 s for 10,000 clips on an H200 before the fixed-batch encoding), so give it a lower
#     TRAIN_CAP, or a second call on the warm machine, for the whole 6,000 steps
# Put it back together on the CPU:
#   cat lm_ARM.tar.part* | tar -x -C runs/   (runs/export_lm_ARM, runs/export_tok_whole_body)
# TRAIN_CAP (seconds, default 420) stops the LM's training, which resumes from its last
# checkpoint (every 1,000 steps) in the next call on a warm machine (/tmp survives there);
# the export is then of the last checkpoint. LM_SETS="--set k=v ..." goes to training.
# CLIPS (default 10,000, as data/synth10k, whose held-out clips the CPU scoring reads): the
# synthetic clips made here (seed 0). A larger set begins with data/synth10k's clips, under the
# same splits (checked on 20,000 on 2026-12-25), so its models are scored on data/synth10k too.
# A dry run on a CPU: CPU=1 (the LM in float32 with XLA attention, 20 + 20 steps, 200 clips).
set -uo pipefail
arm=${1:?usage: gpu_lm.sh parts|whole_body}
[[ $arm == parts || $arm == whole_body ]] || { echo "gpu_lm.sh: ARM must be parts or whole_body, got '$arm'" >&2; exit 2; }
out=${OUT:-experiments/results/gpu_lm}
tmp=${TMPDIR_LM:-/tmp}
source experiments/gpu_preamble.sh
hvla() { python3 -m hvla_jax.cli "$@"; }
clips=${CLIPS:-10000} tok_steps=4000 lm_sets=() workers=16
if [ "${CPU:-0}" != 0 ]; then
  clips=200 tok_steps=20 workers=2
  lm_sets=(--set lm.attention_impl=xla --set lm.dtype=float32 --set lm_train.low_quality_steps=20
           --set lm_train.high_quality_steps=20 --set lm_train.eval_every=20 --set lm_train.log_every=10
           --set lm_train.checkpoint_every=20 --set lm_train.batch_size=4 --set lm_train.caption_gain_clips=4
           --set lm_train.data_workers=1)
fi
read -r -a extra_sets <<< "${LM_SETS:-}"
D=$tmp/synth$clips
stamp "synth $clips clips"
[ -f "$D/info.json" ] || hvla data synth --num-clips "$clips" --seed 0 --out "$D" --workers "$workers" \
  2>&1 | grep -v "writing clips:"
tok=hvla_jax/assets/models/tokenizer
if [ "$arm" = whole_body ]; then
  tok=$tmp/tok_cpu_small_whole_body_$clips
  stamp "tokenizer whole_body ($tok_steps steps)"
  hvla tokenizer train --config experiments/tokenizer_cpu_small_whole_body.py --data "$D" \
    --workdir "$tok" --set tokenizer_train.steps="$tok_steps" --no-progress --no-eval || exit 1
fi
T=$tmp/tokens_${arm}_$clips
stamp "tokens ($tok)"
[ -f "$T/info.json" ] || hvla lm data --data "$D" --tokenizer "$tok" --out "$T" --no-progress || exit 1
W=$tmp/lm_gpu_${arm}_$clips
stamp "lm train ($W)"
run_capped "${TRAIN_CAP:-420}" \
  python3 -m hvla_jax.cli lm train --config experiments/lm_gpu_medium.py --tokens "$T" --workdir "$W" \
  --no-progress "${lm_sets[@]}" "${extra_sets[@]}"
rc=$?
if [ $rc = 124 ]; then stamp "lm train stopped by TRAIN_CAP: it resumes from its last checkpoint next call"
elif [ $rc != 0 ]; then stamp "lm train FAILED (exit $rc)"; fi
[ -f "$W/eval.json" ] && cp "$W/eval.json" "$out/eval_lm_$arm.json"
stamp "export"
E=$tmp/x_$arm
rm -rf "$E" "$out/lm_$arm.tar.part"*
mkdir -p "$E"
hvla export --workdir "$W" --out "$E/export_lm_$arm" || { stamp "export FAILED"; exit 1; }
[ "$arm" = whole_body ] && { hvla export --workdir "$tok" --out "$E/export_tok_whole_body" || exit 1; }
tar -cf - -C "$E" . | split -b 15M -d - "$out/lm_$arm.tar.part"
stamp "export: $(ls "$out"/lm_"$arm".tar.part* | wc -l) parts of $(du -sh "$E" | cut -f1)"
stamp done
