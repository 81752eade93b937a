"""The on-disk motion dataset that every trainer reads, and building one from any source.

A dataset is a folder::

    info.json     format version, source, counts, fps, split counts, how it was made
    clips.jsonl   one JSON object per clip: source_id, offset, num_frames, fps, captions,
                  quality, meta (family, parameters, split assignments, ...)
    joints.npy    [sum of T, 15, 3] float32, all clips end to end (memory-mapped on read)
    stats.npz     feature normalisation statistics (mean, std [93], count) of the train clips
    report.json   what went into it: items read, clips kept, and every bad file with its error

Building from a folder never drops a file silently: each bad file is listed with its error in
``report.json`` and on the console, and every good file is kept (HumanML3D captions skipped
for spans too short for a clip, and motions no split file lists, are listed there too).
Folder builds give every clip a ``split_random`` (HumanML3D's split files, else a hash of the
file path: :mod:`data_pipelines.file_splits`), so ``stats.npz`` and training see train only.
"""

from __future__ import annotations

import datetime
import json
import os
import sys
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from hvla_jax import features as F
from hvla_jax import skeleton
from hvla_jax.clip import Clip, make_meta
from hvla_jax.errors import MotionDataError

FORMAT_VERSION = 1
FILES = ("info.json", "clips.jsonl", "joints.npy", "stats.npz")


def clip_split(clip_meta: dict[str, Any], split_key: str = "split_random") -> str:
    """The split a clip belongs to under ``split_key``; clips without one count as train."""
    return str(clip_meta.get(split_key, "train"))


def write_dataset(
    clips: Iterable[Clip],
    out_dir: str | os.PathLike,
    *,
    source: str,
    fps: float,
    made_by: dict[str, Any] | None = None,
    report: dict[str, Any] | None = None,
    total: int | None = None,
    progress: bool = True,
    stats_split: tuple[str, str] = ("split_random", "train"),
) -> dict[str, Any]:
    """Write clips (all at ``fps``) to ``out_dir``; return the info dict.

    Feature statistics are accumulated over clips whose ``meta[stats_split[0]]`` equals
    ``stats_split[1]`` (clips without that key count as train), streaming in float64.
    """
    os.makedirs(out_dir, exist_ok=True)
    arrays: list[np.ndarray] = []
    index: list[dict[str, Any]] = []
    offset = 0
    total_f = np.zeros(F.FEATURE_DIM, np.float64)
    total_sq = np.zeros(F.FEATURE_DIM, np.float64)
    stats_frames = 0
    splits: dict[str, Counter] = {}
    it = tqdm(clips, total=total, desc="writing clips", unit="clip", disable=not progress)
    for clip in it:
        if abs(clip.fps - fps) > 1e-6:
            raise ValueError(f"{clip.source_id}: clip at {clip.fps} fps in a {fps} fps dataset")
        joints = np.asarray(clip.joints, np.float32)
        meta = clip.meta_dict  # plain JSON types
        arrays.append(joints)
        index.append(
            {
                "source_id": clip.source_id,
                "offset": offset,
                "num_frames": int(joints.shape[0]),
                "fps": float(clip.fps),
                "captions": list(clip.captions),
                "quality": clip.quality,
                "meta": meta,
            }
        )
        offset += joints.shape[0]
        for k, v in meta.items():
            if k.startswith("split_"):
                splits.setdefault(k, Counter())[str(v)] += 1
        if clip_split(meta, stats_split[0]) == stats_split[1]:
            f = np.asarray(F.extract_features(joints, fps), np.float64)
            total_f += f.sum(0)
            total_sq += (f * f).sum(0)
            stats_frames += f.shape[0]
    if not index:
        raise MotionDataError("no clips to write", path=str(out_dir))
    if stats_frames == 0:
        raise MotionDataError(
            f"no clip is in the {stats_split[0]}={stats_split[1]} split to compute statistics on",
            path=str(out_dir),
        )
    np.save(os.path.join(out_dir, "joints.npy"), np.concatenate(arrays, axis=0))
    with open(os.path.join(out_dir, "clips.jsonl"), "w") as f:
        for row in index:
            f.write(json.dumps(row) + "\n")
    mean = total_f / stats_frames
    std = np.maximum(np.sqrt(np.maximum(total_sq / stats_frames - mean * mean, 0.0)), F.MIN_STD)
    np.savez(
        os.path.join(out_dir, "stats.npz"),
        mean=mean.astype(np.float32),
        std=std.astype(np.float32),
        count=np.int64(stats_frames),
        names=np.array(F.FEATURE_NAMES),
    )
    info = {
        "format_version": FORMAT_VERSION,
        "source": source,
        "fps": float(fps),
        "num_clips": len(index),
        "num_frames": int(offset),
        "hours": offset / fps / 3600.0,
        "labeled_clips": sum(1 for r in index if r["captions"]),
        "num_captions": sum(len(r["captions"]) for r in index),
        "qualities": dict(Counter(r["quality"] for r in index)),
        "splits": {k: dict(v) for k, v in splits.items()},
        "feature_dim": F.FEATURE_DIM,
        "part_dims": list(F.PART_DIMS),
        "joint_names": list(skeleton.JOINT_NAMES),
        "stats_split": list(stats_split),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "made_by": made_by or {},
    }
    with open(os.path.join(out_dir, "info.json"), "w") as f:
        json.dump(info, f, indent=2)
    rep = dict(report or {})
    rep.setdefault("bad", [])
    rep["clips_written"] = len(index)
    with open(os.path.join(out_dir, "report.json"), "w") as f:
        json.dump(rep, f, indent=2)
    return info


