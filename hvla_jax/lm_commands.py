"""What ``hvla lm data|train|generate|eval`` do (parsing lives in :mod:`hvla_jax.cli`)."""

from __future__ import annotations

import argparse
import json
import os

import numpy as np


def _config(args: argparse.Namespace):
    from hvla_jax import config as cfg_lib

    cfg = cfg_lib.load_config_file(args.config) if args.config else cfg_lib.Config()
    return cfg_lib.override(cfg, list(args.set))


def data(args: argparse.Namespace) -> int:
    from data_pipelines.instructions import build_token_dataset

    info = build_token_dataset(
        args.data, args.tokenizer, args.out, split_key=args.split_key, progress=not args.no_progress
    )
    print(
        f"wrote {args.out}: {info['num_clips']} clips, {info['num_steps']} token steps"
        + (
            f"; {len(info['skipped'])} clips shorter than one token skipped"
            if info["skipped"]
            else ""
        )
    )
    return 0


def train(args: argparse.Namespace) -> int:
    from hvla_jax.lm.runner import train as run

    cfg = _config(args)
    _, last_eval = run(cfg, args.tokens, args.workdir, progress=not args.no_progress)
    if last_eval:
        print("held-out answers: " + ", ".join(f"{k} {v:.4g}" for k, v in last_eval.items()))
    print(f"checkpoints in {args.workdir}")
    return 0


def generate(args: argparse.Namespace) -> int:
    import jax

    from hvla_jax.lm.generation import generate_motion
    from hvla_jax.lm.runner import load_lm
    from hvla_jax.tokenizer import api
    from hvla_jax.tokenizer.runner import load_tokenizer

    lm = load_lm(args.workdir)
    tok = load_tokenizer(args.tokenizer)
    if tok.codebook.shape[1] != lm.vocab.num_codes:
        raise ValueError(
            f"--tokenizer {args.tokenizer}: {tok.codebook.shape[1]} codes per part, but the model "
            f"in {args.workdir} was trained on {lm.vocab.num_codes}"
        )
    motions = generate_motion(
        lm, args.text, jax.random.PRNGKey(args.seed), num=args.num, max_steps=args.max_steps,
        temperature=args.temperature, top_k=args.top_k,
    )  # fmt: skip
    motions = motions if isinstance(motions, list) else [motions]
    joints = [api.decode(tok, m) for m in motions]
    base, ext = os.path.splitext(args.out)
    ext = ext.lower()
    for i, (m, j) in enumerate(zip(motions, joints, strict=True)):
        path = args.out if len(joints) == 1 else f"{base}_{i}{ext}"
        if ext == ".npz":
            np.savez(path, joints=j, tokens=m, fps=np.float64(tok.fps), text=args.text)
        elif ext in (".gif", ".mp4"):
            from hvla_jax import viz

            viz.render_clip([j], path, fps=tok.fps, titles=[args.text])
        else:
            raise ValueError(f"--out {args.out}: expected .npz, .gif or .mp4")
        print(f"wrote {path}: {m.shape[0]} token steps, {j.shape[0]} frames")
    return 0


def eval(args: argparse.Namespace) -> int:  # noqa: A001 - the subcommand's name
    import jax.numpy as jnp

    from data_pipelines.instructions import PackedBatches, TokenDataset
    from hvla_jax.lm.runner import evaluate, load_lm

    lm = load_lm(args.workdir)
    data = TokenDataset(args.tokens)
    idx = data.indices(args.split, split_key=args.split_key)
    if not idx:
        raise ValueError(f"--tokens {args.tokens}: no clips in split {args.split_key}={args.split}")
    pb = PackedBatches(data, idx, vocab=lm.vocab, text=lm.text, seq_len=args.seq_len,
                       batch_size=args.batch_size, seed=args.seed)  # fmt: skip
    batches = [{k: jnp.asarray(v) for k, v in pb.batch(i).items()} for i in range(args.batches)]
    result = evaluate(lm.params, lm.cfg, batches)
    result.update({"split": args.split, "split_key": args.split_key})
    print(
        ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in result.items())
    )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)
        print(f"wrote {args.out}")
    return 0
