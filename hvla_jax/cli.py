"""The ``hvla`` command.

    hvla run "kick the ball" --scene 3   the main job: words (and an image) to a G1 rollout
    hvla quickstart --out DIR            a first look at the data: synthetic clips, stats, renders
    hvla data synth --num-clips N --seed S --out DIR
    hvla data build --source {humanml3d,amass,bvh,synthetic} --path P --out DIR
    hvla data check PATH                 validate a file or folder; non-zero exit on a bad one
    hvla data stats DIR                  print a dataset's statistics
    hvla show CLIP --out FILE            render a clip (a motion file, or DATASET_DIR:INDEX)
    hvla tokenizer train|eval|encode|decode   the compositional motion tokenizer
    hvla lm data|train|generate|describe|eval the language-motion model
    hvla eval train-evaluator|t2m             the text-motion evaluator and the generation tables
    hvla controller train|eval|rollout        the G1 tracking policy (Brax PPO on MJX)
    hvla vision data|train                    egocentric scenes and the vision adapter
    hvla run TEXT [--image FILE | --scene SEED]   words (+ image) to a G1 physics rollout + report
    hvla eval vision                          success rates on held-out vision scenes
    hvla export --workdir W --out DIR [--lm DIR]  a params-only model directory, for shipping
    hvla generate TEXT [--time 4s] [--state-from CLIP] [--track root:FILE] [--occlude PART:CLIP]

Errors in the user's input are printed as one line naming the file and what was expected,
with no traceback, and the exit status is non-zero.
"""

from __future__ import annotations

import argparse
import faulthandler
import signal
import sys
from collections.abc import Sequence

from hvla_jax import distributed
from hvla_jax.errors import MotionDataError

EXIT_BAD_INPUT = 2


def _add_data_parser(sub) -> None:
    data = sub.add_parser("data", help="make, build, check and inspect motion datasets")
    dsub = data.add_subparsers(dest="data_command", required=True)

    synth = dsub.add_parser("synth", help="generate the embedded synthetic motion dataset")
    synth.add_argument("--out", required=True, help="dataset folder to write")
    _add_config_args(synth)
    synth.add_argument("--summary", action="store_true", help="also write summary.png")

    build = dsub.add_parser("build", help="build a dataset from a local copy of real data")
    build.add_argument(
        "--source", required=True, choices=["humanml3d", "amass", "bvh", "synthetic"]
    )
    build.add_argument("--path", help="the local copy (folder or file); synthetic: unused")
    build.add_argument("--out", required=True, help="dataset folder (or TFDS data_dir) to write")
    build.add_argument("--fps", type=float, default=20.0)
    build.add_argument(
        "--joint-map", help="built-in skeleton map name or JSON file (our joint -> yours)"
    )
    build.add_argument("--quality", choices=["mocap", "video", "synthetic"], default=None)
    build.add_argument(
        "--format",
        choices=["hvla", "tfds"],
        default="hvla",
        help="hvla: the project's dataset folder; tfds: run the TFDS builder (array_record)",
    )
    build.add_argument("--num-clips", type=int, default=2000, help="synthetic only")
    build.add_argument("--seed", type=int, default=0, help="synthetic only")
    build.add_argument("--strict", action="store_true", help="exit non-zero if any file is bad")

    check = dsub.add_parser("check", help="validate a motion file or folder")
    check.add_argument("path")
    check.add_argument("--source", choices=["auto", "humanml3d", "amass", "bvh"], default="auto")
    check.add_argument("--joint-map", default=None)

    stats = dsub.add_parser("stats", help="print a dataset's statistics")
    stats.add_argument("path")


def _add_config_args(p) -> None:
    """An experiment file plus field overrides; the named flags override both."""
    p.add_argument("--config", help="experiment file defining get_config() (experiments/*.py)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a config field, e.g. --set synth.num_clips=500 (repeatable)")  # fmt: skip
    p.add_argument("--num-clips", type=int, help="= --set synth.num_clips=N")
    p.add_argument("--seed", type=int, help="= --set synth.seed=S")
    p.add_argument("--fps", type=float, help="= --set data.fps=F")
    p.add_argument("--workers", type=int, help="= --set synth.workers=W")


