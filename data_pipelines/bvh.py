"""BVH (Biovision hierarchy) motion capture files: parser, forward kinematics, reader.

Format, as read here::

    HIERARCHY
    ROOT Hips
    {
        OFFSET 0 0 0
        CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
        JOINT Spine
        {
            OFFSET 0 10 0
            CHANNELS 3 Zrotation Xrotation Yrotation
            End Site
            {
                OFFSET 0 10 0
            }
        }
    }
    MOTION
    Frames: 2
    Frame Time: 0.033333
    <one line of values per frame, in the order the CHANNELS are declared>

Semantics (those of the common readers, e.g. Holden's BVH.py used for LAFAN1):

* Rotation channels may come in any of the 6 Euler orders, per joint. The local rotation is
  the product of the channel rotations in the order listed: ``Zrotation Xrotation Yrotation``
  means R = Rz(z) @ Rx(x) @ Ry(y) (intrinsic ZXY; scipy's ``from_euler("ZXY", ...)``). Degrees.
* Position channels may be on any joint; where present they *replace* that joint's OFFSET
  along their axis (the root's give its trajectory; exporters that key every joint write the
  offset there).
* Global rotation R_j = R_parent @ L_j; global position p_j = p_parent + R_parent @ t_j.

Forward kinematics is vectorised over frames (a Python loop runs over joints only).

Units (``scale``): a float multiplies the file's values into metres; or a unit name
("m", "cm", "mm", "inch", "cmu"); or "auto" (the default), which measures the skeleton's size
as the largest extent of its rest pose (all OFFSETs, End Sites included, no rotation; the
first frame if the rest pose is degenerate) -- for a T-pose or A-pose that is the standing
height or the arm span, both close to body height -- and picks:

    size < 3      metres          (scale 1)
    3 <= size < 50   CMU units    (scale 0.0254 / 0.45: the CMU ASF length unit, 1/0.45 inch;
                                   CMU's BVH conversions stand about 30 units tall)
    50 <= size < 400 centimetres  (scale 0.01; e.g. LAFAN1, Mixamo)
    size >= 400   millimetres     (scale 0.001)

Inches are never guessed (a 67-inch person is read as 0.67 m): pass ``scale="inch"``. The
choice is recorded in each clip's meta (``unit``, ``scale``, ``rest_size``).

Up axis (``up_axis``): "y" (the BVH convention, default) is rotated to our z up by the proper
rotation (x, y, z) -> (x, -z, y); "z" is kept.

Joints are mapped to our 15 with :func:`hvla_jax.skeleton.detect_bvh_map` (namespace prefixes
such as ``mixamorig:`` ignored) unless a ``skeleton_map`` is given.
"""

from __future__ import annotations

import dataclasses
import decimal
import math
import os
import re
from collections.abc import Iterator
from typing import Any

import numpy as np

from data_pipelines import sources
from hvla_jax import skeleton
from hvla_jax.clip import Clip, validate_fps
from hvla_jax.errors import MotionDataError

ROTATION_CHANNELS = {"Xrotation": 0, "Yrotation": 1, "Zrotation": 2}
POSITION_CHANNELS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}

CMU_UNIT = 0.0254 / 0.45  # metres per CMU ASF length unit
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": CMU_UNIT}
# (upper bound of the rest-pose size in file units, unit) for scale="auto"; see the module doc.
AUTO_UNIT_BANDS = ((3.0, "m"), (50.0, "cmu"), (400.0, "cm"), (math.inf, "mm"))


@dataclasses.dataclass(frozen=True)
class BvhJoint:
    """A node of the hierarchy.

    name: the joint name (End Sites are named ``<parent>/End Site``).
    parent: index of the parent in ``Bvh.joints`` (-1 for the root).
    offset: [3] offset from the parent, file units.
    channels: channel names in file order (empty for End Sites).
    first_column: column of the first channel in ``Bvh.motion``.
    end_site: whether this is an End Site (no channels, not a mappable joint).
    line: line number of the declaration, for messages.
    """

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple[str, ...]
    first_column: int
    end_site: bool = False
    line: int = 0


