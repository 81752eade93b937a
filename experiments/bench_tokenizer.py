"""Tokenizer speed: training throughput and encode+decode throughput, against the device.

    python experiments/bench_tokenizer.py --data DATA_DIR [--config experiments/tokenizer_default.py]
        [--steps 50] [--batch-size 256] [--out experiments/results/bench_tokenizer.json]

Times the jitted train step (compile excluded; median of several timed blocks, each ended
by a device sync), the host-side batch sampling on its own, and encode+decode of a large
batch of windows. FLOPs are counted from the traced program (matrix products and
convolutions, :mod:`hvla_jax.flops`), so the achieved TFLOP/s can be set against the device's
peak. Both layouts (5-part and
whole-body) are timed unless ``--layouts`` says otherwise.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from data_pipelines.dataset import MotionDataset
from data_pipelines.windows import FeatureWindows
from hvla_jax import config as cfg_lib
from hvla_jax.flops import count_flops
from hvla_jax.tokenizer import api
from hvla_jax.tokenizer.runner import INIT_BATCH, to_tokenizer
from hvla_jax.tokenizer.training import init_state, make_train_step


def _timed(fn, blocks: int, per_block: int) -> list[float]:
    out = []
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(per_block):
            r = fn()
        jax.block_until_ready(r)
        out.append((time.perf_counter() - t0) / per_block)
    return out


def bench_layout(cfg: cfg_lib.Config, ds: MotionDataset, windows, args) -> dict:
    tk, tcfg = cfg.tokenizer, cfg.tokenizer_train
    b, w = tcfg.batch_size, tcfg.window
    x0 = jnp.asarray(windows.batch(0, INIT_BATCH, b))
    state = init_state(tk, tcfg, x0, jax.random.PRNGKey(0))
    step = make_train_step(tk, tcfg, ds.stats, ds.fps)
    batches = [jnp.asarray(windows.batch(0, i, b)) for i in range(4)]
    flops = count_flops(step, state, batches[0])
    t0 = time.perf_counter()
    state, m = step(state, batches[0])
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    holder = {"state": state, "i": 0}

    def one():
        holder["state"], met = step(holder["state"], batches[holder["i"] % 4])
        holder["i"] += 1
        return met["loss"]

    times = _timed(one, args.blocks, args.steps)
    step_s = float(np.median(times))
    t0 = time.perf_counter()
    for i in range(args.steps):
        windows.batch(0, i, b)
    host_s = (time.perf_counter() - t0) / args.steps

    tok = to_tokenizer(holder["state"], tk, ds.stats, ds.fps)
    xe = jnp.asarray(np.concatenate([windows.batch(1, i, b) for i in range(args.encode_batches)]))
    enc, dec = api.encode_features, api.decode_tokens
    idx = enc(tok, xe)
    ed_flops = count_flops(enc, tok, xe) + count_flops(dec, tok, idx)
    jax.block_until_ready(dec(tok, idx))
    ed = _timed(lambda: dec(tok, enc(tok, xe)), args.blocks, 5)
    ed_s = float(np.median(ed))
    frames_ed = xe.shape[0] * xe.shape[1]
    row = {
        "layout": tk.layout,
        "codebook": [int(tok.codebook.shape[0]), int(tok.codebook.shape[1])],
        "params": int(sum(x.size for x in jax.tree_util.tree_leaves(holder["state"].params))),
        "batch": b,
        "window": w,
        "compile_s": compile_s,
        "step_ms": step_s * 1e3,
        "train_frames_per_s": b * w / step_s,
        "host_batch_ms": host_s * 1e3,
        "train_step_gflop": flops / 1e9,
        "train_tflops_per_s": flops / step_s / 1e12,
        "encode_decode_frames": frames_ed,
        "encode_decode_ms": ed_s * 1e3,
        "encode_decode_frames_per_s": frames_ed / ed_s,
        "encode_decode_tflops_per_s": ed_flops / ed_s / 1e12,
    }
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--config", default="experiments/tokenizer_default.py",
                   help="the compositional tokenizer's experiment file")  # fmt: skip
    p.add_argument("--baseline-config", default="experiments/tokenizer_whole_body.py",
                   help="the whole-body baseline's experiment file")  # fmt: skip
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--layouts", default="parts,whole_body")
    p.add_argument("--impls", default="vmap,einsum", help="tokenizer.stream_impl values to time")
    p.add_argument("--steps", type=int, default=20, help="steps per timed block")
    p.add_argument("--blocks", type=int, default=5)
    p.add_argument("--encode-batches", type=int, default=8)
    p.add_argument("--out", default="experiments/results/bench_tokenizer.json")
    args = p.parse_args()
    files = {"parts": args.config, "whole_body": args.baseline_config}
    cfgs = {k: cfg_lib.override(cfg_lib.load_config_file(v), args.set) for k, v in files.items()}
    cfg = cfgs["parts"]
    ds = MotionDataset(args.data)
    windows = FeatureWindows(ds, window=cfg.tokenizer_train.window)
    rows = []
    for layout in args.layouts.split(","):
        c = cfgs[layout]
        if c.tokenizer.layout != layout:
            raise ValueError(
                f"{files[layout]}: tokenizer.layout is {c.tokenizer.layout!r}, not {layout!r}"
            )
        for impl in args.impls.split(","):
            ci = cfg_lib.override(c, [f"tokenizer.stream_impl={impl}"])
            rows.append({"stream_impl": impl, **bench_layout(ci, ds, windows, args)})
    dev = jax.devices()[0]
    print(f"device: {dev.device_kind} ({dev.platform}); jax {jax.__version__}")
    print(f"{'layout':<11}{'impl':<7}{'params':>10}{'step ms':>9}{'train fr/s':>12}{'TFLOP/s':>9}"
          f"{'host ms':>9}{'enc+dec fr/s':>14}{'compile s':>11}")  # fmt: skip
    for r in rows:
        tf = r["train_tflops_per_s"]
        print(f"{r['layout']:<11}{r['stream_impl']:<7}{r['params']:>10}{r['step_ms']:>9.2f}"
              f"{r['train_frames_per_s']:>12.3g}{(tf or float('nan')):>9.2f}"
              f"{r['host_batch_ms']:>9.2f}{r['encode_decode_frames_per_s']:>14.3g}"
              f"{r['compile_s']:>11.1f}")  # fmt: skip
    out = {
        "rows": rows,
        "device": dev.device_kind,
        "platform": dev.platform,
        "jax": jax.__version__,
        "date": datetime.date.today().isoformat(),
        "host": platform.platform(),
        "configs": {k: cfg_lib.to_dict(v) for k, v in cfgs.items()},
    }
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
