"""Why the zero action's episodes end: each clip tracked from frame 0 with zero residual (PD on
the reference) in the evaluation env (no pushes, no noise), MJX on the CPU, one jitted vmap.

Prints, per clip, the first control step that ends the episode and why (``fall``: pelvis
below the bound; ``lost``: mean keypoint error above it; ``end``: the clip ran out), and the
pelvis height and keypoint error 10 and 30 steps in; then the mean episode length.

    python experiments/controller_zero_action_terminations.py --workdir runs/ppo_h200_70m --split train --clips 64
    python experiments/controller_zero_action_terminations.py --workdir runs/ppo_h200_70m --standing
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from hvla_jax.control import ppo
from hvla_jax.control import references as refs
from hvla_jax.control import tracking_env as te


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", required=True, help="a controller run (its config and clips)")
    ap.add_argument("--split", default="train", choices=("train", "eval"))
    ap.add_argument("--clips", type=int, default=64, help="the first N clips of the split")
    ap.add_argument("--standing", action="store_true", help="the standing reference instead")
    ap.add_argument("--steps", type=int, default=150)
    args = ap.parse_args(argv)
    if args.steps < 31:
        ap.error(f"--steps {args.steps}: expected at least 31")
    cfg = ppo.read_config(args.workdir)
    if args.standing:
        ref = refs.standing_reference(dt=cfg.env.ctrl_dt)
    else:
        r = ppo.load_references(cfg.motions, workdir=args.workdir, dt=cfg.env.ctrl_dt,
                                min_frames=int(max(cfg.env.lookahead)) + 2)[args.split]  # fmt: skip
        n = min(r.num_clips, args.clips)
        ref = jax.tree_util.tree_map(lambda x: x[:n], r)
    env = te.TrackingEnv(ppo.eval_env_config(cfg.env), references=ref)
    pelvis = env._pelvis

    def roll(clip):
        s = env.reset_at(jax.random.PRNGKey(0), clip, 0)

        def body(s, _):
            s = env.step(s, jnp.zeros(env.action_size))
            m = s.metrics
            return s, (s.data.xpos[pelvis, 2], m["keypoint_error_per_step"], m["fall"],
                       m["tracking_lost"], m["clip_end"])  # fmt: skip

        return jax.lax.scan(body, s, None, length=args.steps)[1]

    z, kp, fall, lost, end = map(np.asarray, jax.jit(jax.vmap(roll))(jnp.arange(ref.num_clips)))
    lengths = []
    for i in range(ref.num_clips):
        done = (fall[i] + lost[i] + end[i]) > 0
        f = int(np.argmax(done)) if done.any() else args.steps
        why = "-" if f == args.steps else "fall" if fall[i, f] else "lost" if lost[i, f] else "end"
        lengths.append(min(f + 1, args.steps))  # a clip that never ends counts its steps
        print(f"clip {i:3d}  ends at step {lengths[-1]:3d} ({why:4s})  pelvis z {z[i, 9]:.3f} / "
              f"{z[i, 29]:.3f} m  keypoint error {kp[i, 9] * 1e3:.0f} / {kp[i, 29] * 1e3:.0f} mm "
              "(steps 10 / 30)")  # fmt: skip
    print(f"mean episode length {np.mean(lengths):.1f} control steps over {ref.num_clips} clips")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
