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
# (device calls return at most 8 files, no more than 2 folders deep).
set -uo pipefail
stages=${1:-train}
train_s=${2:-420}
out=${OUT:-experiments/results/gpu}
mkdir -p "$out"
exec > >(tee "$out/log.txt") 2>&1
export PYTHONUNBUFFERED=1
SECONDS=0
stamp() { echo "[$SECONDS s] $*"; }
python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl
export PYTHONPATH=/tmp/site:$PWD
export MUJOCO_GL=egl
# A warm machine keeps /tmp between calls: a resumed train stage then loads its epoch's
# compiled program instead of compiling it again (ppo._fixed_randomization keeps it the same).
export JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache
python3 -c "import jax, mujoco, brax; print('jax', jax.__version__, 'mujoco', mujoco.__version__, 'brax', brax.__version__, jax.devices())"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
wd=/tmp/controller
mkdir -p $wd
[ -f runs/gpu/controller.tar ] && tar -xf runs/gpu/controller.tar -C $wd && stamp "restored workdir: $(ls $wd/checkpoints 2>/dev/null | tr '\n' ' ')"
[ -f runs/gpu/references.tar ] && tar -xf runs/gpu/references.tar -C $wd && stamp "restored references"
# Two files (each call may return files of at most 16 MiB): the checkpoints, and the
# retargeted reference clips once they exist.
snapshot() {
  tar -cf /tmp/controller.tar -C $wd --exclude=tb --exclude=references . && mv /tmp/controller.tar "$out/controller.tar"
  [ -d $wd/references ] && [ ! -f "$out/references.tar" ] && tar -cf "$out/references.tar" -C $wd references
  true
}
# Shorter epochs than the config (a checkpoint every ~4M env steps) for time-boxed calls.
sets=(--set motions.retarget_batch=256 --set ppo.num_evals=50)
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
  # lengths padded to multiples of 100 frames: two compiled shapes (100 and 200 frames)
  timeout "${RETARGET_CAP:-150}" python3 experiments/bench_retarget.py --num-clips 256 --batch-size 128 \
    --bucket 100 --out "$out/retarget_gpu.json"
fi
if [[ $stages == *train* ]]; then
  # DEADLINE (seconds since the script started) caps the train stage, e.g. DEADLINE=540.
  [ -n "${DEADLINE:-}" ] && train_s=$(( DEADLINE - SECONDS < train_s ? DEADLINE - SECONDS : train_s ))
  stamp "train (at most $train_s s)"
  (while sleep 60; do snapshot; done) &
  snap=$!
  timeout --signal=INT --kill-after=20 "$train_s" python3 -m hvla_jax.cli controller train \
    --config experiments/controller_default.py --workdir $wd "${sets[@]}"
  stamp "train exited $?"
  kill $snap 2>/dev/null
  snapshot
  stamp "workdir: $(ls $wd/checkpoints 2>/dev/null | tr '\n' ' ')"
fi
if [[ $stages == *eval* ]]; then
  stamp eval
  timeout "${EVAL_CAP:-240}" python3 -m hvla_jax.cli controller eval --workdir $wd --out "$out/controller_eval.json"
fi
stamp done
