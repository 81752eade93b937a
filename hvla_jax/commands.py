"""What the ``hvla`` subcommands do (argument parsing lives in :mod:`hvla_jax.cli`)."""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time
from collections import Counter
from typing import Any

import numpy as np

from hvla_jax.clip import Clip
from hvla_jax.errors import MotionDataError

EXIT_OK, EXIT_BAD_FILE = 0, 1

MOTION_EXTENSIONS = {".npy": "humanml3d", ".npz": "amass", ".bvh": "bvh"}


def check_sampling_args(args: argparse.Namespace) -> None:
    """Refuse a negative ``--temperature``, ``--guidance`` or ``--guidance-steps`` before any
    model loads."""
    if getattr(args, "temperature", 1.0) < 0:
        raise ValueError(f"--temperature {args.temperature}: expected >= 0 (0 = greedy)")
    if getattr(args, "guidance", 1.0) < 0:
        raise ValueError(f"--guidance {args.guidance}: expected a weight of at least 0 (1 = off)")
    if getattr(args, "guidance_steps", 0) < 0:
        raise ValueError(f"--guidance-steps {args.guidance_steps}: expected >= 0 (0 = every step)")


# --------------------------------------------------------------------------------------------
# data synth / build


def resolve_config(args: argparse.Namespace):
    """The experiment config of ``--config`` (or the default), then ``--set``, then named flags."""
    from hvla_jax import config as cfg_lib

    cfg = cfg_lib.load_config_file(args.config) if args.config else cfg_lib.Config()
    sets = list(args.set)
    for flag, field in (("num_clips", "synth.num_clips"), ("seed", "synth.seed"),
                        ("fps", "data.fps"), ("workers", "synth.workers")):  # fmt: skip
        if getattr(args, flag, None) is not None:
            sets.append(f"{field}={getattr(args, flag)}")
    return cfg_lib.override(cfg, sets)


def _synthesize(out: str, num_clips: int, seed: int, fps: float, workers: int) -> dict[str, Any]:
    from data_pipelines.dataset import write_dataset
    from data_pipelines.synthetic import generate_clips

    if num_clips < 1:
        raise ValueError(f"--num-clips: expected at least 1, got {num_clips}")
    t0 = time.perf_counter()
    clips = generate_clips(num_clips, seed, fps, num_workers=max(1, workers))
    info = write_dataset(
        clips,
        out,
        source="synthetic",
        fps=fps,
        made_by={"generator": "data_pipelines.synthetic", "num_clips": num_clips, "seed": seed},
        report={"items": num_clips},
        total=num_clips,
    )
    seconds = time.perf_counter() - t0
    print(
        f"wrote {info['num_clips']} clips ({info['num_frames']} frames, {info['hours']:.2f} h) "
        f"to {out} in {seconds:.1f} s ({info['num_clips'] / seconds:.0f} clips/s)"
    )
    return info


def data_synth(args: argparse.Namespace) -> int:
    cfg = resolve_config(args)
    _synthesize(args.out, cfg.synth.num_clips, cfg.synth.seed, cfg.data.fps, cfg.synth.workers)
    if args.summary:
        _summary_plot(args.out, os.path.join(args.out, "summary.png"))
    return EXIT_OK


def _joint_map(name_or_path: str | None):
    if name_or_path is None:
        return None
    from hvla_jax.skeleton import get_skeleton_map

    return get_skeleton_map(name_or_path)


