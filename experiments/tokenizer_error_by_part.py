"""Where a tokenizer's root-relative error comes from: per joint, per token stream, and how much
of it is the pelvis height.

Root-relative MPJPE subtracts the reconstructed pelvis from every reconstructed joint. The
features carry the pelvis height in the torso stream (``root.height``) and every other joint's
height absolutely (floor at 0) in its own part's stream, so an error in the pelvis height alone
moves every joint of the root-relative pose by as much. This script reports, on held-out clips:

* per joint: the root-relative error, and the heading-frame error of the joint's local position
  (the feature channels ``<joint>.pos_*`` of the recovered joints), in mm;
* the pelvis height error (mm) and the mean absolute integrated heading error (degrees);
* the root-relative MPJPE with the reconstructed pelvis height replaced by the true one (the
  share of the root-relative error that is the pelvis height);
* per token stream: the mean squared error of the recovered joints' features in units of the
  training statistics' standard deviation. These are the features extracted again from the
  recovered joints (velocities as their finite differences, contacts thresholded), not the
  decoder's raw output, so they are close to, not equal to, the reconstruction loss's terms.

    python experiments/tokenizer_error_by_part.py --workdir runs/tok --data data/synth \
        --limit 500 --out experiments/results/tokenizer_error_by_part.json
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from experiments.tokenizer_error_by_length import held_out_clips
from hvla_jax import features as F
from hvla_jax import skeleton as S
from hvla_jax.tokenizer import runner
from hvla_jax.tokenizer.evaluate import reconstruct_batch


def error_by_part(recon, targets, fps: float, std: np.ndarray) -> dict:
    """The module docstring's figures for joint arrays [T_i, 15, 3] (reconstructions, targets),
    each frame weighted equally (as ``hvla tokenizer eval`` weights them)."""
    names = F.FEATURE_NAMES
    rel = np.zeros(S.NUM_JOINTS)
    local = np.zeros(S.NUM_JOINTS)
    rel_true_height = 0.0
    sq = np.zeros(len(names))
    height, heading, frames = 0.0, 0.0, 0
    yaw = names.index("root.yaw_rate")
    for r, t in zip(recon, targets, strict=True):
        r, t = np.asarray(r, np.float64), np.asarray(t, np.float64)
        k = slice(S.ROOT, S.ROOT + 1)
        rel += (np.linalg.norm((r - r[:, k]) - (t - t[:, k]), axis=-1) * 1000).sum(0)
        lifted = r.copy()  # the reconstruction with the true pelvis height
        lifted[:, S.ROOT, 2] = t[:, S.ROOT, 2]
        d = (lifted - lifted[:, k]) - (t - t[:, k])
        rel_true_height += (np.linalg.norm(d, axis=-1) * 1000).sum()
        height += np.abs(r[:, S.ROOT, 2] - t[:, S.ROOT, 2]).sum() * 1000
        fr = np.asarray(F.extract_features(r.astype(np.float32), fps), np.float64)
        ft = np.asarray(F.extract_features(t.astype(np.float32), fps), np.float64)
        for j, joint in enumerate(S.JOINT_NAMES):
            if j == S.ROOT:
                continue
            cols = [names.index(f"{joint}.pos_{a}") for a in "xyz"]
            local[j] += (np.linalg.norm(fr[:, cols] - ft[:, cols], axis=-1) * 1000).sum()
        sq += (((fr - ft) / std) ** 2).sum(0)
        # the heading error at frame t: the yaw-rate errors of frames 0..t-1 integrated, as
        # features.recover_root integrates them (the last frame's rate repeats the one before)
        dyaw = np.concatenate([[0.0], np.cumsum(fr[:-1, yaw] - ft[:-1, yaw])]) / fps
        heading += np.abs(dyaw).sum()
        frames += r.shape[0]
    per_stream = {
        part: float((sq[sl] / frames).mean())
        for part, sl in zip(S.PART_NAMES, F.PART_SLICES, strict=True)
    }
    return {
        "frames": frames,
        "mpjpe_root_mm": float(rel.sum() / (frames * S.NUM_JOINTS)),
        "mpjpe_root_true_pelvis_height_mm": float(rel_true_height / (frames * S.NUM_JOINTS)),
        "pelvis_height_error_mm": float(height / frames),
        "heading_error_deg": float(np.degrees(heading / frames)),
        "root_relative_mm": dict(zip(S.JOINT_NAMES, (rel / frames).tolist(), strict=True)),
        # the pelvis has no local position (it is the root): its height error is above
        "local_position_mm": {
            j: float(v) for j, v in zip(S.JOINT_NAMES, local / frames, strict=True) if j != "pelvis"
        },
        "feature_mse_per_stream": per_stream,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", required=True, help="a tokenizer work directory or export")
    ap.add_argument("--data", required=True, help="a dataset written by `hvla data synth`")
    ap.add_argument("--split-key", default="split_random")
    ap.add_argument("--limit", type=int, default=256)
    ap.add_argument("--out", default=None, help="JSON file for the figures")
    args = ap.parse_args(argv)
    tok = runner.load_tokenizer(args.workdir)
    clips = held_out_clips(ap, args.data, args.split_key, args.limit, tok)
    recon, targets, _ = reconstruct_batch(tok, clips)
    out = error_by_part(recon, targets, tok.fps, np.asarray(tok.std, np.float64))
    out.update(workdir=args.workdir, data=args.data, split_key=args.split_key, clips=len(clips))
    print(
        f"root-relative MPJPE {out['mpjpe_root_mm']:.2f} mm; with the true pelvis height "
        f"{out['mpjpe_root_true_pelvis_height_mm']:.2f} mm; pelvis height error "
        f"{out['pelvis_height_error_mm']:.2f} mm; heading error {out['heading_error_deg']:.2f} deg"
    )
    print("| joint | root-relative | local position |")
    print("| --- | ---: | ---: |")
    for j in S.JOINT_NAMES:
        local = out["local_position_mm"].get(j)
        print(f"| {j} | {out['root_relative_mm'][j]:.1f} mm | "
              f"{'—' if local is None else f'{local:.1f} mm'} |")  # fmt: skip
    print("| stream | feature MSE (std units) |")
    print("| --- | ---: |")
    for p, v in out["feature_mse_per_stream"].items():
        print(f"| {p} | {v:.4f} |")
    if args.out:
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(out, f, indent=2)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
