"""Does the residual's authority limit an ankle strategy? A hand-made balance controller on the
G1's ``knees_bent`` keyframe, in CPU MuJoCo, with each action-scale rule of the tracking env.

The PD targets are the keyframe's joint angles plus ``scale * action`` (``tracking_env.
action_scales``, ``action_scale`` 0.25 as ``EnvConfig``), the env's 5 physics steps of 4 ms a
control step. Only the two ankle-pitch joints act: ``action = clip(kp * e + kd * de/dt, -1, 1)``
with ``e`` the centre of mass ahead of the feet (m). For each rule, a grid of (kp, kd) is run
for 10 s and the longest time before the pelvis drops below 0.5 m is reported. About a minute.

    python experiments/controller_balance_probe.py --out experiments/results/controller_balance_probe.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import os

import mujoco
import numpy as np

from hvla_jax.control import tracking_env as te
from hvla_jax.robot import g1

KP = (-100, -50, -20, 20, 50, 100)
KD = (-10, -3, 0, 3, 10)


def time_standing(m, scales, kp: float, kd: float, seconds: float = 10.0) -> float:
    lo, hi = g1.joint_limits(m)
    key = m.key(g1.DEFAULT_KEYFRAME)
    ankles = [g1.JOINT_INDEX["left_ankle_pitch_joint"], g1.JOINT_INDEX["right_ankle_pitch_joint"]]
    feet = [m.body("left_ankle_roll_link").id, m.body("right_ankle_roll_link").id]
    d = mujoco.MjData(m)
    d.qpos[:] = key.qpos
    mujoco.mj_forward(m, d)
    prev = None
    for step in range(int(seconds / 0.02)):
        e = d.subtree_com[1][0] - d.xpos[feet, 0].mean()
        de = 0.0 if prev is None else (e - prev) / 0.02
        prev = e
        action = np.zeros(m.nu)
        action[ankles] = np.clip(kp * e + kd * de, -1.0, 1.0)
        d.ctrl[:] = np.clip(key.qpos[7:] + scales * action, lo, hi)
        for _ in range(5):
            mujoco.mj_step(m, d)
        if d.qpos[2] < 0.5:
            return step * 0.02
    return seconds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="experiments/results/controller_balance_probe.json")
    args = ap.parse_args(argv)
    m = g1.load_model(timestep=0.004)
    cfg = te.default_config()
    cfg.action_scale = 0.25
    rows = [{"rule": "no action", "seconds": time_standing(m, np.zeros(m.nu), 0.0, 0.0)}]
    i = g1.JOINT_INDEX["left_ankle_pitch_joint"]
    for mode in te.ACTION_SCALE_MODES:
        cfg.action_scale_mode = mode
        scales = te.action_scales(m, cfg)
        runs = [(time_standing(m, scales, kp, kd), kp, kd) for kp, kd in itertools.product(KP, KD)]
        best = max(runs)
        rows.append({"rule": mode, "ankle_pitch_scale_rad": float(scales[i]),
                     "ankle_pitch_max_residual_torque_nm": float(scales[i] * m.actuator_gainprm[i, 0]),
                     "seconds": best[0], "kp": best[1], "kd": best[2]})  # fmt: skip
    print(
        "| rule | ankle-pitch scale (rad) | its torque at action 1 (N·m) | best time standing | kp, kd |"
    )
    print("| --- | ---: | ---: | ---: | --- |")
    for r in rows:
        print(f"| {r['rule']} | {r.get('ankle_pitch_scale_rad', 0):.3f} | "
              f"{r.get('ankle_pitch_max_residual_torque_nm', 0):.1f} | {r['seconds']:.2f} s | "
              f"{r.get('kp', '-')}, {r.get('kd', '-')} |")  # fmt: skip
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"rows": rows, "kp_grid": KP, "kd_grid": KD}, f, indent=2)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
