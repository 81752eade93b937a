"""The clip pytree, its validation, canonicalisation and resampling.

A :class:`Clip` holds ``joints [T, 15, 3]`` (metres, z up, joint order of
:mod:`hvla_jax.skeleton`) as its only array leaf; everything else is static metadata, so a clip
passes through ``jax.jit``/``tree_map`` unchanged in structure.

The math here is free of I/O and array-library generic: JAX arrays (and tracers, under ``jit``)
go through ``jax.numpy``, NumPy arrays through NumPy — the data pipelines call it per clip on the
host, where JAX's per-op dispatch would cost more than the arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
from flax.core import FrozenDict

from hvla_jax import skeleton
from hvla_jax.errors import MotionDataError

QUALITIES = ("mocap", "video", "synthetic")
# Frame rates outside this range are treated as a unit mistake, not as data.
MIN_FPS, MAX_FPS = 1.0, 1000.0
# A joint further than this from the origin (metres) means wrong units or corrupt data.
MAX_ABS_POSITION = 1000.0


@flax.struct.dataclass
class Clip:
    """One motion clip.

    joints: [T, 15, 3] float32 positions, metres, z up.
    fps: frames per second.
    captions: zero or more text descriptions (empty: unlabeled motion).
    source_id: where the clip came from (file and segment, or generator id).
    quality: "mocap" (high quality) | "video" | "synthetic" (low quality), as the paper's stages.
    meta: extra JSON-serialisable facts (e.g. the synthetic family and its parameters, split
      assignments), frozen so the clip stays hashable: dicts as FrozenDict, lists as tuples.
      ``meta_dict`` gives them back as plain dicts and lists.
    """

    joints: Any
    fps: float = flax.struct.field(pytree_node=False, default=20.0)
    captions: tuple[str, ...] = flax.struct.field(pytree_node=False, default=())
    source_id: str = flax.struct.field(pytree_node=False, default="")
    quality: str = flax.struct.field(pytree_node=False, default="mocap")
    meta: FrozenDict = flax.struct.field(pytree_node=False, default=FrozenDict())

    @property
    def num_frames(self) -> int:
        return int(self.joints.shape[0])

    @property
    def duration(self) -> float:
        """Seconds spanned by the frames: (T - 1) / fps."""
        return (self.num_frames - 1) / self.fps

    @property
    def labeled(self) -> bool:
        return len(self.captions) > 0

    @property
    def meta_dict(self) -> dict[str, Any]:
        return thaw_meta(self.meta)


def _freeze(v):
    if isinstance(v, Mapping):
        return FrozenDict({str(k): _freeze(x) for k, x in v.items()})
    if isinstance(v, (list, tuple)):
        return tuple(_freeze(x) for x in v)
    if isinstance(v, np.ndarray):
        return tuple(_freeze(x) for x in v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    return v


def make_meta(d: Mapping[str, Any] | None) -> FrozenDict:
    """Hashable meta from a dict: nested dicts become FrozenDicts, lists tuples."""
    return _freeze(dict(d or {}))


def thaw_meta(v):
    """The inverse of :func:`make_meta`: plain dicts and lists (JSON types)."""
    if isinstance(v, Mapping):
        return {k: thaw_meta(x) for k, x in v.items()}
    if isinstance(v, tuple):
        return [thaw_meta(x) for x in v]
    return v


def validate_joints(joints, fps, *, min_frames: int = 2, path: str | None = None) -> np.ndarray:
    """Check positions and frame rate; return joints as float32 [T, 15, 3].

    Raises MotionDataError naming ``path`` and the field for: wrong shape or joint count, fewer
    than ``min_frames`` frames, NaN/Inf, absurd magnitudes, a missing or absurd frame rate.
    """
    try:
        arr = np.asarray(joints)
    except Exception as e:  # ragged lists and the like
        raise MotionDataError(f"cannot be read as an array ({e})", path, "joints") from None
    if not np.issubdtype(arr.dtype, np.number):
        raise MotionDataError(f"expected numbers, got dtype {arr.dtype}", path, "joints")
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise MotionDataError(
            f"expected shape [T, {skeleton.NUM_JOINTS}, 3], got {list(arr.shape)}", path, "joints"
        )
    if arr.shape[1] != skeleton.NUM_JOINTS:
        raise MotionDataError(
            f"expected {skeleton.NUM_JOINTS} joints, got {arr.shape[1]}", path, "joints"
        )
    if arr.shape[0] < min_frames:
        raise MotionDataError(
            f"expected at least {min_frames} frames, got {arr.shape[0]}", path, "joints"
        )
    bad = ~np.isfinite(arr)
    if bad.any():
        t = int(np.argwhere(bad)[0][0])
        kind = "NaN" if np.isnan(arr).any() else "Inf"
        raise MotionDataError(
            f"{int(bad.sum())} non-finite values ({kind}), first at frame {t}", path, "joints"
        )
    big = float(np.abs(arr).max())
    if big > MAX_ABS_POSITION:
        raise MotionDataError(
            f"positions up to {big:.3g} m; expected metres (|x| < {MAX_ABS_POSITION:g})",
            path,
            "joints",
        )
    validate_fps(fps, path=path)
    return arr.astype(np.float32, copy=False)


def validate_fps(fps, *, path: str | None = None) -> float:
    """A frame rate as float, or MotionDataError if missing, non-numeric or outside [1, 1000]."""
    if fps is None:
        raise MotionDataError("missing frame rate", path, "fps")
    try:
        value = float(np.asarray(fps).reshape(()))
    except Exception:
        raise MotionDataError(f"expected a number, got {fps!r}", path, "fps") from None
    if not math.isfinite(value) or not (MIN_FPS <= value <= MAX_FPS):
        raise MotionDataError(
            f"absurd frame rate {value!r}; expected {MIN_FPS:g} to {MAX_FPS:g} frames/s",
            path,
            "fps",
        )
    return value


def make_clip(
    joints,
    fps,
    *,
    captions=(),
    source_id: str = "",
    quality: str = "mocap",
    meta: Mapping[str, Any] | None = None,
    path: str | None = None,
) -> Clip:
    """Validated constructor: checks joints/fps (see validate_joints), captions and quality."""
    arr = validate_joints(joints, fps, path=path)
    if quality not in QUALITIES:
        raise MotionDataError(f"expected one of {QUALITIES}, got {quality!r}", path, "quality")
    caps = tuple(captions)
    for i, c in enumerate(caps):
        if not isinstance(c, str) or not c.strip():
            raise MotionDataError(f"caption {i} is empty or not text: {c!r}", path, "captions")
    return Clip(
        joints=arr,
        fps=float(fps),
        captions=tuple(c.strip() for c in caps),
        source_id=source_id or (path or ""),
        quality=quality,
        meta=make_meta(meta),
    )


# --------------------------------------------------------------------------------------------
# Facing direction and canonicalisation


def array_module(*xs):
    """jax.numpy if any argument is a JAX array or tracer, else NumPy."""
    return jnp if any(isinstance(x, jax.Array) for x in xs) else np


def facing_angle(joints):
    """Yaw (radians about +z) of the direction each pose faces. joints [..., 15, 3] -> [...].

    The across-body vector (left minus right, of hips and shoulders) points to the subject's
    left; forward is across x up.
    """
    xp = array_module(joints)
    joints = xp.asarray(joints)
    across = sum(joints[..., l, :] - joints[..., r, :] for l, r in skeleton.FACING_PAIRS)
    # forward = across x z_up = (ay, -ax, 0)
    return xp.arctan2(-across[..., 0], across[..., 1])


def rotate_z(points, angle):
    """Rotate points [..., 3] by ``angle`` about +z (angle broadcast against points[..., 0])."""
    xp = array_module(points, angle)
    points = xp.asarray(points)
    c, s = xp.cos(angle), xp.sin(angle)
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    return xp.stack([c * x - s * y, s * x + c * y, z + 0 * c], axis=-1)


def canonicalize(joints, *, return_transform: bool = False):
    """Move the root to the origin (in x, y; height kept) and turn frame 0 to face +x.

    joints: [T, 15, 3] -> [T, 15, 3]. With ``return_transform``, also the (yaw, offset [3]) that
    was applied: out = rotate_z(joints - offset, -yaw).
    """
    xp = array_module(joints)
    joints = xp.asarray(joints, xp.float32)
    yaw = facing_angle(joints[0])
    offset = joints[0, skeleton.ROOT] * xp.array([1.0, 1.0, 0.0], xp.float32)
    out = rotate_z(joints - offset, -yaw).astype(xp.float32)
    if return_transform:
        return out, (yaw, offset)
    return out


def uncanonicalize(joints, yaw, offset):
    """Inverse of :func:`canonicalize` for a given transform."""
    return rotate_z(joints, yaw) + offset


def canonicalize_clip(clip: Clip) -> Clip:
    return clip.replace(joints=canonicalize(clip.joints))


def put_on_ground(joints, floor_height: float | None = None):
    """Shift vertically so the floor is at z = 0.

    The floor is ``floor_height`` when given, else the lowest joint height over the clip.
    """
    xp = array_module(joints)
    joints = xp.asarray(joints)
    floor = joints[..., 2].min() if floor_height is None else floor_height
    return joints - xp.array([0.0, 0.0, 1.0], joints.dtype) * floor


# --------------------------------------------------------------------------------------------
# Resampling


def num_resampled_frames(num_frames: int, src_fps: float, dst_fps: float) -> int:
    """Frames covering the same span at the new rate: floor((T - 1) * dst / src) + 1."""
    return int(math.floor((num_frames - 1) * dst_fps / src_fps + 1e-6)) + 1


def resample(joints, src_fps: float, dst_fps: float):
    """Linear interpolation in time to ``dst_fps``. joints [T, ...] -> [T', ...].

    Frame i of the output is at time i / dst_fps; the span (T - 1) / src_fps is kept (the last
    output frame is at or before the last input frame).
    """
    xp = array_module(joints)
    joints = xp.asarray(joints)
    if src_fps == dst_fps:
        return joints
    t_out = num_resampled_frames(joints.shape[0], src_fps, dst_fps)
    pos = xp.arange(t_out) * (src_fps / dst_fps)
    i0 = xp.clip(xp.floor(pos).astype(xp.int32), 0, joints.shape[0] - 1)
    i1 = xp.clip(i0 + 1, 0, joints.shape[0] - 1)
    w = (pos - i0).reshape((-1,) + (1,) * (joints.ndim - 1)).astype(joints.dtype)
    return joints[i0] * (1 - w) + joints[i1] * w


def resample_clip(clip: Clip, fps: float) -> Clip:
    """The clip at another frame rate (metadata kept)."""
    if clip.fps == fps:
        return clip
    return clip.replace(joints=resample(clip.joints, clip.fps, fps), fps=float(fps))
