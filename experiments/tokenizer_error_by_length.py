"""Held-out tokenizer error by clip length: global against root-relative MPJPE and the root's
distance from the truth at the last frame, per length bin (how much of the global error is
drift of the integrated root trajectory).

    python experiments/tokenizer_error_by_length.py --workdir runs/tok --data data/synth10k
"""

import argparse

import numpy as np

from data_pipelines.dataset import MotionDataset
from hvla_jax.tokenizer import runner
from hvla_jax.tokenizer.evaluate import clip_metrics, reconstruct_batch


def by_length(tok, clips, bins) -> list[dict]:
    """Per length bin [lo, hi): clips, frames, frame-weighted global and root-relative MPJPE
    (mm, as `hvla tokenizer eval` weights them) and the mean root error at the last frame."""
    recon, targets, _ = reconstruct_batch(tok, clips)
    per = clip_metrics(recon, targets, tok.fps)  # one compiled program, not one per length
    lengths = np.array([t.shape[0] for t in targets])
    root_end = np.array([np.linalg.norm(r[-1, 0] - t[-1, 0]) * 1000.0
                         for r, t in zip(recon, targets, strict=True)])  # fmt: skip
    out = []
    for lo, hi in zip(bins[:-1], bins[1:], strict=True):
        m = (lengths >= lo) & (lengths < hi)
        if m.any():
            w = lengths[m]
            out.append({
                "frames_from": int(lo), "frames_to": int(hi - 1), "clips": int(m.sum()),
                "frames": int(w.sum()),
                "mpjpe_mm": float(np.average(per["mpjpe_mm"][m], weights=w)),
                "mpjpe_root_mm": float(np.average(per["mpjpe_root_mm"][m], weights=w)),
                "root_error_last_frame_mm": float(root_end[m].mean()),
            })  # fmt: skip
    return out


def held_out_clips(ap: argparse.ArgumentParser, data: str, split_key: str, limit: int, tok,
                    *, minimum: int = 1) -> list[np.ndarray]:  # fmt: skip
    """The first ``limit`` ``split_key=test`` clips of ``data`` that hold one token window (the
    tokenizer scripts' held-out set); at least ``minimum`` of them, else ``ap.error``."""
    clips = runner.eval_clips(MotionDataset(data), "test", split_key, limit,
                              min_frames=max(tok.frames_per_token, 2))  # fmt: skip
    if len(clips) < minimum:
        ap.error(f"--data {data}: {len(clips)} {split_key}=test clips of at least one token "
                 f"window (--limit {limit}), expected at least {minimum}")  # fmt: skip
    return clips


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", required=True, help="a tokenizer work directory")
    ap.add_argument("--data", required=True, help="a dataset written by `hvla data synth`")
    ap.add_argument("--split-key", default="split_random")
    ap.add_argument("--limit", type=int, default=256)
    ap.add_argument("--bins", type=int, nargs="+", default=[0, 64, 100, 150, 201])
    args = ap.parse_args(argv)
    if len(args.bins) < 2 or any(
        b <= a for a, b in zip(args.bins[:-1], args.bins[1:], strict=True)
    ):
        ap.error(f"--bins: expected at least two increasing frame counts, got {args.bins}")
    tok = runner.load_tokenizer(args.workdir)
    clips = held_out_clips(ap, args.data, args.split_key, args.limit, tok)
    print("| frames | clips | MPJPE global | root-relative | root error at the last frame |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for b in by_length(tok, clips, args.bins):
        print(f"| {b['frames_from']}-{b['frames_to']} | {b['clips']} | {b['mpjpe_mm']:.1f} mm | "
              f"{b['mpjpe_root_mm']:.1f} mm | {b['root_error_last_frame_mm']:.0f} mm |")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
