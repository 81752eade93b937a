"""What ``hvla vision data|train`` and ``hvla eval vision`` do (parsing in :mod:`hvla_jax.cli`)."""

from __future__ import annotations

import argparse
import itertools
import json
import os

from hvla_jax.commands import check_sampling_args


def add_vision_parser(sub) -> None:
    v = sub.add_parser("vision", help="egocentric vision tasks: scenes, data, fine-tuning")
    vsub = v.add_subparsers(dest="vision_command", required=True)
    d = vsub.add_parser("data", help="render scenes and script motions: OUT/train and OUT/test")
    d.add_argument("--out", required=True, help="data root to write (train/ and test/ inside)")
    d.add_argument("--train-scenes", type=int, default=200, help="training scenes per task")
    d.add_argument("--test-scenes", type=int, default=20, help="held-out scenes per task")
    d.add_argument("--image-size", type=int, default=96)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--tasks", default="", help="comma list (default: all eight)")
    d.add_argument("--workers", type=int, default=0, help="render processes (0: one per CPU)")
    d.add_argument("--no-progress", action="store_true")

    t = vsub.add_parser("train", help="fine-tune the vision adapter over a frozen language model")
    t.add_argument("--config", help="experiment file (experiments/vision_*.py)")
    t.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    t.add_argument("--data", required=True, help="vision data root (hvla vision data)")
    t.add_argument("--tokenizer", required=True, help="the motion tokenizer's work directory")
    t.add_argument("--lm", help="the language model's work directory (= --set vision_train.lm=DIR)")
    t.add_argument("--workdir", required=True)
    t.add_argument("--no-progress", action="store_true")


def add_eval_vision_parser(esub) -> None:
    e = esub.add_parser("vision", help="success rates on held-out vision scenes (the seed's table)")
    e.add_argument(
        "--workdir",
        required=True,
        help="the vision adapter's work directory, or a language model's (hvla lm train or "
        "export) to score it alone, text only",
    )
    e.add_argument("--data", required=True, help="vision data root (its test/ split is used)")
    e.add_argument("--tokenizer", required=True, help="the motion tokenizer's work directory")
    e.add_argument("--out", required=True, help="folder for vision.md and vision.json")
    e.add_argument("--max-trials", type=int, default=0, help="first N held-out scenes (0: all)")
    e.add_argument("--batch-size", type=int, default=32)
    e.add_argument("--temperature", type=float, default=1.0)
    e.add_argument("--top-k", type=int, default=0)
    e.add_argument("--top-p", type=float, default=1.0)
    e.add_argument("--image-guidance", type=float, default=1.0,
                   help="guidance weight on the image for the vision columns (1 = off): "
                        "log p(blank image) + w * (log p(image) - log p(blank image))")  # fmt: skip
    e.add_argument("--guidance", type=float, default=1.0,
                   help="guidance weight on the instruction, every column (1 = off; the twin "
                        "has the instruction emptied); not with --image-guidance")  # fmt: skip
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--controller", help="also track each motion with this controller in "
                   "physics (CPU MuJoCo) and judge the robot (column vision_physics)")  # fmt: skip
    e.add_argument("--no-progress", action="store_true")


def data(args: argparse.Namespace) -> int:
    from data_pipelines.vision_data import build_vision_dataset
    from hvla_jax.vision import tasks as vtasks

    chosen = tuple(t for t in args.tasks.split(",") if t) or vtasks.TASKS
    for split, n in (("train", args.train_scenes), ("test", args.test_scenes)):
        if n <= 0:
            continue
        info = build_vision_dataset(
            os.path.join(args.out, split), n, args.seed, split, image_size=args.image_size,
            tasks=chosen, workers=args.workers, progress=not args.no_progress,
        )  # fmt: skip
        print(f"wrote {os.path.join(args.out, split)}: {info['num_items']} scenes")
    return 0


def _config(args):
    from hvla_jax import config as cfg_lib

    cfg = cfg_lib.load_config_file(args.config) if args.config else cfg_lib.Config()
    sets = list(args.set)
    if args.lm:
        sets.append(f"vision_train.lm={os.path.abspath(args.lm)}")
    return cfg_lib.override(cfg, sets)


def train(args: argparse.Namespace) -> int:
    from hvla_jax.vision import runner

    cfg = _config(args)
    state, ev = runner.train(cfg, args.data, args.tokenizer, args.workdir,
                             progress=not args.no_progress)  # fmt: skip
    msg = f"trained {int(state.step)} steps; checkpoints in {args.workdir}/checkpoints"
    if ev:
        msg += f"; held-out answer loss {ev['loss']:.3f}, accuracy {ev['answer_accuracy']:.3f}"
    print(msg)
    return 0


