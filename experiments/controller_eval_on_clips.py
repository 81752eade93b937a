"""A controller (a run or an export) tracking the held-out clips of another run's config.

    python experiments/controller_eval_on_clips.py --workdir hvla_jax/assets/models/controller \
        --clips-config experiments/controller_default.py --clips-workdir runs/controller \
        --out experiments/results/controller_shipped_on_default_heldout.json

``hvla controller eval --workdir W`` scores W's policy on W's own held-out clips. Two policies
trained on different motion configs are compared here on one set: the test split of
``--clips-config``'s motions, read from (or retargeted into) ``--clips-workdir``'s reference
cache. The policy keeps its own env config (observation layout, gains); MJX and CPU MuJoCo.
"""

from __future__ import annotations

import argparse
import json
import os

from hvla_jax.control import evaluate, ppo


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", required=True, help="the policy: a controller run or export")
    ap.add_argument("--clips-config", required=True, help="experiment file whose motions to use")
    ap.add_argument("--clips-workdir", required=True, help="where those clips are cached")
    ap.add_argument("--out", required=True, help="JSON file for the metrics")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cfg = ppo.load_config_file(args.clips_config)
    own = ppo.read_config(args.workdir)
    refs = ppo.load_references(cfg.motions, workdir=args.clips_workdir, dt=own.env.ctrl_dt,
                               min_frames=int(max(own.env.lookahead)) + 2)["eval"]  # fmt: skip
    env, policy, info = evaluate.load_for_eval(args.workdir, references=refs)
    res = evaluate.evaluate(env, policy, seed=args.seed)
    table = {k: res[k] for k in ("mjx", "mujoco_cpu")}
    print(evaluate.markdown_table(table))
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"workdir": os.path.abspath(args.workdir), "env_steps": info["step"],
                   "clips_config": args.clips_config, "clips": int(env.references.num_clips),
                   "seconds": res["seconds"], **table}, f, indent=2)  # fmt: skip
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