@dataclasses.dataclass(frozen=True)
class Bvh:
    """A parsed BVH file.

    joints: the hierarchy in file order (a parent always precedes its children).
    frame_time: seconds per frame.
    motion: [F, C] float64 channel values, C = total number of channels.
    """

    path: str
    joints: tuple[BvhJoint, ...]
    frame_time: float
    motion: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the real joints (End Sites excluded)."""
        return tuple(j.name for j in self.joints if not j.end_site)


class _Tokens:
    """Whitespace tokens of the HIERARCHY section with their line numbers."""

    def __init__(self, lines: list[str], path: str):
        self.path = path
        self.toks = [(t, n) for n, line in enumerate(lines, 1) for t in line.split()]
        self.i = 0
        self.last_line = len(lines)

    def error(self, msg: str, line: int | None = None) -> MotionDataError:
        return MotionDataError(f"line {line or self.last_line}: {msg}", self.path)

    def peek(self) -> tuple[str, int] | None:
        return self.toks[self.i] if self.i < len(self.toks) else None

    def next(self, what: str) -> tuple[str, int]:
        if self.i >= len(self.toks):
            raise self.error(f"HIERARCHY ends where {what} was expected (unbalanced braces?)")
        tok = self.toks[self.i]
        self.i += 1
        return tok

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok != word:
            raise self.error(f"expected {word!r}, got {tok!r}", line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise self.error(f"bad number {tok!r} in {what}", line) from None
        if not math.isfinite(value):
            raise self.error(f"non-finite number {tok!r} in {what}", line)
        return value


def _parse_hierarchy(lines: list[str], path: str) -> list[BvhJoint]:
    toks = _Tokens(lines, path)
    first = toks.peek()
    if first is None or first[0] != "HIERARCHY":
        raise MotionDataError("not a BVH file: it does not start with HIERARCHY", path)
    toks.next("HIERARCHY")
    joints: list[BvhJoint] = []
    columns = 0

    def node(parent: int, name: str, line: int, end_site: bool) -> None:
        nonlocal columns
        toks.expect("{")
        toks.expect("OFFSET")
        offset = np.array([toks.number(f"the OFFSET of {name}") for _ in range(3)])
        channels: tuple[str, ...] = ()
        if not end_site:
            tok, ln = toks.next(f"CHANNELS of {name}")
            if tok != "CHANNELS":
                raise toks.error(f"expected CHANNELS for joint {name!r}, got {tok!r}", ln)
            count_tok, ln = toks.next("the channel count")
            if not count_tok.isdigit() or int(count_tok) > 6:
                raise toks.error(f"bad channel count {count_tok!r} for {name!r} (0 to 6)", ln)
            # Exporters differ in case ("XROTATION", "Xrotation"): normalise before checking.
            channels = tuple(
                c[:1].upper() + c[1:].lower()
                for c in (toks.next(f"channel names of {name}")[0] for _ in range(int(count_tok)))
            )
            unknown = [c for c in channels if c not in ROTATION_CHANNELS | POSITION_CHANNELS]
            if unknown or len(set(channels)) != len(channels):
                raise toks.error(
                    f"bad channels {list(channels)} for {name!r}: expected distinct names from "
                    f"{list(POSITION_CHANNELS) + list(ROTATION_CHANNELS)}",
                    ln,
                )
        index = len(joints)
        joints.append(BvhJoint(name, parent, offset, channels, columns, end_site, line))
        columns += len(channels)
        while True:
            tok, ln = toks.next(f"'}}' closing {name}")
            if tok == "}":
                return
            if end_site:
                raise toks.error(f"unexpected {tok!r} inside the End Site of {name!r}", ln)
            if tok == "JOINT":
                child, _ = toks.next("a joint name")
                node(index, child, ln, False)
            elif tok == "End":
                site, ln2 = toks.next("'Site'")
                if site.lower() != "site":
                    raise toks.error(f"expected 'End Site', got 'End {site}'", ln2)
                node(index, f"{name}/End Site", ln, True)
            else:
                raise toks.error(f"unexpected {tok!r} in joint {name!r}", ln)

    tok, line = toks.next("ROOT")
    if tok != "ROOT":
        raise toks.error(f"expected ROOT, got {tok!r}", line)
    root_name, _ = toks.next("the root name")
    node(-1, root_name, line, False)
    rest = toks.peek()
    if rest is not None:
        raise toks.error(
            f"unexpected {rest[0]!r} after the root joint (one ROOT supported)", rest[1]
        )
    return joints


_FRAMES = re.compile(r"^Frames\s*:\s*(\S*)\s*$")
_FRAME_TIME = re.compile(r"^Frame\s+Time\s*:\s*(\S*)\s*$")


def parse_bvh(path: str | os.PathLike) -> Bvh:
    """Parse a BVH file; MotionDataError naming the file (and line) for any defect."""
    path = os.fspath(path)
    try:
        # utf-8-sig drops a byte-order mark; undecodable bytes only ever hit names or garbage.
        with open(path, encoding="utf-8-sig", errors="replace") as f:
            lines = f.read().splitlines()
    except FileNotFoundError:
        raise MotionDataError("file not found", path) from None
    except OSError as e:
        raise MotionDataError(f"cannot read: {e}", path) from None
    motion_at = next((i for i, ln in enumerate(lines) if ln.strip() == "MOTION"), None)
    joints = _parse_hierarchy(lines[: motion_at if motion_at is not None else len(lines)], path)
    if motion_at is None:
        raise MotionDataError("missing MOTION section (the file ends after HIERARCHY)", path)
    num_channels = sum(len(j.channels) for j in joints)

    # Remaining lines with their 1-based line numbers, blank ones dropped.
    body = [(n, ln.strip()) for n, ln in enumerate(lines[motion_at + 1 :], motion_at + 2)]
    body = [(n, ln) for n, ln in body if ln]
    if not body or not (m := _FRAMES.match(body[0][1])):
        line = body[0][0] if body else motion_at + 1
        raise MotionDataError(f"line {line}: expected 'Frames: <count>' after MOTION", path)
    if not m.group(1).isdigit():
        raise MotionDataError(f"line {body[0][0]}: bad frame count {m.group(1)!r}", path)
    num_frames = int(m.group(1))
    if num_frames == 0:
        raise MotionDataError(f"line {body[0][0]}: zero frames (Frames: 0)", path)
    if len(body) < 2 or not (m := _FRAME_TIME.match(body[1][1])):
        line = body[1][0] if len(body) > 1 else body[0][0] + 1
        raise MotionDataError(f"line {line}: missing 'Frame Time: <seconds>'", path)
    try:
        frame_time = float(m.group(1))
    except ValueError:
        raise MotionDataError(f"line {body[1][0]}: bad Frame Time {m.group(1)!r}", path) from None
    if not math.isfinite(frame_time) or frame_time <= 0:
        raise MotionDataError(
            f"line {body[1][0]}: Frame Time must be a positive number of seconds, got "
            f"{m.group(1)!r}",
            path,
            "fps",
        )

    data = body[2:]
    if len(data) < num_frames:
        raise MotionDataError(
            f"truncated: 'Frames: {num_frames}' but only {len(data)} frame lines", path
        )
    if len(data) > num_frames:
        raise MotionDataError(
            f"line {data[num_frames][0]}: more frame lines than 'Frames: {num_frames}' says "
            f"({len(data)})",
            path,
        )
    rows = [ln.split() for _, ln in data]
    for (n, _), row in zip(data, rows, strict=True):
        if len(row) != num_channels:
            raise MotionDataError(
                f"line {n}: expected {num_channels} values (one per channel), got {len(row)}", path
            )
    try:
        motion = np.array(rows, dtype=np.float64).reshape(num_frames, num_channels)
    except ValueError:
        for (n, _), row in zip(data, rows, strict=True):
            for v in row:
                try:
                    float(v)
                except ValueError:
                    raise MotionDataError(f"line {n}: bad number {v!r}", path) from None
        raise  # unreachable: some value failed above
    finite = np.isfinite(motion).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        raise MotionDataError(f"line {data[i][0]}: non-finite value (NaN or Inf)", path)
    return Bvh(path, tuple(joints), frame_time, motion)


def _axis_rotation(axis: int, degrees: np.ndarray) -> np.ndarray:
    """Rotation matrices [F, 3, 3] about x/y/z (axis 0/1/2) by ``degrees`` [F]."""
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]  # the plane rotated, right-handed
    m = np.zeros(a.shape + (3, 3))
    m[..., axis, axis] = 1.0
    m[..., i, i], m[..., i, j] = c, -s
    m[..., j, i], m[..., j, j] = s, c
    return m


def forward_kinematics(bvh: Bvh, joints: list[int] | None = None) -> np.ndarray:
    """Global positions [F, N, 3] (file units and axes) of all N nodes (End Sites included).

    ``joints`` restricts the work to these node indices and their ancestors; other nodes are
    left as NaN.
    """
    nodes = bvh.joints
    needed = set(range(len(nodes))) if joints is None else set()
    for j in joints or ():
        while j >= 0 and j not in needed:
            needed.add(j)
            j = nodes[j].parent
    num_frames = bvh.num_frames
    pos = np.full((num_frames, len(nodes), 3), np.nan)
    rot: dict[int, np.ndarray] = {}
    for j, node in enumerate(nodes):
        if j not in needed:
            continue
        local_t = np.broadcast_to(node.offset, (num_frames, 3)).copy()
        local_r = np.broadcast_to(np.eye(3), (num_frames, 3, 3))
        for k, ch in enumerate(node.channels):
            values = bvh.motion[:, node.first_column + k]
            if ch in POSITION_CHANNELS:
                local_t[:, POSITION_CHANNELS[ch]] = values
            else:  # listed order = multiplication order (intrinsic rotations)
                local_r = local_r @ _axis_rotation(ROTATION_CHANNELS[ch], values)
        if node.parent < 0:
            pos[:, j] = local_t
            rot[j] = local_r
        else:
            parent_r = rot[node.parent]
            pos[:, j] = pos[:, node.parent] + np.einsum("fab,fb->fa", parent_r, local_t)
            rot[j] = parent_r @ local_r
    return pos


def rest_positions(bvh: Bvh) -> np.ndarray:
    """[N, 3] node positions with every rotation zero and every offset as declared."""
    pos = np.zeros((len(bvh.joints), 3))
    for j, node in enumerate(bvh.joints):
        pos[j] = node.offset + (pos[node.parent] if node.parent >= 0 else 0.0)
    return pos


def auto_unit(size: float) -> str:
    """The unit guessed for a rest-pose size (file units); see the module docstring."""
    return next(unit for bound, unit in AUTO_UNIT_BANDS if size < bound)


def _extent(points: np.ndarray) -> float:
    """Largest side of the bounding box of points [N, 3]."""
    return float((points.max(axis=0) - points.min(axis=0)).max())


def _resolve_scale(bvh: Bvh, scale: float | str) -> tuple[float, str, float]:
    """(metres per file unit, unit name, rest-pose size in file units)."""
    size = _extent(rest_positions(bvh))
    if size <= 1e-9:  # all offsets zero: measure the first frame instead
        size = _extent(forward_kinematics(dataclasses.replace(bvh, motion=bvh.motion[:1]))[0])
    if isinstance(scale, str):
        if scale == "auto":
            if size <= 1e-9:
                raise MotionDataError(
                    "cannot guess units: the skeleton has zero size; pass scale=", bvh.path
                )
            unit = auto_unit(size)
            return UNITS[unit], unit, size
        if scale not in UNITS:
            raise ValueError(
                f"scale must be 'auto', a number or one of {list(UNITS)}, got {scale!r}"
            )
        return UNITS[scale], scale, size
    value = float(scale)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"scale must be a positive number, got {scale!r}")
    return value, "custom", size


def _map_indices(bvh: Bvh, smap: skeleton.SkeletonMap | None) -> tuple[list[int], str]:
    """Node index of each of our 15 joints, and the map's name."""
    names = [(j, node.name) for j, node in enumerate(bvh.joints) if not node.end_site]
    if smap is None:
        try:
            smap = skeleton.detect_bvh_map([n for _, n in names])
        except ValueError as e:
            raise MotionDataError(str(e), bvh.path, "joints") from None
    by_name: dict[str, list[int]] = {}
    for j, n in names:
        by_name.setdefault(n, []).append(j)
    by_stripped: dict[str, list[int]] = {}
    for j, n in names:
        by_stripped.setdefault(skeleton.strip_namespace(n), []).append(j)
    out, missing = [], []
    for ours, theirs in zip(skeleton.JOINT_NAMES, smap.source_names(), strict=True):
        found = by_name.get(theirs) or by_stripped.get(skeleton.strip_namespace(theirs))
        if not found:
            missing.append(f"{ours}<-{theirs}")
        elif len(found) > 1:
            raise MotionDataError(
                f"joint name {theirs!r} (for our {ours}) occurs {len(found)} times", bvh.path
            )
        else:
            out.append(found[0])
    if missing:
        raise MotionDataError(
            f"skeleton map {smap.name!r} does not fit: missing {missing}; the file's joints "
            f"are {[n for _, n in names]}",
            bvh.path,
            "joints",
        )
    return out, smap.name


