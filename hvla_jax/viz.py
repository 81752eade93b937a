"""Stick-figure rendering of clips (GIF/MP4/frame arrays) and a dataset summary figure.

This module sits at the edge: it writes files. It draws with Matplotlib's Agg canvas directly
(``matplotlib.figure.Figure``, not ``pyplot``), so it never needs a display and never changes the
backend of a notebook that imports it.

Speed: one figure per call; every frame only moves existing artists (``set_data_3d``,
``set_verts``, ``set_text``) and redraws the canvas, then copies ``buffer_rgba()``. The 3-D axes'
own panes, ticks and labels are switched off (they dominate draw time); the ground grid drawn
here shows scale instead (lines every ``GRID_STEP`` metres).
"""

from __future__ import annotations

import math
import os
import textwrap
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from hvla_jax import skeleton
from hvla_jax.clip import Clip

# Left side warm, right side cool, torso neutral: left/right read at a glance.
PART_COLORS: Mapping[str, str] = {
    "left_leg": "#d62728",  # red
    "right_leg": "#1f77b4",  # blue
    "torso": "#3a3a3a",  # dark grey
    "left_arm": "#ff7f0e",  # orange
    "right_arm": "#17becf",  # cyan
}
GROUND_COLOR = "#ececec"
GRID_COLOR = "#c4c4c4"
PATH_COLOR = "#9467bd"  # root path travelled so far
PATH_ALL_COLOR = "#b9a6d3"  # the whole root path, faint
SHADOW_COLOR = "#cfcfcf"
MAX_CAMERA_LAG = 0.15  # metres the smoothed camera centre may trail or lead the root
GRID_STEP = 0.5  # metres between ground grid lines
ZOOM = 1.25  # zoom of the 3-D box within its axes (larger cuts the ground square's corners)
AXES_BOTTOM, AXES_HEIGHT = 0.04, 0.92  # 3-D axes placement, fractions of the panel height
DEFAULT_FPS = 20.0
VIDEO_EXTENSIONS = (".gif", ".mp4")


# --------------------------------------------------------------------------------------------
# Inputs


def _as_motions(
    clips_or_arrays, fps: float | None, titles: Sequence[str] | None
) -> tuple[list[np.ndarray], list[float], list[str]]:
    """Normalise one clip/array or a list of them to (joints [T, 15, 3] list, fps list, titles)."""
    items = (
        list(clips_or_arrays) if isinstance(clips_or_arrays, (list, tuple)) else [clips_or_arrays]
    )
    if not items:
        raise ValueError("nothing to render: got an empty list of clips")
    joints, rates, names = [], [], []
    for i, item in enumerate(items):
        if isinstance(item, Clip):
            arr, rate = np.asarray(item.joints, np.float32), float(item.fps)
            name = item.captions[0] if item.captions else (item.source_id or f"clip {i}")
        else:
            arr, rate, name = np.asarray(item, np.float32), None, f"clip {i}"
        if arr.ndim != 3 or arr.shape[1:] != (skeleton.NUM_JOINTS, 3):
            raise ValueError(
                f"clip {i}: expected joints [T, {skeleton.NUM_JOINTS}, 3], got {list(arr.shape)}"
            )
        if arr.shape[0] < 1 or not np.isfinite(arr).all():
            raise ValueError(f"clip {i}: empty or non-finite joints")
        joints.append(arr)
        rates.append(float(fps) if rate is None and fps is not None else (rate or DEFAULT_FPS))
        names.append(name)
    if titles is not None:
        titles = list(titles)
        if len(titles) != len(items):
            raise ValueError(f"got {len(titles)} titles for {len(items)} clips")
        names = [str(t) for t in titles]
    return joints, rates, names


