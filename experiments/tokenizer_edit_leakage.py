"""How independent a compositional tokenizer's parts are: swap one part's tokens between two
held-out clips and measure how far every part's decoded local joint positions move.

With ``tokenizer.cross_part`` off, each part's decoder reads only its own tokens, so the other
parts' decoded features do not move at all (0 mm, up to float rounding); with it on, every
decoder also reads the other parts' latents, and this says by how much an edit leaks.
Positions are the decoded ``<joint>.pos_*`` feature channels (heading frame of each frame,
metres before the ×1000), compared before and after the swap, per part: mean over the frames
and the part's joints, then over the pairs.

    python experiments/tokenizer_edit_leakage.py --workdir runs/tok --data data/synth \
        --part left_arm --part right_arm --pairs 32 --out experiments/results/edit_leakage.json
"""

from __future__ import annotations

import argparse
import json
import os

import jax.numpy as jnp
import numpy as np

from experiments.tokenizer_error_by_length import held_out_clips
from hvla_jax import features as F
from hvla_jax import skeleton as S
from hvla_jax.tokenizer import api, runner


def _position_columns(part: int) -> np.ndarray:
    """The part's ``<joint>.pos_*`` feature columns (the pelvis has none: it is the root)."""
    names = [f"{S.JOINT_NAMES[j]}.pos_{a}" for j in S.PART_JOINTS[part] for a in "xyz"]
    return np.array([F.FEATURE_NAMES.index(n) for n in names if n in F.FEATURE_NAMES], np.int32)


def leakage(tok: api.MotionTokenizer, pairs, parts: list[str]) -> dict[str, float]:
    """{part: mean movement (mm) of its decoded local joint positions} when ``parts``' tokens
    of each pair's first clip are replaced by the second clip's (pairs of joints [T, 15, 3])."""
    moved = {p: [] for p in S.PART_NAMES}
    for a, b in pairs:
        ta, tb = api.encode(tok, a), api.encode(tok, b)
        edited = ta
        for p in parts:
            edited = api.replace_part(tok, edited, tb, p)
        x = np.asarray(api.decode_tokens(tok, jnp.asarray(np.stack([ta, edited]))))
        x = x[:, : np.shape(a)[0]] * np.asarray(tok.std) + np.asarray(tok.mean)  # the clip's frames
        for i, p in enumerate(S.PART_NAMES):
            c = _position_columns(i)
            d = (x[0][:, c] - x[1][:, c]).reshape(x.shape[1], -1, 3)
            moved[p].append(float(np.linalg.norm(d, axis=-1).mean() * 1000.0))
    return {p: float(np.mean(v)) for p, v in moved.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", required=True, help="a tokenizer work directory or export")
    ap.add_argument("--data", required=True, help="a dataset written by `hvla data synth`")
    ap.add_argument("--part", action="append", default=None,
                    help=f"part whose tokens are swapped (repeatable; {', '.join(S.PART_NAMES)})")  # fmt: skip
    ap.add_argument("--pairs", type=int, default=32)
    ap.add_argument("--split-key", default="split_random")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    parts = args.part or ["left_arm", "right_arm"]
    for p in parts:
        if p not in S.PART_NAMES:
            ap.error(f"--part {p!r}: expected one of {', '.join(S.PART_NAMES)}")
    tok = runner.load_tokenizer(args.workdir)
    clips = held_out_clips(ap, args.data, args.split_key, 2 * args.pairs, tok, minimum=2)
    pairs = list(zip(clips[0::2], clips[1::2], strict=False))
    out = leakage(tok, pairs, parts)
    print(
        f"{args.workdir} (cross_part={tok.cfg.cross_part}): {', '.join(parts)} swapped in "
        f"{len(pairs)} pairs; decoded local positions moved:"
    )
    print("| part | moved |")
    print("| --- | ---: |")
    for p, v in out.items():
        print(f"| {p}{' (swapped)' if p in parts else ''} | {v:.2f} mm |")
    if args.out:
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        with open(args.out, "w") as f:
            json.dump({"workdir": args.workdir, "cross_part": tok.cfg.cross_part,
                       "swapped": parts, "pairs": len(pairs), "moved_mm": out}, f, indent=2)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
