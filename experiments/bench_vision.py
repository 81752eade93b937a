"""Vision fine-tuning throughput: examples/s, tokens/s and model-FLOPs utilisation.

    python experiments/bench_vision.py --shape cpu_small --batch-size 16 --seq-len 256   # CPU
    python experiments/bench_vision.py --shape smollm2 --batch-size 32 --seq-len 256 \
        --dtype bfloat16 --cross-every 3                                                # one GPU

Times the jitted train step of :mod:`hvla_jax.vision.training` (frozen language model, AdamW
on the ViT and the gated cross-attention layers) on random tokens and random 96 px images,
compile excluded, median of timed blocks each ended by a device sync. Model FLOPs are
analytic: the frozen language model costs 4 x its matmul parameters per token (forward, and
the backward pass to the activations only: ``stop_gradient`` leaves its weight gradients
uncomputed) plus 3 x its causal attention's forward; the adapter 6 x its matmul parameters per token it
touches (cross-attention queries/outputs and feed-forward per sequence token, keys/values per
visual token per layer, the ViT per visual token). MFU = that over the device's dense bf16 peak.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from hvla_jax.config import LMConfig, VisionConfig, VisionTrainConfig
from hvla_jax.lm import flops as lm_flops
from hvla_jax.lm import model as lm_model
from hvla_jax.lm.runner import peak_flops
from hvla_jax.vision import model as vm
from hvla_jax.vision import training as vt

SMOLLM2_PLUS_MOTION = 49152 + 14 + 5 * 1024 + 256 + 601 + 301
SHAPES = {
    "smollm2": (LMConfig(vocab_size=SMOLLM2_PLUS_MOTION), VisionConfig()),
    "cpu_small": (
        LMConfig(vocab_size=10_900, d_model=192, n_layers=3, n_heads=4, n_kv_heads=2, d_ff=512),
        VisionConfig(image_size=96, patch_size=12, d_model=128, n_layers=4, n_heads=4, d_ff=384),
    ),
}


def adapter_flops_per_example(cfg: LMConfig, vcfg: VisionConfig, seq_len: int) -> float:
    """6 x matmul parameters x tokens touched, for the ViT and the cross-attention layers."""
    d, dv, nv = cfg.d_model, vcfg.d_model, vcfg.num_patches
    groups = cfg.n_layers // vcfg.cross_every
    f = vcfg.cross_d_ff or cfg.d_ff
    per_tok = 2 * d * d + (3 * d * f if vcfg.cross_mlp else 0)  # q, o; gate, up, down
    per_vis = 2 * dv * d  # k, v
    attn = 4 * seq_len * nv * d  # scores + weighted sum, forward
    vit = vcfg.n_layers * (4 * dv * dv + 2 * dv * vcfg.d_ff) + 3 * vcfg.patch_size**2 * dv
    vit_attn = vcfg.n_layers * 4 * nv * nv * dv
    fwd = groups * (2 * per_tok * seq_len + 2 * per_vis * nv + attn) + 2 * vit * nv + vit_attn
    return 3.0 * fwd


def frozen_lm_flops_per_example(cfg: LMConfig, seq_len: int) -> float:
    """Forward (2N) + backward to activations (2N) per token; attention 3 x forward."""
    return lm_flops.frozen_train_flops_per_token(cfg, seq_len, causal=True) * seq_len


def bench(cfg: LMConfig, vcfg: VisionConfig, args) -> dict:
    tcfg = VisionTrainConfig(steps=1000, batch_size=args.batch_size)
    tx = vt.make_optimizer(tcfg)
    params = {
        "lm": lm_model.init_params(cfg, jax.random.PRNGKey(0)),
        "vision": vm.init_vision_params(cfg, vcfg, jax.random.PRNGKey(1)),
    }
    state = vt.init_state(params, tx, 0)
    step = vt.make_train_step(cfg, vcfg, tx, remat=args.remat)
    rng = np.random.default_rng(0)
    b, t, s = args.batch_size, args.seq_len, vcfg.image_size

    def batch():
        tok = rng.integers(0, cfg.vocab_size, (b, t + 1)).astype(np.int32)
        mask = np.zeros((b, t), np.int32)
        mask[:, t // 4 :] = 1
        return {
            "tokens": jnp.asarray(tok[:, :-1]), "targets": jnp.asarray(tok[:, 1:]),
            "loss_mask": jnp.asarray(mask), "segment_ids": jnp.ones((b, t), jnp.int32),
            "positions": jnp.broadcast_to(jnp.arange(t, dtype=jnp.int32), (b, t)),
            "images": jnp.asarray(rng.integers(0, 256, (b, s, s, 3)).astype(np.uint8)),
        }  # fmt: skip

    batches = [batch(), batch()]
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
    flops = b * (frozen_lm_flops_per_example(cfg, t) + adapter_flops_per_example(cfg, vcfg, t))
    peak = peak_flops()
    row = {
        "dtype": cfg.dtype, "attention_impl": cfg.attention_impl, "cross_every": vcfg.cross_every,
        "lm_params_M": vm.count_params(params["lm"]) / 1e6,
        "adapter_params_M": vm.count_params(params["vision"]) / 1e6,
        "batch_size": b, "seq_len": t, "image_size": s, "visual_tokens": vcfg.num_patches,
        "compile_s": compile_s, "step_ms": sec * 1e3, "examples_per_s": b / sec,
        "tokens_per_s": b * t / sec, "model_tflop_per_step": flops / 1e12,
        "tflops_per_s": flops / sec / 1e12, "mfu": flops / sec / peak if peak else None,
        "loss": float(m["loss"]),
    }  # fmt: skip
    if jax.default_backend() == "gpu":
        row["peak_bytes"] = jax.devices()[0].memory_stats().get("peak_bytes_in_use")
    return row


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--shape", choices=sorted(SHAPES), default="cpu_small")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--seq-len", type=int, default=256)
    p.add_argument("--dtype", default="float32")
    p.add_argument("--impls", default="xla", help="comma list of xla,cudnn (LM self-attention)")
    p.add_argument("--cross-every", type=int, default=1)
    p.add_argument("--remat", action="store_true")
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--blocks", type=int, default=3)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    base, vbase = SHAPES[args.shape]
    rows = []
    for impl in args.impls.split(","):
        if impl == "cudnn" and jax.default_backend() != "gpu":
            print("skipping cudnn: no GPU")
            continue
        cfg = dataclasses.replace(base, dtype=args.dtype, attention_impl=impl, max_len=args.seq_len)
        vcfg = dataclasses.replace(vbase, dtype=args.dtype, cross_every=args.cross_every)
        rows.append(bench(cfg, vcfg, args))
        print(rows[-1], flush=True)
    dev = jax.devices()[0]
    print(f"\n{dev.device_kind} ({jax.default_backend()}), {args.shape}, "
          f"B={args.batch_size} L={args.seq_len}, cross-attention every {args.cross_every}")  # fmt: skip
    print("| impl | dtype | step ms | examples/s | tokens/s | model TFLOP/s | MFU |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        mfu = f"{r['mfu']:.1%}" if r["mfu"] is not None else "-"
        print(f"| {r['attention_impl']} | {r['dtype']} | {r['step_ms']:.1f} | "
              f"{r['examples_per_s']:.1f} | {r['tokens_per_s']:.0f} | {r['tflops_per_s']:.2f} | {mfu} |")  # fmt: skip
    out = args.out or f"experiments/results/bench_vision_{jax.default_backend()}.json"
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    with open(out, "w") as f:
        json.dump({"date": datetime.date.today().isoformat(), "device": dev.device_kind,
                   "backend": jax.default_backend(), "shape": args.shape, "rows": rows}, f,
                  indent=2)  # fmt: skip
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
