"""AMASS-style ``.npz`` files of joint positions.

Each ``.npz`` (found recursively under the root) holds:

* joint positions ``[T, J, 3]`` (metres) under ``joints``, ``positions`` or
  ``joint_positions``. J = 22 / 24 / 52 / 55 is read as SMPL / SMPL+hands / SMPL-H / SMPL-X
  (:mod:`hvla_jax.skeleton`), J = 15 as our own order; any other J needs a ``skeleton_map``
  with ``source_joints``.
* the frame rate under ``mocap_framerate``, ``mocap_frame_rate``, ``fps`` or ``framerate``.
* optionally captions, an array of strings, under ``texts`` or ``captions``.

AMASS itself is z up (the default); pass ``up_axis="y"`` for y-up exports, rotated by
(x, y, z) -> (x, -z, y). Raw AMASS archives store SMPL parameters (``poses``, ``trans``), not
joint positions: run them through a body model first (the error says so). AMASS's
per-subject ``shape.npz`` files hold no motion and are not listed.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import numpy as np

from data_pipelines import sources
from hvla_jax import skeleton
from hvla_jax.clip import Clip, validate_fps
from hvla_jax.errors import MotionDataError

JOINT_KEYS = ("joints", "positions", "joint_positions")
FPS_KEYS = ("mocap_framerate", "mocap_frame_rate", "fps", "framerate")
CAPTION_KEYS = ("texts", "captions")
# Body-shape files that come with AMASS subjects (betas, gender) and hold no motion.
NON_MOTION_FILES = ("shape.npz",)

MAPS_BY_JOINT_COUNT: dict[int, skeleton.SkeletonMap] = {
    len(m.source_joints): m
    for m in (skeleton.SMPL22, skeleton.SMPL24, skeleton.SMPLH, skeleton.SMPLX)
}


def list_items(root: str | os.PathLike) -> list[str]:
    """All ``.npz`` files under ``root`` (recursively; or ``root`` itself), sorted by path."""
    files = sources.list_files(root, (".npz",), ".npz")
    if os.path.isfile(os.fspath(root)):
        return files
    return [f for f in files if os.path.basename(f) not in NON_MOTION_FILES]


def _first_key(keys: list[str], wanted: tuple[str, ...]) -> str | None:
    return next((k for k in wanted if k in keys), None)


def _load_npz(path: str) -> dict[str, np.ndarray]:
    """Every array of an .npz, read eagerly so that corrupt members fail here."""
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise MotionDataError("file not found", path) from None
    except Exception as e:  # BadZipFile, EOFError, ValueError, OSError...
        raise MotionDataError(f"not a valid .npz: {type(e).__name__}: {e}", path) from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise MotionDataError("not a valid .npz: it is a single .npy array", path)
    try:
        return {k: np.asarray(data[k]) for k in data.files}
    except Exception as e:  # a truncated or corrupt member: zlib, CRC, EOF, bad .npy header
        raise MotionDataError(f"not a valid .npz: {type(e).__name__}: {e}", path) from None
    finally:
        data.close()


def _captions(data: dict[str, np.ndarray], path: str) -> tuple[str, ...]:
    key = _first_key(list(data), CAPTION_KEYS)
    if key is None:
        return ()
    arr = data[key]
    if arr.dtype.kind not in "US":
        raise MotionDataError(f"expected an array of strings, got dtype {arr.dtype}", path, key)
    caps = [c.decode("utf-8") if isinstance(c, bytes) else str(c) for c in arr.reshape(-1)]
    return tuple(caps)


def read_item(
    item_path: str | os.PathLike,
    *,
    fps: float = sources.DEFAULT_FPS,
    skeleton_map: skeleton.SkeletonMap | str | None = None,
    root: str | os.PathLike | None = None,
    quality: str = "mocap",
    up_axis: str = "z",
) -> list[Clip]:
    """The clip of one ``.npz`` at ``fps`` (a one-element list).

    source_id: the path relative to ``root`` (the path itself without one). Raises
    MotionDataError naming the file for corrupt archives, a missing joints or frame-rate key,
    a joint count no map fits, NaN/Inf, absurd frame rates and clips under 2 frames.
    """
    path = os.fspath(item_path)
    target = sources.check_options(fps=fps, quality=quality, up_axis=up_axis)
    smap = sources.resolve_map(skeleton_map)
    data = _load_npz(path)
    keys = sorted(data)

    jkey = _first_key(keys, JOINT_KEYS)
    if jkey is None:
        hint = ""
        if "poses" in data:
            hint = (
                "; it holds SMPL parameters (poses/trans): compute joint positions with a "
                "body model first"
            )
        raise MotionDataError(
            f"no joint positions: looked for keys {list(JOINT_KEYS)}, found {keys}{hint}", path
        )
    fkey = _first_key(keys, FPS_KEYS)
    if fkey is None:
        raise MotionDataError(
            f"no frame rate: looked for keys {list(FPS_KEYS)}, found {keys}", path, "fps"
        )
    src_fps = validate_fps(data[fkey], path=path)

    arr = data[jkey]
    if not np.issubdtype(arr.dtype, np.number):
        raise MotionDataError(f"expected numbers, got dtype {arr.dtype}", path, jkey)
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise MotionDataError(f"expected shape [T, J, 3], got {list(arr.shape)}", path, jkey)
    sources.check_finite(arr, path, jkey)
    n = arr.shape[1]
    if smap is None:
        if n == skeleton.NUM_JOINTS:
            ours, map_name = arr, "ours"
        elif n in MAPS_BY_JOINT_COUNT:
            smap = MAPS_BY_JOINT_COUNT[n]
        else:
            raise MotionDataError(
                f"{n} joints fit no built-in map (known joint counts: "
                f"{sorted([skeleton.NUM_JOINTS, *MAPS_BY_JOINT_COUNT])}); pass a skeleton map "
                f"with source_joints",
                path,
                jkey,
            )
    if smap is not None:
        if smap.source_joints is None:
            raise ValueError(f"skeleton map {smap.name!r} needs source_joints for .npz arrays")
        if n < len(smap.source_joints):
            raise MotionDataError(
                f"{n} joints, but skeleton map {smap.name!r} expects {len(smap.source_joints)}",
                path,
                jkey,
            )
        ours, map_name = smap.select(arr), smap.name
    ours = sources.to_z_up(np.asarray(ours, np.float64), up_axis)
    meta: dict[str, Any] = {"source": "amass", "skeleton_map": map_name, "up_axis": up_axis}
    clip = sources.finish_clip(
        ours,
        src_fps,
        fps=target,
        path=path,
        source_id=sources.source_id_for(path, root),
        captions=_captions(data, path),
        quality=quality,
        meta=meta,
    )
    return [clip]


def iter_amass(
    root: str | os.PathLike, fps: float = sources.DEFAULT_FPS, **opts: Any
) -> Iterator[Clip]:
    """Every clip under ``root``; raises on the first bad file."""
    root = os.fspath(root)
    for item in list_items(root):
        yield from read_item(item, fps=fps, root=root, **opts)
