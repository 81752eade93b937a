"""Which root channels make a tokenizer's global error: reconstructions with one group of
root channels replaced by the ground truth's, then the held-out global MPJPE of each.

The features carry the root as rates (``root.yaw_rate``, ``root.vel_x/y``) and a height;
recovering joints integrates the rates over the whole clip, so a small bias in one of them
grows with the clip's length. Putting the true values back in one group at a time says how
much of the global error (against the root-relative one) each group causes. Each row is
``tokenizer.evaluate`` with an ``edit`` that puts the group back; the first row (nothing put
back) is the eval itself.

    python experiments/tokenizer_drift_sources.py --workdir hvla_jax/assets/models/tokenizer \
        --data data/synth10k --limit 256 --out experiments/results/tokenizer_drift_sources.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from data_pipelines.dataset import MotionDataset
from hvla_jax import features as F
from hvla_jax.tokenizer.evaluate import evaluate
from hvla_jax.tokenizer.runner import eval_clips, load_tokenizer

GROUPS = {
    "none": (),
    "yaw rate": ("root.yaw_rate",),
    "planar velocity": ("root.vel_x", "root.vel_y"),
    "yaw rate + planar velocity": ("root.yaw_rate", "root.vel_x", "root.vel_y"),
    "height": ("root.height",),
}


def put_back(channels):
    """An ``edit`` for :func:`evaluate`: the true values of ``channels`` (feature names) in
    place of the reconstruction's (None for no channel)."""
    cols = np.array([F.FEATURE_NAMES.index(c) for c in channels], np.int32)
    if not cols.size:
        return None
    return lambda x, recon: recon.at[..., cols].set(x[..., cols])


def sources(tok, clips) -> dict[str, dict[str, float]]:
    rows = {}
    for name, channels in GROUPS.items():
        ev = evaluate(tok, clips, edit=put_back(channels))
        rows[name] = {"mpjpe_mm": ev["mpjpe_mm"], "mpjpe_root_mm": ev["mpjpe_root_mm"]}
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", required=True, help="a tokenizer run or export")
    ap.add_argument("--data", required=True)
    ap.add_argument("--split-key", default="split_random")
    ap.add_argument("--limit", type=int, default=256)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    tok = load_tokenizer(args.workdir)
    ds = MotionDataset(args.data)
    clips = eval_clips(ds, "test", args.split_key, args.limit,
                       min_frames=max(tok.frames_per_token, 2))  # fmt: skip
    if not clips:
        ap.error(f"--data {args.data}: no {args.split_key}=test clips of at least one token "
                 f"window (--limit {args.limit})")  # fmt: skip
    rows = sources(tok, clips)
    frames = sum(c.shape[0] for c in clips)
    print(f"{len(clips)} held-out clips, {frames} frames ({args.workdir})")
    print("| ground truth put back in | MPJPE global | root-relative |")
    print("| --- | ---: | ---: |")
    for name, r in rows.items():
        print(f"| {name} | {r['mpjpe_mm']:.1f} mm | {r['mpjpe_root_mm']:.1f} mm |")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"workdir": args.workdir, "data": args.data, "clips": len(clips),
                       "frames": frames, "rows": rows}, fh, indent=2)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