def _add_tokenizer_parser(sub) -> None:
    tok = sub.add_parser("tokenizer", help="train, evaluate and use the motion tokenizer")
    tsub = tok.add_subparsers(dest="tokenizer_command", required=True)
    train = tsub.add_parser("train", help="train (or resume) a tokenizer")
    train.add_argument("--data", required=True, help="dataset folder (hvla data synth/build)")
    train.add_argument("--workdir", required=True, help="checkpoints, logs; resumes if present")
    train.add_argument("--config", help="experiment file (experiments/tokenizer_*.py)")
    train.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    train.add_argument("--steps", type=int, help="= --set tokenizer_train.steps=N")
    train.add_argument("--no-progress", action="store_true")
    train.add_argument(
        "--no-eval",
        action="store_true",
        help="no held-out evaluation while training (hvla tokenizer eval measures it after)",
    )
    ev = tsub.add_parser("eval", help="reconstruction quality on held-out clips")
    ev.add_argument("--workdir", required=True)
    ev.add_argument("--data", required=True)
    ev.add_argument("--split", default="test")
    ev.add_argument("--split-key", default="split_random",
                    help="split_random | split_param | split_phrasing")  # fmt: skip
    ev.add_argument("--limit", type=int, default=1000, help="at most this many clips")
    ev.add_argument("--out", help="write the metrics as JSON here")
    ev.add_argument(
        "--render",
        type=int,
        default=0,
        help="also write this many GIFs: each clip beside its reconstruction",
    )
    ev.add_argument("--render-dir", default="tokenizer_eval", help="where the GIFs go")  # fmt: skip
    enc = tsub.add_parser("encode", help="a clip to tokens (.npy [T/4, P] int32)")
    enc.add_argument("--workdir", required=True)
    enc.add_argument("--clip", required=True, help="a motion file or DATASET_DIR:INDEX")
    enc.add_argument("--out", required=True,
                     help=".npy (the tokens) or .npz (the tokens and the clip's frame count)")  # fmt: skip
    dec = tsub.add_parser("decode", help="tokens to motion (.npz of joints, or .gif/.mp4)")
    dec.add_argument("--workdir", required=True)
    dec.add_argument("--tokens", required=True,
                     help=".npy of [T', P] token ids, or encode's .npz")  # fmt: skip
    dec.add_argument("--num-frames", type=int, default=None,
                     help="frames to keep (default: an .npz's num_frames, else T' x frames per token)")  # fmt: skip
    dec.add_argument("--out", required=True, help=".npz, .gif or .mp4")


