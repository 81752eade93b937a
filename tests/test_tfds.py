"""TFDS builders on tiny files in tmp_path, written as ArrayRecord and read back without TF."""

from __future__ import annotations

import json
import logging
import os

import numpy as np
import pytest

tfds = pytest.importorskip("tensorflow_datasets")

from data_pipelines import tfds_builders as tb  # noqa: E402
from data_pipelines.sources import Y_UP_TO_Z_UP  # noqa: E402
from hvla_jax import skeleton  # noqa: E402
from hvla_jax.errors import MotionDataError  # noqa: E402


def motion(num_frames: int, num_joints: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.uniform(-0.8, 0.8, (1, num_joints, 3)) + np.array([0.0, 0.0, 1.0])
    t = np.arange(num_frames)[:, None, None] / 20.0
    return (base + 0.1 * np.sin(t)).astype(np.float32)


def build(builder, manual_dir):
    builder.download_and_prepare(download_config=tb.download_config(manual_dir))
    return builder


def read_split(builder, split: str) -> dict:
    ds = builder.as_data_source(split=split)
    clips = [tb.clip_from_example(ds[i]) for i in range(len(ds))]
    return {c.source_id: c for c in clips}


def test_humanml3d_builder_with_split_files(tmp_path):
    manual = tmp_path / "manual" / "HumanML3D"  # the release folder one level down is found
    (manual / "new_joints").mkdir(parents=True)
    (manual / "texts").mkdir()
    data = {name: motion(40, 22, i) for i, name in enumerate(("000001", "000002", "000003"))}
    for name, joints in data.items():
        np.save(manual / "new_joints" / f"{name}.npy", joints)
    (manual / "texts" / "000001.txt").write_text("a man walks#a/DET#0.0#0.0\nhe turns#t#0.5#1.5\n")
    (manual / "train.txt").write_text("000001\n000002\n")
    (manual / "test.txt").write_text("000003\n")
    builder = build(tb.HumanML3DJoints(data_dir=tmp_path / "data"), tmp_path / "manual")
    assert set(builder.info.splits) == {"train", "test"}
    train = read_split(builder, "train")
    assert set(train) == {"000001", "000001#0.5-1.5", "000002"}
    c = train["000001"]
    ours = data["000001"][:, skeleton.SMPL22.indices()] @ Y_UP_TO_Z_UP.T
    np.testing.assert_allclose(c.joints, ours, atol=1e-5)
    assert c.captions == ("a man walks",) and c.fps == 20.0 and c.quality == "mocap"
    assert c.meta_dict["name"] == "000001"
    assert train["000001#0.5-1.5"].captions == ("he turns",)
    assert train["000002"].captions == ()
    assert set(read_split(builder, "test")) == {"000003"}
    assert builder.info.metadata["bad_files"] == []


def test_amass_builder_skips_bad_files_but_records_each(tmp_path, caplog):
    manual = tmp_path / "manual"
    (manual / "sub").mkdir(parents=True)
    good = motion(13, 52)
    np.savez(manual / "sub" / "good.npz", joints=good, mocap_framerate=120.0, texts=["jumps"])
    np.savez(manual / "no_fps.npz", joints=good)  # every name here falls in train by its hash
    (manual / "broken.npz").write_bytes(b"PK\x03\x04 truncated")
    with caplog.at_level(logging.WARNING):
        builder = build(tb.AmassJoints(data_dir=tmp_path / "data"), manual)
    (clip,) = read_split(builder, "train").values()
    assert clip.source_id == "sub/good.npz" and clip.captions == ("jumps",)
    np.testing.assert_allclose(clip.joints, good[::6, skeleton.SMPLH.indices()], atol=1e-6)
    bad = builder.info.metadata["bad_files"]
    assert sorted(os.path.basename(b["path"]) for b in bad) == ["broken.npz", "no_fps.npz"]
    assert "broken.npz" in caplog.text and "no_fps.npz" in caplog.text
    # The list is saved with the dataset: a fresh builder reads it back.
    again = tb.AmassJoints(data_dir=tmp_path / "data")
    assert len(again.info.metadata["bad_files"]) == 2
    meta = json.loads((tmp_path / "data" / again.info.full_name / "metadata.json").read_text())
    assert len(meta["bad_files"]) == 2


def test_file_builders_hold_out_files_by_path_hash_as_the_folder_build(tmp_path):
    from data_pipelines import file_splits
    from tests.test_bvh import RIG, random_motion, write_bvh

    manual = tmp_path / "manual"
    (manual / "s").mkdir(parents=True)
    names = [f"s/take{i}.bvh" for i in range(16)]
    for i, name in enumerate(names):
        write_bvh(manual / name, RIG, random_motion(np.random.default_rng(i), 6, len(RIG)))
    builder = build(tb.BvhMotion(data_dir=tmp_path / "data"), manual)
    want = {s: sorted(n for n in names if file_splits.hashed_split(n) == s)
            for s in ("train", "val", "test")}  # fmt: skip
    assert all(want.values())  # all three splits occur among these 16 names
    assert set(builder.info.splits) == {"train", "val", "test"}
    for split, ids in want.items():
        got = read_split(builder, split)
        assert sorted(got) == ids
        assert {c.meta_dict["split_random"] for c in got.values()} == {split}
    assert builder.info.metadata["split_random"] == "file path hash"
    assert "split_note" not in builder.info.metadata

    # a folder without a file that hashes to train: all train, and the metadata says so
    lone = tmp_path / "lone"
    lone.mkdir()
    held = next(n for n in names if file_splits.hashed_split(n) == "test")
    lone_name = next(
        f"x{i}.bvh" for i in range(100) if file_splits.hashed_split(f"x{i}.bvh") != "train"
    )
    (lone / lone_name).write_bytes((manual / held).read_bytes())
    builder = build(tb.BvhMotion(data_dir=tmp_path / "data2"), lone)
    assert set(builder.info.splits) == {"train"}
    assert "all are kept as train" in builder.info.metadata["split_note"]

    # a held-out split whose every file is bad cannot be written: an error naming it
    for name in want["test"]:
        (manual / name).write_text("HIERARCHY broken")
    with pytest.raises(
        MotionDataError, match=rf"(?s)split 'test' could be read.*{want['test'][0]}"
    ):
        build(tb.BvhMotion(data_dir=tmp_path / "data3"), manual)


def test_humanml3d_builder_without_split_files_hashes_names(tmp_path):
    from data_pipelines import file_splits

    manual = tmp_path / "manual"
    (manual / "new_joints").mkdir(parents=True)
    (manual / "texts").mkdir()
    names = [f"{i:06d}" for i in range(12)]
    for i, name in enumerate(names):
        np.save(manual / "new_joints" / f"{name}.npy", motion(30, 22, i))
        (manual / "texts" / f"{name}.txt").write_text("a man walks#a/DET#0.0#0.0\n")
    builder = build(tb.HumanML3DJoints(data_dir=tmp_path / "data"), manual)
    for split in builder.info.splits:
        assert sorted(read_split(builder, split)) == sorted(
            n for n in names if file_splits.hashed_split(n) == split
        )
    assert set(builder.info.splits) == {file_splits.hashed_split(n) for n in names}


def test_builder_fails_when_no_file_is_good(tmp_path):
    manual = tmp_path / "manual"
    manual.mkdir()
    (manual / "a.npz").write_bytes(b"junk")
    (manual / "broken.npz").write_bytes(b"junk too")  # both names hash to train
    with pytest.raises(MotionDataError, match="none of the 2 files") as e:
        build(tb.AmassJoints(data_dir=tmp_path / "data"), manual)
    assert "a.npz" in str(e.value) and "broken.npz" in str(e.value)


def test_bvh_builder_with_reader_options_and_fps(tmp_path):
    from tests.test_bvh import RIG, random_motion, reference_fk, write_bvh

    manual = tmp_path / "manual"
    manual.mkdir()
    m = random_motion(np.random.default_rng(0), 11, len(RIG))
    write_bvh(manual / "take.bvh", RIG, m, frame_time=0.05)
    builder = tb.make_builder(
        "bvh",
        data_dir=tmp_path / "data",
        manual_dir=manual,
        fps=10.0,
        reader_options={"scale": "cm"},
    )
    assert builder.builder_config.name.startswith("fps10_opts")
    build(builder, None)  # manual_dir given to the builder itself
    (clip,) = read_split(builder, "train").values()
    expected = 0.01 * reference_fk(RIG, m, {})[::2] @ Y_UP_TO_Z_UP.T
    np.testing.assert_allclose(clip.joints, expected, atol=1e-5)
    assert clip.fps == 10.0 and clip.source_id == "take.bvh" and clip.meta_dict["unit"] == "cm"
    # The default config is reused (TFDS refuses a second object with a registered name).
    assert (
        tb.BvhMotion(data_dir=tmp_path / "d2", fps=20.0).builder_config
        is (tb.BvhMotion.BUILDER_CONFIGS[0])
    )


def test_synthetic_builder(tmp_path):
    pytest.importorskip("data_pipelines.synthetic")
    if tb.generate_clips is None:
        pytest.skip("data_pipelines.synthetic.generate_clips is not available")
    from data_pipelines.synthetic import generate_clips

    builder = build(tb.SyntheticMotion(num_clips=4, seed=3, data_dir=tmp_path / "data"), None)
    # Each clip is in the split of its split_random, as in the folder dataset (seed 3: clips
    # 0-2 are train, clip 3 test; no val clip, so no val split).
    assert set(builder.info.splits) == {"train", "test"}
    got = {s: read_split(builder, s) for s in ("train", "test")}
    want = list(generate_clips(4, 3, 20.0))
    for split in ("train", "test"):
        ids = [c.source_id for c in want if c.meta_dict["split_random"] == split]
        assert sorted(got[split]) == ids
        for c in want:
            if c.source_id in got[split]:
                np.testing.assert_array_equal(got[split][c.source_id].joints, c.joints)
    assert len(got["train"]) == 3 and len(got["test"]) == 1
    clips = list(got["train"].values())
    assert all(c.joints.shape[1:] == (15, 3) and c.fps == 20.0 for c in clips)
    assert builder.builder_config.name == "n4_seed3_fps20"


def test_example_round_trip_keeps_every_field():
    from hvla_jax.clip import make_clip

    clip = make_clip(
        motion(3, 15),
        29.97,
        captions=("a", "b c"),
        source_id="x/y.bvh",
        quality="video",
        meta={"source": "bvh", "frames": [1, 2], "nested": {"k": 1.5}},
    )
    back = tb.clip_from_example(tb.clip_to_example(clip))
    np.testing.assert_array_equal(back.joints, clip.joints)
    assert (back.fps, back.captions, back.source_id, back.quality, back.meta) == (
        29.97,
        clip.captions,
        clip.source_id,
        clip.quality,
        clip.meta,
    )


def test_make_builder_rejects_unknown_source(tmp_path):
    with pytest.raises(ValueError, match="humanml3d, amass, bvh, synthetic"):
        tb.make_builder("fbx", data_dir=tmp_path)
