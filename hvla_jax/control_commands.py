"""What ``hvla controller train|eval|rollout`` do, and their arguments.

    hvla controller train --config experiments/controller_ci_tiny.py --workdir runs/ctl
    hvla controller eval --workdir runs/ctl --out experiments/results/controller_ctl.json
    hvla controller rollout --workdir runs/ctl --out runs/ctl/rollout.mp4 --clip 0
    hvla controller references --config experiments/controller_default.py --workdir runs/ctl

Hooked into :mod:`hvla_jax.cli` by ``add_controller_parser(sub)`` and, for
``args.command == "controller"``, ``getattr(control_commands, args.controller_command)(args)``.
"""

from __future__ import annotations

import argparse
import json
import os

# Rendering (rollout) needs a GL backend chosen before MuJoCo is first imported; headless here.
os.environ.setdefault("MUJOCO_GL", "egl")


def add_controller_parser(subparsers) -> None:
    ctl = subparsers.add_parser(
        "controller", help="train, evaluate and film the G1 tracking controller (Brax PPO, MJX)"
    )
    csub = ctl.add_subparsers(dest="controller_command", required=True)

    def config_args(p, *, required_workdir=True):
        p.add_argument("--workdir", required=required_workdir,
                       help="run folder: config.json, observation_layout.json, checkpoints/, tb/")  # fmt: skip
        p.add_argument("--config", help="experiment file defining get_config() "
                       "(experiments/controller_*.py)")  # fmt: skip
        p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                       help="override a config field, e.g. --set ppo.num_envs=64 (repeatable)")  # fmt: skip

    train = csub.add_parser("train", help="train with Brax PPO; resumes from the latest checkpoint "
                            "(with WORKDIR/config.json's settings unless --config is given)")  # fmt: skip
    config_args(train)
    train.add_argument("--data", help="a motion dataset folder (= --set motions.source=DIR); "
                       "default: synthetic clips")  # fmt: skip
    train.add_argument("--cache-dir", help="where retargeted references are cached "
                       "(= --set motions.cache_dir=DIR; default WORKDIR/references)")  # fmt: skip
    train.add_argument("--timesteps", type=int, help="= --set ppo.num_timesteps=N")
    train.add_argument("--num-envs", type=int, help="= --set ppo.num_envs=N")

    refs = csub.add_parser("references", help="retarget the run's reference motions and cache "
                           "them, without training (e.g. on a CPU before a GPU run: "
                           "JAX_PLATFORMS=cpu)")  # fmt: skip
    config_args(refs)
    refs.add_argument("--data", help="= --set motions.source=DIR (default: synthetic clips)")
    refs.add_argument(
        "--cache-dir", help="= --set motions.cache_dir=DIR (default WORKDIR/references)"
    )

    ev = csub.add_parser("eval", help="held-out tracking metrics in MJX and CPU MuJoCo")
    config_args(ev)
    ev.add_argument("--max-clips", type=int, default=0, help="first N held-out clips (0: all)")
    ev.add_argument("--no-cpu-mujoco", action="store_true", help="MJX only (no sim-to-sim)")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--out", help="JSON file for the metrics (and a .md table beside it)")

    ro = csub.add_parser("rollout", help="a video of the robot tracking a held-out clip")
    config_args(ro)
    ro.add_argument("--out", required=True, help="video file (.mp4 or .gif)")
    ro.add_argument("--clip", type=int, default=0, help="index into the held-out clips")
    ro.add_argument("--sim", choices=["mjx", "mujoco"], default="mjx")
    ro.add_argument("--stride", type=_stride, default=2, help="keep every n-th control step (>= 1)")
    ro.add_argument("--height", type=int, default=240)
    ro.add_argument("--width", type=int, default=320)


