#!/usr/bin/env bash
# Issue 7 at GPU scale, in one or two device calls on one warm machine: a language model of
# experiments/lm_gpu_medium.py pre-aligned on the synthetic clips and on the vision training
# scenes' scripted motions (text only, as experiments/cpu_vision_tasks.sh does at CPU scale),
# then the vision adapter of experiments/vision_gpu_medium.py over it, then `hvla eval vision`
# on the held-out scenes, and a params-only export of both into $OUT (15 MiB tar parts, about
# 50 MB) for scoring again on a CPU: cat vision_gpu.tar.part* | tar -x -C runs/X. Logged to $OUT/log.txt as it goes.
#   bash experiments/gpu_vision.sh
# Each stage is skipped when its output exists in $TMPDIR_VISION (default /tmp), which a warm
# machine keeps between calls: LM_CAP and ADAPTER_CAP (seconds; default 330 and 240) stop the
# language model's and the adapter's training, which resume from their last checkpoints in the
# next call. LM_SETS and AD_SETS add arguments to each, as in gpu_lm.sh (e.g.
# LM_SETS="--set lm_train.seq_len=640"). SCENES (default 1000) is the training scenes per task
# (8 tasks); the held-out
# scenes are `hvla vision data`'s 25 per task of the seed-0 scene seeds, as data/vision's.
# The head camera renders with EGL (MUJOCO_GL=egl): if the GPU host cannot, the call stops at
# that stage with the renderer's error. A dry run on a CPU: CPU=1 (200 clips, 4 scenes a task,
# 20 + 20 LM steps and 20 adapter steps, float32 with XLA attention).
set -uo pipefail
out=${OUT:-experiments/results/gpu_vision}
tmp=${TMPDIR_VISION:-/tmp}
source experiments/gpu_preamble.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
hvla() { python3 -m hvla_jax.cli "$@"; }
clips=10000 scenes=${SCENES:-1000} test_scenes=25 workers=16 lm_sets=() ad_sets=()
if [ "${CPU:-0}" != 0 ]; then
  clips=200 scenes=4 test_scenes=2 workers=2
  lm_sets=(--set lm.attention_impl=xla --set lm.dtype=float32 --set lm_train.low_quality_steps=20
           --set lm_train.high_quality_steps=20 --set lm_train.eval_every=20 --set lm_train.log_every=10
           --set lm_train.checkpoint_every=20 --set lm_train.batch_size=4 --set lm_train.caption_gain_clips=4
           --set lm_train.data_workers=1)
  ad_sets=(--set lm.attention_impl=xla --set lm.dtype=float32 --set vision_train.steps=20
           --set vision_train.position_pretrain_steps=10 --set vision_train.batch_size=4
           --set vision_train.eval_every=20 --set vision_train.log_every=10 --set vision_train.checkpoint_every=10)
fi
# LM_SETS / AD_SETS: extra arguments for the two trainings, "--set k=v ..." as in gpu_lm.sh
read -r -a extra <<< "${LM_SETS:-}"
lm_sets+=("${extra[@]}")
read -r -a extra <<< "${AD_SETS:-}"
ad_sets+=("${extra[@]}")
tok=hvla_jax/assets/models/tokenizer
D=$tmp/synth$clips V=$tmp/vision_$scenes T=$tmp/tokens_vision_$scenes
L=$tmp/lm_gpu_vision_$scenes A=$tmp/adapter_gpu_vision_$scenes
if [ -n "${LM:-}" ]; then
  L=$LM A=$tmp/adapter_gpu_vision_${scenes}_$(basename "$LM")
  [ -d "$L/checkpoints" ] || [ -f "$L/config.json" ] || { stamp "LM=$L: no language model work directory there"; exit 1; }
fi
ldconfig -p 2>/dev/null | grep -q libEGL || stamp "warning: ldconfig lists no libEGL (see the GL loaders above)"
stamp "synth $clips clips"
[ -n "${LM:-}" ] || [ -f "$D/info.json" ] || hvla data synth --num-clips "$clips" --seed 0 --out "$D" --workers "$workers" \
  2>&1 | grep -v "writing clips:"
stamp "vision data ($scenes training scenes a task, $test_scenes held out)"
if [ ! -f "$V/test/instructions.jsonl" ]; then
  hvla vision data --out "$V" --train-scenes "$scenes" --test-scenes "$test_scenes" \
    --workers "$workers" --no-progress || { stamp "vision data FAILED (MUJOCO_GL=$MUJOCO_GL)"; exit 1; }
fi
stamp "tokens (synthetic clips + the training scenes' motions)"
[ -n "${LM:-}" ] || [ -f "$T/info.json" ] || hvla lm data --data "$D" --data "$V/train/motions" --tokenizer $tok \
  --out "$T" --no-progress || exit 1
stamp "lm train ($L)"
if [ -z "${LM:-}" ] && [ ! -f "$L/eval.json" ]; then
  run_capped "${LM_CAP:-330}" python3 -m hvla_jax.cli lm train \
    --config experiments/lm_gpu_medium.py --tokens "$T" --workdir "$L" --no-progress "${lm_sets[@]}"
  rc=$?
  [ $rc = 124 ] && { stamp "lm train stopped by LM_CAP: it resumes next call"; exit 0; }
  [ $rc != 0 ] && { stamp "lm train FAILED (exit $rc)"; exit 1; }
fi
stamp "adapter train ($A)"
if [ ! -f "$A/eval.json" ]; then
  run_capped "${ADAPTER_CAP:-240}" python3 -m hvla_jax.cli vision train \
    --config experiments/vision_gpu_medium.py --data "$V" --tokenizer $tok --workdir "$A" \
    --set vision_train.lm="$L" --no-progress "${ad_sets[@]}"
  rc=$?
  [ $rc = 124 ] && { stamp "adapter train stopped by ADAPTER_CAP: it resumes next call"; exit 0; }
  [ $rc != 0 ] && { stamp "adapter train FAILED (exit $rc)"; exit 1; }
fi
stamp "eval vision"
[ -f "$out/vision.json" ] || hvla eval vision --workdir "$A" --data "$V" --tokenizer $tok \
  --out "$out" --no-progress
stamp "export"
E=$tmp/x_vision_$scenes
rm -rf "$E" "$out/vision_gpu.tar.part"*
mkdir -p "$E"
# the adapter export holds no frozen copy: it points at the language model's export beside it
hvla export --workdir "$L" --out "$E/export_lm_vision" \
  && hvla export --workdir "$A" --out "$E/export_adapter" --lm "$E/export_lm_vision" \
  || { stamp "export FAILED"; exit 1; }
tar -cf - -C "$E" . | split -b 15M -d - "$out/vision_gpu.tar.part"
stamp "export: $(ls "$out"/vision_gpu.tar.part* | wc -l) parts of $(du -sh "$E" | cut -f1)"
(( $(ls "$out" | wc -l) > 8 )) && stamp "WARNING: $out holds more than the 8 files a call returns"
stamp done