def data_build(args: argparse.Namespace) -> int:
    if args.source == "synthetic":
        given = [f for f, v in (("--joint-map", args.joint_map), ("--quality", args.quality)) if v]
        if given:
            raise ValueError(f"{', '.join(given)}: not used by --source synthetic")
        if args.format == "tfds":
            return _build_tfds(args)
        _synthesize(args.out, args.num_clips, args.seed, args.fps, workers=os.cpu_count() or 1)
        return EXIT_OK
    if not args.path:
        raise ValueError(f"--path: the local copy of the {args.source} data is required")
    if not os.path.exists(args.path):
        raise MotionDataError("no such file or folder", path=args.path, field="--path")
    if args.format == "tfds":
        return _build_tfds(args)

    from data_pipelines import file_splits
    from data_pipelines.dataset import print_report, read_items_lenient, write_dataset
    from data_pipelines.sources import get_source

    source = get_source(args.source)
    items = source.list_items(args.path)
    if not items:
        raise MotionDataError(f"no {args.source} files found", path=args.path)
    opts: dict[str, Any] = {
        "fps": args.fps,
        "skeleton_map": _joint_map(args.joint_map),
        "root": args.path,  # source ids relative to the local copy
    }
    if args.quality:
        opts["quality"] = args.quality
    report: dict[str, Any] = {"source": args.source, "path": os.path.abspath(args.path)}
    plan = None
    if args.source == "humanml3d":
        report["dropped_captions"] = opts["dropped_captions"] = []
        if os.path.isdir(args.path):
            plan = file_splits.humanml3d_plan(args.path)
    read = functools.partial(source.read_item, **opts)
    if plan is not None:  # HumanML3D's split files decide; sub-span crops keep their file's
        items, split_of, report["not_in_split_files"] = plan

        def read(item: str, _read=read) -> list[Clip]:
            split = split_of[os.path.basename(item).removesuffix(".npy")]
            return [file_splits.with_split(c, split) for c in _read(item)]

    report["items"] = len(items)
    report["bad"] = bad = []
    clips = list(read_items_lenient(items, read, bad=bad))
    if not clips:
        print_report({**report, "clips_written": 0}, file=sys.stderr)
        raise MotionDataError(f"none of the {len(items)} items could be read", path=args.path)
    if plan is None:
        clips, note = file_splits.hashed_splits(clips)
        if note:
            report["split_note"] = note
    made_by = {"path": os.path.abspath(args.path), "joint_map": args.joint_map}
    made_by["split_random"] = "split files" if plan is not None else "file path hash"
    try:
        info = write_dataset(
            clips,
            args.out,
            source=args.source,
            fps=args.fps,
            made_by=made_by,
            report=report,
            total=len(clips),
        )
    except MotionDataError:
        print_report({**report, "clips_written": 0}, file=sys.stderr)
        raise
    report["clips_written"] = info["num_clips"]
    print_report(report)
    print(f"splits: {info['splits'].get('split_random', {})}")
    print(f"wrote {args.out}")
    return EXIT_BAD_FILE if (args.strict and bad) else EXIT_OK


def _build_tfds(args: argparse.Namespace) -> int:
    from data_pipelines import tfds_builders

    reader_options: dict[str, Any] = {}
    if args.joint_map:
        from hvla_jax.skeleton import BUILTIN_MAPS

        _joint_map(args.joint_map)  # a bad map fails here, before any file is read
        jm = args.joint_map
        # A file by its absolute path: the config name (a digest of the options) and the
        # reader then name the same file wherever the command runs from.
        reader_options["skeleton_map"] = jm if jm in BUILTIN_MAPS else os.path.abspath(jm)
    builder = tfds_builders.make_builder(
        args.source,
        data_dir=args.out,
        manual_dir=args.path,
        fps=args.fps,
        num_clips=args.num_clips,
        seed=args.seed,
        quality=args.quality,
        reader_options=reader_options or None,
    )
    builder.download_and_prepare(download_config=tfds_builders.download_config(args.path))
    for split, info in builder.info.splits.items():
        print(f"{split}: {info.num_examples} clips")
    bad = list(builder.info.metadata.get("bad_files", []) if builder.info.metadata else [])
    if bad:
        print(f"{len(bad)} bad files skipped:")
        for b in bad:
            print(f"  bad: {b['error']}")
    print(f"wrote TFDS dataset {builder.name} to {builder.data_dir}")
    return EXIT_BAD_FILE if (args.strict and bad) else EXIT_OK


# --------------------------------------------------------------------------------------------
# data check