def _frame_schedule(
    joints: list[np.ndarray],
    rates: list[float],
    out_fps: float,
    stride: int,
    max_frames: int | None,
) -> tuple[list[np.ndarray], np.ndarray, float]:
    """Which source frame each panel shows at each output frame.

    Output frame k is at time k * stride / out_fps; each clip shows its frame nearest that
    time, holding its last frame once it ends. ``max_frames`` raises the stride so the whole
    clip still fits. Returns (per-clip frame indices [K], times [K] s, playback fps).
    """
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    duration = max((len(j) - 1) / r for j, r in zip(joints, rates, strict=True))
    n_all = int(math.floor(duration * out_fps + 1e-6)) + 1
    if max_frames is not None:
        if max_frames < 1:
            raise ValueError(f"max_frames must be >= 1, got {max_frames}")
        stride = max(stride, math.ceil(n_all / max_frames))
    times = np.arange(0, n_all, stride) / out_fps
    idx = [
        np.minimum(np.round(times * r).astype(int), len(j) - 1)
        for j, r in zip(joints, rates, strict=True)
    ]
    return idx, times, out_fps / stride


# --------------------------------------------------------------------------------------------
# Scene


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average along axis 0 (edges use the available frames) [T, D] -> [T, D]."""
    if window <= 1 or len(x) <= 1:
        return x
    c = np.cumsum(np.pad(x, ((1, 0), (0, 0))), axis=0)
    half = window // 2
    lo = np.clip(np.arange(len(x)) - half, 0, len(x))
    hi = np.clip(np.arange(len(x)) + half + 1, 0, len(x))
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def _view_geometry(
    joints: list[np.ndarray], rates: list[float]
) -> tuple[list[np.ndarray], float, tuple[float, float]]:
    """Camera centres (smoothed root xy [T, 2] per clip), a common half-width and z range (m).

    The half-width fits every joint of every frame around its centre and the z range spans
    floor to the highest joint, so nothing is clipped; both are shared by all panels so
    side-by-side clips are drawn at the same scale.
    """
    centres, reach, zmin, zmax = [], 0.9, 0.0, 1.8
    for j, r in zip(joints, rates, strict=True):
        # ~0.5 s of smoothing keeps the camera from swaying with the pelvis; clamping its offset
        # from the root keeps fast or accelerating motion (and the clip's ends) centred.
        root = j[:, skeleton.ROOT, :2]
        c = _smooth(root, max(1, int(round(0.5 * r))))
        c = root + np.clip(c - root, -MAX_CAMERA_LAG, MAX_CAMERA_LAG)
        centres.append(c)
        reach = max(reach, float(np.abs(j[..., :2] - c[:, None, :]).max()) + 0.25)
        zmin = min(zmin, float(j[..., 2].min()) - 0.02)
        zmax = max(zmax, float(j[..., 2].max()) + 0.1)
    return centres, reach, (zmin, zmax)


class _Panel:
    """One 3-D axes showing one clip; :meth:`update` moves its artists to frame t."""

    def __init__(
        self, fig: Figure, pos: int, n: int, joints, centre, half, zlim, title, elev, azim
    ):
        self.joints, self.centre, self.half, self.zlim = joints, centre, half, zlim
        # The 3-D box is centred in its axes, but its top (above the head) stays empty while the
        # ground's near corner is what gets cut: place the axes a little higher, under the title.
        ax = fig.add_axes((pos / n, AXES_BOTTOM, 1.0 / n, AXES_HEIGHT), projection="3d")
        ax.set_axis_off()
        ax.computed_zorder = False  # draw in our order: ground, grid, paths, bones, joints
        ax.view_init(elev=elev, azim=azim)
        # Box sides proportional to the data ranges: equal scaling on x, y and z.
        ax.set_box_aspect((2 * half, 2 * half, zlim[1] - zlim[0]), zoom=ZOOM)
        ax.set_zlim(*zlim)
        self.ax = ax
        self.ground = Poly3DCollection(
            [np.zeros((4, 3))], facecolor=GROUND_COLOR, edgecolor="none", zorder=0
        )
        ax.add_collection3d(self.ground)
        (self.grid,) = ax.plot([], [], [], color=GRID_COLOR, lw=0.8, zorder=1)
        root = joints[:, skeleton.ROOT]
        self.root_xy = root[:, :2]
        (self.path_all,) = ax.plot([], [], [], color=PATH_ALL_COLOR, lw=1.0, ls="--", zorder=2)
        (self.path,) = ax.plot([], [], [], color=PATH_COLOR, lw=2.0, zorder=2)
        # The figure's shadow on the ground makes height (jumps, foot contact) readable.
        (self.shadow,) = ax.plot([], [], [], color=SHADOW_COLOR, lw=3.0, zorder=2)
        bones = np.array(skeleton.BONES)
        self._shadow_idx = np.stack([bones[:, 0], bones[:, 1], bones[:, 1]], -1).reshape(-1)
        self._shadow_gap = np.tile([False, False, True], len(bones))  # NaN between bones
        self.bones = []
        for parent, child in skeleton.BONES:
            color = PART_COLORS[skeleton.PART_NAMES[skeleton.PART_OF_JOINT[child]]]
            (line,) = ax.plot([], [], [], color=color, lw=3.0, solid_capstyle="round", zorder=3)
            self.bones.append((parent, child, line))
        (self.dots,) = ax.plot([], [], [], "o", color="#222222", ms=2.5, zorder=4)
        (self.head,) = ax.plot(
            [], [], [], "o", color=PART_COLORS["torso"], ms=9, mfc="white", mew=2, zorder=4
        )
        width = max(20, int(fig.get_size_inches()[0] * fig.dpi / n / 7.0))  # ~7 px per char
        lines = textwrap.wrap(title, width) or [""]
        if len(lines) > 3:
            lines = lines[:3]
            lines[-1] = lines[-1][: max(0, width - 1)] + "…"
        fig.text((pos + 0.5) / n, 0.99, "\n".join(lines), ha="center", va="top", fontsize=9)
        self.clock = ax.text2D(0.02, 0.02, "", transform=ax.transAxes, fontsize=8, color="#555555")

    def update(self, t: int, time_s: float) -> None:
        pose = self.joints[t]
        cx, cy = self.centre[t]
        h = self.half
        x0, x1, y0, y1 = cx - h, cx + h, cy - h, cy + h
        self.ax.set_xlim(x0, x1)
        self.ax.set_ylim(y0, y1)
        self.ax.set_zlim(*self.zlim)
        self.ground.set_verts([[(x0, y0, 0), (x1, y0, 0), (x1, y1, 0), (x0, y1, 0)]])
        self.grid.set_data_3d(*_grid_lines(x0, x1, y0, y1))
        # Path points outside the view would be drawn outside the axes box: hide them.
        inside = (
            (self.root_xy[:, 0] >= x0)
            & (self.root_xy[:, 0] <= x1)
            & (self.root_xy[:, 1] >= y0)
            & (self.root_xy[:, 1] <= y1)
        )
        xy = np.where(inside[:, None], self.root_xy, np.nan)
        z = np.full(len(xy), 0.002)
        self.path_all.set_data_3d(xy[:, 0], xy[:, 1], z)
        self.path.set_data_3d(xy[: t + 1, 0], xy[: t + 1, 1], z[: t + 1])
        sx = np.where(self._shadow_gap, np.nan, pose[self._shadow_idx, 0])
        sy = np.where(self._shadow_gap, np.nan, pose[self._shadow_idx, 1])
        self.shadow.set_data_3d(sx, sy, np.where(self._shadow_gap, np.nan, 0.003))
        for parent, child, line in self.bones:
            seg = pose[[parent, child]]
            line.set_data_3d(seg[:, 0], seg[:, 1], seg[:, 2])
        self.dots.set_data_3d(pose[:, 0], pose[:, 1], pose[:, 2])
        head = pose[skeleton.HEAD : skeleton.HEAD + 1]
        self.head.set_data_3d(head[:, 0], head[:, 1], head[:, 2])
        self.clock.set_text(f"{time_s:5.2f} s  frame {t}")


def _grid_lines(x0: float, x1: float, y0: float, y1: float) -> tuple[np.ndarray, ...]:
    """World-fixed grid lines inside a window, as one NaN-separated polyline (x, y, z)."""
    xs = np.arange(math.ceil(x0 / GRID_STEP), math.floor(x1 / GRID_STEP) + 1) * GRID_STEP
    ys = np.arange(math.ceil(y0 / GRID_STEP), math.floor(y1 / GRID_STEP) + 1) * GRID_STEP
    px = [v for x in xs for v in (x, x, np.nan)] + [v for _ in ys for v in (x0, x1, np.nan)]
    py = [v for _ in xs for v in (y0, y1, np.nan)] + [v for y in ys for v in (y, y, np.nan)]
    px, py = np.array(px, float), np.array(py, float)
    return px, py, np.where(np.isnan(px), np.nan, 0.001)


def _iter_frames(
    clips_or_arrays,
    *,
    fps: float | None,
    titles: Sequence[str] | None,
    elev: float,
    azim: float,
    size: tuple[int, int],
    dpi: int,
    stride: int,
    max_frames: int | None,
) -> tuple[Iterator[np.ndarray], int, float]:
    """(generator of [H, W, 3] uint8 frames, number of frames, playback fps)."""
    joints, rates, names = _as_motions(clips_or_arrays, fps, titles)
    out_fps = float(fps) if fps is not None else rates[0]
    idx, times, play_fps = _frame_schedule(joints, rates, out_fps, stride, max_frames)
    centres, half, zlim = _view_geometry(joints, rates)
    w, h = size
    n = len(joints)
    fig = Figure(figsize=(w * n / dpi, h / dpi), dpi=dpi, facecolor="white")
    canvas = FigureCanvasAgg(fig)
    panels = [
        _Panel(fig, i, n, joints[i], centres[i], half, zlim, names[i], elev, azim) for i in range(n)
    ]

    def gen() -> Iterator[np.ndarray]:
        for k, time_s in enumerate(times):
            for p, ix in zip(panels, idx, strict=True):
                p.update(int(ix[k]), float(time_s))
            canvas.draw()
            yield np.asarray(canvas.buffer_rgba())[..., :3].copy()

    return gen(), len(times), play_fps


# --------------------------------------------------------------------------------------------
# Public API


def render_frames(
    clips_or_arrays,
    *,
    fps: float | None = None,
    titles: Sequence[str] | None = None,
    elev: float = 15.0,
    azim: float = -65.0,
    size: tuple[int, int] = (384, 416),
    dpi: int = 96,
    stride: int = 1,
    max_frames: int | None = None,
) -> np.ndarray:
    """Render stick figures to frames [K, H, W, 3] uint8 (W = n_clips * size[0], H = size[1]).

    clips_or_arrays: a :class:`Clip`, a joints array [T, 15, 3] (metres, z up), or a list of
      them drawn side by side (shared time axis and scale; a shorter clip holds its last frame).
    fps: output frame rate, and the rate of bare arrays (default: the first clip's rate, else
      20). Clips at other rates are shown at their frame nearest each output time.
    titles: one per clip (default: the first caption, else the source id, else "clip i");
      long titles are wrapped to 3 lines.
    elev, azim: camera elevation and azimuth (degrees); the camera follows the root.
    size: (width, height) pixels of one panel. dpi: text size scales with it.
    stride: draw every stride-th output frame. max_frames: cap on K (the stride grows to fit
      the whole clip).
    """
    frames, _, _ = _iter_frames(
        clips_or_arrays,
        fps=fps,
        titles=titles,
        elev=elev,
        azim=azim,
        size=size,
        dpi=dpi,
        stride=stride,
        max_frames=max_frames,
    )
    return np.stack(list(frames))


def render_clip(
    clips_or_arrays,
    out_path: str | os.PathLike,
    *,
    fps: float | None = None,
    titles: Sequence[str] | None = None,
    elev: float = 15.0,
    azim: float = -65.0,
    size: tuple[int, int] = (384, 416),
    dpi: int = 96,
    stride: int = 1,
    max_frames: int | None = None,
) -> str:
    """Render one clip, or a list side by side, to ``out_path`` (.gif or .mp4); return the path.

    Arguments as :func:`render_frames`. Playback is real time: the file's frame rate is the
    output rate divided by the effective stride. GIF goes through Pillow (frame delays are
    rounded to 10 ms), MP4 through imageio-ffmpeg (H.264, yuv420p; frames are padded with white
    to a multiple of 16 pixels). Raises ValueError for any other extension.
    """
    out_path = os.fspath(out_path)
    ext = os.path.splitext(out_path)[1].lower()
    if ext not in VIDEO_EXTENSIONS:
        raise ValueError(
            f"{out_path}: unsupported video extension {ext or '(none)'!r}; "
            f"expected one of {', '.join(VIDEO_EXTENSIONS)}"
        )
    frames, _, play_fps = _iter_frames(
        clips_or_arrays,
        fps=fps,
        titles=titles,
        elev=elev,
        azim=azim,
        size=size,
        dpi=dpi,
        stride=stride,
        max_frames=max_frames,
    )
    parent = os.path.dirname(out_path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    if ext == ".gif":
        _write_gif(frames, out_path, play_fps)
    else:
        _write_mp4(frames, out_path, play_fps)
    return out_path


def _write_gif(frames: Iterator[np.ndarray], path: str, fps: float) -> None:
    import imageio.v3 as iio

    # Pillow merges identical consecutive frames; the clock text makes every frame distinct,
    # so the file keeps one image per rendered frame.
    with iio.imopen(path, "w", plugin="pillow") as f:
        for frame in frames:
            f.write(frame, duration=1000.0 / fps, loop=0)


def _pad16(frame: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    ph, pw = (-h) % 16, (-w) % 16
    if ph or pw:
        frame = np.pad(frame, ((0, ph), (0, pw), (0, 0)), constant_values=255)
    return frame


def _write_mp4(frames: Iterator[np.ndarray], path: str, fps: float) -> None:
    import imageio_ffmpeg

    writer = None
    try:
        for frame in frames:
            frame = _pad16(frame)
            if writer is None:
                h, w = frame.shape[:2]
                writer = imageio_ffmpeg.write_frames(
                    path,
                    (w, h),
                    fps=fps,
                    codec="libx264",
                    pix_fmt_in="rgb24",
                    pix_fmt_out="yuv420p",
                    quality=7,
                    macro_block_size=16,
                    ffmpeg_log_level="error",
                )
                writer.send(None)  # start the generator
            writer.send(np.ascontiguousarray(frame))
    finally:
        if writer is not None:
            writer.close()


# --------------------------------------------------------------------------------------------
# Dataset summary


def _segment_families(meta: Mapping[str, Any]) -> list[str]:
    """The family of each segment of a clip: meta["segments"][i]["family"], or a "walk+turn"
    family split at "+", or the family itself; clips without one (real data) get their
    source ("source: X" from meta "source"/"dataset") or "unknown"."""
    segs = meta.get("segments")
    if isinstance(segs, (list, tuple)) and segs:
        fams = [s.get("family") for s in segs if isinstance(s, Mapping)]
        fams = [str(f) for f in fams if f]
        if fams:
            return fams
    fam = meta.get("family")
    if fam:
        return [p.strip() for p in str(fam).split("+") if p.strip()] or [str(fam)]
    src = meta.get("source") or meta.get("dataset")
    return [f"source: {src}" if src else "unknown"]


def _row(item) -> dict[str, Any]:
    if isinstance(item, Clip):
        return {
            "num_frames": item.num_frames,
            "fps": item.fps,
            "captions": list(item.captions),
            "quality": item.quality,
            "meta": item.meta_dict,
        }
    return item


def plot_dataset_summary(
    clips_meta: Sequence[Mapping[str, Any]], out_path: str | os.PathLike
) -> str:
    """A one-page PNG summary of a dataset; returns the path.

    clips_meta: per clip a dict with ``num_frames``, ``fps``, ``captions`` (list of str),
      ``quality`` and ``meta`` (a dataset's ``clips.jsonl`` rows; :class:`Clip` objects work too).
    Panels: segments per family (each segment of a multi-segment clip counted under its own
    family), segments per clip, clip durations (s, (T - 1) / fps), captions per clip, clips per
    quality, and a title line of totals (clips, hours, segments, captions, durations, fps).
    """
    rows = [_row(r) for r in clips_meta]
    if not rows:
        raise ValueError("plot_dataset_summary: no clips")
    families: Counter = Counter()
    n_segments = []
    for r in rows:
        fams = _segment_families(r.get("meta") or {})
        families.update(fams)
        n_segments.append(len(fams))
    durations = np.array([(r["num_frames"] - 1) / float(r["fps"]) for r in rows])
    n_caps = np.array([len(r.get("captions") or ()) for r in rows])
    qualities = Counter(str(r.get("quality", "unknown")) for r in rows)
    hours = float(sum(r["num_frames"] / float(r["fps"]) for r in rows) / 3600)

    fig = Figure(figsize=(13, 8), dpi=100, facecolor="white")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 3, hspace=0.35, wspace=0.3, left=0.1, right=0.97, top=0.9)

    ax = fig.add_subplot(grid[:, 0])
    names = [k for k, _ in sorted(families.items(), key=lambda kv: (-kv[1], kv[0]))][:40]
    counts = [families[k] for k in names]
    ax.barh(range(len(names)), counts, color="#4c72b0")
    ax.set_yticks(range(len(names)), names, fontsize=8 if len(names) < 25 else 6)
    ax.invert_yaxis()
    more = f" (top 40 of {len(families)})" if len(families) > 40 else ""
    ax.set_title(f"segments per family{more}", fontsize=10)
    ax.set_xlabel("segments")
    for y, c in enumerate(counts):
        ax.text(c, y, f" {c}", va="center", fontsize=7)

    ax = fig.add_subplot(grid[0, 1])
    seg_vals = Counter(n_segments)
    ks = sorted(seg_vals)
    ax.bar(ks, [seg_vals[k] for k in ks], color="#55a868")
    ax.set_xticks(ks)
    ax.set_title("segments per clip", fontsize=10)
    ax.set_xlabel("segments")
    ax.set_ylabel("clips")

    ax = fig.add_subplot(grid[0, 2])
    ax.hist(durations, bins=min(30, max(5, len(rows) // 5)), color="#c44e52")
    ax.set_title("clip duration", fontsize=10)
    ax.set_xlabel("seconds")
    ax.set_ylabel("clips")

    ax = fig.add_subplot(grid[1, 1])
    cap_vals = Counter(n_caps.tolist())
    ks = sorted(cap_vals)
    ax.bar(ks, [cap_vals[k] for k in ks], color="#8172b2")
    ax.set_xticks(ks if len(ks) <= 15 else ks[:: math.ceil(len(ks) / 15)])
    ax.set_title("captions per clip", fontsize=10)
    ax.set_xlabel("captions")
    ax.set_ylabel("clips")

    ax = fig.add_subplot(grid[1, 2])
    qn = sorted(qualities)
    ax.bar(qn, [qualities[q] for q in qn], color="#ccb974")
    ax.set_title("clips per quality", fontsize=10)
    ax.set_ylabel("clips")

    fps_set = sorted({float(r["fps"]) for r in rows})
    fig.suptitle(
        f"{len(rows)} clips, {hours:.2f} h, {sum(n_segments)} segments, "
        f"{int((n_caps > 0).sum())} captioned ({int(n_caps.sum())} captions), "
        f"duration {durations.min():.1f}-{durations.max():.1f} s "
        f"(mean {durations.mean():.1f}), fps {', '.join(f'{f:g}' for f in fps_set)}",
        fontsize=11,
    )
    out_path = os.fspath(out_path)
    parent = os.path.dirname(out_path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    fig.savefig(out_path, format="png")
    return out_path