def _add_lm_parser(sub) -> None:
    lm = sub.add_parser(
        "lm", help="instruction data, training and generation of the language-motion model"
    )
    lsub = lm.add_subparsers(dest="lm_command", required=True)
    data = lsub.add_parser("data", help="tokenise a dataset with a trained motion tokenizer")
    data.add_argument("--data", required=True, action="append",
                      help="dataset folder (hvla data synth/build); repeat it to join several "
                           "into one token dataset (a vision dataset's motions/ folder too)")  # fmt: skip
    data.add_argument("--tokenizer", required=True, help="tokenizer work directory")
    data.add_argument("--out", required=True, help="token dataset folder to write")
    data.add_argument(
        "--split-key", default="split_random", help="whose train split trains the text tokenizer"
    )
    data.add_argument("--no-progress", action="store_true")
    train = lsub.add_parser("train", help="train (or resume) the model, both stages")
    train.add_argument("--tokens", required=True, help="token dataset folder (hvla lm data)")
    train.add_argument("--workdir", required=True, help="checkpoints, logs; resumes if present")
    train.add_argument("--config", help="experiment file (experiments/lm_*.py)")
    train.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    train.add_argument("--no-progress", action="store_true")
    distributed.add_args(train)
    gen = lsub.add_parser("generate", help="text to motion (constrained decoding)")
    gen.add_argument("text", help="what the motion should be, e.g. 'a person waves'")
    gen.add_argument("--workdir", required=True, help="the model's work directory")
    gen.add_argument("--tokenizer", required=True, help="the motion tokenizer's work directory")
    gen.add_argument("--out", required=True, help=".npz, .gif or .mp4 (numbered when --num > 1)")
    gen.add_argument("--num", type=int, default=1)
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--temperature", type=float, default=0.7,
                     help="sampling temperature (0 = greedy); 0.7 gave the shipped model "
                          "its lowest FID (RESULTS.md)")  # fmt: skip
    gen.add_argument("--top-k", type=int, default=0)
    gen.add_argument("--top-p", type=float, default=1.0, help="nucleus sampling mass")
    gen.add_argument("--max-steps", type=int, default=50, help="token steps (4 frames each)")
    gen.add_argument("--guidance", type=float, default=1.0,
                     help="caption guidance weight w (1 = off): log p(no caption) + w * (log p(prompt) "
                        "- log p(no caption)); twice the decoding work")  # fmt: skip
    gen.add_argument("--guidance-steps", type=int, default=0,
                     help="caption guidance on the first N token steps only (0 = every step)")  # fmt: skip
    desc = lsub.add_parser("describe", help="the model's caption and duration of a motion clip")
    desc.add_argument("clip", help="a motion file or DATASET_DIR:INDEX")
    desc.add_argument("--workdir", required=True)
    desc.add_argument("--tokenizer", required=True)
    desc.add_argument("--seed", type=int, default=0)
    ev = lsub.add_parser("eval", help="answer loss and accuracy on held-out instruction data")
    ev.add_argument("--workdir", required=True)
    ev.add_argument("--tokens", required=True)
    ev.add_argument("--split", default="test")
    ev.add_argument("--split-key", default=None,
                    help="the split key (default: the model's lm_train.split_key); clips the "
                         "model trained on are refused")  # fmt: skip
    ev.add_argument("--batches", type=int, default=8)
    ev.add_argument("--batch-size", type=int, default=8)
    ev.add_argument("--seq-len", type=int, default=None,
                    help="held-out rows' length (default: the model's lm_train.seq_len)")  # fmt: skip
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument(
        "--gains",
        default="default",
        help="comma list of subtasks whose prompt-swap gain (how much the answers depend on "
        "the prompt, nats per answer token) is measured on the split's clips; 'default': one "
        "of each condition kind (hvla_jax.lm.probe.DEFAULT_SUBTASKS); 'none' to skip",
    )
    ev.add_argument("--gain-clips", type=int, default=128, help="clips per prompt-swap gain")
    ev.add_argument("--caption-crop", choices=("random", "start", "fit"), default="random",
                    help="where the held-out batches crop clips longer than the context: at a "
                         "random token step (the default, as in RESULTS.md), captioned "
                         "examples from the clip's start, or whole when they fit "
                         "(lm_train.caption_crop)")  # fmt: skip
    ev.add_argument("--packing", choices=("carry", "drop"), default="drop",
                    help="the held-out batches' packing (lm_train.packing): 'drop' (the default, "
                         "as in RESULTS.md) discards the example that does not fit a row, "
                         "'carry' opens the next row with it")  # fmt: skip
    ev.add_argument("--out", help="write the metrics as JSON here")


