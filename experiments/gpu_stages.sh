#!/usr/bin/env bash
# GPU work for one device call, by stage, logged to $OUT/log.txt as it goes.
#   bash experiments/gpu_stages.sh STAGES TRAIN_SECONDS
# STAGES: comma list of stream (time to the first frame and real-time factor of streaming
# generation, alone and into physics, experiments/bench_stream.py; STREAM_GEN=0 or
# STREAM_PHYSICS=0 skips one, STREAM_CAP caps each), vision (fine-tuning
# throughput, experiments/bench_vision.py, SmolLM2 shape, bf16), bench (env steps/s, ours vs
# Playground's G1 joystick at 1024/4096/8192, or $BENCH_BATCHES, capped at $BENCH_CAP s),
# retarget (retargeting frames/s, experiments/bench_retarget.py, capped at $RETARGET_CAP s),
# train (Brax PPO, experiments/controller_default.py, for at most TRAIN_SECONDS or until
# $DEADLINE, then stopped; it resumes from its last checkpoint next call), eval (held-out MJX
# + CPU-MuJoCo metrics, capped at $EVAL_CAP s).
# The work directory travels between calls as one tar file: it is read from
# runs/gpu/controller.tar when carried there and written to $OUT/controller.tar every minute
# (device calls return at most 8 files, no more than 2 folders deep): config, layout,
# TensorBoard logs and the latest checkpoint only (with its optimizer state ~10 MB of the
# default networks; all three orbax keeps would pass the 16 MiB a returned file may have).
# Carry: the tracked tree (~30 MB), .whl (~30 MB) and runs/gpu/controller.tar (~9 MB) pass
# the 64 MiB a call may carry together. For a resumed train-only call, move pyopengl-*.whl and
# glfw-*.whl out of .whl (to a folder git ignores or outside the checkout) and run with
# MUJOCO_GL=disable: 62.9 MiB on 2026-12-24, and 0.3 MiB over the limit by that evening, as
# the tree grew; `python experiments/slim_playground_wheel.py` takes 4.9 MB out of Playground's
# wheel (three robots' terrain textures nothing here reads). The retargeted references (12 MB)
# do not fit, so each call retargets again (~40 s on the H200, compile included).
set -uo pipefail
stages=${1:-train}
train_s=${2:-420}
out=${OUT:-experiments/results/gpu}
mkdir -p "$out"
exec > >(tee "$out/log.txt") 2>&1
export PYTHONUNBUFFERED=1
SECONDS=0
stamp() { echo "[$SECONDS s] $*"; }
# SKIP_WHEELS=1: the Python already has MuJoCo, MJX and Brax (a dry run on a CPU machine)
if [ "${SKIP_WHEELS:-0}" != 1 ]; then
  python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl
  export PYTHONPATH=/tmp/site:$PWD
else
  export PYTHONPATH=$PWD