def load_pair(workdir: str, tokenizer: str):
    """(vision model, motion tokenizer), checked to speak the same tokens."""
    from hvla_jax.tokenizer.runner import load_tokenizer
    from hvla_jax.vision.runner import load_vision_lm

    vlm = load_vision_lm(workdir)
    tok = load_tokenizer(tokenizer)
    if tok.codebook.shape[:2] != (vlm.vocab.num_parts, vlm.vocab.num_codes):
        raise ValueError(
            f"--tokenizer {tokenizer}: {tok.codebook.shape[0]} parts x {tok.codebook.shape[1]} "
            f"codes, but the model in {workdir} speaks {vlm.vocab.num_parts} x "
            f"{vlm.vocab.num_codes}"
        )
    return vlm, tok


def load_image(path: str, size: int):
    """An RGB image file as uint8 [size, size, 3]: a .png / .jpg of 8 bits a channel (via
    Pillow, or matplotlib without it), or a .npy array [H, W, 3] of integers 0..255 or floats
    in [0, 1]; an alpha channel only when every pixel is opaque. ValueError naming the file for
    what it cannot read faithfully (16-bit or float image files, values out of those ranges,
    transparency, a shape that is not a square RGB image). A square image of another size is
    resized (nearest neighbour), with a warning on stderr."""
    import sys

    import numpy as np

    if not os.path.isfile(path):
        raise ValueError(f"--image {path}: no such file")
    if path.endswith(".npy"):
        try:
            img = np.load(path)
        except (ValueError, OSError) as e:
            raise ValueError(f"--image {path}: not a readable .npy array ({e})") from None
    else:
        img = _read_image_file(path)
    img = np.asarray(img)
    if img.ndim != 3 or img.shape[-1] not in (3, 4) or img.shape[0] != img.shape[1]:
        raise ValueError(f"--image {path}: expected a square RGB image, got {list(img.shape)}")
    img = _as_uint8(img, path)
    if img.shape[-1] == 4:
        see_through = int((img[..., 3] < 255).sum())
        if see_through:
            raise ValueError(
                f"--image {path}: {see_through} of {img[..., 3].size} pixels are transparent "
                "(alpha below 255); expected an opaque RGB image (flatten it onto a background "
                "first)"
            )
        img = img[..., :3]
    if img.shape[0] != size:
        print(
            f"warning: --image {path}: {img.shape[0]} x {img.shape[1]} px, resized (nearest "
            f"neighbour) to the model's {size} x {size} (vision.image_size)",
            file=sys.stderr,
        )
        idx = (np.arange(size) * img.shape[0] / size).astype(int)
        img = img[idx][:, idx]
    return img


def _read_image_file(path: str):
    """An image file's pixels: uint8 [H, W, 3], or [H, W, 4] where it has transparency."""
    import numpy as np

    try:
        from PIL import Image
    except ImportError:
        import matplotlib.image as mpimg

        return mpimg.imread(path)  # PNG: floats in [0, 1]; JPEG: uint8
    try:
        with Image.open(path) as im:
            im.load()
            mode = im.mode
            if mode in ("I", "F") or mode.startswith("I;"):
                raise ValueError(
                    f"--image {path}: a {'float' if mode == 'F' else '16/32-bit integer'} "
                    f"image (mode {mode}); expected 8 bits a channel (save it as an 8-bit RGB "
                    "PNG or JPEG)"
                )
            alpha = "A" in mode or "a" in mode or "transparency" in im.info
            return np.asarray(im.convert("RGBA" if alpha else "RGB"))
    except OSError as e:
        raise ValueError(f"--image {path}: not a readable image ({e})") from None


def _as_uint8(img, path: str):
    """Integers 0..255 or floats in [0, 1] as uint8; ValueError naming ``path`` otherwise."""
    import numpy as np

    want = "expected integers 0..255 (8 bits a channel) or floats in [0, 1]"
    if img.dtype == np.uint8:
        return img
    if img.dtype.kind not in "uif":
        raise ValueError(f"--image {path}: dtype {img.dtype}; {want}")
    lo, hi = (img.min(), img.max()) if img.size else (0, 0)
    if img.dtype.kind == "f":
        if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo and hi <= 1.0):
            raise ValueError(f"--image {path}: {img.dtype} values {lo:g}..{hi:g}; {want}")
        return np.rint(np.asarray(img, np.float64) * 255.0).astype(np.uint8)
    if lo < 0 or hi > 255:
        raise ValueError(f"--image {path}: {img.dtype} values {lo}..{hi}; {want}")
    return img.astype(np.uint8)


