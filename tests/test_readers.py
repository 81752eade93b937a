"""HumanML3D and AMASS-style readers, the source registry, and every bad-input case."""

from __future__ import annotations

import logging
import os

import numpy as np
import pytest

from data_pipelines import amass, humanml3d, sources
from hvla_jax import skeleton
from hvla_jax.errors import MotionDataError


def y_up_to_ours(points: np.ndarray) -> np.ndarray:
    """The documented conversion, written out: (x, y, z) -> (x, -z, y)."""
    return np.stack([points[..., 0], -points[..., 2], points[..., 1]], axis=-1)


def smpl_motion(num_frames: int, num_joints: int = 22, seed: int = 0) -> np.ndarray:
    """[T, J, 3] plausible-magnitude positions (metres) with distinct values per joint."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(-0.8, 0.8, (1, num_joints, 3)) + np.array([0.0, 1.0, 0.0])
    t = np.arange(num_frames)[:, None, None] / 20.0
    return (base + 0.1 * np.sin(t * (1 + np.arange(3)))).astype(np.float32)


# --------------------------------------------------------------------------------------------
# HumanML3D


def make_hml(root, name: str, joints: np.ndarray, captions: list[str] | None) -> str:
    os.makedirs(root / "new_joints", exist_ok=True)
    os.makedirs(root / "texts", exist_ok=True)
    path = root / "new_joints" / f"{name}.npy"
    np.save(path, joints)
    if captions is not None:
        (root / "texts" / f"{name}.txt").write_text("\n".join(captions) + "\n")
    return str(path)


def test_humanml3d_round_trip_whole_clip(tmp_path):
    joints = smpl_motion(30)
    path = make_hml(tmp_path, "000001", joints, ["a person walks.#a/DET person/NOUN#0.0#0.0"])
    (clip,) = humanml3d.read_item(path)
    idx = skeleton.SMPL22.indices()
    np.testing.assert_allclose(clip.joints, y_up_to_ours(joints[:, idx]), atol=1e-6)
    assert clip.captions == ("a person walks.",)
    assert clip.source_id == "000001" and clip.fps == 20.0 and clip.quality == "mocap"
    # A proper rotation: the subject's left/right are not mirrored.
    assert np.isclose(np.linalg.det(sources.Y_UP_TO_Z_UP), 1.0)


def test_humanml3d_sub_spans_make_cropped_clips(tmp_path):
    joints = smpl_motion(100)
    path = make_hml(
        tmp_path,
        "000002",
        joints,
        [
            "whole one#t#0.0#0.0",
            "a crop#t#1.0#2.5",
            "the same crop#t#1.0#2.5",
            "whole two#t#nan#nan",
            "to the end#t#0.0#9.0",  # reaches past the last frame: the whole clip
            "later part#t#3.0#nan",
        ],
    )
    clips = humanml3d.read_item(path, quality="video")
    assert [c.source_id for c in clips] == ["000002", "000002#1-2.5", "000002#3-5"]
    full, crop, tail = clips
    assert full.captions == ("whole one", "whole two", "to the end")
    assert crop.captions == ("a crop", "the same crop")
    ours = y_up_to_ours(joints[:, skeleton.SMPL22.indices()])
    np.testing.assert_allclose(crop.joints, ours[20:50], atol=1e-6)
    np.testing.assert_allclose(tail.joints, ours[60:], atol=1e-6)
    assert crop.meta_dict["frames"] == [20, 50] and all(c.quality == "video" for c in clips)


def test_humanml3d_only_sub_spans_gives_no_full_clip(tmp_path):
    path = make_hml(tmp_path, "x", smpl_motion(40), ["crop#t#0.5#1.0"])
    clips = humanml3d.read_item(path)
    assert [c.source_id for c in clips] == ["x#0.5-1"] and clips[0].num_frames == 10


def test_humanml3d_missing_or_empty_texts_is_unlabeled(tmp_path):
    a = make_hml(tmp_path, "a", smpl_motion(10), None)
    b = make_hml(tmp_path, "b", smpl_motion(10), [""])
    for path in (a, b):
        (clip,) = humanml3d.read_item(path)
        assert clip.captions == () and not clip.labeled


def test_humanml3d_missing_texts_folder_is_an_error(tmp_path):
    path = make_hml(tmp_path, "a", smpl_motion(10), None)
    os.rmdir(tmp_path / "texts")
    texts = str(tmp_path / "texts")
    # a build lists the root's motions: refused
    with pytest.raises(MotionDataError, match="no texts/ folder") as e:
        humanml3d.list_items(str(tmp_path))
    assert texts in str(e.value)
    with pytest.raises(MotionDataError, match="no texts/ folder"):
        humanml3d.read_item(path, texts_dir=tmp_path / "elsewhere")
    # one motion read alone (hvla show, tokenizer encode --clip): unlabeled, as a lone .npy
    (clip,) = humanml3d.read_item(path)
    assert clip.captions == ()
    lone = tmp_path / "lone.npy"
    np.save(lone, smpl_motion(10))
    (clip,) = humanml3d.read_item(lone)
    assert clip.captions == ()


def test_humanml3d_too_short_spans_are_skipped_unless_nothing_is_left(tmp_path, caplog):
    path = make_hml(tmp_path, "s", smpl_motion(40), ["ok#t#0#0", "tiny#t#1.0#1.04", "past#t#5#6"])
    dropped: list = []
    with caplog.at_level(logging.WARNING):
        clips = humanml3d.read_item(path, dropped_captions=dropped)
    assert [c.captions for c in clips] == [("ok",)]
    assert "line 2" in caplog.text and "line 3" in caplog.text
    assert [d["reason"][:6] for d in dropped] == ["line 2", "line 3"]
    assert all(d["path"] == str(tmp_path / "texts" / "s.txt") for d in dropped)
    bad = make_hml(tmp_path, "t", smpl_motion(40), ["tiny#t#1.0#1.04", "past#t#5#6"])
    with pytest.raises(MotionDataError, match="no usable clip") as e:
        humanml3d.read_item(bad)
    assert str(tmp_path / "texts" / "t.txt") in str(e.value)
    # A span long enough at 20 fps but not at the target rate is skipped the same way.
    path = make_hml(tmp_path, "u", smpl_motion(40), ["ok#t#0#0", "short#t#1.0#1.15"])
    assert [c.captions for c in humanml3d.read_item(path)] == [("ok",), ("short",)]
    assert [c.captions for c in humanml3d.read_item(path, fps=5.0)] == [("ok",)]


@pytest.mark.parametrize(
    "line, match",
    [
        ("a man runs#t#0.0", "expected 4 '#'-separated fields"),
        ("a man#runs#t#0.0#0.0", "expected 4 '#'-separated fields"),
        ("a man runs#t#zero#1.0", "start time 'zero' is not a number"),
        ("a man runs#t#0.0#", "end time '' is not a number"),
        ("a man runs#t#2.0#1.0", "end 1 s is before start 2 s"),
        ("a man runs#t#2.0#0.0", "end 0 s is before start 2 s"),
        ("a man runs#t#-1.0#1.0", "must be >= 0"),
        ("   #t#0.0#0.0", "empty caption"),
    ],
)
def test_humanml3d_malformed_caption_lines(tmp_path, line, match):
    path = make_hml(tmp_path, "m", smpl_motion(30), ["fine#t#0.0#0.0", line])
    with pytest.raises(MotionDataError, match=match) as e:
        humanml3d.read_item(path)
    txt = str(tmp_path / "texts" / "m.txt")
    assert e.value.path == txt and f"{txt}: line 2:" in str(e.value)


@pytest.mark.parametrize("shape", [(30, 24, 3), (30, 15, 3), (30, 22), (30, 22, 2)])
def test_humanml3d_wrong_shape(tmp_path, shape):
    path = make_hml(tmp_path, "w", np.zeros(shape, np.float32), None)
    with pytest.raises(MotionDataError, match=r"expected shape \[T, 22, 3\]") as e:
        humanml3d.read_item(path)
    assert path in str(e.value)


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_humanml3d_non_finite(tmp_path, value):
    joints = smpl_motion(20)
    joints[7, 3, 1] = value
    path = make_hml(tmp_path, "n", joints, ["x#t#0#0"])
    with pytest.raises(MotionDataError, match="non-finite.*frame 7") as e:
        humanml3d.read_item(path)
    assert path in str(e.value)


@pytest.mark.parametrize("frames", [0, 1])
def test_humanml3d_zero_and_one_frame(tmp_path, frames):
    path = make_hml(tmp_path, "z", smpl_motion(2)[:frames], None)
    with pytest.raises(MotionDataError, match=f"at least 2 frames, got {frames}") as e:
        humanml3d.read_item(path)
    assert path in str(e.value)


def test_humanml3d_truncated_and_corrupt_npy(tmp_path):
    path = make_hml(tmp_path, "c", smpl_motion(50), None)
    data = open(path, "rb").read()
    with open(path, "wb") as f:
        f.write(data[: len(data) // 2])
    with pytest.raises(MotionDataError, match="not a valid .npy") as e:
        humanml3d.read_item(path)
    assert path in str(e.value)
    with open(path, "wb") as f:
        f.write(b"\x93NUMPY garbage header" + data[40:200])
    with pytest.raises(MotionDataError, match="not a valid .npy"):
        humanml3d.read_item(path)
    os.remove(path)
    with pytest.raises(MotionDataError, match="file not found"):
        humanml3d.read_item(path)


def test_humanml3d_resamples_and_lists_splits(tmp_path):
    for name in ("b", "a", "c"):
        make_hml(tmp_path, name, smpl_motion(41), None)
    (tmp_path / "train.txt").write_text("c\na\n\n")
    (tmp_path / "test.txt").write_text("b\nmissing\n")
    root = str(tmp_path)
    assert [os.path.basename(p) for p in humanml3d.list_items(root)] == ["a.npy", "b.npy", "c.npy"]
    assert [os.path.basename(p) for p in humanml3d.list_items(root, "train")] == ["a.npy", "c.npy"]
    assert humanml3d.available_splits(root) == ["train", "test"]
    # Names without a file stay listed, so reading reports them.
    test_items = humanml3d.list_items(root, "test")
    with pytest.raises(MotionDataError, match="file not found"):
        humanml3d.read_item(test_items[1])
    with pytest.raises(MotionDataError, match="split file not found"):
        humanml3d.list_items(root, "val")
    clips = list(humanml3d.iter_humanml3d(root, fps=10.0, split="train"))
    assert [c.num_frames for c in clips] == [21, 21] and clips[0].fps == 10.0
    with pytest.raises(MotionDataError, match="no new_joints"):
        humanml3d.list_items(str(tmp_path / "texts"))
    # The unzipped release folder one level down is found too.
    assert len(humanml3d.list_items(str(tmp_path.parent / tmp_path.name))) == 3


# --------------------------------------------------------------------------------------------
# AMASS-style npz


def save_npz(path, **arrays) -> str:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    np.savez(path, **arrays)
    return str(path)


@pytest.mark.parametrize(
    "num_joints, smap",
    [(22, skeleton.SMPL22), (24, skeleton.SMPL24), (52, skeleton.SMPLH), (55, skeleton.SMPLX)],
)
def test_amass_round_trip_smpl_maps(tmp_path, num_joints, smap):
    joints = smpl_motion(12, num_joints)
    path = save_npz(tmp_path / "s" / "a.npz", joints=joints, mocap_framerate=np.float64(20.0))
    (clip,) = amass.read_item(path, root=str(tmp_path))
    np.testing.assert_allclose(clip.joints, joints[:, smap.indices()], atol=1e-6)
    assert clip.source_id == "s/a.npz" and clip.meta_dict["skeleton_map"] == smap.name


@pytest.mark.parametrize("jkey", amass.JOINT_KEYS)
@pytest.mark.parametrize("fkey", amass.FPS_KEYS)
def test_amass_key_aliases_and_resampling(tmp_path, jkey, fkey):
    joints = smpl_motion(13, 15)
    path = save_npz(tmp_path / "x.npz", **{jkey: joints, fkey: 120})
    (clip,) = amass.read_item(path)
    np.testing.assert_allclose(clip.joints, joints[::6], atol=1e-6)  # 120 -> 20 fps exactly
    assert clip.num_frames == 3 and clip.meta_dict["source_fps"] == 120.0


def test_amass_y_up_captions_and_quality(tmp_path):
    joints = smpl_motion(5)
    path = save_npz(
        tmp_path / "y.npz", positions=joints, fps=20.0, texts=np.array(["walks", "strolls"])
    )
    (clip,) = amass.read_item(path, up_axis="y", quality="video")
    np.testing.assert_allclose(clip.joints, y_up_to_ours(joints[:, skeleton.SMPL22.indices()]))
    assert clip.captions == ("walks", "strolls") and clip.quality == "video"


def test_amass_custom_joint_count_needs_a_map(tmp_path):
    joints = smpl_motion(6, 30)
    path = save_npz(tmp_path / "c.npz", joints=joints, fps=20)
    with pytest.raises(MotionDataError, match="30 joints fit no built-in map") as e:
        amass.read_item(path)
    assert path in str(e.value)
    names = tuple(f"j{i}" for i in range(30))
    smap = skeleton.SkeletonMap(
        "mine", {n: f"j{29 - i}" for i, n in enumerate(skeleton.JOINT_NAMES)}, names
    )
    (clip,) = amass.read_item(path, skeleton_map=smap)
    np.testing.assert_allclose(clip.joints, joints[:, 29:14:-1])


def test_amass_missing_frame_rate_names_keys(tmp_path):
    path = save_npz(tmp_path / "f.npz", joints=smpl_motion(5), gender="male")
    with pytest.raises(MotionDataError, match="no frame rate") as e:
        amass.read_item(path)
    assert (
        path in str(e.value) and "mocap_framerate" in str(e.value) and "framerate" in str(e.value)
    )


@pytest.mark.parametrize("fps", [0.0, -30.0, 5000.0, np.nan, np.inf])
def test_amass_absurd_frame_rate(tmp_path, fps):
    path = save_npz(tmp_path / "f.npz", joints=smpl_motion(5), mocap_framerate=fps)
    with pytest.raises(MotionDataError, match="absurd frame rate") as e:
        amass.read_item(path)
    assert path in str(e.value)


def test_amass_no_joints_key_explains_smpl_parameters(tmp_path):
    path = save_npz(tmp_path / "p.npz", poses=np.zeros((5, 156)), trans=np.zeros((5, 3)), fps=60)
    with pytest.raises(MotionDataError, match="no joint positions.*body model") as e:
        amass.read_item(path)
    assert path in str(e.value)


def test_amass_truncated_and_corrupt_npz(tmp_path):
    path = save_npz(tmp_path / "t.npz", joints=smpl_motion(200), fps=20)
    data = open(path, "rb").read()
    for broken in (data[: len(data) // 2], b"PK\x03\x04" + b"\x00" * 50, b"not a zip at all"):
        with open(path, "wb") as f:
            f.write(broken)
        with pytest.raises(MotionDataError, match="not a valid .npz") as e:
            amass.read_item(path)
        assert path in str(e.value)
    # A bit-flip inside a compressed member (valid zip directory, bad data).
    cpath = str(tmp_path / "z.npz")
    np.savez_compressed(cpath, joints=smpl_motion(200), fps=20)
    raw = bytearray(open(cpath, "rb").read())
    raw[200:260] = bytes(60)
    open(cpath, "wb").write(bytes(raw))
    with pytest.raises(MotionDataError, match="not a valid .npz"):
        amass.read_item(cpath)
    npy = str(tmp_path / "single.npz")
    with open(npy, "wb") as f:
        np.save(f, smpl_motion(3))
    with pytest.raises(MotionDataError, match="single .npy array"):
        amass.read_item(npy)


@pytest.mark.parametrize("value", [np.nan, -np.inf])
@pytest.mark.parametrize("joint", [0, 3])  # 3 (spine1) is not one of ours: still corrupt data
def test_amass_non_finite(tmp_path, value, joint):
    joints = smpl_motion(10)
    joints[4, joint, 0] = value
    path = save_npz(tmp_path / "n.npz", joints=joints, fps=20)
    with pytest.raises(MotionDataError, match="non-finite") as e:
        amass.read_item(path)
    assert path in str(e.value)


@pytest.mark.parametrize("frames", [0, 1])
def test_amass_zero_and_one_frame(tmp_path, frames):
    path = save_npz(tmp_path / "z.npz", joints=smpl_motion(2)[:frames], fps=20)
    with pytest.raises(MotionDataError, match=f"got {frames}") as e:
        amass.read_item(path)
    assert path in str(e.value)


def test_amass_too_short_after_resampling(tmp_path):
    path = save_npz(tmp_path / "s.npz", joints=smpl_motion(4), fps=120)
    with pytest.raises(MotionDataError, match="leave 1 frame at 20 fps") as e:
        amass.read_item(path)
    assert path in str(e.value)


@pytest.mark.parametrize("shape", [(10, 22), (10, 22, 4)])
def test_amass_wrong_shape(tmp_path, shape):
    path = save_npz(tmp_path / "w.npz", joints=np.zeros(shape), fps=20)
    with pytest.raises(MotionDataError, match=r"expected shape \[T, J, 3\]") as e:
        amass.read_item(path)
    assert path in str(e.value)


def test_amass_empty_caption_is_an_error(tmp_path):
    path = save_npz(
        tmp_path / "e.npz", joints=smpl_motion(5), fps=20, captions=np.array(["ok", " "])
    )
    with pytest.raises(MotionDataError, match="caption 1 is empty") as e:
        amass.read_item(path)
    assert path in str(e.value)


def test_amass_listing_is_recursive_sorted_and_skips_shape_files(tmp_path):
    for rel in ("B/02.npz", "A/10.npz", "A/01.npz", "A/shape.npz"):
        save_npz(tmp_path / rel, joints=smpl_motion(4), fps=20)
    (tmp_path / "readme.txt").write_text("x")
    items = amass.list_items(tmp_path)
    assert [os.path.relpath(i, tmp_path) for i in items] == ["A/01.npz", "A/10.npz", "B/02.npz"]
    assert [c.source_id for c in amass.iter_amass(tmp_path)] == ["A/01.npz", "A/10.npz", "B/02.npz"]
    assert amass.list_items(items[0]) == [items[0]]
    save_npz(tmp_path / "C" / "bad.npz", joints=smpl_motion(4))
    with pytest.raises(MotionDataError, match="bad.npz"):
        list(amass.iter_amass(tmp_path))


# --------------------------------------------------------------------------------------------
# Registry


def test_registry_and_get_source(tmp_path):
    assert set(sources.SOURCES) == {"humanml3d", "amass", "bvh"}
    src = sources.get_source("amass")
    assert src.name == "amass" and src.read_item is amass.read_item
    with pytest.raises(ValueError, match="humanml3d, amass, bvh"):
        sources.get_source("fbx")
    save_npz(tmp_path / "d" / "a.npz", joints=smpl_motion(4), fps=20)
    assert [c.source_id for c in src.iter_clips(tmp_path)] == ["d/a.npz"]


def test_list_items_errors(tmp_path):
    with pytest.raises(MotionDataError, match="no such file or folder"):
        sources.get_source("bvh").list_items(str(tmp_path / "nope"))
    (tmp_path / "x.txt").write_text("x")
    with pytest.raises(MotionDataError, match="expected a folder or a .npz file"):
        amass.list_items(tmp_path / "x.txt")
    (tmp_path / "empty").mkdir()
    assert amass.list_items(tmp_path / "empty") == []  # the CLI tries formats in turn


def test_bad_reader_options_are_value_errors(tmp_path):
    path = save_npz(tmp_path / "a.npz", joints=smpl_motion(4), fps=20)
    with pytest.raises(ValueError, match="up_axis"):
        amass.read_item(path, up_axis="x")
    with pytest.raises(ValueError, match="quality"):
        amass.read_item(path, quality="great")
    with pytest.raises(ValueError, match="target fps"):
        amass.read_item(path, fps=0)


def test_humanml3d_split_names_are_read_from_the_root_not_the_working_directory(
    tmp_path, monkeypatch
):
    root = tmp_path / "hml"
    for name in ("a", "b"):
        make_hml(root, name, smpl_motion(30), None)
    (root / "train.txt").write_text("a\n")
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    (elsewhere / "train").write_text("b\n")  # a file named like the split, beside the user
    monkeypatch.chdir(elsewhere)
    assert humanml3d.read_split(str(root), "train") == ["a"]
    assert humanml3d.read_split(str(root), str(elsewhere / "train")) == ["b"]  # a path still is
