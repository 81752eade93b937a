"""A registry of motion sources, and the helpers every reader shares.

Each source knows how to list the items under a root (a folder, or a single file) and how to
read one item into clips::

    src = get_source("bvh")
    for item in src.list_items(root):
        clips = src.read_item(item, fps=20.0, root=root)   # raises MotionDataError if bad

All readers return clips at the target ``fps`` (default 20, by linear resampling), in our
15-joint order (:mod:`hvla_jax.skeleton`), metres, z up, with ``quality`` set ("mocap" unless
the ``quality=`` option says otherwise) and ``source_id`` relative to ``root`` when ``root=``
is given (HumanML3D uses its clip names; a ``#...`` suffix marks a segment of a file).

``read_item`` either returns complete, validated clips or raises
:class:`~hvla_jax.errors.MotionDataError` with the file path set; it never returns partial
data. Reporting every bad file while keeping the good ones is the dataset builder's job
(:func:`data_pipelines.dataset.read_items_lenient`); :meth:`Source.iter_clips` and the
``iter_*`` functions of the reader modules stop at the first bad file.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np

from hvla_jax import skeleton
from hvla_jax.clip import QUALITIES, Clip, make_clip, resample_clip, validate_fps
from hvla_jax.errors import MotionDataError

DEFAULT_FPS = 20.0

# A proper rotation (+90 degrees about x) taking y-up data to our z-up frame:
# (x, y, z) -> (x, -z, y). A plain axis swap would mirror the body (left <-> right).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
UP_AXES = ("y", "z")


@dataclasses.dataclass(frozen=True)
class Source:
    """One motion format.

    name: "humanml3d" | "amass" | "bvh".
    list_items: root folder (or a single file) -> item paths, sorted and deterministic.
    read_item: (item_path, *, fps=20.0, skeleton_map=None, root=None, quality="mocap",
      **format_options) -> clips at ``fps``; raises MotionDataError naming the file.
    description: one line for help texts.
    """

    name: str
    list_items: Callable[..., list[str]]
    read_item: Callable[..., list[Clip]]
    description: str = ""

    def iter_clips(self, root: str | os.PathLike, **opts: Any) -> Iterator[Clip]:
        """Every clip under ``root`` (source ids relative to it); raises on the first bad item."""
        root = os.fspath(root)
        for item in self.list_items(root):
            yield from self.read_item(item, root=root, **opts)


class _Registry(Mapping[str, Source]):
    """The sources, imported on first use so that reader modules can import this module."""

    def __init__(self) -> None:
        self._sources: dict[str, Source] | None = None

    def _load(self) -> dict[str, Source]:
        if self._sources is None:
            from data_pipelines import amass, bvh, humanml3d

            self._sources = {
                "humanml3d": Source(
                    "humanml3d",
                    humanml3d.list_items,
                    humanml3d.read_item,
                    "HumanML3D root: new_joints/<name>.npy [T, 22, 3] y-up + texts/<name>.txt",
                ),
                "amass": Source(
                    "amass",
                    amass.list_items,
                    amass.read_item,
                    "AMASS-style .npz with joint positions [T, J, 3] and a frame rate",
                ),
                "bvh": Source("bvh", bvh.list_items, bvh.read_item, "BVH motion capture files"),
            }
        return self._sources

    def __getitem__(self, name: str) -> Source:
        return self._load()[name]

    def __iter__(self):
        return iter(self._load())

    def __len__(self) -> int:
        return len(self._load())


SOURCES: Mapping[str, Source] = _Registry()


def get_source(name: str) -> Source:
    """The source called ``name``; ValueError listing the valid names otherwise."""
    if name not in SOURCES:
        raise ValueError(f"unknown motion source {name!r}; expected one of {', '.join(SOURCES)}")
    return SOURCES[name]


# --------------------------------------------------------------------------------------------
# Helpers shared by the readers


def source_id_for(path: str, root: str | os.PathLike | None) -> str:
    """``path`` relative to ``root`` with forward slashes (the path itself without a root)."""
    if root is None:
        return path.replace(os.sep, "/")
    root = os.fspath(root)
    if os.path.isfile(root):  # a root that is the item itself: keep its file name
        root = os.path.dirname(root)
    return os.path.relpath(path, root).replace(os.sep, "/")


def list_files(root: str | os.PathLike, suffixes: tuple[str, ...], what: str) -> list[str]:
    """Files under ``root`` (recursively) ending in one of ``suffixes`` (any case), sorted.

    A root that is itself such a file lists just that file; a folder without any gives [] (the
    caller decides whether that is an error: the CLI tries several formats on one folder). A
    missing root raises MotionDataError.
    """
    root = os.fspath(root)
    if os.path.isfile(root):
        if not root.lower().endswith(suffixes):
            raise MotionDataError(f"expected a folder or a {what} file", path=root)
        return [root]
    if not os.path.isdir(root):
        raise MotionDataError("no such file or folder", path=root)
    found = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()  # os.walk order depends on the file system; sort for determinism
        found.extend(os.path.join(dirpath, f) for f in filenames if f.lower().endswith(suffixes))
    return sorted(found, key=lambda p: os.path.relpath(p, root).replace(os.sep, "/"))


def to_z_up(points: np.ndarray, up_axis: str) -> np.ndarray:
    """Points [..., 3] with ``up_axis`` ("y" or "z") up -> our z-up frame [..., 3]."""
    if up_axis == "z":
        return points
    if up_axis == "y":
        return points @ Y_UP_TO_Z_UP.T
    raise ValueError(f"up_axis must be one of {UP_AXES}, got {up_axis!r}")


def check_options(*, fps: float, quality: str, up_axis: str | None = None) -> float:
    """Validate reader options (caller mistakes, hence ValueError); return the target fps."""
    try:
        target = validate_fps(fps)
    except MotionDataError as e:
        raise ValueError(f"target fps: {e.reason}") from None
    if quality not in QUALITIES:
        raise ValueError(f"quality must be one of {QUALITIES}, got {quality!r}")
    if up_axis is not None and up_axis not in UP_AXES:
        raise ValueError(f"up_axis must be one of {UP_AXES}, got {up_axis!r}")
    return target


def resolve_map(skeleton_map: skeleton.SkeletonMap | str | None) -> skeleton.SkeletonMap | None:
    """A SkeletonMap from a map, a built-in map name or a JSON file path (None stays None)."""
    if skeleton_map is None or isinstance(skeleton_map, skeleton.SkeletonMap):
        return skeleton_map
    return skeleton.get_skeleton_map(str(skeleton_map))


def finish_clip(
    joints: np.ndarray,
    src_fps: float,
    *,
    fps: float,
    path: str,
    source_id: str,
    captions: tuple[str, ...] = (),
    quality: str = "mocap",
    meta: Mapping[str, Any] | None = None,
) -> Clip:
    """Validate ``joints`` [T, 15, 3] (metres, z up) at ``src_fps`` and resample to ``fps``.

    Raises MotionDataError naming ``path`` for anything :func:`hvla_jax.clip.make_clip`
    rejects, and when resampling leaves fewer than 2 frames.
    """
    clip = make_clip(
        joints,
        src_fps,
        captions=captions,
        source_id=source_id,
        quality=quality,
        meta={**(meta or {}), "source_fps": float(src_fps)},
        path=path,
    )
    out = resample_clip(clip, fps)
    if out.num_frames < 2:
        raise MotionDataError(
            f"{clip.num_frames} frames at {src_fps:g} fps ({clip.duration:.3g} s) leave "
            f"{out.num_frames} frame at {fps:g} fps; a clip needs at least 2",
            path,
            "joints",
        )
    return out.replace(joints=np.asarray(out.joints, np.float32))


def load_npy(path: str) -> np.ndarray:
    """A .npy array, or MotionDataError("not a valid .npy: ...") for truncated/corrupt files."""
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise MotionDataError("file not found", path) from None
    except Exception as e:  # numpy raises ValueError, OSError, EOFError... for bad files
        raise MotionDataError(f"not a valid .npy: {type(e).__name__}: {e}", path) from None
    if not isinstance(arr, np.ndarray):  # np.load also opens .npz archives
        raise MotionDataError("not a valid .npy: it is an .npz archive", path)
    return arr


def check_finite(arr: np.ndarray, path: str, field: str = "joints") -> None:
    """MotionDataError for NaN/Inf anywhere in a source array [T, J, 3], even in joints that
    are not kept: they mean a corrupt file, whose other values cannot be trusted either."""
    bad = ~np.isfinite(arr)
    if bad.any():
        t, j = (int(v) for v in np.argwhere(bad)[0][:2])
        kind = "NaN" if np.isnan(arr).any() else "Inf"
        raise MotionDataError(
            f"{int(bad.sum())} non-finite values ({kind}), first at frame {t}, source joint {j}",
            path,
            field,
        )