def _items_to_check(path: str, source: str) -> list[tuple[str, str]]:
    """(source name, item) pairs for a file or folder."""
    from data_pipelines.sources import get_source

    if os.path.isfile(path):
        if source == "auto":
            ext = os.path.splitext(path)[1].lower()
            if ext not in MOTION_EXTENSIONS:
                raise MotionDataError(
                    f"unknown motion file type {ext!r}; expected one of "
                    f"{', '.join(MOTION_EXTENSIONS)} (or pass --source)",
                    path=path,
                )
            source = MOTION_EXTENSIONS[ext]
        return [(source, item) for item in get_source(source).list_items(path)]
    if not os.path.isdir(path):
        raise MotionDataError("no such file or folder", path=path)
    if source != "auto":
        return [(source, item) for item in get_source(source).list_items(path)]
    if os.path.isdir(os.path.join(path, "new_joints")):
        return [("humanml3d", item) for item in get_source("humanml3d").list_items(path)]
    pairs = []
    for name in ("amass", "bvh"):
        pairs += [(name, item) for item in get_source(name).list_items(path)]
    return pairs


def data_check(args: argparse.Namespace) -> int:
    from data_pipelines.dataset import MotionDataset

    path = args.path
    if os.path.isdir(path) and os.path.exists(os.path.join(path, "info.json")):
        return _check_dataset(MotionDataset(path))
    from data_pipelines.sources import get_source

    pairs = _items_to_check(path, args.source)
    if not pairs:
        raise MotionDataError(
            "no motion files found (looked for HumanML3D new_joints/*.npy, *.npz, *.bvh)",
            path=path,
        )
    skeleton_map = _joint_map(args.joint_map)
    bad = 0
    clips = 0
    for source, item in pairs:
        try:
            got = get_source(source).read_item(item, skeleton_map=skeleton_map)
        except MotionDataError as e:
            bad += 1
            print(f"BAD  {e}")
            continue
        except (OSError, ValueError) as e:
            bad += 1
            print(f"BAD  {item}: {type(e).__name__}: {e}")
            continue
        clips += len(got)
        frames = sum(c.num_frames for c in got)
        labeled = sum(1 for c in got if c.captions)
        print(f"ok   {item} ({source}): {len(got)} clips, {frames} frames, {labeled} captioned")
    print(f"{len(pairs)} checked: {len(pairs) - bad} good ({clips} clips), {bad} bad")
    return EXIT_BAD_FILE if bad else EXIT_OK


def _check_dataset(ds) -> int:
    from hvla_jax.clip import validate_joints

    bad = 0
    for i in range(len(ds)):
        row = ds.index[i]
        try:
            validate_joints(ds.joints(i), row["fps"], path=f"{ds.path}[{i}] {row['source_id']}")
        except MotionDataError as e:
            bad += 1
            print(f"BAD  {e}")
    print(f"dataset {ds.path}: {len(ds)} clips checked, {bad} bad")
    return EXIT_BAD_FILE if bad else EXIT_OK


# --------------------------------------------------------------------------------------------
# data stats


def dataset_statistics(ds) -> dict[str, Any]:
    """Counts a person looks at first: clips, hours, families, durations, captions, splits."""
    frames = np.array([r["num_frames"] for r in ds.index])
    durations = (frames - 1) / ds.fps
    families: Counter = Counter()
    for r in ds.index:
        for seg in r["meta"].get("segments", []) or [{"family": r["meta"].get("family", "-")}]:
            families[seg.get("family", "-")] += 1
    caps = np.array([len(r["captions"]) for r in ds.index])
    words = [len(c.split()) for r in ds.index for c in r["captions"]]
    return {
        "clips": len(ds),
        "frames": int(frames.sum()),
        "hours": float(frames.sum() / ds.fps / 3600),
        "fps": ds.fps,
        "duration_s": {
            "min": float(durations.min()),
            "mean": float(durations.mean()),
            "max": float(durations.max()),
        },
        "captioned_clips": int((caps > 0).sum()),
        "captions_per_clip": float(caps.mean()),
        "unique_captions": len({c for r in ds.index for c in r["captions"]}),
        "words_per_caption": float(np.mean(words)) if words else 0.0,
        "qualities": dict(Counter(r["quality"] for r in ds.index)),
        "segment_families": dict(sorted(families.items())),
        "splits": ds.info.get("splits", {}),
    }