def _stride(text: str) -> int:
    """--stride's type: an integer >= 1 (argparse names the flag when this fails)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def _config(args: argparse.Namespace, *, saved: bool):
    """--config, else the run's own config (for eval/rollout always; for train when the
    workdir already holds one, so that a resume keeps its settings; a new train run: the
    defaults), then --set and named flags."""
    from hvla_jax import config as cfg_lib
    from hvla_jax.control import ppo

    if args.config:
        cfg = ppo.load_config_file(args.config)
    elif saved or os.path.exists(os.path.join(args.workdir, "config.json")):
        cfg = ppo.read_config(args.workdir)
    else:
        cfg = ppo.ControllerConfig()
    sets = list(args.set)
    for flag, field in (("data", "motions.source"), ("cache_dir", "motions.cache_dir"),
                        ("timesteps", "ppo.num_timesteps"), ("num_envs", "ppo.num_envs")):  # fmt: skip
        if getattr(args, flag, None) is not None:
            sets.append(f"{field}={getattr(args, flag)}")
    return cfg_lib.override(cfg, sets)


def train(args: argparse.Namespace) -> int:
    from hvla_jax.control import ppo

    cfg = _config(args, saved=False)
    if not args.config and os.path.exists(os.path.join(args.workdir, "config.json")):
        print(f"continuing with {os.path.join(args.workdir, 'config.json')} (no --config)")
    result = ppo.train_controller(cfg, args.workdir)
    last = {k: v for k, v in result.metrics.items() if k.startswith("eval/episode_reward")}
    print(
        f"trained {result.step} env steps (this run from {result.start_step}, "
        f"{result.wall_s:.0f} s); checkpoints in {args.workdir}/checkpoints"
        + (f"; {', '.join(f'{k} {v:.4g}' for k, v in last.items())}" if last else "")
    )
    return 0


def references(args: argparse.Namespace) -> int:
    """Retarget and cache the reference clips that ``train`` with the same config will read."""
    from hvla_jax.control import ppo

    cfg = _config(args, saved=False)
    path = ppo.reference_cache_path(cfg.motions, args.workdir)
    cached = os.path.exists(path)
    refs = ppo.load_references(
        cfg.motions, workdir=args.workdir, dt=cfg.env.ctrl_dt,
        min_frames=int(max(cfg.env.lookahead)) + 2,
    )  # fmt: skip
    print(
        f"{'already cached' if cached else 'cached'}: {path} "
        f"({refs['train'].num_clips} train clips, {refs['eval'].num_clips} held-out clips)"
    )
    return 0


def _eval_env(args):
    from hvla_jax.control import evaluate

    cfg = _config(args, saved=True) if (args.config or args.set) else None
    return evaluate.load_for_eval(args.workdir, cfg, max_clips=getattr(args, "max_clips", 0))


def eval(args: argparse.Namespace) -> int:  # noqa: A001 - the subcommand's name
    from hvla_jax.control import evaluate

    env, policy, info = _eval_env(args)
    res = evaluate.evaluate(env, policy, seed=args.seed, cpu_mujoco=not args.no_cpu_mujoco)
    table = {k: res[k] for k in ("mjx", "mujoco_cpu") if k in res}
    out = {
        "workdir": os.path.abspath(args.workdir),
        "env_steps": info["step"],
        "clips": int(env.references.num_clips),
        "seconds": res["seconds"],
        **table,
    }
    print(evaluate.markdown_table(table))
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(out, f, indent=2)
        with open(os.path.splitext(args.out)[0] + ".md", "w") as f:
            f.write(evaluate.markdown_table(table) + "\n")
        print(f"wrote {args.out}")
    return 0


def rollout(args: argparse.Namespace) -> int:
    import numpy as np

    from hvla_jax.control import evaluate
    from hvla_jax.control import rollout as video

    video.check_stride(args.stride)  # before loading and compiling anything
    env, policy, _ = _eval_env(args)
    n = env.references.num_clips
    if not 0 <= args.clip < n:
        raise ValueError(f"--clip {args.clip}: expected 0..{n - 1} (held-out clips)")
    run = evaluate.rollout_mjx if args.sim == "mjx" else evaluate.rollout_mujoco
    r = run(env, policy, np.array([args.clip]))
    m = evaluate.tracking_metrics(r, env.references, 1.0 / env.dt)
    path = video.save_rollout_video(
        args.out, r, env.references, 0, stride=args.stride, height=args.height, width=args.width
    )
    print(f"wrote {path}: clip {args.clip} ({args.sim}), mpjpe {m['mpjpe_mm']:.0f} mm, "
          f"success {bool(m['success_rate'])}")  # fmt: skip
    return 0
