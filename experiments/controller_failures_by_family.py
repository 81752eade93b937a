"""Where a controller fails: its held-out clips grouped by motion family (synthetic motions).

    python experiments/controller_failures_by_family.py --workdir runs/ppo_effort_h100 \
        --out experiments/results/controller_failures_by_family_188m.json

The policy tracks each held-out clip from frame 0 in MJX (``evaluate.rollout_mjx``, as
``hvla controller eval`` does); ``evaluate.tracking_metrics`` scores the clips of each family
(``meta["family"]`` of ``data_pipelines.synthetic``). Also per clip: its family, length, the
frame of its first termination, what raised it there (fall, lost track or NaN), and how fast the
reference's planted ankles slide (``foot_skate``: an infeasible reference would show there). ``--zero-action``
replaces the policy's actions by zeros (PD on the reference), the baseline.
"""

from __future__ import annotations

import argparse
import collections
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from hvla_jax import metrics as mx
from hvla_jax.control import evaluate, ppo


def clip_families(motions: ppo.MotionConfig) -> dict[int, str]:
    """{clip index: family} of the synthetic motions a controller config draws."""
    if motions.source != "synthetic":
        raise ValueError(
            f"motions.source: families are known for synthetic motions only, got {motions.source!r}"
        )
    from data_pipelines.synthetic import generate_clips

    return {
        int(c.meta["index"]): str(c.meta["family"])
        for c in generate_clips(motions.num_clips, motions.seed, motions.fps)
    }


def foot_skate(keypoints: np.ndarray, length: int, fps: float, *, tol: float = 0.02) -> float:
    """Mean horizontal ankle speed (m/s) of one reference clip while an ankle is within ``tol``
    of the clip's lowest ankle height (``metrics.foot_skating``'s mean speed, no moving
    average), over 0.1 s steps: finite differences at 50 Hz would count jitter as sliding.
    keypoints [L, 15, 3]."""
    step = max(1, int(round(fps * 0.1)))
    j = np.asarray(keypoints)[:length:step]
    res = mx.foot_skating(j, fps / step, height_thresh=tol, avg_window=1)
    return float(res.mean_speed) / 1000.0


def by_family(rollout: dict, references, ids: np.ndarray, families: dict[int, str], fps: float):
    """(rows per family, rows per clip) of one rollout."""
    names = np.array([families[int(i)] for i in np.asarray(ids)[rollout["clips"]]])
    lengths = np.asarray(rollout["lengths"])
    _, failed = evaluate.terminations(rollout)
    first = evaluate.tracked_frames(rollout)
    at = np.minimum(first, failed.shape[1] - 1)  # the flags of the first termination

    def why(k):
        if not failed[k].any():
            return None
        if rollout["nan"][k, at[k]]:
            return "nan"
        return "fall" if rollout["fall"][k, at[k]] else "lost track"

    clips = [
        {
            "clip": int(np.asarray(ids)[c]),
            "family": str(names[k]),
            "frames": int(lengths[k]),
            "terminated_at": int(first[k]) if failed[k].any() else None,
            "why": why(k),
            "reference_foot_skate_m_s": foot_skate(
                np.asarray(references.keypoints)[c], int(lengths[k]), fps
            ),
        }
        for k, c in enumerate(rollout["clips"])
    ]
    rows = {}
    for fam in sorted(set(names)):
        sel = np.flatnonzero(names == fam)
        sub = {
            k: (v[sel] if isinstance(v, np.ndarray) and v.ndim else v) for k, v in rollout.items()
        }
        m = evaluate.tracking_metrics(sub, references, fps)
        rows[fam] = {
            "clips": int(len(sel)),
            "no_fall": int(round(m["success_rate"] * len(sel))),
            "mpjpe_mm": m["mpjpe_mm"],
            "tracked_fraction": m["tracked_fraction"],
            "mean_frames": float(lengths[sel].mean()),
            "reference_foot_skate_m_s": float(
                np.mean([clips[i]["reference_foot_skate_m_s"] for i in sel])
            ),
            "mean_seconds_to_termination": float(
                np.mean([first[i] / fps for i in sel if failed[i].any()] or [np.nan])
            ),
        }
    return rows, clips


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--workdir", required=True, help="a controller run (it reads its reference cache)"
    )
    ap.add_argument("--zero-action", action="store_true", help="zeros instead of the policy")
    ap.add_argument("--out", required=True, help="JSON file for the table")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cfg = ppo.read_config(args.workdir)
    loaded = ppo.load_references(cfg.motions, workdir=args.workdir, dt=cfg.env.ctrl_dt,
                                 min_frames=int(max(cfg.env.lookahead)) + 2)  # fmt: skip
    env, policy, info = evaluate.load_for_eval(args.workdir, references=loaded["eval"])
    if args.zero_action:
        trained = policy

        def policy(obs, key):
            action, extra = trained(obs, key)
            return jnp.zeros_like(action), extra

    ids = np.asarray(loaded["eval_ids"])
    fps = 1.0 / env.dt
    rollout = evaluate.rollout_mjx(env, policy, seed=args.seed)
    rows, clips = by_family(rollout, env.references, ids, clip_families(cfg.motions), fps)
    print("| family | clips | no fall | MPJPE | frames tracked | mean length | time to termination "
          "| reference foot skate |")  # fmt: skip
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for fam, r in sorted(rows.items(), key=lambda kv: kv[1]["tracked_fraction"]):
        print(f"| {fam} | {r['clips']} | {r['no_fall']} | {r['mpjpe_mm']:.1f} mm | "
              f"{100 * r['tracked_fraction']:.0f}% | {r['mean_frames'] / fps:.1f} s | "
              f"{r['mean_seconds_to_termination']:.1f} s | "
              f"{100 * r['reference_foot_skate_m_s']:.1f} cm/s |")  # fmt: skip
    why = collections.Counter(c["why"] for c in clips)
    print(f"terminations: {dict(why)}")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"workdir": os.path.abspath(args.workdir), "env_steps": info["step"],
                   "policy": "zero action" if args.zero_action else "trained",
                   "device": str(jax.devices()[0]), "families": rows, "clips": clips},
                  f, indent=2)  # fmt: skip
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
