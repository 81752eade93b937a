"""What ``hvla lm data|train|generate|eval`` do (parsing lives in :mod:`hvla_jax.cli`)."""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from hvla_jax.commands import check_sampling_args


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
    from hvla_jax import distributed

    distributed.from_args(args)  # before anything touches a device
    from hvla_jax.lm.runner import train as run

    cfg = _config(args)
    _, last_eval = run(cfg, args.tokens, args.workdir, progress=not args.no_progress)
    if not distributed.is_primary():
        return 0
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

    check_sampling_args(args)
    lm = load_lm(args.workdir)
    tok = load_tokenizer(args.tokenizer)
    if tok.codebook.shape[1] != lm.vocab.num_codes:
        raise ValueError(
            f"--tokenizer {args.tokenizer}: {tok.codebook.shape[1]} codes per part, but the model "
            f"in {args.workdir} was trained on {lm.vocab.num_codes}"
        )
    motions = generate_motion(
        lm, args.text, jax.random.PRNGKey(args.seed), num=args.num, max_steps=args.max_steps,
        temperature=args.temperature, top_k=args.top_k, top_p=args.top_p, guidance=args.guidance,
        guidance_steps=args.guidance_steps,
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

    names = gain_subtasks(args.gains)  # before any loading: a misspelt name costs nothing
    if names and args.gain_clips < 2:
        raise ValueError(f"--gain-clips {args.gain_clips}: a prompt swap needs at least 2 clips")
    from hvla_jax.checkpoint import load_config_json

    lm = load_lm(args.workdir)
    trained = load_config_json(args.workdir).get("lm_train", {})
    trained_key = trained.get("split_key", "split_random")
    # by default the held-out split of the key the model was trained with, at its context
    args.split_key = args.split_key or trained_key
    args.seq_len = args.seq_len or int(trained.get("seq_len", 512))
    data = TokenDataset(args.tokens)
    idx = data.indices(args.split, split_key=args.split_key)
    if not idx:
        raise ValueError(f"--tokens {args.tokens}: no clips in split {args.split_key}={args.split}")
    # (which data the model trained on is not recorded: a warning, for data of the same layout)
    seen = set(idx) & set(data.indices("train", split_key=trained_key))
    if seen:
        print(f"warning: --split {args.split} --split-key {args.split_key}: {len(seen)} of its "
              f"{len(idx)} clips are in {trained_key}=train, the split this model trained on; "
              "if it trained on these data, the figures are not held-out", file=sys.stderr)  # fmt: skip
    pb = PackedBatches(data, idx, vocab=lm.vocab, text=lm.text, seq_len=args.seq_len,
                       batch_size=args.batch_size, seed=args.seed,
                       caption_crop=args.caption_crop, packing=args.packing)  # fmt: skip
    batches = [{k: jnp.asarray(v) for k, v in pb.batch(i).items()} for i in range(args.batches)]
    result = evaluate(lm.params, lm.cfg, batches)
    result.update(
        {
            "split": args.split,
            "split_key": args.split_key,
            "caption_crop": args.caption_crop,
            "packing": args.packing,
        }
    )
    print(
        ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in result.items())
    )
    if names:
        from hvla_jax.lm import probe

        clips = [data.clip(i) for i in idx[: args.gain_clips]]
        gains = probe.prompt_gains(lm, clips, names, seed=args.seed, seq_len=args.seq_len,
                                   batch_size=32)  # fmt: skip
        result["prompt_gain"] = gains
        print("prompt-swap gain (answer loss after another clip's prompt - after its own, "
              "nats/token):")  # fmt: skip
        for name, g in gains.items():
            print(f"  {name:34s} {g['gain']:+.4f} (95% {g['gain_lo']:+.4f} .. "
                  f"{g['gain_hi']:+.4f}), loss {g['loss']:.3f}, {g['examples']} examples, "
                  f"{g['gain_per_answer']:+.3f} nats per answer of {g['answer_tokens']:.0f} "
                  "tokens")  # fmt: skip
            if "gain_by_part" in g:
                cells = ["  -   " if v is None else f"{v:+.4f}" for v in g["gain_by_part"]]
                print(f"  {'':34s} by part (token-step position 0..): {' '.join(cells)}")
                cells = ["  -   " if v is None else f"{v:+.4f}" for v in g["gain_by_step"]]
                print(f"  {'':34s} by token step from {g['step_bins']}: {' '.join(cells)}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)
        print(f"wrote {args.out}")
    return 0


def gain_subtasks(spec: str, flag: str = "--gains") -> tuple[str, ...]:
    """Subtask names from a comma list ('default': probe.DEFAULT_SUBTASKS, 'none': none)."""
    from hvla_jax import tasks
    from hvla_jax.lm import probe

    if spec.strip() in ("", "none"):
        return ()
    if spec.strip() == "default":
        return probe.DEFAULT_SUBTASKS
    names = tuple(n.strip() for n in spec.split(",") if n.strip())
    known = {s.name for s in tasks.SUBTASKS}
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(
            f"{flag}: unknown subtask(s) {', '.join(bad)}; expected names such as "
            f"{', '.join(probe.DEFAULT_SUBTASKS[:3])} (hvla_jax.tasks.SUBTASKS)"
        )
    return names


def _load_pair(args):
    from hvla_jax.lm.runner import load_lm
    from hvla_jax.tokenizer.runner import load_tokenizer

    lm = load_lm(args.workdir)
    tok = load_tokenizer(args.tokenizer)
    if tok.codebook.shape[0] != lm.vocab.num_parts or tok.codebook.shape[1] != lm.vocab.num_codes:
        raise ValueError(
            f"--tokenizer {args.tokenizer}: {tok.codebook.shape[0]} parts x {tok.codebook.shape[1]} "
            f"codes, but the model in {args.workdir} was trained on {lm.vocab.num_parts} x "
            f"{lm.vocab.num_codes} (use the tokenizer its token dataset was made with)"
        )
    return lm, tok


def _clip_tokens(tok, spec: str, what: str):
    """(canonical joints, tokens) of a clip named on the command line."""
    from hvla_jax.clip import canonicalize
    from hvla_jax.commands import load_clip
    from hvla_jax.errors import MotionDataError
    from hvla_jax.tokenizer import api

    try:
        clip = load_clip(spec, fps=tok.fps)
    except MotionDataError as e:
        raise MotionDataError(f"{what}: {e.reason}", path=e.path or spec, field=e.field) from None
    joints = canonicalize(np.asarray(clip.joints, np.float32))
    return joints, api.encode(tok, joints, path=spec)


def _split_spec(value: str, flag: str) -> tuple[str, str]:
    name, sep, path = value.partition(":")
    if not sep or not name or not path:
        raise ValueError(f"{flag} {value!r}: expected NAME:FILE, e.g. {flag} left_arm:walk.npz")
    return name.replace("_", " "), path


def generate_cli(args: argparse.Namespace) -> int:
    """``hvla generate``: text and conditions -> motion clips (npz + GIF) in --out."""
    import jax

    from hvla_jax import tasks
    from hvla_jax.lm import conditions as C
    from hvla_jax.lm.generation import answer_to_motion, generate_answers
    from hvla_jax.tokenizer import api

    check_sampling_args(args)
    context = None
    if getattr(args, "image", None):
        from hvla_jax.vision_commands import load_image, load_pair

        lm, tok = load_pair(args.workdir, args.tokenizer)
        image = load_image(args.image, lm.vcfg.image_size)
        context = lm.visual_tokens(np.repeat(image[None], args.num, axis=0))
    else:
        from hvla_jax.run_commands import is_vision_dir

        if is_vision_dir(args.workdir):
            raise ValueError(
                f"--workdir {args.workdir} is a vision adapter (hvla vision train): pass the "
                "image it should see with --image, or a language-motion model's directory"
            )
        lm, tok = _load_pair(args)
    fpt = tok.frames_per_token
    seconds = frames = None
    if args.time:
        seconds, frames = C.parse_duration(args.time)
    start = track = occlude = None
    steps = None
    if args.state_from:
        _, t = _clip_tokens(tok, args.state_from, "--state-from")
        start = t[-1]  # continue from where that clip ends
    if args.track:
        joint, path = _split_spec(args.track, "--track")
        if path.endswith(".npy") and os.path.isfile(path):
            arr = np.load(path)
            if arr.ndim != 2 or arr.shape[1] != 3:
                raise ValueError(
                    f"--track {path}: expected [T, 3] positions in metres, got {list(arr.shape)}"
                )
            tr = arr[::fpt]
        else:
            joints, _ = _clip_tokens(tok, path, "--track")
            if joint not in tasks.TRACK_JOINTS:
                raise ValueError(
                    f"--track {args.track}: joint must be one of {', '.join(tasks.TRACK_JOINTS)}"
                )
            tr = tasks.compute_tracks(joints, fpt)[tasks.TRACK_JOINTS.index(joint)]
        track = (joint, tr)
        steps = len(tr)
    if args.occlude:
        part, path = _split_spec(args.occlude, "--occlude")
        _, t = _clip_tokens(tok, path, "--occlude")
        occlude = (part, t)
        steps = len(t)
    cond = C.Conditions(caption=args.text, seconds=seconds, frames=frames, start_pose=start,
                        track=track, occlude=occlude)  # fmt: skip
    subtask, segments = C.build_prompt(cond, frames_per_token=fpt, fps=tok.fps)
    if seconds is not None or frames is not None:
        n = frames if frames is not None else int(round(seconds * tok.fps))
        steps = max(1, -(-n // fpt))
    max_steps = steps or args.max_steps
    min_steps = steps or 1
    answers = generate_answers(
        lm, [segments] * args.num, jax.random.PRNGKey(args.seed), kind="motion",
        max_steps=max_steps, min_steps=min_steps, temperature=args.temperature,
        top_k=args.top_k, top_p=args.top_p, context=context, guidance=args.guidance,
        guidance_steps=args.guidance_steps,
    )  # fmt: skip
    os.makedirs(args.out, exist_ok=True)
    print(f"task {subtask}: {tasks.segments_to_string(segments)}")
    for i, a in enumerate(answers):
        m = answer_to_motion(lm, a)
        j = api.decode(tok, m)
        base = os.path.join(args.out, f"motion_{i:02d}")
        np.savez(base + ".npz", joints=j, tokens=m, fps=np.float64(tok.fps), text=args.text or "",
                 subtask=subtask)  # fmt: skip
        from hvla_jax import viz

        viz.render_clip([j], base + ".gif", fps=tok.fps, titles=[args.text or subtask])
        print(
            f"wrote {base}.npz and .gif: {m.shape[0]} token steps, {j.shape[0]} frames ({j.shape[0] / tok.fps:.1f} s)"
        )
    return 0


def describe(args: argparse.Namespace) -> int:
    """``hvla lm describe CLIP``: the model's caption and duration of a motion."""
    import jax

    from hvla_jax import tasks
    from hvla_jax.lm.generation import answer_to_text, generate_answers

    lm, tok = _load_pair(args)
    _, t = _clip_tokens(tok, args.clip, "clip")
    motion = {"<Motion>": tasks.motion_span(t)}
    rng = jax.random.PRNGKey(args.seed)
    out = {}
    (cap,) = generate_answers(
        lm, [tasks.fill_template(tasks.get_subtask("motion_to_caption/plain").templates[0], motion)],
        rng, kind="caption", temperature=0.0,
    )  # fmt: skip
    out["caption"] = answer_to_text(lm, cap)
    for unit in ("frames", "seconds"):
        tmpl = tasks.get_subtask(f"motion_to_time/{unit}").templates[0]
        (a,) = generate_answers(lm, [tasks.fill_template(tmpl, motion)], rng, kind="time", unit=unit,
                                temperature=0.0)  # fmt: skip
        off = lm.vocab.frames_offset if unit == "frames" else lm.vocab.deciseconds_offset
        value = int(a[1]) - off
        out[unit] = value if unit == "frames" else value / 10
    out["true_frames"] = int(len(_clip_tokens(tok, args.clip, "clip")[0]))
    print(json.dumps(out, indent=2))
    return 0