def _add_eval_parser(sub) -> None:
    ev = sub.add_parser("eval", help="the text-motion evaluator and the generation tables")
    esub = ev.add_subparsers(dest="eval_command", required=True)
    tr = esub.add_parser("train-evaluator", help="train (or resume) the contrastive evaluator")
    tr.add_argument("--data", required=True, help="dataset folder; only its train split is read")
    tr.add_argument("--workdir", required=True)
    tr.add_argument("--config", help="experiment file (experiments/evaluator_*.py)")
    tr.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    tr.add_argument("--no-progress", action="store_true")
    t = esub.add_parser("t2m", help="FID / Diversity / R-precision / MM-Dist tables, with 95%% CIs")
    t.add_argument("--evaluator", required=True, help="the evaluator's work directory")
    t.add_argument("--data", required=True, help="dataset folder holding the held-out clips")
    t.add_argument("--model", action="append", default=[], metavar="NAME=LM_DIR:TOKENIZER_DIR",
                   help="a model to score (repeatable), e.g. parts=runs/lm:runs/tok")  # fmt: skip
    t.add_argument(
        "--tiers",
        default="D",
        help="comma list of D,T,A,S_n,D+T,D+A,D+S_n,D+S1SN (the seed's tiers), Tr,D+Tr (root <Track>)",
    )
    t.add_argument("--split", default="test")
    t.add_argument("--split-key", default="split_random")
    t.add_argument("--limit", type=int, default=1000, help="at most this many held-out clips")
    t.add_argument("--max-frames", type=int, default=200,
                   help="crop held-out clips to this many frames (what the models trained on)")  # fmt: skip
    t.add_argument("--repeats", type=int, default=20)
    t.add_argument("--batch", type=int, default=64)
    t.add_argument("--temperature", type=float, default=1.0)
    t.add_argument("--guidance", type=float, default=1.0,
                   help="caption guidance weight w (1 = off): sample from log p(x | prompt "
                        "without its caption) + w * its difference to log p(x | prompt)")  # fmt: skip
    t.add_argument("--guidance-steps", type=int, default=0,
                   help="guide only the first N token steps of each motion (0 = all of it)")  # fmt: skip
    t.add_argument("--time-length", choices=["free", "forced"], default="free",
                   help="T and D+T tiers: leave the length to the model (free: the duration "
                        "error measures it) or hold it to the asked duration, as `hvla generate "
                        "--time` does (forced: the error is only the rounding to a token)")  # fmt: skip
    t.add_argument(
        "--mm-captions",
        type=int,
        default=32,
        help="MultiModality (tier D): this many captions a repeat (0 = leave it out)",
    )
    t.add_argument(
        "--mm-generations",
        type=int,
        default=10,
        help="MultiModality: motions generated for each of those captions (>= 2)",
    )
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", required=True, help="folder for t2m.md and t2m.json")
    from hvla_jax.vision_commands import add_eval_vision_parser

    add_eval_vision_parser(esub)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hvla", description="Humanoid-VLA in JAX: motion data, models and the G1 controller"
    )
    sub = parser.add_subparsers(dest="command", required=True)

    quick = sub.add_parser("quickstart", help="a first look at the embedded default data: a "
                           "synthetic dataset, its statistics, rendered clips")  # fmt: skip
    quick.add_argument("--out", default="out/quickstart")
    quick.add_argument("--render", type=int, default=4, help="how many clips to render")
    _add_config_args(quick)

    _add_data_parser(sub)
    _add_tokenizer_parser(sub)
    _add_lm_parser(sub)
    _add_eval_parser(sub)
    from hvla_jax.control_commands import add_controller_parser

    add_controller_parser(sub)
    from hvla_jax.vision_commands import add_vision_parser

    add_vision_parser(sub)
    from hvla_jax.run_commands import add_run_parser

    add_run_parser(sub)
    from hvla_jax.shipped import add_export_parser

    add_export_parser(sub)
    gen = sub.add_parser("generate", help="text (and conditions) to motion: npz + GIF in --out")
    gen.add_argument(
        "text", nargs="?", default=None, help="e.g. 'a person waves with the right hand'"
    )
    gen.add_argument("--workdir", required=True,
                     help="the language-motion model's work directory (with --image: the "
                          "vision adapter's, hvla vision train)")  # fmt: skip
    gen.add_argument("--image", help="an egocentric RGB image (.png/.jpg/.npy) to condition on")
    gen.add_argument("--tokenizer", required=True, help="the motion tokenizer's work directory")
    gen.add_argument("--out", required=True, help="folder for motion_NN.npz / .gif")
    gen.add_argument("--time", help="duration, e.g. 4s or 80f (the motion is exactly this long)")
    gen.add_argument("--state-from", help="start from the last pose of this clip")
    gen.add_argument(
        "--track", help="JOINT:FILE, joint root|left_hand|right_hand; FILE a clip or [T,3] .npy"
    )
    gen.add_argument(
        "--occlude", help="PART:CLIP, complete this part of the clip (left_arm, legs, ...)"
    )
    gen.add_argument("--num", type=int, default=1)
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--temperature", type=float, default=0.7,
                     help="sampling temperature (0 = greedy); 0.7 gave the shipped model "
                          "its lowest FID (RESULTS.md)")  # fmt: skip
    gen.add_argument("--top-k", type=int, default=0)
    gen.add_argument("--top-p", type=float, default=1.0, help="nucleus sampling mass")
    gen.add_argument("--max-steps", type=int, default=50, help="token steps (4 frames each)")
    gen.add_argument("--guidance", type=float, default=1.0,
                     help="caption guidance weight w (1 = off): log p(no caption) + w * (log p(prompt) "
                        "- log p(no caption)); twice the decoding work")  # fmt: skip
    gen.add_argument("--guidance-steps", type=int, default=0,
                     help="caption guidance on the first N token steps only (0 = every step)")  # fmt: skip

    show = sub.add_parser("show", help="render a clip to GIF/MP4")
    show.add_argument("clip", help="a .npy/.npz/.bvh file, or DATASET_DIR:INDEX")
    show.add_argument("--out", required=True, help=".gif or .mp4")
    show.add_argument("--compare", help="a second clip, drawn side by side")
    show.add_argument("--fps", type=float, default=20.0)
    show.add_argument("--joint-map", default=None)
    show.add_argument("--max-frames", type=int, default=None)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # `kill -USR1 PID` prints every thread's Python stack to stderr and the run goes on: where
    # a long run that stopped reporting is waiting (not where stderr is no file: a notebook,
    # a captured test)
    if hasattr(signal, "SIGUSR1"):
        try:
            faulthandler.register(signal.SIGUSR1, all_threads=True)
        except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is an OSError
            pass
    try:
        if args.command == "quickstart":
            from hvla_jax.commands import quickstart

            return quickstart(args)
        if args.command == "show":
            from hvla_jax.commands import show

            return show(args)
        if args.command == "tokenizer":
            from hvla_jax import tokenizer_commands

            return getattr(tokenizer_commands, args.tokenizer_command)(args)
        if args.command == "generate":
            from hvla_jax import lm_commands

            return lm_commands.generate_cli(args)
        if args.command == "controller":
            from hvla_jax import control_commands

            return getattr(control_commands, args.controller_command)(args)
        if args.command == "run":
            from hvla_jax import run_commands

            return run_commands.run(args)
        if args.command == "export":
            from hvla_jax import shipped

            return shipped.export_cli(args)
        if args.command == "vision":
            from hvla_jax import vision_commands

            return getattr(vision_commands, args.vision_command)(args)
        if args.command == "eval" and args.eval_command == "vision":
            from hvla_jax import vision_commands

            return vision_commands.eval_vision(args)
        if args.command == "eval":
            from hvla_jax import eval_commands

            return getattr(eval_commands, args.eval_command.replace("-", "_"))(args)
        if args.command == "lm":
            from hvla_jax import lm_commands

            return getattr(lm_commands, args.lm_command)(args)
        from hvla_jax import commands

        return getattr(commands, f"data_{args.data_command}")(args)
    except MotionDataError as e:
        print(f"hvla: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (FileNotFoundError, NotADirectoryError, IsADirectoryError) as e:
        print(f"hvla: error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ValueError as e:
        print(f"hvla: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("hvla: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