fi
# MUJOCO_GL=disable for a call carrying no PyOpenGL wheel (mujoco imports it for egl)
export MUJOCO_GL=${MUJOCO_GL:-egl}
# A warm machine keeps /tmp between calls: a resumed train stage then loads its epoch's
# compiled program instead of compiling it again (ppo._fixed_randomization keeps it the same).
export JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache
python3 -c "import jax, mujoco, brax; print('jax', jax.__version__, 'mujoco', mujoco.__version__, 'brax', brax.__version__, jax.devices())"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
wd=/tmp/controller
mkdir -p $wd
[ -f runs/gpu/controller.tar ] && tar -xf runs/gpu/controller.tar -C $wd && stamp "restored workdir: $(ls $wd/checkpoints 2>/dev/null | tr '\n' ' ')"
[ -f runs/gpu/references.tar ] && tar -xf runs/gpu/references.tar -C $wd && stamp "restored references"
# Two files (each call may return files of at most 16 MiB): the work directory (its latest
# checkpoint), and the retargeted reference clips once they exist. Each is written to a
# temporary file beside it and renamed over it, so $OUT never holds half a tar.
snapshot() {
  local members=() f latest tmp="$out/controller.tar.tmp$BASHPID"
  for f in "$wd"/*; do
    case ${f##*/} in references|checkpoints|*.tmp*) ;; *) members+=("${f##*/}") ;; esac
  done
  latest=$(ls "$wd/checkpoints" 2>/dev/null | grep -E '^[0-9]+$' | sort -n | tail -1)
  [ -n "$latest" ] && members+=("checkpoints/$latest")
  if [ ${#members[@]} -gt 0 ]; then
    if tar -cf "$tmp" -C "$wd" "${members[@]}"; then
      mv -f "$tmp" "$out/controller.tar"
      (( $(stat -c %s "$out/controller.tar") > 16 * 1024 * 1024 )) && stamp "WARNING: controller.tar is over 16 MiB: it will not come back"
    else
      rm -f "$tmp"
    fi
  fi
  if [ -d "$wd/references" ] && [ ! -f "$out/references.tar" ]; then
    tmp="$out/references.tar.tmp$BASHPID"
    if tar -cf "$tmp" -C "$wd" references; then mv -f "$tmp" "$out/references.tar"; else rm -f "$tmp"; fi
  fi
  true
}
# Snapshots every minute until TERM; a TERM stops it between snapshots or after the one in
# progress (it waits for its tar), so no tar of it outlives `kill; wait`.
snapshot_loop() {
  stop=0 nap=
  trap 'stop=1; [ -n "$nap" ] && kill "$nap" 2>/dev/null' TERM
  while [ "$stop" = 0 ]; do
    sleep 60 & nap=$!
    wait "$nap"; nap=
    [ "$stop" = 0 ] && snapshot && stamp "gpu $(nvidia-smi --query-gpu=utilization.gpu,memory.used,clocks.sm,power.draw --format=csv,noheader)"
  done
}
# Shorter epochs than the config (a checkpoint every ~4M env steps) for time-boxed calls, and
# no in-training evaluation: on the H200 (2026-12-24) Brax's evaluator took ~140 s to compile
# and compiled again (~110 s) after the first epoch (on the CPU too: BENCHMARKS.md), the
# training epoch ~105 s: two thirds of a 10-minute call. The eval stage (or `hvla controller
# eval`) measures the held-out clips. EXTRA_SETS="--set ppo.log_training_metrics=true" logs
# the training rollouts' episode length, reward and clip-end share each epoch (a learning
# curve without evals), but its host callback keeps the epoch out of the compilation cache:
# a warm machine's next call then compiles it again (~2 minutes).
sets=(--set motions.retarget_batch=256 --set ppo.num_evals=50 --set ppo.run_evals=false)
# CONTROLLER_CONFIG / EXTRA_SETS: another experiment file and more overrides, e.g. a CPU dry
# run of the whole stage: SKIP_WHEELS=1 CONTROLLER_CONFIG=experiments/controller_ci_tiny.py
# EXTRA_SETS="--set ppo.num_evals=3 --set ppo.num_timesteps=3072" (word-split, no quoting)
config=${CONTROLLER_CONFIG:-experiments/controller_default.py}
read -r -a extra <<< "${EXTRA_SETS:-}"
sets+=("${extra[@]}")
if [[ $stages == *stream* ]]; then
  # generation on the GPU, decoding as chunks arrive; then the same into CPU-MuJoCo physics
  stamp "streaming generation"
  m=hvla_jax/assets/models
  # STREAM_CAP caps each of the two runs; STREAM_PHYSICS=0 skips the physics one.
  if [ "${STREAM_GEN:-1}" != 0 ]; then
    timeout "${STREAM_CAP:-120}" python3 experiments/bench_stream.py --lm $m/lm --tokenizer $m/tokenizer \
      --chunks 1 5 10 --repeats 3 --out "$out/bench_stream_gpu.json"
  fi
  if [ "${STREAM_PHYSICS:-1}" != 0 ]; then
    timeout "${STREAM_CAP:-120}" python3 experiments/bench_stream.py --lm $m/lm --tokenizer $m/tokenizer \
      --controller $m/controller --chunks 1 5 --repeats 2 --out "$out/bench_stream_physics_gpu.json"
  fi
fi
if [[ $stages == *vision* ]]; then
  stamp "vision fine-tuning throughput"
  timeout 150 python3 experiments/bench_vision.py --shape smollm2 --batch-size 32 --seq-len 256 \
    --dtype bfloat16 --impls xla,cudnn --cross-every 3 --out "$out/bench_vision_gpu.json"
fi
if [[ $stages == *bench* ]]; then
  stamp bench
  timeout "${BENCH_CAP:-420}" python3 experiments/bench_env.py --batch-sizes ${BENCH_BATCHES:-1024 4096 8192} \
    --steps 50 --repeats 2 --out "$out/bench_env_gpu.json"
fi
if [[ $stages == *retarget* ]]; then
  stamp "retargeting throughput"
  # every clip (2-10 s at 20 fps) padded to 200 frames: one compiled shape (two shapes of
  # 256 clips ran past caps of 110 s and 170 s on 2026-12-24, printing nothing)
  timeout "${RETARGET_CAP:-150}" python3 experiments/bench_retarget.py --num-clips 256 --batch-size 128 \
    --bucket 200 --out "$out/retarget_gpu.json"
fi
if [[ $stages == *train* ]]; then
  # DEADLINE (seconds since the script started) caps the train stage, e.g. DEADLINE=540.
  [ -n "${DEADLINE:-}" ] && train_s=$(( DEADLINE - SECONDS < train_s ? DEADLINE - SECONDS : train_s ))
  if (( train_s < 1 )); then
    stamp "train skipped: no time left before DEADLINE"  # (timeout 0 would mean no limit)
  else
    stamp "train (at most $train_s s)"
    snapshot_loop &
    snap=$!
    timeout --signal=INT --kill-after=20 "$train_s" python3 -m hvla_jax.cli controller train \
      --config "$config" --workdir $wd "${sets[@]}" &
    trainer=$!
    # every thread's Python stack 15 s before the stop (the CLI dumps them on SIGUSR1): where a
    # run that stopped reporting is. Sent to timeout's child only (a SIGUSR1 kills timeout
    # itself, which then never stops the trainer); a TERM ends the wait before it, quietly.
    dog=
    if (( train_s > 30 )); then
      (
        nap=
        trap '[ -n "$nap" ] && kill "$nap" 2>/dev/null; exit 0' TERM
        sleep $(( train_s - 15 )) >/dev/null 2>&1 & nap=$!
        wait "$nap"
        pkill -USR1 -P "$trainer"
      ) &
      dog=$!
    fi
    wait $trainer
    stamp "train exited $?"
    kill $snap $dog 2>/dev/null; wait $snap $dog 2>/dev/null
    snapshot
    stamp "workdir: $(ls $wd/checkpoints 2>/dev/null | tr '\n' ' ')"
  fi
fi
if [[ $stages == *eval* ]]; then
  stamp eval
  timeout "${EVAL_CAP:-240}" python3 -m hvla_jax.cli controller eval --workdir $wd --out "$out/controller_eval.json"
fi
stamp done
