"""The zero action (PD on the reference, no network) on a controller run's held-out clips.

    python experiments/controller_zero_action_eval.py --workdir runs/controller \
        --out experiments/results/controller_default_zero_action_eval.json

The same env, clips and metrics as ``hvla controller eval --workdir W`` (MJX and CPU
MuJoCo), with the policy's actions replaced by zeros: the baseline that a trained policy
must beat (with ``env.action_mode="reference"`` a zero residual PD-tracks the clip).
"""

from __future__ import annotations

import argparse
import json
import os

import jax.numpy as jnp

from hvla_jax.control import evaluate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", required=True, help="a controller run or export folder")
    ap.add_argument("--out", required=True, help="JSON file for the metrics")
    ap.add_argument("--max-clips", type=int, default=0, help="first N held-out clips (0: all)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    env, policy, _ = evaluate.load_for_eval(args.workdir, max_clips=args.max_clips)

    def zero(obs, key):
        action, extra = policy(obs, key)
        return jnp.zeros_like(action), extra

    res = evaluate.evaluate(env, zero, seed=args.seed)
    table = {k: res[k] for k in ("mjx", "mujoco_cpu")}
    print(evaluate.markdown_table(table))
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"policy": "zero action", "workdir": os.path.abspath(args.workdir),
                   "clips": int(env.references.num_clips), "seconds": res["seconds"], **table},
                  f, indent=2)  # fmt: skip
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