# frame rates of capture systems and video, preferred when a short Frame Time fits several
COMMON_FPS = (24, 25, 30, 48, 50, 60, 90, 100, 120, 200, 240, 250, 480)


def source_fps(frame_time: float) -> float:
    """1 / frame_time, snapped to an integer rate when it is within 0.01 fps of one, or when
    that rate's frame time rounds to the Frame Time as printed (exporters
    print 1/120 s as 0.008333 or 0.0083 and 1/30 s as 0.0333 or 0.033, which taken literally
    are 120.48 or 30.3 fps and would stretch the resampled motion in time by up to 1%). Where
    several integer rates round to it, the one common rate among them (``COMMON_FPS``: 0.0083
    fits 120 and 121), else none. A Frame Time that more than 3 rates fit (0.03: 29 to 40 fps)
    is taken as it is."""
    fps = 1.0 / frame_time
    nearest = round(fps)
    if nearest < 1:
        return fps
    if abs(fps - nearest) < 0.01:
        return float(nearest)
    # half a unit in the last decimal place of the shortest text that reads back as frame_time
    half_ulp = 0.5 * 10.0 ** decimal.Decimal(repr(frame_time)).as_tuple().exponent
    lo, hi = 1.0 / (frame_time + half_ulp), 1.0 / (frame_time - half_ulp)
    fits = [n for n in range(max(1, math.floor(lo)), math.ceil(hi) + 1)
            if abs(1.0 / n - frame_time) <= half_ulp * (1 + 1e-9)]  # fmt: skip
    if len(fits) > 3:  # printed too coarsely to tell the rate
        return fps
    if len(fits) > 1:
        fits = [n for n in fits if n in COMMON_FPS]
    return float(fits[0]) if len(fits) == 1 else fps


