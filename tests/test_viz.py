"""Rendering: files, frame counts, layout, colours; the dataset summary figure."""

from __future__ import annotations

import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
import pytest

from hvla_jax import skeleton, viz
from hvla_jax.clip import make_clip

SMALL = (192, 208)  # panel pixels: small keeps the tests fast


def standing_pose() -> np.ndarray:
    """[15, 3] a person standing at the origin facing +x (left is +y)."""
    p = {
        "pelvis": (0, 0, 0.95),
        "left_hip": (0, 0.1, 0.9),
        "left_knee": (0.02, 0.1, 0.5),
        "left_ankle": (0, 0.1, 0.08),
        "right_hip": (0, -0.1, 0.9),
        "right_knee": (0.02, -0.1, 0.5),
        "right_ankle": (0, -0.1, 0.08),
        "spine": (0, 0, 1.35),
        "head": (0, 0, 1.62),
        "left_shoulder": (0, 0.18, 1.42),
        "left_elbow": (0, 0.22, 1.15),
        "left_wrist": (0, 0.24, 0.9),
        "right_shoulder": (0, -0.18, 1.42),
        "right_elbow": (0, -0.22, 1.15),
        "right_wrist": (0, -0.24, 0.9),
    }
    return np.array([p[n] for n in skeleton.JOINT_NAMES], np.float32)


def waving(t: int = 10, walk_speed: float = 0.0, fps: float = 20.0) -> np.ndarray:
    """[t, 15, 3]: arms raised and lowered sideways, optionally moving along +x."""
    j = np.repeat(standing_pose()[None], t, 0)
    angle = np.linspace(0, np.pi / 2, t)  # arm abduction from down to horizontal
    for side, sgn in (("left", 1.0), ("right", -1.0)):
        sh = j[0, skeleton.JOINT_INDEX[f"{side}_shoulder"]]
        for name, length in ((f"{side}_elbow", 0.27), (f"{side}_wrist", 0.52)):
            k = skeleton.JOINT_INDEX[name]
            j[:, k, 1] = sh[1] + sgn * length * np.sin(angle)
            j[:, k, 2] = sh[2] - length * np.cos(angle)
    j[..., 0] += (walk_speed * np.arange(t) / fps)[:, None]
    return j


def color_mask(frame: np.ndarray, hex_color: str, tol: int = 40) -> np.ndarray:
    rgb = np.array([int(hex_color[i : i + 2], 16) for i in (1, 3, 5)])
    return (np.abs(frame[..., :3].astype(int) - rgb).max(-1) < tol).astype(bool)


def test_gif_frame_count_and_motion(tmp_path):
    clip = make_clip(waving(10), 20.0, captions=["a person raises both arms to the side"])
    path = viz.render_clip(clip, tmp_path / "c.gif", size=SMALL)
    frames = iio.imread(path, index=None)
    assert frames.shape[0] == 10
    assert frames.shape[1:3] == (SMALL[1], SMALL[0])
    # Not blank, and the moving arms change pixels between the first and last frame.
    assert frames[0].std() > 10
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).sum() > 1000


def test_mp4_frame_count(tmp_path):
    path = viz.render_clip([waving(10)], tmp_path / "c.mp4", fps=10.0, size=SMALL)
    n_frames, secs = imageio_ffmpeg.count_frames_and_secs(path)
    assert n_frames == 10
    assert secs == pytest.approx(1.0, abs=0.15)
    reader = imageio_ffmpeg.read_frames(path)
    meta = next(reader)
    w, h = meta["size"]
    frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader]
    assert len(frames) == 10 and w % 16 == 0 and h % 16 == 0
    assert frames[0].std() > 10
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.5


def test_render_frames_side_by_side_is_wider_and_coloured():
    one = viz.render_frames(waving(4), size=SMALL)
    two = viz.render_frames([waving(4), waving(6)], size=SMALL, titles=["a", "b"])
    assert one.dtype == np.uint8 and one.shape == (4, SMALL[1], SMALL[0], 3)
    # The longer clip sets the length; the shorter one holds its last frame.
    assert two.shape == (6, SMALL[1], 2 * SMALL[0], 3)
    # Every body part is drawn in its colour, in both panels.
    for half in (two[0, :, : SMALL[0]], two[0, :, SMALL[0] :]):
        for part, color in viz.PART_COLORS.items():
            assert color_mask(half, color).sum() > 15, part


