"""Streaming generation: time to the first motion frame and the sustained real-time factor.

    python experiments/bench_stream.py --lm runs/lm_cpu_small --tokenizer runs/tok_cpu_small
    python experiments/bench_stream.py --lm hvla_jax/assets/models/lm \
        --tokenizer hvla_jax/assets/models/tokenizer --controller runs/controller

For each chunk size, ``hvla_jax.lm.generation.stream_motion`` generates a 10 s motion
(50 token steps) from a caption and ``stream_joints`` decodes it into frames as the chunks
arrive. Time to the first frame: from the call to the first decoded frames (prefill + the
chunks until the tokens reach past the decoder's look-ahead, token step 9 for the shipped
tokenizer, + their decode), compilation excluded (a warm-up run first). Real-time factor:
seconds of motion produced per second of wall time after the first frame (> 1: faster than
the motion plays, so a controller fed by the stream never waits). Median of --repeats runs;
a cold run of each chunk size is reported beside them (``cold_*``: what a user's first
streamed motion costs): before it, ``jax.clear_caches()`` and the generation code's own cache
(``grammar.make_logits_fn``) are emptied, so every chunk size's cold figure compiles
everything again (the compiled programs are otherwise shared across chunk sizes); a
persistent compilation cache, if one is set (``JAX_COMPILATION_CACHE_DIR``), still serves.

With ``--controller``, the frames go on as they arrive to per-frame retargeting and the
tracking controller in CPU MuJoCo (``hvla_jax.control.streaming``, what ``hvla run --stream``
does): time to the first physics step, and the real-time factor of the whole chain (seconds
of motion over the wall time from the call to the end of the rollout).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import time

import jax
import numpy as np

from hvla_jax.lm import grammar
from hvla_jax.lm.generation import stream_joints, stream_motion
from hvla_jax.lm.runner import load_lm
from hvla_jax.tokenizer.runner import load_tokenizer


def run_once(lm, tok, prompt, key, chunk_steps, steps, guidance=1.0):
    t0 = time.perf_counter()
    first, frames = None, 0
    for out in stream_joints(tok, stream_motion(lm, prompt, key, chunk_steps=chunk_steps,
                                                  min_steps=steps, max_steps=steps,
                                                  guidance=guidance)):  # fmt: skip
        if first is None:
            first = time.perf_counter() - t0
            first_frames = len(out)
        frames += len(out)
    total = time.perf_counter() - t0
    rest_s = (frames - first_frames) / tok.fps
    return {"first_frame_s": first, "total_s": total, "frames": frames,
            "real_time_factor": rest_s / max(total - first, 1e-9)}  # fmt: skip


def run_physics(lm, tok, tracker, prompt, key, chunk_steps, steps, guidance=1.0):
    from hvla_jax.control.streaming import track_stream

    tracker.restart()
    chunks = stream_joints(tok, stream_motion(lm, prompt, key, chunk_steps=chunk_steps,
                                              min_steps=steps, max_steps=steps,
                                              guidance=guidance))  # fmt: skip
    out = track_stream(chunks, tracker)
    t = out["times"]
    seconds = len(out["joints"]) / tok.fps
    return {"first_frame_s": t["first_frame_s"], "first_physics_step_s": t["first_step_s"],
            "total_s": t["total_s"], "frames": len(out["joints"]),
            "control_steps": int(tracker.t), "real_time_factor": seconds / t["total_s"]}  # fmt: skip


def clear_compiled() -> None:
    """Forget every compiled program (and the cached grammar functions the programs close
    over), so that the next run compiles as a fresh process would."""
    jax.clear_caches()
    grammar.make_logits_fn.cache_clear()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lm", required=True)
    ap.add_argument("--tokenizer", required=True)
    ap.add_argument("--prompt", default="a person walks forward and waves")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--chunks", type=int, nargs="+", default=[1, 5, 10])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--controller", default=None, help="also track the stream in physics")
    ap.add_argument("--guidance", type=float, default=1.0, help="caption guidance weight")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    lm, tok = load_lm(args.lm), load_tokenizer(args.tokenizer)
    steps = int(round(args.seconds * tok.fps / tok.frames_per_token))
    once = run_once
    if args.controller:
        from hvla_jax.control import evaluate as ev
        from hvla_jax.control import references as R
        from hvla_jax.control.streaming import StreamingTracker

        env, policy, _ = ev.load_for_eval(args.controller, references=R.standing_reference())
        tracker = StreamingTracker(env, policy, max_frames=steps * tok.frames_per_token,
                                   fps=tok.fps)  # fmt: skip

        def once(lm, tok, prompt, key, c, steps, guidance=1.0):
            return run_physics(lm, tok, tracker, prompt, key, c, steps, guidance)

    rows = []
    for c in args.chunks:
        clear_compiled()
        cold = once(lm, tok, args.prompt, jax.random.PRNGKey(0), c, steps, args.guidance)
        runs = [once(lm, tok, args.prompt, jax.random.PRNGKey(i + 1), c, steps, args.guidance)
                for i in range(args.repeats)]  # fmt: skip
        row = {"chunk_steps": c, **{k: float(np.median([r[k] for r in runs])) for k in runs[0]},
               "cold_first_frame_s": float(cold["first_frame_s"]),
               "cold_total_s": float(cold["total_s"])}  # fmt: skip
        rows.append(row)
        print(json.dumps(row))
    dev = jax.devices()[0]
    print(
        f"\n{dev.device_kind}: {args.seconds:.0f} s of motion, model {args.lm}, "
        f"guidance {args.guidance:g}"
    )
    if args.controller:
        print("| chunk (token steps) | first frame (s) | first physics step (s) | whole (s) | "
              "real-time factor |\n| ---: | ---: | ---: | ---: | ---: |")  # fmt: skip
        for r in rows:
            print(f"| {r['chunk_steps']} | {r['first_frame_s']:.3f} | "
                  f"{r['first_physics_step_s']:.3f} | {r['total_s']:.2f} | "
                  f"{r['real_time_factor']:.2f} |")  # fmt: skip
    else:
        print("| chunk (token steps) | first frame (s) | whole motion (s) | real-time factor | "
              "first run, compiling: first frame / whole (s) |")  # fmt: skip
        print("| ---: | ---: | ---: | ---: | ---: |")
        for r in rows:
            print(f"| {r['chunk_steps']} | {r['first_frame_s']:.3f} | {r['total_s']:.2f} | "
                  f"{r['real_time_factor']:.1f} | {r['cold_first_frame_s']:.1f} / "
                  f"{r['cold_total_s']:.1f} |")  # fmt: skip
    kind = "physics_" if args.controller else ""
    out = args.out or f"experiments/results/bench_stream_{kind}{jax.default_backend()}.json"
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    with open(out, "w") as f:
        json.dump({"date": datetime.date.today().isoformat(), "device": dev.device_kind,
                   "lm": args.lm, "controller": args.controller, "seconds": args.seconds,
                   "guidance": args.guidance, "load_average": os.getloadavg(),
                   "rows": rows}, f, indent=2)  # fmt: skip
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
