"""A controller (a run or an export), or the zero action, on chosen held-out clips.

    # the shipped policy on another run's held-out clips
    python experiments/controller_eval_on_clips.py --workdir hvla_jax/assets/models/controller \
        --clips-config experiments/controller_default.py --clips-workdir runs/controller \
        --out experiments/results/controller_shipped_on_default_heldout.json
    # the zero action (PD on the reference, no network) on a run's own held-out clips
    python experiments/controller_eval_on_clips.py --workdir runs/controller --zero-action \
        --out experiments/results/controller_default_zero_action_eval.json

``hvla controller eval --workdir W`` scores W's policy on W's own held-out clips. Here two
policies trained on different motion configs are compared on one set: the test split of
``--clips-config``'s motions, read from (or retargeted into) ``--clips-workdir``'s reference
cache (default: W's own clips). ``--zero-action`` replaces the policy's actions by zeros: with
``env.action_mode="reference"`` that PD-tracks the clip, the baseline a policy must beat. The
policy keeps its own env config (observation layout, gains); MJX and CPU MuJoCo.
"""

from __future__ import annotations

import argparse
import json
import os

import jax.numpy as jnp

from hvla_jax.control import evaluate, ppo


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", required=True, help="the policy: a controller run or export")
    ap.add_argument("--clips-config", help="experiment file whose held-out clips to track "
                    "(default: the workdir's own)")  # fmt: skip
    ap.add_argument("--clips-workdir", help="where those clips are cached (with --clips-config)")
    ap.add_argument("--zero-action", action="store_true", help="zeros instead of the policy")
    ap.add_argument("--out", required=True, help="JSON file for the metrics")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    refs = None
    if args.clips_workdir and not args.clips_config:
        ap.error("--clips-workdir is read only with --clips-config (whose clips it caches)")
    if args.clips_config:
        if not args.clips_workdir:
            ap.error("--clips-config needs --clips-workdir (where its clips are cached)")
        cfg = ppo.load_config_file(args.clips_config)
        own = ppo.read_config(args.workdir)
        refs = ppo.load_references(cfg.motions, workdir=args.clips_workdir, dt=own.env.ctrl_dt,
                                   min_frames=int(max(own.env.lookahead)) + 2)["eval"]  # fmt: skip
    env, policy, info = evaluate.load_for_eval(args.workdir, references=refs)
    if args.zero_action:
        trained = policy

        def policy(obs, key):
            action, extra = trained(obs, key)
            return jnp.zeros_like(action), extra

    res = evaluate.evaluate(env, policy, seed=args.seed)
    table = {k: res[k] for k in ("mjx", "mujoco_cpu")}
    print(evaluate.markdown_table(table))
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"workdir": os.path.abspath(args.workdir),
                   "policy": "zero action" if args.zero_action else "trained",
                   "env_steps": info["step"], "clips_config": args.clips_config,
                   "clips": int(env.references.num_clips), "seconds": res["seconds"], **table},
                  f, indent=2)  # fmt: skip
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
