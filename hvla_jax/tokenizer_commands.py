"""What ``hvla tokenizer train|eval|encode|decode`` do (parsing lives in :mod:`hvla_jax.cli`)."""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from hvla_jax.errors import MotionDataError


def _config(args: argparse.Namespace):
    from hvla_jax import config as cfg_lib

    cfg = cfg_lib.load_config_file(args.config) if args.config else cfg_lib.Config()
    sets = list(args.set)
    if args.steps is not None:
        sets.append(f"tokenizer_train.steps={args.steps}")
    return cfg_lib.override(cfg, sets)


def train(args: argparse.Namespace) -> int:
    from hvla_jax.tokenizer.runner import summarize
    from hvla_jax.tokenizer.runner import train as run

    cfg = _config(args)
    kwargs = {"eval_limit": 0} if getattr(args, "no_eval", False) else {}
    _, last_eval = run(cfg, args.data, args.workdir, progress=not args.no_progress, **kwargs)
    if last_eval:
        print("held-out reconstruction:\n" + summarize(last_eval))
    print(f"checkpoints in {args.workdir}")
    return 0


def eval(args: argparse.Namespace) -> int:  # noqa: A001 - the subcommand's name
    from data_pipelines.dataset import MotionDataset
    from hvla_jax.tokenizer.evaluate import evaluate
    from hvla_jax.tokenizer.runner import eval_clips, load_tokenizer, summarize

    tok = load_tokenizer(args.workdir)
    ds = MotionDataset(args.data)
    if abs(ds.fps - tok.fps) > 1e-6:
        raise MotionDataError(f"dataset is at {ds.fps} fps, the tokenizer at {tok.fps}",
                              path=args.data)  # fmt: skip
    _refuse_trained_clips(args, ds, tok)
    clips = eval_clips(ds, args.split, args.split_key, args.limit,
                       min_frames=max(tok.frames_per_token, 2))  # fmt: skip
    if not clips:
        raise MotionDataError(f"no clips in split {args.split_key}={args.split}", path=args.data)
    result = evaluate(tok, clips)
    result.update({"split": args.split, "split_key": args.split_key, "data": args.data})
    print(summarize(result))
    if args.render:
        _render_reconstructions(tok, clips[: args.render], args.render_dir)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)
        print(f"wrote {args.out}")
    return 0


def _refuse_trained_clips(args: argparse.Namespace, ds, tok) -> None:
    """Refuse to score clips the tokenizer trained on. The dataset is the training one when its
    feature statistics are the tokenizer's (a dataset's statistics are its own); the training
    clips are that dataset's ``train`` clips of ``tokenizer_train.split_key``."""
    from hvla_jax.checkpoint import load_config_json

    if not (np.array_equal(np.asarray(tok.mean), ds.stats.mean)
            and np.array_equal(np.asarray(tok.std), ds.stats.std)):  # fmt: skip
        return  # other data: nothing of it was trained on
    key = load_config_json(args.workdir).get("tokenizer_train", {}).get("split_key", "split_random")
    trained = set(ds.indices("train", key))
    scored = ds.indices(args.split, args.split_key)
    both = [i for i in scored if i in trained]
    if both:
        raise MotionDataError(
            f"{len(both)} of the {len(scored)} clips of {args.split_key}={args.split} are "
            f"clips the tokenizer trained on ({key}=train): their errors would not be "
            f"held-out; evaluate a split of {key}, or train a tokenizer with "
            f"--set tokenizer_train.split_key={args.split_key}",
            path=args.data,
        )


def _render_reconstructions(tok, clips, out_dir: str) -> None:
    from hvla_jax import viz
    from hvla_jax.tokenizer.evaluate import reconstruct_batch

    os.makedirs(out_dir, exist_ok=True)
    recon, targets, _ = reconstruct_batch(tok, clips)
    for i, (r, t) in enumerate(zip(recon, targets, strict=True)):
        path = os.path.join(out_dir, f"reconstruction_{i:03d}.gif")
        viz.render_clip([t, r], path, fps=tok.fps, titles=["original", "tokenized and decoded"])
        print(f"wrote {path}")


def encode(args: argparse.Namespace) -> int:
    from hvla_jax.commands import load_clip
    from hvla_jax.tokenizer import api
    from hvla_jax.tokenizer.runner import load_tokenizer

    tok = load_tokenizer(args.workdir)
    clip = load_clip(args.clip, fps=tok.fps)
    ext = os.path.splitext(args.out)[1].lower()
    if ext not in (".npy", ".npz"):
        raise ValueError(f"--out {args.out}: expected .npy (tokens) or .npz (tokens and length)")
    tokens = api.encode(tok, clip.joints, path=args.clip)
    n = int(clip.joints.shape[0])
    if ext == ".npz":  # the clip's length too, so that decode gives back n frames, not T' x 4
        np.savez(args.out, tokens=tokens, num_frames=np.int64(n), fps=np.float64(tok.fps))
        print(f"wrote {args.out}: {tokens.shape[0]} token steps x {tokens.shape[1]} streams, "
              f"{n} frames")  # fmt: skip
    else:
        np.save(args.out, tokens)
        print(f"wrote {args.out}: {tokens.shape[0]} token steps x {tokens.shape[1]} streams (the "
              f"clip's {n} frames decode as {tokens.shape[0] * tok.frames_per_token}: pass "
              f"decode --num-frames {n}, or write .npz)")  # fmt: skip
    return 0


def decode(args: argparse.Namespace) -> int:
    from hvla_jax.tokenizer import api
    from hvla_jax.tokenizer.runner import load_tokenizer

    tok = load_tokenizer(args.workdir)
    num_frames = args.num_frames
    try:
        loaded = np.load(args.tokens)
        if isinstance(loaded, np.lib.npyio.NpzFile):
            with loaded:
                if "tokens" not in loaded.files:
                    raise MotionDataError(f"no 'tokens' array (has {loaded.files})",
                                          path=args.tokens)  # fmt: skip
                tokens = loaded["tokens"]
                if num_frames is None and "num_frames" in loaded.files:
                    num_frames = int(loaded["num_frames"])
        else:
            tokens = loaded
    except (OSError, ValueError) as e:
        if isinstance(e, MotionDataError):
            raise
        raise MotionDataError(f"not a valid .npy or .npz of token ids: {e}",
                              path=args.tokens) from None  # fmt: skip
    if num_frames is not None and num_frames < 1:
        raise ValueError(f"--num-frames {num_frames}: expected at least 1 frame")
    try:
        joints = api.decode(tok, tokens, num_frames=num_frames)
    except MotionDataError as e:
        raise e.with_path(args.tokens) from None
    ext = os.path.splitext(args.out)[1].lower()
    if ext == ".npz":
        np.savez(args.out, joints=joints, fps=np.float64(tok.fps))
    elif ext in (".gif", ".mp4"):
        from hvla_jax import viz

        viz.render_clip([joints], args.out, fps=tok.fps, titles=[os.path.basename(args.tokens)])
    else:
        raise ValueError(f"--out {args.out}: expected .npz, .gif or .mp4")
    print(f"wrote {args.out}: {joints.shape[0]} frames")
    return 0
