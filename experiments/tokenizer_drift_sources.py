"""Which root channels make a tokenizer's global error: reconstructions with one group of
root channels replaced by the ground truth's, then the held-out global MPJPE of each.

The features carry the root as rates (``root.yaw_rate``, ``root.vel_x/y``) and a height;
recovering joints integrates the rates over the whole clip, so a small bias in one of them
grows with the clip's length. Putting the true values back in one group at a time says how
much of the global error (against the root-relative one) each group causes.

    python experiments/tokenizer_drift_sources.py --workdir hvla_jax/assets/models/tokenizer \
        --data data/synth10k --limit 256 --out experiments/results/tokenizer_drift_sources.json
"""

from __future__ import annotations

import argparse
import functools
import json

import jax
import jax.numpy as jnp
import numpy as np

from data_pipelines.dataset import MotionDataset
from hvla_jax import features as F
from hvla_jax import skeleton
from hvla_jax.clip import canonicalize
from hvla_jax.tokenizer import api
from hvla_jax.tokenizer.runner import eval_clips, load_tokenizer

GROUPS = {
    "none": (),
    "yaw rate": ("root.yaw_rate",),
    "planar velocity": ("root.vel_x", "root.vel_y"),
    "yaw rate + planar velocity": ("root.yaw_rate", "root.vel_x", "root.vel_y"),
    "height": ("root.height",),
}


def _bucketed(f: np.ndarray, bucket: int) -> np.ndarray:
    length = -(-f.shape[0] // bucket) * bucket
    return np.pad(f, [(0, length - f.shape[0]), (0, 0)], mode="edge")


def reconstructed_features(tok: api.MotionTokenizer, feats: list[np.ndarray], bucket: int):
    """Normalised reconstructions, each [T_i rounded up to the bucket, 93] (edge-padded input;
    the padding comes after the clip, and recovery integrates forward, so it changes nothing
    before the crop)."""
    out = []
    for f in feats:
        rec = api.decode_tokens(
            tok, api.encode_features(tok, jnp.asarray(_bucketed(f, bucket)[None]))
        )
        out.append(np.asarray(rec)[0])
    return out


def _mpjpe_mm(pred: np.ndarray, target: np.ndarray, root_relative: bool = False) -> float:
    if root_relative:
        pred = pred - pred[:, skeleton.ROOT : skeleton.ROOT + 1]
        target = target - target[:, skeleton.ROOT : skeleton.ROOT + 1]
    return 1000.0 * float(np.linalg.norm(pred - target, axis=-1).mean())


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
    clips = eval_clips(ds, "test", args.split_key, args.limit, min_frames=tok.frames_per_token)
    targets = [canonicalize(np.asarray(c, np.float32)) for c in clips]
    feats = [np.asarray(api.normalize(tok, F.extract_features(t, tok.fps))) for t in targets]
    bucket = -(-32 // tok.frames_per_token) * tok.frames_per_token
    recon = reconstructed_features(tok, feats, bucket)
    mean, std = np.asarray(tok.mean), np.asarray(tok.std)
    # one compiled recovery per bucket length (eager jnp ops would compile per clip length)
    recover = jax.jit(functools.partial(F.recover_joints, fps=tok.fps))
    frames = sum(t.shape[0] for t in targets)
    rows = {}
    for name, channels in GROUPS.items():
        cols = [F.FEATURE_NAMES.index(c) for c in channels]
        err, err_root = 0.0, 0.0
        for f, r, t in zip(feats, recon, targets, strict=True):
            r = r.copy()
            r[:, cols] = _bucketed(f, bucket)[:, cols]
            joints = np.asarray(recover(jnp.asarray(r * std + mean)))[: t.shape[0]]
            err += _mpjpe_mm(joints, t) * t.shape[0]
            err_root += _mpjpe_mm(joints, t, root_relative=True) * t.shape[0]
        rows[name] = {"mpjpe_mm": err / frames, "mpjpe_root_mm": err_root / frames}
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
