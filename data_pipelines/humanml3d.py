"""HumanML3D joint positions and captions.

Layout of a HumanML3D root (the output of its ``motion_representation.ipynb``)::

    new_joints/<name>.npy   [T, 22, 3] float, SMPL-22 joint order, 20 fps, metres, y up
    texts/<name>.txt        one caption per line: ``caption#tokens#start#end``
    train.txt, val.txt, test.txt   optional split files, one <name> per line

Positions are rotated to our z-up frame by the proper rotation (x, y, z) -> (x, -z, y)
(+90 degrees about x), so a subject facing +z in HumanML3D faces -y here.

Captions, as HumanML3D's own loader reads them: ``start``/``end`` are seconds; ``0.0#0.0`` or
NaN means the whole clip (a NaN start counts as 0, a NaN end as the end of the motion).
Captions on the whole clip (including a span [0, end] reaching the last frame) go to the full
clip. A caption on a sub-span makes its own clip, cropped to frames
[floor(start*20), floor(end*20)) and named ``<name>#<start>-<end>``; captions sharing a span
share one clip. The full clip is produced only when some caption covers it, or when the file
has no captions at all (no texts file for it, or an empty one: unlabeled motion), as HumanML3D
does. A root without a ``texts/`` folder at all raises MotionDataError naming the folder (an
empty ``texts/`` folder is how to build motion without captions).

A sub-span leaving fewer than 2 frames (e.g. starting past the end of the motion, or too
short for the target fps) is skipped with a logged warning, not an error: the rest of the
file is good data. Only when *nothing* usable is left does the file raise. Malformed caption
lines (wrong number of ``#`` fields, non-numeric or negative times, end before start, an empty
caption) always raise, naming the .txt file and line number: they mean a broken or
mis-generated texts file.

Unlike HumanML3D's training loader, no length filter is applied (it drops motions under 40 frames or
of 200 or more): that is a training choice, not a property of the data.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterator
from typing import Any

import numpy as np

from data_pipelines import sources
from hvla_jax import skeleton
from hvla_jax.clip import Clip
from hvla_jax.errors import MotionDataError

HUMANML3D_FPS = 20.0
SPLITS = ("train", "val", "test")
JOINTS_DIR = "new_joints"
TEXTS_DIR = "texts"

log = logging.getLogger(__name__)


def find_root(path: str | os.PathLike) -> str:
    """The HumanML3D root at ``path`` or at ``path/HumanML3D`` (the unzipped release folder)."""
    path = os.fspath(path)
    for cand in (path, os.path.join(path, "HumanML3D")):
        if os.path.isdir(os.path.join(cand, JOINTS_DIR)):
            return cand
    return path


def available_splits(root: str | os.PathLike) -> list[str]:
    """Which of train/val/test have a split file ``<root>/<split>.txt``."""
    root = find_root(root)
    return [s for s in SPLITS if os.path.isfile(os.path.join(root, f"{s}.txt"))]


def read_split(root: str | os.PathLike, split: str) -> list[str]:
    """Names listed by a split: "train" | "val" | "test" (``<root>/<split>.txt``) or a file path."""
    root = find_root(root)
    # a split name is always <root>/<split>.txt, whatever file of that name the working
    # directory may hold; anything else is a path to a split file
    in_root = split in SPLITS or not os.path.isfile(split)
    path = os.path.join(root, f"{split}.txt") if in_root else split
    try:
        with open(path, encoding="utf-8") as f:
            names = [line.strip() for line in f]
    except FileNotFoundError:
        raise MotionDataError(
            f"split file not found (split {split!r}; expected a file listing one name per line)",
            path,
        ) from None
    except (OSError, UnicodeDecodeError) as e:
        raise MotionDataError(f"cannot read split file: {e}", path) from None
    return sorted({n.removesuffix(".npy") for n in names if n})


def list_items(root: str | os.PathLike, split: str | None = None) -> list[str]:
    """Paths ``<root>/new_joints/<name>.npy``, sorted by name; all of them, or those of ``split``.

    A single ``.npy`` file is its own item list. Names in a split file without a .npy file are
    kept, so that reading them reports the missing file instead of dropping it silently.
    """
    root = os.fspath(root)
    if os.path.isfile(root):
        if not root.endswith(".npy"):
            raise MotionDataError("expected a HumanML3D root folder or a new_joints .npy", root)
        return [root]
    root = find_root(root)
    jdir = os.path.join(root, JOINTS_DIR)
    if not os.path.isdir(jdir):
        raise MotionDataError(
            f"no {JOINTS_DIR}/ folder; a HumanML3D root holds {JOINTS_DIR}/<name>.npy and "
            f"{TEXTS_DIR}/<name>.txt",
            root,
        )
    check_texts_dir(os.path.join(root, TEXTS_DIR))
    if split is None:
        names = sorted(f[: -len(".npy")] for f in os.listdir(jdir) if f.endswith(".npy"))
    else:
        names = read_split(root, split)
    return [os.path.join(jdir, f"{n}.npy") for n in names]


def check_texts_dir(texts_dir: str | os.PathLike) -> None:
    """MotionDataError naming ``texts_dir`` when that folder is absent: without it every motion
    would silently become unlabeled (a missing per-motion .txt still means unlabeled)."""
    texts_dir = os.fspath(texts_dir)
    if not os.path.isdir(texts_dir):
        raise MotionDataError(
            f"no {TEXTS_DIR}/ folder of captions beside {JOINTS_DIR}/ (expected "
            f"{TEXTS_DIR}/<name>.txt); for motion without captions, create an empty "
            f"{TEXTS_DIR}/ folder",
            texts_dir,
        )


def parse_captions(path: str) -> list[tuple[str, float, float, int]]:
    """The caption lines of a texts file as (caption, start_s, end_s, line_number).

    NaN times are kept as NaN. Raises MotionDataError naming the file and line for
    malformed lines; blank lines are ignored.
    """
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise MotionDataError(f"cannot read captions: {e}", path) from None
    out = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        fields = line.split("#")
        if len(fields) != 4:
            raise MotionDataError(
                f"line {n}: expected 4 '#'-separated fields (caption#tokens#start#end), "
                f"got {len(fields)}: {line[:80]!r}",
                path,
            )
        caption, _tokens, s_start, s_end = fields
        if not caption.strip():
            raise MotionDataError(f"line {n}: empty caption", path)
        times = []
        for label, s in (("start", s_start), ("end", s_end)):
            try:
                t = float(s)
            except ValueError:
                raise MotionDataError(
                    f"line {n}: {label} time {s.strip()!r} is not a number", path
                ) from None
            if t < 0 or math.isinf(t):
                raise MotionDataError(f"line {n}: {label} time {t!r} must be >= 0 seconds", path)
            times.append(t)
        start, end = times
        # 0.0#0.0 (the whole clip) passes; so does a NaN on either side.
        if end < start:
            raise MotionDataError(f"line {n}: end {end:g} s is before start {start:g} s", path)
        out.append((caption.strip(), start, end, n))
    return out


def _frame(seconds: float) -> int:
    # HumanML3D uses int(t * 20); the epsilon keeps e.g. 1.15 s at frame 23, not 22.
    return int(math.floor(seconds * HUMANML3D_FPS + 1e-6))


def read_item(
    item_path: str | os.PathLike,
    *,
    fps: float = sources.DEFAULT_FPS,
    skeleton_map: skeleton.SkeletonMap | str | None = None,
    root: str | os.PathLike | None = None,
    quality: str = "mocap",
    texts_dir: str | os.PathLike | None = None,
    dropped_captions: list[dict[str, str]] | None = None,
) -> list[Clip]:
    """Clips of one HumanML3D motion ``<root>/new_joints/<name>.npy`` at ``fps``.

    The captions come from ``<texts_dir>/<name>.txt`` (default: the ``texts`` folder beside
    ``new_joints``). A texts folder given explicitly that does not exist raises MotionDataError
    naming it; by default a missing one means unlabeled motion (a build, through
    :func:`list_items`, refuses a root without one). ``skeleton_map`` overrides the SMPL-22 order (it needs source_joints).
    ``root`` is accepted for interface uniformity: source ids are HumanML3D names either way.
    ``dropped_captions``: a list to which each caption skipped for a too-short span is
    appended as {"path": the .txt file, "reason": ...} (for a build report).
    Returns the full clip (when captioned on the whole or uncaptioned) first, then the
    sub-span clips ordered by span. Raises MotionDataError naming the .npy or .txt file.
    """
    del root  # source ids are names, which HumanML3D's split files also use
    path = os.fspath(item_path)
    target = sources.check_options(fps=fps, quality=quality)
    smap = sources.resolve_map(skeleton_map) or skeleton.SMPL22
    if smap.source_joints is None:
        raise ValueError(f"skeleton map {smap.name!r} needs source_joints for .npy arrays")
    name = os.path.basename(path).removesuffix(".npy")
    if texts_dir is None:
        # one motion read alone (``hvla show``, ``tokenizer encode --clip``) without a texts
        # folder is motion without captions; a build checks the folder (:func:`list_items`)
        jdir = os.path.dirname(os.path.abspath(path))
        texts_dir = os.path.join(os.path.dirname(jdir), TEXTS_DIR)
    else:
        check_texts_dir(texts_dir)
    txt_path = os.path.join(os.fspath(texts_dir), f"{name}.txt")

    arr = sources.load_npy(path)
    n_src = len(smap.source_joints)
    if arr.ndim != 3 or arr.shape[1] != n_src or arr.shape[2] != 3:
        raise MotionDataError(
            f"expected shape [T, {n_src}, 3] ({smap.name} joints), got {list(arr.shape)}",
            path,
            "joints",
        )
    if not np.issubdtype(arr.dtype, np.number):
        raise MotionDataError(f"expected numbers, got dtype {arr.dtype}", path, "joints")
    sources.check_finite(arr, path)
    ours = sources.to_z_up(smap.select(arr.astype(np.float64)), "y")
    num_frames = ours.shape[0]
    base_meta: dict[str, Any] = {"source": "humanml3d", "name": name}

    def clip(joints: np.ndarray, source_id: str, captions: tuple[str, ...], **meta: Any) -> Clip:
        return sources.finish_clip(
            joints,
            HUMANML3D_FPS,
            fps=target,
            path=path,
            source_id=source_id,
            captions=captions,
            quality=quality,
            meta={**base_meta, **meta},
        )

    # Validate the whole motion first, so a NaN anywhere rejects the file, not only some crops.
    full = clip(ours, name, ())
    captions = parse_captions(txt_path) if os.path.exists(txt_path) else []
    if not captions:
        return [full]

    whole: list[str] = []
    spans: dict[tuple[int, int], tuple[float, float, list[str]]] = {}
    skipped: list[str] = []
    for caption, start, end, line in captions:
        s = 0 if math.isnan(start) else _frame(start)
        e = num_frames if math.isnan(end) or end == 0.0 else min(_frame(end), num_frames)
        if s == 0 and e >= num_frames:
            whole.append(caption)
        elif e - s < 2:
            skipped.append(
                f"line {line}: span {start:g}-{end:g} s is frames [{s}, {e}) of a "
                f"{num_frames}-frame motion"
            )
        else:
            spans.setdefault((s, e), (start, end, []))[2].append(caption)
    out = [full.replace(captions=tuple(whole))] if whole else []
    for (s, e), (start, end, caps) in sorted(spans.items()):
        t0 = 0.0 if math.isnan(start) else start
        t1 = (num_frames / HUMANML3D_FPS) if math.isnan(end) else end
        try:
            out.append(
                clip(
                    ours[s:e], f"{name}#{t0:g}-{t1:g}", tuple(caps), span_s=[t0, t1], frames=[s, e]
                )
            )
        except MotionDataError as err:  # the full motion passed: only resampling can fail here
            skipped.append(f"span {t0:g}-{t1:g} s: {err.reason}")
    if not out:
        raise MotionDataError(
            "no usable clip: every caption is on a span too short for a clip ("
            + "; ".join(skipped)
            + ")",
            txt_path,
        )
    for reason in skipped:
        log.warning("%s: skipped a caption (a clip needs 2 frames): %s", txt_path, reason)
        if dropped_captions is not None:
            dropped_captions.append({"path": txt_path, "reason": reason})
    return out


def iter_humanml3d(
    root: str | os.PathLike,
    fps: float = sources.DEFAULT_FPS,
    *,
    split: str | None = None,
    **opts: Any,
) -> Iterator[Clip]:
    """Every clip of a HumanML3D root (or one split of it); raises on the first bad file."""
    for item in list_items(root, split=split):
        yield from read_item(item, fps=fps, **opts)