def _physics_tracker(controller: str, fps: float):
    """[joints] -> ([the G1's simulated keypoints at human scale, or None where the robot fell,
    lost track or the motion is too short to track], control rate): batched retargeting, then
    the controller in CPU MuJoCo over every clip (as ``hvla run``)."""
    import numpy as np

    from hvla_jax.control import evaluate as cev
    from hvla_jax.control import ppo
    from hvla_jax.control import references as R
    from hvla_jax.robot import retarget
    from hvla_jax.run_commands import tracked_keypoints

    cfg = ppo.read_config(controller)
    dt = cfg.env.ctrl_dt
    min_frames = int(max(cfg.env.lookahead)) + 2

    def track(motions):
        out: list = [None] * len(motions)
        # too short to track once resampled to the control rate: a failure, not a crash
        keep = [i for i, m in enumerate(motions) if int(len(m) / fps / dt) >= min_frames + 1]
        if not keep:
            return out, 1.0 / dt
        joints, lengths = retarget.pad_clips([motions[i] for i in keep])
        res = retarget.unbatch(retarget.retarget_batch(joints, lengths, fps))
        refs = R.make_reference_set([np.asarray(r.qpos) for r in res], fps, dt=dt,
                                    min_frames=min_frames)  # fmt: skip
        env, policy, _ = cev.load_for_eval(controller, references=refs)
        roll = cev.rollout_mujoco(env, policy)
        for j, (i, r) in enumerate(zip(keep, res, strict=True)):
            out[i] = tracked_keypoints(roll, j, float(np.asarray(r.scale)), motions[i])
        return out, 1.0 / env.references.dt

    return track


def _image_size(data: str) -> int:
    """The test split's image size (a language model evaluated alone has none of its own)."""
    from data_pipelines.vision_data import VisionDataset

    return int(VisionDataset(os.path.join(data, "test")).info["image_size"][0])


def eval_vision(args: argparse.Namespace) -> int:
    import datetime

    import jax
    from tqdm.auto import tqdm

    from hvla_jax.vision import evaluate as ve
    from hvla_jax.vision.runner import open_split

    check_sampling_args(args)
    if args.image_guidance < 0:
        raise ValueError(
            f"--image-guidance {args.image_guidance}: expected a weight of at least 0 (1 = off)"
        )
    if args.guidance != 1.0 and args.image_guidance != 1.0:
        raise ValueError("--guidance and --image-guidance: guide on one of them (the other 1)")
    from hvla_jax import shipped

    if shipped.model_kind(args.workdir) == "lm":
        # a language model alone: its success on the instructions, text only (no adapter)
        if args.image_guidance != 1.0 or args.controller:
            raise ValueError(
                f"--workdir {args.workdir} is a language model (no adapter): "
                "--image-guidance and --controller need a vision adapter"
            )
        from hvla_jax.lm_commands import _load_pair

        vlm, tok = _load_pair(args)
        ds = open_split(args.data, "test", _image_size(args.data))
    else:
        vlm, tok = load_pair(args.workdir, args.tokenizer)
        ds = open_split(args.data, "test", vlm.vcfg.image_size)
    if abs(float(ds.info["fps"]) - float(tok.fps)) > 1e-6:
        raise ValueError(
            f"{ds.path}: motions at {ds.info['fps']} fps, but --tokenizer reads {tok.fps} fps"
        )
    n = len(ds) if args.max_trials <= 0 else min(args.max_trials, len(ds))
    # spread a limited number of trials over the tasks (the folder is ordered by task)
    by_task: dict[str, list[int]] = {}
    for i, r in enumerate(ds.rows):
        by_task.setdefault(r["task"], []).append(i)
    order = [
        i for group in itertools.zip_longest(*by_task.values()) for i in group if i is not None
    ]
    examples = [ds[i] for i in sorted(order[:n])]
    track_fn = _physics_tracker(args.controller, tok.fps) if args.controller else None
    bar = tqdm(total=n, desc="vision eval", unit="scene", disable=args.no_progress)
    result = ve.evaluate(
        vlm, tok, examples, jax.random.PRNGKey(args.seed), batch_size=args.batch_size,
        temperature=args.temperature, top_k=args.top_k, top_p=args.top_p, progress=bar.update,
        track_fn=track_fn, image_guidance=args.image_guidance, guidance=args.guidance,
    )  # fmt: skip
    bar.close()
    dev = jax.devices()[0]
    result["meta"] = {
        "date": datetime.date.today().isoformat(), "device": f"{dev.platform}: {dev.device_kind}",
        "workdir": args.workdir, "tokenizer": args.tokenizer, "data": args.data,
        "temperature": args.temperature, "top_k": args.top_k, "top_p": args.top_p,
        "image_guidance": args.image_guidance, "guidance": args.guidance, "seed": args.seed,
    }  # fmt: skip
    os.makedirs(args.out, exist_ok=True)
    md = ve.markdown(result)
    with open(os.path.join(args.out, "vision.md"), "w") as f:
        f.write(md)
    with open(os.path.join(args.out, "vision.json"), "w") as f:
        json.dump(result, f, indent=2)
    print(md)
    print(f"wrote {args.out}/vision.md and vision.json")
    return 0