class MotionDataset:
    """Read a dataset folder written by :func:`write_dataset`.

    ``ds[i]`` is a :class:`Clip`; ``ds.index`` the per-clip JSON rows; ``ds.stats`` the feature
    statistics; ``ds.iter_clips(split="test", split_key="split_param")`` filters by split.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = str(path)
        if not os.path.isdir(self.path):
            raise MotionDataError("not a dataset folder (does not exist)", path=self.path)
        for name in FILES:
            if not os.path.exists(os.path.join(self.path, name)):
                raise MotionDataError(
                    f"missing {name}; a dataset folder holds {', '.join(FILES)} "
                    f"(make one with `hvla data build` or `hvla data synth`)",
                    path=self.path,
                )
        self.info = _read_json(os.path.join(self.path, "info.json"))
        if self.info.get("format_version") != FORMAT_VERSION:
            raise MotionDataError(
                f"format_version {self.info.get('format_version')!r}, expected {FORMAT_VERSION}",
                path=os.path.join(self.path, "info.json"),
            )
        self.index = _read_jsonl(os.path.join(self.path, "clips.jsonl"))
        jpath = os.path.join(self.path, "joints.npy")
        try:
            self._joints = np.load(jpath, mmap_mode="r")
        except (ValueError, OSError) as e:
            raise MotionDataError(f"not a valid .npy: {e}", path=jpath) from None
        end = self.index[-1]["offset"] + self.index[-1]["num_frames"] if self.index else 0
        if self._joints.ndim != 3 or self._joints.shape[1:] != (skeleton.NUM_JOINTS, 3):
            raise MotionDataError(
                f"expected [frames, 15, 3], got {list(self._joints.shape)}", path=jpath
            )
        if self._joints.shape[0] != end:
            raise MotionDataError(
                f"holds {self._joints.shape[0]} frames but clips.jsonl indexes {end}", path=jpath
            )
        spath = os.path.join(self.path, "stats.npz")
        try:
            with np.load(spath) as s:
                self.stats = F.FeatureStats(
                    np.asarray(s["mean"]), np.asarray(s["std"]), int(s["count"])
                )
        except (ValueError, OSError, KeyError) as e:
            raise MotionDataError(f"not a valid stats file: {e}", path=spath) from None
        self.fps = float(self.info["fps"])

    def __len__(self) -> int:
        return len(self.index)

    def joints(self, i: int) -> np.ndarray:
        """[T, 15, 3] float32 of clip i (a copy, not the memory map)."""
        row = self.index[i]
        return np.array(self._joints[row["offset"] : row["offset"] + row["num_frames"]])

    def __getitem__(self, i: int) -> Clip:
        if not -len(self) <= i < len(self):
            raise IndexError(f"clip index {i} out of range for {len(self)} clips in {self.path}")
        i %= len(self)
        row = self.index[i]
        return Clip(
            joints=self.joints(i),
            fps=row["fps"],
            captions=tuple(row["captions"]),
            source_id=row["source_id"],
            quality=row["quality"],
            meta=make_meta(row["meta"]),
        )

    def indices(self, split: str | None = None, split_key: str = "split_random") -> list[int]:
        if split is None:
            return list(range(len(self)))
        return [i for i, r in enumerate(self.index) if clip_split(r["meta"], split_key) == split]

    def iter_clips(
        self, split: str | None = None, split_key: str = "split_random"
    ) -> Iterator[Clip]:
        for i in self.indices(split, split_key):
            yield self[i]


def _read_json(path: str) -> dict[str, Any]:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise MotionDataError(f"not valid JSON: {e}", path=path) from None


def _read_jsonl(path: str) -> list[dict[str, Any]]:
    rows = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise MotionDataError(f"line {n} is not valid JSON: {e}", path=path) from None
    return rows


# --------------------------------------------------------------------------------------------
# Lenient building from a source folder


def read_items_lenient(
    items: list[str],
    read_item: Callable[[str], list[Clip]],
    *,
    progress: bool = True,
    bad: list[dict[str, str]] | None = None,
) -> Iterator[Clip]:
    """Yield the clips of every readable item; append each bad one to ``bad`` as {path, error}."""
    bad = [] if bad is None else bad
    for item in tqdm(items, desc="reading", unit="file", disable=not progress):
        try:
            clips = read_item(item)
        except MotionDataError as e:
            bad.append({"path": e.path or item, "error": str(e)})
            continue
        except (OSError, ValueError) as e:  # a reader's unforeseen failure still names the file
            bad.append({"path": item, "error": f"{item}: {type(e).__name__}: {e}"})
            continue
        yield from clips


def print_report(report: dict[str, Any], file=None) -> None:
    file = sys.stdout if file is None else file  # looked up per call: stdout may be replaced
    bad = report.get("bad", [])
    print(
        f"read {report.get('items', '?')} items: {report.get('items', 0) - len(bad)} good, "
        f"{len(bad)} bad; {report.get('clips_written', '?')} clips kept",
        file=file,
    )
    for b in bad:
        print(f"  bad: {b['error']}", file=file)
    dropped = report.get("dropped_captions") or []
    if dropped:
        print(f"{len(dropped)} captions dropped (spans too short for a clip):", file=file)
        for d in dropped[:20]:
            print(f"  dropped: {d['path']}: {d['reason']}", file=file)
        if len(dropped) > 20:
            print(f"  ... and {len(dropped) - 20} more (all listed in report.json)", file=file)
    unlisted = report.get("not_in_split_files") or []
    if unlisted:
        print(
            f"{len(unlisted)} motions listed in no split file were not built "
            f"(e.g. {', '.join(unlisted[:5])}; all listed in report.json)",
            file=file,
        )
    if report.get("split_note"):
        print(f"split_random: {report['split_note']}", file=file)
