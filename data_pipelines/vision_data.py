"""The vision-task dataset: head-camera images, instructions and scripted motions, on disk.

A dataset is a folder::

    info.json           format version, split, seed, counts per task, image size, fps,
                        camera, package versions, how it was made
    images.npy          [N, H, W, 3] uint8: the robot's head-camera view of each scene
    instructions.jsonl  one JSON object per item: index, task, instruction, split, scene_seed,
                        scene (``Scene.to_dict()``), num_frames, success (of the scripted
                        motion) and its measured quantities
    motions/            a regular motion dataset (:mod:`data_pipelines.dataset`) with one clip
                        per item, in the same order: captions (the instruction), meta (task,
                        scene, split_vision, image_index); the tokenizer encodes it as any
                        other motion dataset

Item i of ``images.npy``, ``instructions.jsonl`` and ``motions/`` belong together. Splits come
from disjoint scene seeds: item ``index`` of dataset ``seed`` uses scene seed
``2 * (seed * SEED_STRIDE + index)`` for train and that plus one for test, so a train and a
test dataset never share a scene, whatever their sizes.

Build one with :func:`build_vision_dataset` (or ``python -m data_pipelines.vision_data``);
read it with :class:`VisionDataset`.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import json
import multiprocessing
import os
import zlib
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from data_pipelines.dataset import MotionDataset, write_dataset
from hvla_jax.clip import make_clip
from hvla_jax.errors import MotionDataError
from hvla_jax.vision import scenes
from hvla_jax.vision import tasks as vtasks

FORMAT_VERSION = 1
FILES = ("info.json", "images.npy", "instructions.jsonl", "motions")
SPLITS = ("train", "test")
SEED_STRIDE = 1_000_000  # most items per task in one dataset
SPLIT_KEY = "split_vision"
ROW_FIELDS = ("index", "task", "instruction", "split", "scene_seed", "scene", "num_frames")
_SALT = 0x7A51


def scene_seed(split: str, seed: int, index: int) -> int:
    """The scene seed of item ``index`` of dataset ``seed`` in ``split`` (disjoint per split)."""
    if split not in SPLITS:
        raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
    if not 0 <= int(index) < SEED_STRIDE or int(seed) < 0:
        raise ValueError(f"seed, index: expected seed >= 0, 0 <= index < {SEED_STRIDE}")
    return 2 * (int(seed) * SEED_STRIDE + int(index)) + SPLITS.index(split)


def make_item(task: str, seed: int, fps: float = 20.0) -> dict[str, Any]:
    """Everything but the image of one item: scene, instruction, scripted motion, its success.
    A function of (task, scene seed, fps) only."""
    scene = scenes.sample_scene(task, seed)
    rng = np.random.default_rng([_SALT, zlib.crc32(task.encode()), int(seed)])
    text = vtasks.scene_instruction(scene, rng)
    joints = vtasks.scripted_motion(scene, rng, fps)
    ok, details = vtasks.success(scene, joints, fps)
    return {"scene": scene, "instruction": text, "joints": joints, "success": ok,
            "details": details}  # fmt: skip


# One renderer per worker process (an OpenGL context cannot cross processes).
_WORKER: dict[str, Any] = {}


def _init_worker(height: int, width: int) -> None:
    _WORKER["renderer"] = scenes.Renderer(height, width)


def _make_chunk(jobs: list[tuple[str, int, float]]) -> list[tuple[dict[str, Any], np.ndarray]]:
    out = []
    for task, seed, fps in jobs:
        item = make_item(task, seed, fps)
        out.append((item, _WORKER["renderer"].render(item["scene"])))
    return out


def _items(
    jobs: list[tuple[str, int, float]], image_size: tuple[int, int], workers: int, chunk: int
) -> Iterator[tuple[dict[str, Any], np.ndarray]]:
    chunks = [jobs[i : i + chunk] for i in range(0, len(jobs), chunk)]
    if workers <= 1 or len(chunks) <= 1:
        _init_worker(*image_size)
        try:
            for c in chunks:
                yield from _make_chunk(c)
        finally:
            _WORKER.pop("renderer").close()
        return
    # spawn, not fork: the parent may hold JAX's threads and an OpenGL context.
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=image_size) as pool:
        for out in pool.imap(_make_chunk, chunks):
            yield from out


def _versions() -> dict[str, str]:
    out = {}
    for pkg in ("hvla_jax", "mujoco", "numpy"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "unknown"
    return out


def build_vision_dataset(
    out_dir: str | os.PathLike,
    num_scenes_per_task: int,
    seed: int = 0,
    split: str = "train",
    *,
    image_size: int | tuple[int, int] = 96,
    tasks: Sequence[str] = vtasks.TASKS,
    fps: float = 20.0,
    workers: int = 1,
    chunk_size: int = 16,
    progress: bool = True,
) -> dict[str, Any]:
    """Write a vision dataset folder (see the module docstring); return its info dict.

    image_size: H = W, or (H, W). workers: processes to render in (0 or -1: one per CPU); the
    dataset is the same whatever their number. Scripted motions that fail their own success
    test (rare) are kept and marked ``success: false`` in instructions.jsonl.
    """
    if int(num_scenes_per_task) < 1 or int(num_scenes_per_task) > SEED_STRIDE:
        raise ValueError(
            f"num_scenes_per_task: expected 1..{SEED_STRIDE}, got {num_scenes_per_task}"
        )
    if split not in SPLITS:
        raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
    tasks = tuple(tasks)
    if not tasks:
        raise ValueError("tasks: expected at least one task")
    for t in tasks:
        if t not in vtasks.TASKS:
            raise ValueError(f"tasks: unknown task {t!r}; expected some of {vtasks.TASKS}")
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"tasks: each task at most once, got {tasks}")
    hw = (int(image_size), int(image_size)) if np.ndim(image_size) == 0 else tuple(image_size)
    if len(hw) != 2 or min(hw) < 8:
        raise ValueError(f"image_size: expected a size >= 8 or (H, W), got {image_size}")
    if workers in (0, -1):
        workers = os.cpu_count() or 1
    out_dir = str(out_dir)
    os.makedirs(out_dir, exist_ok=True)

    n = int(num_scenes_per_task)
    jobs = [(t, scene_seed(split, seed, i), float(fps)) for t in tasks for i in range(n)]
    images = np.lib.format.open_memmap(
        os.path.join(out_dir, "images.npy"), mode="w+", dtype=np.uint8, shape=(len(jobs), *hw, 3)
    )
    rows: list[dict[str, Any]] = []

    def clips():
        stream = _items(jobs, hw, workers, chunk_size)
        for k, (item, image) in enumerate(
            tqdm(stream, total=len(jobs), desc="vision scenes", unit="scene", disable=not progress)
        ):
            scene = item["scene"]
            images[k] = image
            rows.append(
                {
                    "index": k,
                    "task": scene.task,
                    "instruction": item["instruction"],
                    "split": split,
                    "scene_seed": scene.seed,
                    "scene": scene.to_dict(),
                    "num_frames": int(item["joints"].shape[0]),
                    "success": bool(item["success"]),
                    "success_details": {a: float(b) for a, b in item["details"].items()},
                }
            )
            yield make_clip(
                item["joints"],
                fps,
                captions=(item["instruction"],),
                source_id=f"vision/{scene.task}/{scene.seed}",
                quality="synthetic",
                meta={
                    "task": scene.task,
                    "scene": scene.to_dict(),
                    SPLIT_KEY: split,
                    "image_index": k,
                },
            )

    made_by = {"builder": "data_pipelines.vision_data", "seed": int(seed), "split": split}
    write_dataset(
        clips(),
        os.path.join(out_dir, "motions"),
        source="vision",
        fps=float(fps),
        made_by=made_by,
        total=len(jobs),
        progress=False,
        stats_split=(SPLIT_KEY, split),
    )
    images.flush()
    with open(os.path.join(out_dir, "instructions.jsonl"), "w") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")
    counts = {t: sum(1 for r in rows if r["task"] == t) for t in tasks}
    info = {
        "format_version": FORMAT_VERSION,
        "kind": "hvla_jax.vision",
        "split": split,
        "seed": int(seed),
        "num_items": len(rows),
        "counts": counts,
        "scripted_success": {
            t: sum(r["success"] for r in rows if r["task"] == t) / max(counts[t], 1) for t in tasks
        },
        "image_size": list(hw),
        "fps": float(fps),
        "tasks": list(tasks),
        "camera": {
            "name": scenes.CAMERA_NAME,
            "body": scenes.CAMERA_BODY,
            "pos": list(scenes.CAMERA_POS),
            "pitch_deg": scenes.CAMERA_PITCH_DEG,
            "fovy_deg": scenes.CAMERA_FOVY_DEG,
        },
        "versions": _versions(),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "made_by": made_by,
    }
    with open(os.path.join(out_dir, "info.json"), "w") as f:
        json.dump(info, f, indent=2)
    return info


class VisionDataset:
    """Read a folder written by :func:`build_vision_dataset`.

    ``ds[i]`` is a dict: image uint8 [H, W, 3], joints float32 [T, 15, 3], instruction, task,
    scene (a :class:`~hvla_jax.vision.scenes.Scene`), split, fps, index. ``ds.images`` is the
    memory-mapped [N, H, W, 3] array, ``ds.rows`` the instruction rows, ``ds.motions`` the
    :class:`~data_pipelines.dataset.MotionDataset` of the clips. Bad folders raise
    :class:`~hvla_jax.errors.MotionDataError` (a ValueError) naming the file and field.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = str(path)
        if not os.path.isdir(self.path):
            raise MotionDataError("not a vision dataset folder (does not exist)", path=self.path)
        for name in FILES:
            if not os.path.exists(os.path.join(self.path, name)):
                raise MotionDataError(
                    f"missing {name}; a vision dataset folder holds {', '.join(FILES)} "
                    f"(make one with data_pipelines.vision_data.build_vision_dataset)",
                    path=self.path,
                )
        ipath = os.path.join(self.path, "info.json")
        try:
            with open(ipath) as f:
                self.info = json.load(f)
        except (OSError, json.JSONDecodeError) as e:
            raise MotionDataError(f"not valid JSON: {e}", path=ipath) from None
        for key in ("format_version", "num_items", "image_size", "fps"):
            if key not in self.info:
                raise MotionDataError("missing", path=ipath, field=key)
        if self.info["format_version"] != FORMAT_VERSION:
            raise MotionDataError(
                f"{self.info['format_version']!r}, expected {FORMAT_VERSION}",
                path=ipath,
                field="format_version",
            )
        n = int(self.info["num_items"])
        hw = tuple(int(v) for v in self.info["image_size"])

        mpath = os.path.join(self.path, "images.npy")
        try:
            self.images = np.load(mpath, mmap_mode="r")
        except (ValueError, OSError) as e:
            raise MotionDataError(f"not a valid .npy: {e}", path=mpath) from None
        if self.images.dtype != np.uint8 or self.images.shape != (n, *hw, 3):
            raise MotionDataError(
                f"expected uint8 [{n}, {hw[0]}, {hw[1]}, 3] (info.json num_items, image_size), "
                f"got {self.images.dtype} {list(self.images.shape)}",
                path=mpath,
                field="images",
            )

        rpath = os.path.join(self.path, "instructions.jsonl")
        self.rows = []
        with open(rpath) as f:
            for line_no, line in enumerate(f, 1):
                if not line.strip():
                    continue
                try:
                    row = json.loads(line)
                except json.JSONDecodeError as e:
                    raise MotionDataError(
                        f"line {line_no} is not valid JSON: {e}", path=rpath
                    ) from None
                missing = [k for k in ROW_FIELDS if k not in row]
                if missing:
                    raise MotionDataError(
                        f"line {line_no} lacks {missing}", path=rpath, field=missing[0]
                    )
                self.rows.append(row)
        if len(self.rows) != n:
            raise MotionDataError(
                f"{len(self.rows)} rows, but info.json num_items is {n}", path=rpath, field="rows"
            )

        self.motions = MotionDataset(os.path.join(self.path, "motions"))
        if len(self.motions) != n:
            raise MotionDataError(
                f"{len(self.motions)} clips, but info.json num_items is {n}",
                path=os.path.join(self.path, "motions"),
                field="num_clips",
            )
        for k, (row, mrow) in enumerate(zip(self.rows, self.motions.index, strict=True)):
            if row["num_frames"] != mrow["num_frames"] or row["index"] != k:
                raise MotionDataError(
                    f"item {k}: index/num_frames {row['index']}/{row['num_frames']} do not match "
                    f"clip {k} of motions/ ({mrow['num_frames']} frames)",
                    path=rpath,
                    field="num_frames",
                )
        self.fps = float(self.info["fps"])

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"item {i} out of range for {len(self)} items in {self.path}")
        i %= len(self)
        row = self.rows[i]
        try:
            scene = scenes.Scene.from_dict(row["scene"])
        except ValueError as e:
            raise MotionDataError(
                f"item {i}: {e}", path=os.path.join(self.path, "instructions.jsonl"), field="scene"
            ) from None
        return {
            "index": i,
            "image": np.array(self.images[i]),
            "joints": self.motions.joints(i),
            "instruction": row["instruction"],
            "task": row["task"],
            "scene": scene,
            "split": row["split"],
            "fps": self.fps,
        }

    def indices(self, task: str | None = None) -> list[int]:
        """Items of one task (all items when None)."""
        return [k for k, r in enumerate(self.rows) if task is None or r["task"] == task]

    def padded_joints(self, max_frames: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """All motions zero-padded: (joints float32 [N, T_max, 15, 3], lengths int32 [N]);
        longer clips are cut at ``max_frames``."""
        lengths = np.array([r["num_frames"] for r in self.rows], np.int32)
        t_max = int(lengths.max()) if max_frames is None else int(max_frames)
        out = np.zeros((len(self), t_max, 15, 3), np.float32)
        for k in range(len(self)):
            j = self.motions.joints(k)[:t_max]
            out[k, : len(j)] = j
        return out, np.minimum(lengths, t_max)


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="Build a vision-task dataset folder.")
    p.add_argument("--out", required=True)
    p.add_argument("--num", type=int, default=100, help="scenes per task")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--split", choices=SPLITS, default="train")
    p.add_argument("--size", type=int, default=96, help="image height = width (pixels)")
    p.add_argument("--tasks", default=",".join(vtasks.TASKS))
    p.add_argument("--workers", type=int, default=1)
    a = p.parse_args(argv)
    info = build_vision_dataset(
        a.out, a.num, a.seed, a.split, image_size=a.size, tasks=a.tasks.split(","),
        workers=a.workers,
    )  # fmt: skip
    print(json.dumps({k: info[k] for k in ("num_items", "counts", "scripted_success")}, indent=2))


if __name__ == "__main__":
    main()
