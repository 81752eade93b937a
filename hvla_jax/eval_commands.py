"""What ``hvla eval train-evaluator|t2m`` do (parsing lives in :mod:`hvla_jax.cli`)."""

from __future__ import annotations

import argparse
import json
import os
import sys

from hvla_jax.commands import check_sampling_args


def _evaluator_config(args):
    from hvla_jax import config as cfg_lib
    from hvla_jax.eval.evaluator import EvaluatorConfig

    cfg = (
        cfg_lib.load_config_file(args.config, EvaluatorConfig) if args.config else EvaluatorConfig()
    )
    return cfg_lib.override(cfg, list(args.set))


def train_evaluator(args: argparse.Namespace) -> int:
    from hvla_jax.eval.evaluator_runner import train_evaluator as run

    cfg = _evaluator_config(args)
    _, metrics = run(cfg, args.data, args.workdir, progress=not args.no_progress)
    if metrics:
        print(
            "held-out: "
            + ", ".join(f"{k} {v:.4g}" for k, v in metrics.items() if isinstance(v, float))
        )
    print(f"evaluator in {args.workdir}")
    return 0


def _parse_model(spec: str) -> tuple[str, str, str]:
    name, sep, rest = spec.partition("=")
    lm, sep2, tok = rest.partition(":")
    if not sep or not sep2 or not name or not lm or not tok:
        raise ValueError(f"--model {spec!r}: expected NAME=LM_WORKDIR:TOKENIZER_WORKDIR")
    return name, lm, tok


def load_models(specs) -> dict:
    """{name: (language model, tokenizer)} of ``--model NAME=LM_DIR:TOKENIZER_DIR`` specs."""
    from hvla_jax.lm_commands import _load_pair

    models = {}
    for spec in specs:
        name, lm_dir, tok_dir = _parse_model(spec)
        models[name] = _load_pair(argparse.Namespace(workdir=lm_dir, tokenizer=tok_dir))
    return models


def load_held_out(args: argparse.Namespace):
    """(t2m_tables.HeldOut, dataset indices) of ``--data``'s captioned ``--split`` clips (at most
    ``--limit``, cropped to ``--max-frames``, one caption each drawn with ``--seed``)."""
    import numpy as np

    from data_pipelines.dataset import MotionDataset
    from hvla_jax.clip import canonicalize
    from hvla_jax.eval import t2m_tables

    ds = MotionDataset(args.data)
    idx = [i for i in ds.indices(args.split, args.split_key) if ds.index[i]["captions"]][
        : args.limit
    ]
    if len(idx) < 32:
        raise ValueError(f"--data {args.data}: {len(idx)} captioned clips in {args.split_key}={args.split}; "
                         "R-precision needs at least 32")  # fmt: skip
    rng = np.random.default_rng(args.seed)
    held = t2m_tables.HeldOut(
        # cropped to what the models saw in training (their seq_len bounds the clip length)
        joints=[canonicalize(ds.joints(i))[: args.max_frames] for i in idx],
        captions=[
            ds.index[i]["captions"][int(rng.integers(len(ds.index[i]["captions"])))] for i in idx
        ],
        fps=ds.fps,
    )
    return held, idx


def _warn_if_evaluator_trained_on(args: argparse.Namespace, evaluator, idx) -> None:
    """Warn when held-out clips are in the evaluator's training split of ``--data`` (which data
    the evaluator trained on is not recorded, so this is a warning, not an error)."""
    from data_pipelines.dataset import MotionDataset

    ecfg = evaluator.cfg
    split, key = getattr(ecfg, "split", "train"), getattr(ecfg, "split_key", "split_random")
    seen = set(idx) & set(MotionDataset(args.data).indices(split, key))
    if seen:
        print(f"warning: {len(seen)} of the {len(idx)} clips of --split {args.split} "
              f"--split-key {args.split_key} are in {key}={split}, the split the evaluator "
              f"trained on; if it trained on {args.data}, its figures are not held-out",
              file=sys.stderr)  # fmt: skip


def t2m(args: argparse.Namespace) -> int:

    from hvla_jax.eval import t2m_tables
    from hvla_jax.eval.evaluator_runner import load_evaluator

    tiers = [t.strip() for t in args.tiers.split(",") if t.strip()]
    bad = [t for t in tiers if t not in t2m_tables.TIERS]
    if bad:
        raise ValueError(f"--tiers: unknown {bad}; expected some of {', '.join(t2m_tables.TIERS)}")
    check_sampling_args(args)
    if args.mm_captions < 0:
        raise ValueError(f"--mm-captions {args.mm_captions}: expected >= 0 (0 = no MultiModality)")
    if args.mm_captions and args.mm_generations < 2:
        raise ValueError(f"--mm-generations {args.mm_generations}: MultiModality needs at least 2 "
                         "motions a caption")  # fmt: skip
    evaluator = load_evaluator(args.evaluator)
    held, idx = load_held_out(args)
    if abs(float(held.fps) - float(evaluator.fps)) > 1e-6:
        raise ValueError(f"--data {args.data}: clips at {held.fps} fps, but the evaluator "
                         f"{args.evaluator} was trained at {evaluator.fps} fps; resample the "
                         "data first")  # fmt: skip
    _warn_if_evaluator_trained_on(args, evaluator, idx)
    models = load_models(args.model)
    results = t2m_tables.run_tables(
        models, evaluator, held, tiers=tiers, repeats=args.repeats, batch=args.batch,
        temperature=args.temperature, guidance=args.guidance,
        guidance_steps=args.guidance_steps, time_length=args.time_length,
        mm_captions=args.mm_captions, mm_generations=args.mm_generations, progress=print,
    )  # fmt: skip
    os.makedirs(args.out, exist_ok=True)
    meta = {"data": args.data, "split": args.split, "split_key": args.split_key, "clips": len(idx),
            "repeats": args.repeats, "evaluator": args.evaluator, "models": args.model,
            "temperature": args.temperature, "guidance": args.guidance,
            "guidance_steps": args.guidance_steps, "time_length": args.time_length,
            "mm_captions": args.mm_captions, "mm_generations": args.mm_generations}  # fmt: skip
    with open(os.path.join(args.out, "t2m.json"), "w") as f:
        json.dump({"meta": meta, "results": results}, f, indent=2)
    md = t2m_tables.to_markdown(results, tiers=tiers)
    with open(os.path.join(args.out, "t2m.md"), "w") as f:
        f.write(md)
    print(md)
    print(f"wrote {args.out}/t2m.md and t2m.json")
    return 0
