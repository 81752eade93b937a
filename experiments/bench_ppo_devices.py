"""Brax PPO on the G1 tracking env over 1, 2, 4, 8 local GPUs: environment steps/s of training.

    python experiments/bench_ppo_devices.py --config experiments/controller_default.py \
        --devices 1,2,4,8 --epochs 3 [--set motions.retarget_batch=256] [--workdir /tmp/bench]

For each device count n, ``hvla_jax.control.ppo.train_controller`` runs ``--epochs`` training
epochs (no evaluations in between) of the config with ``ppo.max_devices_per_host = n``: Brax
pmaps the epoch over n devices, each stepping ``num_envs / n`` environments (the config's
num_envs is kept, so this is strong scaling of one training job). The figure is Brax's own
``training/sps`` of the last epoch (the first one includes compilation). Scaling efficiency:
sps(n) / (n * sps(1)). Reference motions are retargeted once, cached in the work directory.
Writes a table and ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import shutil
import tempfile

import jax


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="experiments/controller_default.py")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--devices", default="1,2,4,8")
    ap.add_argument("--epochs", type=int, default=3, help="timed: the last one")
    ap.add_argument("--workdir", default=None, help="for the reference cache (default: a tmp dir)")
    ap.add_argument("--out", default="experiments/results/bench_ppo_devices.json")
    args = ap.parse_args()

    from hvla_jax import config as cfg_lib
    from hvla_jax.control import ppo

    cfg = cfg_lib.override(ppo.load_config_file(args.config), list(args.set))
    root = args.workdir or tempfile.mkdtemp(prefix="bench_ppo_")
    loaded = ppo.load_references(
        cfg.motions, workdir=root, dt=cfg.env.ctrl_dt, min_frames=int(max(cfg.env.lookahead)) + 2
    )
    p = cfg.ppo
    steps_per_epoch = p.batch_size * p.unroll_length * p.num_minibatches
    rows = []
    for n in [int(c) for c in args.devices.split(",")]:
        if n > jax.local_device_count():
            print(f"skipping {n} devices: {jax.local_device_count()} here")
            continue
        run_cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(
            p, max_devices_per_host=n, num_timesteps=args.epochs * steps_per_epoch,
            num_evals=args.epochs + 1, run_evals=False))  # fmt: skip
        wd = os.path.join(root, f"run_{n}")
        shutil.rmtree(wd, ignore_errors=True)
        res = ppo.train_controller(
            run_cfg, wd, references=loaded["train"], eval_references=loaded["eval"],
            progress_fn=lambda s, m: None,
        )  # fmt: skip
        sps = [m["training/sps"] for _, m in res.history if "training/sps" in m]
        rows.append({"devices": n, "num_envs": p.num_envs, "envs_per_device": p.num_envs // n,
                     "epoch_env_steps": steps_per_epoch, "sps_per_epoch": sps,
                     "sps": sps[-1] if sps else None, "wall_s": res.wall_s})  # fmt: skip
        print(rows[-1], flush=True)
    one = next((r["sps"] for r in rows if r["devices"] == 1), None)
    for r in rows:
        r["scaling_efficiency"] = r["sps"] / (r["devices"] * one) if one and r["sps"] else None
    dev = jax.devices()[0]
    print(f"\n{dev.device_kind}: {args.config}, num_envs {p.num_envs}")
    print(f"{'devices':>7} {'envs/device':>11} {'env steps/s':>12} {'scaling':>8}")
    for r in rows:
        eff = f"{r['scaling_efficiency']:.0%}" if r["scaling_efficiency"] is not None else "-"
        sps = f"{r['sps']:12.0f}" if r["sps"] is not None else f"{'-':>12}"
        print(f"{r['devices']:7d} {r['envs_per_device']:11d} {sps} {eff:>8}")
    out = {"date": datetime.date.today().isoformat(), "device": dev.device_kind,
           "host": platform.node(), "config": args.config, "sets": args.set, "rows": rows}  # fmt: skip
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
