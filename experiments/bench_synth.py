"""Benchmark of the synthetic motion generator: clips and frames per second.

    python experiments/bench_synth.py --num-clips 10000 --workers 2

Prints a small table and writes ``experiments/results/bench_synth.json``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time

from data_pipelines.synthetic import FAMILIES, generate_clips


def run(num_clips: int, workers: int, seed: int, fps: float) -> dict:
    t0 = time.perf_counter()
    frames = 0
    segments = 0
    for clip in generate_clips(num_clips, seed=seed, fps=fps, num_workers=workers):
        frames += clip.num_frames
        segments += len(clip.meta_dict["segments"])
    seconds = time.perf_counter() - t0
    return {
        "clips": num_clips,
        "frames": frames,
        "segments": segments,
        "seconds": round(seconds, 3),
        "clips_per_s": round(num_clips / seconds, 1),
        "frames_per_s": round(frames / seconds, 1),
        "ms_per_clip_per_worker": round(1000.0 * seconds * max(workers, 1) / num_clips, 3),
        "workers": workers,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-clips", type=int, default=10000)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fps", type=float, default=20.0)
    ap.add_argument(
        "--out", default=os.path.join(os.path.dirname(__file__), "results", "bench_synth.json")
    )
    args = ap.parse_args(argv)

    res = run(args.num_clips, args.workers, args.seed, args.fps)
    cols = ("clips", "frames", "seconds", "clips_per_s", "frames_per_s", "workers")
    print(" | ".join(f"{c:>12s}" for c in cols))
    print(" | ".join(f"{res[c]:>12}" for c in cols))
    res.update(
        {
            "benchmark": "synthetic_generator",
            "seed": args.seed,
            "fps": args.fps,
            "families": len(FAMILIES),
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "python": sys.version.split()[0],
        }
    )
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(res, f, indent=2)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