def test_left_and_right_sides_differ_in_colour():
    frame = viz.render_frames(waving(2), size=SMALL)[0]
    # Facing +x with the default camera, the subject's left (red leg) appears right of its
    # right (blue leg) in the image.
    red = np.argwhere(color_mask(frame, viz.PART_COLORS["left_leg"], tol=30))[:, 1].mean()
    blue = np.argwhere(color_mask(frame, viz.PART_COLORS["right_leg"], tol=30))[:, 1].mean()
    assert red > blue


def test_camera_follows_root():
    # 10 m in 10 frames: a fixed camera would lose the figure.
    frames = viz.render_frames(waving(10, walk_speed=20.0), size=SMALL)
    cols = []
    for f in (frames[0], frames[-1]):
        m = color_mask(f, viz.PART_COLORS["torso"], tol=30)
        m[int(0.9 * m.shape[0]) :] = False  # ignore the clock text at the bottom
        m[: int(0.12 * m.shape[0])] = False  # and the title
        assert m.sum() > 15
        cols.append(np.argwhere(m)[:, 1].mean())
    assert abs(cols[0] - cols[1]) < 0.15 * SMALL[0]


def test_stride_and_max_frames():
    j = waving(30)
    assert viz.render_frames(j, stride=3, size=SMALL).shape[0] == 10
    assert viz.render_frames(j, max_frames=10, size=SMALL).shape[0] == 10
    assert viz.render_frames(j, max_frames=100, size=SMALL).shape[0] == 30


def test_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match=r"\.avi"):
        viz.render_clip(waving(3), tmp_path / "x.avi")
    with pytest.raises(ValueError, match="none"):
        viz.render_clip(waving(3), tmp_path / "x")
    with pytest.raises(ValueError, match="joints"):
        viz.render_frames(np.zeros((3, 10, 3)))
    with pytest.raises(ValueError, match="titles"):
        viz.render_frames([waving(3), waving(3)], titles=["only one"])
    with pytest.raises(ValueError, match="empty"):
        viz.render_frames([])
    assert not (tmp_path / "x.avi").exists()


def test_dataset_summary_png(tmp_path):
    rows = [
        {
            "num_frames": 41,
            "fps": 20.0,
            "captions": ["a person walks", "someone walks forward"],
            "quality": "synthetic",
            "meta": {"family": "walk"},
        },
        {
            "num_frames": 81,
            "fps": 20.0,
            "captions": ["walks then turns"],
            "quality": "synthetic",
            "meta": {"family": "walk+turn", "segments": [{"family": "walk"}, {"family": "turn"}]},
        },
        {"num_frames": 61, "fps": 20.0, "captions": [], "quality": "synthetic", "meta": {}},
        {
            "num_frames": 200,
            "fps": 30.0,
            "captions": ["a person jumps"],
            "quality": "mocap",
            "meta": {"source": "humanml3d"},
        },
    ]
    path = viz.plot_dataset_summary(rows, tmp_path / "sub" / "summary.png")
    img = iio.imread(path)
    assert img.shape[0] > 400 and img.shape[1] > 600
    assert img[..., :3].std() > 10
    with pytest.raises(ValueError):
        viz.plot_dataset_summary([], tmp_path / "empty.png")


def test_segment_families():
    assert viz._segment_families({"segments": [{"family": "walk"}, {"family": "turn"}]}) == [
        "walk",
        "turn",
    ]
    assert viz._segment_families({"family": "walk+turn"}) == ["walk", "turn"]
    assert viz._segment_families({"family": "jump"}) == ["jump"]
    assert viz._segment_families({"source": "amass"}) == ["source: amass"]
    assert viz._segment_families({}) == ["unknown"]
