"""Streaming generation: time to the first motion frame and the sustained real-time factor.

    python experiments/bench_stream.py --lm runs/lm_cpu_small --tokenizer runs/tok_cpu_small

For each chunk size, ``hvla_jax.lm.generation.stream_motion`` generates a 10 s motion
(50 token steps) from a caption and ``stream_joints`` decodes it into frames as the chunks
arrive. Time to the first frame: from the call to the first decoded frames (prefill + the
first chunk + its decode), compilation excluded (a warm-up run first). Real-time factor:
seconds of motion produced per second of wall time after the first frame (> 1: faster than
the motion plays, so a controller fed by the stream never waits). Median of --repeats runs.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import time

import jax
import numpy as np

from hvla_jax.lm.generation import stream_joints, stream_motion
from hvla_jax.lm.runner import load_lm
from hvla_jax.tokenizer.runner import load_tokenizer


def run_once(lm, tok, prompt, key, chunk_steps, steps):
    t0 = time.perf_counter()
    first, frames = None, 0
    for out in stream_joints(tok, stream_motion(lm, prompt, key, chunk_steps=chunk_steps,
                                                  min_steps=steps, max_steps=steps)):  # fmt: skip
        if first is None:
            first = time.perf_counter() - t0
            first_frames = len(out)
        frames += len(out)
    total = time.perf_counter() - t0
    rest_s = (frames - first_frames) / tok.fps
    return {"first_frame_s": first, "total_s": total, "frames": frames,
            "real_time_factor": rest_s / max(total - first, 1e-9)}  # fmt: skip


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lm", required=True)
    ap.add_argument("--tokenizer", required=True)
    ap.add_argument("--prompt", default="a person walks forward and waves")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--chunks", type=int, nargs="+", default=[1, 5, 10])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    lm, tok = load_lm(args.lm), load_tokenizer(args.tokenizer)
    steps = int(round(args.seconds * tok.fps / tok.frames_per_token))
    rows = []
    for c in args.chunks:
        run_once(lm, tok, args.prompt, jax.random.PRNGKey(0), c, steps)  # compile
        runs = [run_once(lm, tok, args.prompt, jax.random.PRNGKey(i + 1), c, steps)
                for i in range(args.repeats)]  # fmt: skip
        row = {"chunk_steps": c, **{k: float(np.median([r[k] for r in runs])) for k in runs[0]}}
        rows.append(row)
        print(json.dumps(row))
    dev = jax.devices()[0]
    print(f"\n{dev.device_kind}: {args.seconds:.0f} s of motion, model {args.lm}")
    print("| chunk (token steps) | first frame (s) | whole motion (s) | real-time factor |")
    print("| ---: | ---: | ---: | ---: |")
    for r in rows:
        print(f"| {r['chunk_steps']} | {r['first_frame_s']:.3f} | {r['total_s']:.2f} | "
              f"{r['real_time_factor']:.1f} |")  # fmt: skip
    out = args.out or f"experiments/results/bench_stream_{jax.default_backend()}.json"
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    with open(out, "w") as f:
        json.dump({"date": datetime.date.today().isoformat(), "device": dev.device_kind,
                   "lm": args.lm, "seconds": args.seconds, "load_average": os.getloadavg(),
                   "rows": rows}, f, indent=2)  # fmt: skip
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