def read_bvh(
    path: str | os.PathLike,
    *,
    fps: float = sources.DEFAULT_FPS,
    skeleton_map: skeleton.SkeletonMap | str | None = None,
    root: str | os.PathLike | None = None,
    quality: str = "mocap",
    scale: float | str = "auto",
    up_axis: str = "y",
) -> Clip:
    """One BVH file as a clip [T, 15, 3] at ``fps`` (metres, z up); see the module docstring.

    The source frame rate is 1 / Frame Time, snapped to the nearest integer rate when the
    Frame Time is that rate's up to the precision it was printed with (:func:`source_fps`:
    exporters print e.g. 0.008333 or 0.0083 for 1/120 s). Raises MotionDataError naming the
    file.
    """
    path = os.fspath(path)
    target = sources.check_options(fps=fps, quality=quality, up_axis=up_axis)
    smap = sources.resolve_map(skeleton_map)
    bvh = parse_bvh(path)
    src_fps = source_fps(bvh.frame_time)
    validate_fps(src_fps, path=path)
    indices, map_name = _map_indices(bvh, smap)
    metres, unit, size = _resolve_scale(bvh, scale)
    ours = forward_kinematics(bvh, indices)[:, indices] * metres
    return sources.finish_clip(
        sources.to_z_up(ours, up_axis),
        src_fps,
        fps=target,
        path=path,
        source_id=sources.source_id_for(path, root),
        quality=quality,
        meta={
            "source": "bvh",
            "skeleton_map": map_name,
            "unit": unit,
            "scale": metres,
            "rest_size": round(size, 6),
            "up_axis": up_axis,
            "frame_time": bvh.frame_time,
        },
    )


def list_items(root: str | os.PathLike) -> list[str]:
    """All ``.bvh`` files under ``root`` (recursively; or ``root`` itself), sorted by path."""
    return sources.list_files(root, (".bvh",), ".bvh")


def read_item(item_path: str | os.PathLike, **opts: Any) -> list[Clip]:
    """[read_bvh(item_path, **opts)]: the source interface (one clip per file)."""
    return [read_bvh(item_path, **opts)]


def iter_bvh(
    root: str | os.PathLike, fps: float = sources.DEFAULT_FPS, **opts: Any
) -> Iterator[Clip]:
    """Every clip under ``root``; raises on the first bad file."""
    root = os.fspath(root)
    for item in list_items(root):
        yield read_bvh(item, fps=fps, root=root, **opts)
