"""Reference rows for the <Track> tiers' trajectory error (what the Tr / D+Tr rows of
`hvla eval t2m` are compared with), on the same held-out clips:

    python experiments/t2m_track_reference.py --data data/synth10k --tokenizer DIR \
        --limit 128 --max-frames 88 --out runs/t2m_track/reference.json

- "standing still": the clip's first pose held for its token steps (a model that ignores the
  track and does not move);
- "tokenizer round trip": the clip's own tokens decoded (what exact answers would reach).

Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os

import numpy as np

from hvla_jax import tasks
from hvla_jax.eval import t2m
from hvla_jax.eval_commands import load_held_out
from hvla_jax.tokenizer import api
from hvla_jax.tokenizer.runner import load_tokenizer


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--tokenizer", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--split-key", default="split_random")
    ap.add_argument("--limit", type=int, default=128)
    ap.add_argument("--max-frames", type=int, default=88)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    held, _ = load_held_out(args)
    tok = load_tokenizer(args.tokenizer)
    fpt = tok.frames_per_token
    clip_tokens = api.encode_many(tok, held.joints)
    tracks = [tasks.compute_tracks(j, fpt)[0] for j in held.joints]
    still = [
        np.repeat(j[:1], fpt * t.shape[0], axis=0)
        for j, t in zip(held.joints, clip_tokens, strict=True)
    ]
    rows = {
        "standing still": t2m.trajectory_error(still, tracks, frames_per_token=fpt),
        "tokenizer round trip": t2m.trajectory_error(
            [api.decode(tok, t) for t in clip_tokens], tracks, frames_per_token=fpt
        ),
    }
    print(f"{len(held.joints)} held-out clips, at most {args.max_frames} frames")
    print("| reference | trajectory error (mm), mean | median |")
    print("| --- | ---: | ---: |")
    for k, v in rows.items():
        print(f"| {k} | {v.mean():.1f} | {np.median(v):.1f} |")
    out = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "args": vars(args),
        "clips": len(held.joints),
        "rows": {
            k: {"mean_mm": float(v.mean()), "median_mm": float(np.median(v))}
            for k, v in rows.items()
        },  # fmt: skip
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
