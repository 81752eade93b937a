"""Language-motion model training throughput: tokens/s and model-FLOPs utilisation.

    python experiments/bench_lm.py [--shape smollm2|smollm2_360m|gpu_medium|tiny] [--batch-size 32] [--seq-len 512]
        [--dtype bfloat16] [--impls xla,cudnn] [--out experiments/results/bench_lm.json]
    python experiments/bench_lm.py --devices 1,2,4,8 [--fsdp N]   # scaling over the GPUs

Times the jitted train step of :mod:`hvla_jax.lm.training` (AdamW, answer-only loss) on
packed random batches of the model's full vocabulary (SmolLM2-135M's shape grown by our
motion vocabulary, so the figures are what the pretrained start trains at), compile excluded,
median of timed blocks each ended by a device sync. FLOPs per token are analytic
(:mod:`hvla_jax.lm.flops`: 6 x matmul parameters + causal attention), so MFU = achieved
FLOP/s over the device's dense bf16 peak.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.lm_gpu_medium import get_config as _gpu_medium
from hvla_jax.config import LMConfig, LMTrainConfig
from hvla_jax.lm import flops as lm_flops
from hvla_jax.lm import model as lm_model
from hvla_jax.lm import runner
from hvla_jax.lm.runner import peak_flops
from hvla_jax.lm.training import init_state, make_optimizer, make_train_step

# SmolLM2's 49,152 text tokens + tags + 5 x 1024 codes + 256 track bins + time tokens
SMOLLM2_PLUS_MOTION = 49152 + 14 + 5 * 1024 + 256 + 601 + 301
SHAPES = {
    "smollm2": LMConfig(vocab_size=SMOLLM2_PLUS_MOTION),
    # SmolLM2-360M's shape: ~360M parameters with our vocabulary
    "smollm2_360m": LMConfig(
        vocab_size=SMOLLM2_PLUS_MOTION,
        d_model=960,
        n_layers=32,
        n_heads=15,
        n_kv_heads=5,
        d_ff=2560,
    ),
    # experiments/lm_gpu_medium.py's model with the shipped tokenizer's 7,420 ids: its step
    # alone, to set beside the training loop's rate (train/input_wait)
    "gpu_medium": dataclasses.replace(
        _gpu_medium().lm, vocab_size=7420, attention_impl="xla", dtype="float32"
    ),
    "tiny": LMConfig(vocab_size=2048, d_model=64, n_layers=2, n_heads=4, n_kv_heads=2, d_ff=128),
}


def packed_batch(rng, b: int, t: int, vocab: int, mean_len: int = 160) -> dict:
    """Random tokens packed as training batches are: segments of ~mean_len, answer mask on
    the second half of each segment."""
    tokens = rng.integers(0, vocab, size=(b, t + 1)).astype(np.int32)
    seg = np.zeros((b, t), np.int32)
    pos = np.zeros((b, t), np.int32)
    mask = np.zeros((b, t), np.int32)
    for row in range(b):
        used, s = 0, 0
        while used < t:
            n = min(int(rng.integers(mean_len // 2, mean_len * 3 // 2)), t - used)
            s += 1
            seg[row, used : used + n] = s
            pos[row, used : used + n] = np.arange(n)
            mask[row, used + n // 2 : used + n] = 1
            used += n
    return {"tokens": tokens[:, :-1], "targets": tokens[:, 1:], "segment_ids": seg,
            "positions": pos, "loss_mask": mask}  # fmt: skip


def bench(cfg: LMConfig, args, num_devices: int | None = None) -> dict:
    """One device (num_devices None), or a (data, fsdp) mesh of the first num_devices devices
    with --batch-size rows per device (weak scaling), sharded as ``hvla lm train`` shards."""
    n = num_devices or 1
    batch = args.batch_size * n
    fsdp = min(args.fsdp or n, n)
    tcfg = LMTrainConfig(batch_size=batch, seq_len=args.seq_len, fsdp=fsdp)
    tx = make_optimizer(tcfg)
    step = make_train_step(cfg, tx, remat=args.remat)
    rng = np.random.default_rng(0)
    host = [packed_batch(rng, batch, args.seq_len, cfg.vocab_size) for _ in range(2)]
    if num_devices is None:
        params = lm_model.init_params(cfg, jax.random.PRNGKey(0))
        state = init_state(params, tx, 0)
        batches = [{k: jnp.asarray(v) for k, v in h.items()} for h in host]
    else:
        abstract = jax.eval_shape(
            lambda: init_state(lm_model.init_params(cfg, jax.random.PRNGKey(0)), tx, 0)
        )
        mesh, shardings, put_batch = runner.sharding_plan(abstract, cfg, tcfg, n)
        state = jax.jit(
            lambda: init_state(lm_model.init_params(cfg, jax.random.PRNGKey(0)), tx, 0),
            out_shardings=shardings,
        )()
        batches = [put_batch(h) for h in host]
        step = runner.under_mesh(step, mesh)
    t0 = time.perf_counter()
    state, m = step(state, batches[0])
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(args.blocks):
        t0 = time.perf_counter()
        for i in range(args.steps):
            state, m = step(state, batches[i % 2])
        jax.block_until_ready(m)
        times.append((time.perf_counter() - t0) / args.steps)
    sec = float(np.median(times))
    tokens = batch * args.seq_len
    fpt = lm_flops.train_flops_per_token(cfg, args.seq_len, causal=True)
    peak = peak_flops()
    tps = tokens / sec
    return {
        "devices": n,
        "fsdp": fsdp if num_devices is not None else None,
        "attention_impl": cfg.attention_impl,
        "dtype": cfg.dtype,
        "params_M": lm_flops.num_params(cfg) / 1e6,
        "batch_size": batch,
        "seq_len": args.seq_len,
        "compile_s": compile_s,
        "step_ms": sec * 1e3,
        "tokens_per_s": tps,
        "train_flops_per_token": fpt,
        "tflops_per_s": tps * fpt / 1e12,
        "mfu": tps * fpt / peak / n if peak else None,
        "loss": float(m["loss"]),
    }


HBM_BYTES_PER_S = {"H100": 3.35e12, "H200": 4.8e12, "A100": 2.0e12}


def bench_decode(cfg: LMConfig, batch: int, new_tokens: int, prompt_len: int = 64) -> dict:
    """Per-token decode latency (prefill subtracted) against the memory-bandwidth floor: every
    step reads all weights and the KV cache written so far."""
    from hvla_jax.lm import decode

    params = lm_model.init_params(cfg, jax.random.PRNGKey(0))
    prompt = jnp.asarray(
        np.random.default_rng(0).integers(0, cfg.vocab_size, (batch, prompt_len)), jnp.int32
    )
    lengths = jnp.full((batch,), prompt_len, jnp.int32)

    def run(n):
        out = decode.generate(params, cfg, prompt, lengths, jax.random.PRNGKey(0), max_new_tokens=n)
        return jax.block_until_ready(out.tokens)

    for n in (1, new_tokens):
        run(n)  # compile
    t1 = min(_time(lambda: run(1)) for _ in range(3))
    tn = min(_time(lambda: run(new_tokens)) for _ in range(3))
    per_token = (tn - t1) / (new_tokens - 1)
    itemsize = jnp.dtype(cfg.param_dtype).itemsize
    weight_bytes = lm_flops.num_params(cfg) * itemsize
    mean_ctx = prompt_len + new_tokens / 2
    kv_bytes = (
        2
        * cfg.n_layers
        * batch
        * mean_ctx
        * cfg.n_kv_heads
        * cfg.dim_per_head
        * jnp.dtype(cfg.dtype).itemsize
    )
    kind = jax.devices()[0].device_kind
    bw = next((v for k, v in HBM_BYTES_PER_S.items() if k in kind), None)
    floor = (weight_bytes + kv_bytes) / bw if bw else None
    return {
        "batch": batch,
        "new_tokens": new_tokens,
        "prefill_plus_one_ms": t1 * 1e3,
        "per_token_ms": per_token * 1e3,
        "tokens_per_s": batch / per_token,
        "bandwidth_floor_ms": floor * 1e3 if floor else None,
        "weight_bytes": weight_bytes,
    }


def _time(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--shape", choices=sorted(SHAPES), default="smollm2")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--seq-len", type=int, default=512)
    p.add_argument("--dtype", default="bfloat16")
    p.add_argument("--impls", default="xla,cudnn")
    p.add_argument("--remat", action="store_true")
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--blocks", type=int, default=3)
    p.add_argument("--decode", action="store_true", help="also decode latency at batch 1 and 64")
    p.add_argument(
        "--devices",
        default=None,
        help="scaling: comma list of device counts (e.g. 1,2,4,8), each a sharded run with "
        "--batch-size rows per device; with several processes (jax.distributed), all devices",
    )
    p.add_argument("--fsdp", type=int, default=0, help="FSDP axis size (default: all devices)")
    p.add_argument("--out", default="experiments/results/bench_lm.json")
    args = p.parse_args()
    rows, decode_rows = [], []
    for impl in args.impls.split(","):
        if impl == "cudnn" and jax.default_backend() != "gpu":
            print("skipping cudnn: no GPU")
            continue
        cfg = dataclasses.replace(
            SHAPES[args.shape], attention_impl=impl, dtype=args.dtype, max_len=args.seq_len
        )
        counts = [None] if args.devices is None else [int(c) for c in args.devices.split(",")]
        for n in counts:
            if n is not None and n > jax.device_count():
                print(f"skipping {n} devices: {jax.device_count()} here")
                continue
            rows.append(bench(cfg, args, n))
            if jax.default_backend() == "gpu":
                rows[-1]["peak_bytes"] = jax.devices()[0].memory_stats().get("peak_bytes_in_use")
            print(rows[-1], flush=True)
        base = {r["attention_impl"]: r for r in rows if r["devices"] == 1}
        for r in rows:  # weak scaling: tokens/s per device against one device's
            b1 = base.get(r["attention_impl"])
            r["scaling_efficiency"] = (
                r["tokens_per_s"] / (r["devices"] * b1["tokens_per_s"]) if b1 else None
            )
    if args.decode:
        # 10 s of motion at 20 fps = 50 token steps x 5 parts + tags = 253 new tokens
        cfg = dataclasses.replace(SHAPES[args.shape], dtype=args.dtype, param_dtype=args.dtype,
                                  max_len=1024, attention_impl="xla")  # fmt: skip
        for b in (1, 64):
            decode_rows.append(bench_decode(cfg, b, 253))
            print(decode_rows[-1], flush=True)
    dev = jax.devices()[0]
    print(
        f"\n{dev.device_kind} ({jax.default_backend()}), {args.shape}, B={args.batch_size} L={args.seq_len}"
    )
    print(f"{'impl':6} {'dtype':9} {'devices':>7} {'batch':>6} {'step ms':>8} {'tokens/s':>10} "
          f"{'TFLOP/s':>8} {'MFU':>6} {'scaling':>7}")  # fmt: skip
    for r in rows:
        mfu = f"{r['mfu']:.1%}" if r["mfu"] is not None else "-"
        eff = f"{r['scaling_efficiency']:.0%}" if r["scaling_efficiency"] is not None else "-"
        print(f"{r['attention_impl']:6} {r['dtype']:9} {r['devices']:7d} {r['batch_size']:6d} "
              f"{r['step_ms']:8.1f} {r['tokens_per_s']:10.0f} {r['tflops_per_s']:8.1f} {mfu:>6} "
              f"{eff:>7}")  # fmt: skip
    out = {
        "date": datetime.date.today().isoformat(),
        "device": dev.device_kind,
        "backend": jax.default_backend(),
        "host": platform.node(),
        "shape": args.shape,
        "rows": rows,
        "decode": decode_rows,
    }
    for r in decode_rows:
        fl = f"{r['bandwidth_floor_ms']:.2f}" if r["bandwidth_floor_ms"] else "-"
        print(f"decode B={r['batch']:3d}: {r['per_token_ms']:.2f} ms/token (floor {fl} ms), "
              f"{r['tokens_per_s']:.0f} tokens/s, 10 s of motion in {r['prefill_plus_one_ms'] + 252 * r['per_token_ms']:.0f} ms")  # fmt: skip
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
