# Sourced by the device-call scripts (gpu_session.sh, gpu_lm.sh, gpu_tokenizer.sh) once they
# have set $out: the log to $out/log.txt as it goes (it comes back even if the call runs out of
# time), `stamp` for time-stamped stage lines, the carried wheels (.whl) installed when the
# machine lacks them, the checkout on PYTHONPATH, and which JAX and device the call got.
mkdir -p "$out"
exec > >(tee "$out/log.txt") 2>&1
export PYTHONUNBUFFERED=1
SECONDS=0
stamp() { echo "[$SECONDS s] $*"; }
if ! python3 -c "import tqdm, tensorboardX" 2>/dev/null; then
  python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl
  export PYTHONPATH=/tmp/site
fi
export PYTHONPATH=${PYTHONPATH:+$PYTHONPATH:}$PWD
python3 -c "import jax; print('jax', jax.__version__, jax.devices())"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null || true
