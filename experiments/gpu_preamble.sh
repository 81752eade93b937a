# Sourced by the device-call scripts (gpu_session.sh, gpu_lm.sh, gpu_tokenizer.sh) once they
# have set $out: the log to $out/log.txt as it goes (it comes back even if the call runs out of
# time), `stamp` for time-stamped stage lines, the carried wheels (.whl) installed when the
# machine lacks them, the checkout on PYTHONPATH, and which JAX and device the call got.
mkdir -p "$out"
exec > >(tee "$out/log.txt") 2>&1
export PYTHONUNBUFFERED=1
SECONDS=0
stamp() { echo "[$SECONDS s] $*"; }
# run_capped CAP CMD...: CMD under a wall-clock cap of CAP whole seconds (SIGINT, then SIGKILL
# 20 s later). Returns 124 whenever the cap ended it: when CMD left on the INT (a training run
# stops with `hvla: interrupted`) and when it had to be killed at the cap's SIGKILL (an INT
# that arrives during an XLA compilation is seen only after it; timeout then exits 137, as
# the vision adapter did on an H200 on 2026-12-25). Either way the run resumes from its last
# periodic checkpoint in the next call. A kill before the cap's own (an OOM kill) stays 137.
# Otherwise CMD's own exit status.
run_capped() {
  local cap=$1 t0=$SECONDS rc
  shift
  timeout --signal=INT --kill-after=20 "$cap" "$@"
  rc=$?
  if [ $rc = 137 ] && (( SECONDS - t0 >= cap + 19 )); then rc=124; fi
  return $rc
}
if ! python3 -c "import tqdm, tensorboardX" 2>/dev/null; then
  python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl
  export PYTHONPATH=/tmp/site
fi
export PYTHONPATH=${PYTHONPATH:+$PYTHONPATH:}$PWD
python3 -c "import jax; print('jax', jax.__version__, jax.devices())"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null || true
