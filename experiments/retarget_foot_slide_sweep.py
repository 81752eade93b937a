"""How the retargeting's ``foot_slide`` weight trades planted-ankle slide for keypoint error.

    python experiments/retarget_foot_slide_sweep.py --config experiments/controller_effort.py \
        --weights 1e-3 1e-1 1 10 --out experiments/results/retarget_foot_slide_sweep_cpu.json

The held-out clips of a controller config (its ``motions``: the clips ``hvla controller eval``
tracks), retargeted as ``ppo.load_references`` does (the config's step counts, clips cut to
``max_frames`` and padded to it, one batch) once per ``RetargetConfig.foot_slide`` value, and
scored with ``retarget.summarize`` over all clips and over the clips of each ``--families``
entry (a clip counts for a family when the family is one of its ``+``-joined parts).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import time

import jax
import numpy as np

from data_pipelines.synthetic import generate_clips
from hvla_jax.control import ppo
from hvla_jax.robot import retarget as rt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="experiments/controller_effort.py")
    ap.add_argument("--weights", type=float, nargs="+", default=[1e-3, 1e-1, 1.0, 10.0])
    ap.add_argument("--families", nargs="+", default=["squat", "lunge", "run", "walk"])
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    m = ppo.load_config_file(args.config).motions
    if m.source != "synthetic":
        ap.error(f"--config: motions.source must be 'synthetic', got {m.source!r}")
    family, joints = {}, []
    for c in generate_clips(m.num_clips, m.seed, m.fps):
        if c.meta[m.split_key] == m.eval_split and c.num_frames >= m.min_frames:
            family[len(joints)] = str(c.meta["family"]).split("+")
            joints.append(np.asarray(c.joints)[: m.max_frames])
    if m.max_eval_clips > 0:
        joints = joints[: m.max_eval_clips]
    padded, lengths = rt.pad_clips(joints, m.max_frames)
    base = ppo.retarget_config(m)
    rows = []
    for w in args.weights:
        t = time.time()
        res = jax.device_get(
            rt.retarget_batch(padded, lengths, m.fps, dataclasses.replace(base, foot_slide=w))
        )
        seconds = time.time() - t
        groups = {"all": list(range(len(joints)))}
        for f in args.families:
            groups[f] = [i for i in range(len(joints)) if f in family[i]]
        for name, idx in groups.items():
            if not idx:
                continue
            s = rt.summarize(jax.tree.map(lambda x, idx=idx: x[np.array(idx)], res))
            rows.append({"foot_slide": w, "clips": name, "num_clips": len(idx), **s,
                         "seconds": seconds})  # fmt: skip
    print("| foot_slide | clips | n | keypoint error | p95 | planted slide | soft-limit entries |")
    print("| ---: | --- | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        print(f"| {r['foot_slide']:g} | {r['clips']} | {r['num_clips']} | "
              f"{r['keypoint_error_mm_mean']:.1f} mm | {r['keypoint_error_mm_p95']:.1f} mm | "
              f"{r['planted_slide_mm_s_mean'] / 10:.1f} cm/s | {r['soft_limit_violations']} |")  # fmt: skip
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"config": args.config, "device": str(jax.devices()[0]),
                   "date": datetime.date.today().isoformat(), "rows": rows}, f, indent=2)  # fmt: skip
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
