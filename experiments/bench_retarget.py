"""Benchmark of retargeting synthetic human clips to the G1: throughput and quality.

    python experiments/bench_retarget.py --num-clips 32 --batch-size 16

Generates ``--num-clips`` synthetic clips (``data_pipelines.synthetic.generate_clips``, 20 fps),
buckets them by length (padded to a multiple of ``--bucket`` frames) into batches of
``--batch-size`` (a short last batch is filled with repeats, which are not counted), and
retargets every batch with one compiled call per bucket shape. Each shape is compiled and run
once untimed first, so frames/s excludes compilation (reported apart). Prints a table and writes
``experiments/results/retarget_<device>.json``.

Figures: frames/s (valid frames over the timed seconds), keypoint error against the
scale-normalised targets (mean and 95th percentile over frames, mm), hard joint-limit
violations (frame-joint entries outside the G1's ranges; retargeting projects onto them, so
this checks that), soft-limit entries (inside the outer 5% of a range), deepest sole corner
below the floor (mm) and the mean slide of planted ankles (mm/s).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import sys
import time

import jax
import numpy as np

from data_pipelines.synthetic import generate_clips
from hvla_jax.robot import retarget as rt


def _batches(clips, batch_size: int, bucket: int):
    """(joints [B, L, 15, 3], lengths [B], valid count) per batch, clips sorted by length."""
    order = sorted(range(len(clips)), key=lambda i: clips[i].num_frames)
    groups: dict[int, list[int]] = {}
    for i in order:
        L = -(-clips[i].num_frames // bucket) * bucket
        groups.setdefault(L, []).append(i)
    for L, idx in sorted(groups.items()):
        for lo in range(0, len(idx), batch_size):
            chunk = idx[lo : lo + batch_size]
            valid = len(chunk)
            chunk = chunk + [chunk[-1]] * (batch_size - valid)
            joints, lengths = rt.pad_clips([clips[i] for i in chunk], length=L)
            yield joints, lengths, valid


def _say(msg: str) -> None:
    # each phase's time as it ends, so a run stopped at a cap still shows where its time went
    print(f"[bench_retarget] {msg}", flush=True)


def run(num_clips: int, batch_size: int, bucket: int, seed: int, config: rt.RetargetConfig):
    t0 = time.perf_counter()
    clips = list(generate_clips(num_clips, seed=seed, fps=20.0))
    batches = list(_batches(clips, batch_size, bucket))
    _say(f"{len(clips)} clips in {len(batches)} batches, made in {time.perf_counter() - t0:.1f} s")
    compile_s, seen = 0.0, set()
    for joints, lengths, _ in batches:  # compile (and run once) every shape, untimed
        if joints.shape not in seen:
            seen.add(joints.shape)
            t0 = time.perf_counter()
            jax.block_until_ready(rt.retarget_batch(joints, lengths, 20.0, config))
            compile_s += time.perf_counter() - t0
            _say(
                f"shape {list(joints.shape)}: compiled and run once in {time.perf_counter() - t0:.1f} s"
            )
    results, seconds = [], 0.0
    for i, (joints, lengths, valid) in enumerate(batches):
        t0 = time.perf_counter()
        out = jax.block_until_ready(rt.retarget_batch(joints, lengths, 20.0, config))
        seconds += time.perf_counter() - t0
        results.extend(rt.unbatch(out)[:valid])
        _say(f"batch {i + 1}/{len(batches)} {list(joints.shape)}: {time.perf_counter() - t0:.2f} s")
    errors = np.concatenate([r.error_mm for r in results])
    valid_frames = int(sum(len(r.error_mm) for r in results))
    timing = {
        "clips": len(results),
        "frames": valid_frames,
        "batches": len(batches),
        "batch_size": batch_size,
        "shapes": sorted(list(s) for s in seen),
        "seconds": round(seconds, 3),
        "compile_and_first_run_seconds": round(compile_s, 1),
        "frames_per_s": round(valid_frames / seconds, 1),
        "keypoint_error_mm_mean": round(float(errors.mean()), 2),
        "keypoint_error_mm_p95": round(float(np.percentile(errors, 95)), 2),
        "keypoint_error_mm_max": round(float(errors.max()), 2),
    }
    return timing, results


def figures(results) -> dict:
    """Per-clip quality figures (each clip has its own length), summed over the clips.

    Run on the host's CPU device: on an H200 and then an H100 (2026-12-24) this phase ran past
    150 s and 120 s caps after the timed batches had finished, on the GPU, even once
    kinematics.body_points stopped compiling per clip length (its cause there is not known);
    these are small per-clip NumPy/FK computations that need no accelerator.
    """
    t0 = time.perf_counter()
    try:
        cpu = jax.devices("cpu")[0]
    except RuntimeError:  # JAX_PLATFORMS without cpu: the default device, then
        cpu = jax.devices()[0]
    with jax.default_device(cpu):
        per_clip = [rt.summarize(r) for r in results]
    _say(f"figures of {len(per_clip)} clips in {time.perf_counter() - t0:.1f} s")
    slides = [s["planted_slide_mm_s_mean"] for s in per_clip if s["planted_slide_mm_s_mean"] > 0]
    return {
        "limit_violations": int(sum(s["limit_violations"] for s in per_clip)),
        "soft_limit_entries": int(sum(s["soft_limit_violations"] for s in per_clip)),
        "floor_penetration_mm_max": round(max(s["floor_penetration_mm_max"] for s in per_clip), 2),
        "planted_slide_mm_s_mean": round(float(np.mean(slides)), 1) if slides else 0.0,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-clips", type=int, default=32)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--bucket", type=int, default=50, help="pad lengths to multiples of this")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--out", default=None, help="default experiments/results/retarget_<device>.json"
    )
    args = ap.parse_args(argv)

    config = rt.RetargetConfig()
    load_before = os.getloadavg()[0]
    res, results = run(args.num_clips, args.batch_size, args.bucket, args.seed, config)
    device = jax.devices()[0]
    res.update(
        {
            "benchmark": "retarget",
            "seed": args.seed,
            "fps": 20.0,
            "config": dataclasses.asdict(config),
            "device": device.platform,
            "device_kind": device.device_kind,
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "cpu_count": os.cpu_count(),
            # Other processes on a shared machine slow every figure: record how busy it was.
            "load_average_1m": [round(load_before, 2), round(os.getloadavg()[0], 2)],
            "platform": platform.platform(),
            "python": sys.version.split()[0],
            "jax": jax.__version__,
        }
    )
    out = args.out or os.path.join(
        os.path.dirname(os.path.abspath(__file__)), "results", f"retarget_{device.platform}.json"
    )
    os.makedirs(os.path.dirname(out), exist_ok=True)

    def write():
        tmp = out + ".tmp"
        with open(tmp, "w") as f:
            json.dump(res, f, indent=2)
        os.replace(tmp, out)

    # The throughput first: a run stopped while the per-clip figures are worked out keeps it.
    write()
    _say(f"{res['frames_per_s']} valid frames/s; throughput written to {out}")
    res.update(figures(results))
    write()
    cols = (
        "clips",
        "frames",
        "frames_per_s",
        "keypoint_error_mm_mean",
        "keypoint_error_mm_p95",
        "limit_violations",
    )
    heads = ("clips", "frames", "frames/s", "kp err mm", "kp err p95", "violations")
    print(" | ".join(f"{h:>11s}" for h in heads))
    print(" | ".join(f"{res[c]:>11}" for c in cols))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