def print_statistics(stats: dict[str, Any]) -> None:
    d = stats["duration_s"]
    print(
        f"clips {stats['clips']}  frames {stats['frames']}  hours {stats['hours']:.2f}  "
        f"fps {stats['fps']:g}"
    )
    print(f"duration s: min {d['min']:.1f}  mean {d['mean']:.1f}  max {d['max']:.1f}")
    print(
        f"captions: {stats['captioned_clips']} clips captioned, "
        f"{stats['captions_per_clip']:.2f} per clip, {stats['unique_captions']} unique, "
        f"{stats['words_per_caption']:.1f} words each"
    )
    print("quality: " + ", ".join(f"{k} {v}" for k, v in stats["qualities"].items()))
    fam = stats["segment_families"]
    if fam:
        print(f"segments by family ({len(fam)} families):")
        items = sorted(fam.items(), key=lambda kv: -kv[1])
        for i in range(0, len(items), 4):
            print("  " + "".join(f"{k:<18}{v:>5}   " for k, v in items[i : i + 4]))
    for key, counts in stats["splits"].items():
        print(f"{key}: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))


def data_stats(args: argparse.Namespace) -> int:
    from data_pipelines.dataset import MotionDataset

    print_statistics(dataset_statistics(MotionDataset(args.path)))
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# show / quickstart


def load_clip(spec: str, *, fps: float = 20.0, joint_map: str | None = None) -> Clip:
    """A clip from 'DATASET_DIR:INDEX', a dataset folder (clip 0), or a motion file (first clip)."""
    from data_pipelines.dataset import MotionDataset
    from data_pipelines.sources import get_source

    head, sep, tail = spec.rpartition(":")
    if sep and tail.lstrip("-").isdigit() and os.path.isdir(head):
        return MotionDataset(head)[int(tail)]
    if os.path.isdir(spec) and os.path.exists(os.path.join(spec, "info.json")):
        return MotionDataset(spec)[0]
    if not os.path.exists(spec):
        raise MotionDataError(
            "no such file or folder (expected a motion file or DATASET_DIR:INDEX)", path=spec
        )
    pairs = _items_to_check(spec, "auto")
    if not pairs:
        raise MotionDataError("no motion file found", path=spec)
    source, item = pairs[0]
    clips = get_source(source).read_item(item, fps=fps, skeleton_map=_joint_map(joint_map))
    return clips[0]


def _title(clip: Clip) -> str:
    return clip.captions[0] if clip.captions else (clip.source_id or "(no caption)")


def show(args: argparse.Namespace) -> int:
    from hvla_jax import viz

    clips = [load_clip(args.clip, fps=args.fps, joint_map=args.joint_map)]
    if args.compare:
        clips.append(load_clip(args.compare, fps=args.fps, joint_map=args.joint_map))
    viz.render_clip(clips, args.out, titles=[_title(c) for c in clips], max_frames=args.max_frames)
    print(f"wrote {args.out}")
    return EXIT_OK


def _summary_plot(dataset_dir: str, out_png: str) -> None:
    from data_pipelines.dataset import MotionDataset
    from hvla_jax import viz

    viz.plot_dataset_summary(MotionDataset(dataset_dir).index, out_png)
    print(f"wrote {out_png}")


def quickstart(args: argparse.Namespace) -> int:
    """Generate the default dataset, print its statistics, render a few clips and a summary."""
    from data_pipelines.dataset import MotionDataset
    from hvla_jax import viz

    cfg = resolve_config(args)
    data_dir = os.path.join(args.out, "data")
    _synthesize(data_dir, cfg.synth.num_clips, cfg.synth.seed, cfg.data.fps, cfg.synth.workers)
    ds = MotionDataset(data_dir)
    print_statistics(dataset_statistics(ds))
    _summary_plot(data_dir, os.path.join(args.out, "summary.png"))
    # Render clips of different families, so the first look shows variety.
    seen, picks = set(), []
    for i, row in enumerate(ds.index):
        fam = row["meta"].get("family", "")
        if fam not in seen:
            seen.add(fam)
            picks.append(i)
        if len(picks) >= args.render:
            break
    clip_dir = os.path.join(args.out, "clips")
    os.makedirs(clip_dir, exist_ok=True)
    for i in picks:
        clip = ds[i]
        path = os.path.join(clip_dir, f"{i:05d}_{clip.meta_dict.get('family', 'clip')}.gif")
        viz.render_clip([clip], path, titles=[_title(clip)])
        print(f"wrote {path}: {_title(clip)}")
    return EXIT_OK
