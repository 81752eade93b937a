"""`hvla data build` (folder and TFDS formats): held-out splits, report contents, options."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from data_pipelines import file_splits
from data_pipelines.dataset import MotionDataset
from hvla_jax import skeleton
from hvla_jax.cli import main
from hvla_jax.clip import make_clip
from hvla_jax.errors import MotionDataError
from tests.conftest import turning_walk
from tests.test_readers import make_hml, smpl_motion


def _build(*args: str) -> int:
    return main(["data", "build", *args])


def test_humanml3d_folder_build_honours_split_files(tmp_path, capsys):
    root = tmp_path / "HumanML3D"
    make_hml(
        root, "a", smpl_motion(40, seed=1), ["walks#t#0#0", "a crop#t#0.5#1.5", "tiny#t#1#1.04"]
    )
    make_hml(root, "b", smpl_motion(30, seed=2), ["jumps#t#0#0"])
    make_hml(root, "c", smpl_motion(20, seed=3), ["unlisted#t#0#0"])
    (root / "train.txt").write_text("a\n")
    (root / "test.txt").write_text("b\n")
    out = tmp_path / "ds"
    assert _build("--source", "humanml3d", "--path", str(root), "--out", str(out)) == 0
    ds = MotionDataset(out)
    split_of = {r["source_id"]: r["meta"]["split_random"] for r in ds.index}
    # The sub-span crop keeps its file's split; c (in no split file) is not built.
    assert split_of == {"a": "train", "a#0.5-1.5": "train", "b": "test"}
    assert ds.info["splits"]["split_random"] == {"train": 2, "test": 1}
    assert ds.info["made_by"]["split_random"] == "split files"
    train_frames = sum(r["num_frames"] for r in ds.index if r["source_id"].startswith("a"))
    assert ds.stats.count == train_frames == 40 + 20
    rep = json.loads((out / "report.json").read_text())
    assert rep["not_in_split_files"] == ["c"]
    (dropped,) = rep["dropped_captions"]
    assert dropped["path"].endswith("a.txt") and "line 3" in dropped["reason"]
    text = capsys.readouterr().out
    assert "1 captions dropped" in text and "listed in no split file" in text


def test_humanml3d_split_files_listing_a_name_twice_is_an_error(tmp_path):
    make_hml(tmp_path, "a", smpl_motion(20), None)
    (tmp_path / "train.txt").write_text("a\n")
    (tmp_path / "test.txt").write_text("a\n")
    with pytest.raises(MotionDataError, match=r"a \(train.txt and test.txt\)"):
        file_splits.humanml3d_split_names(tmp_path)


def test_hashed_split_is_per_file_with_the_synthetic_proportions():
    from data_pipelines.synthetic.splits import RANDOM_FRACTIONS

    # Every segment of a file falls where the file does.
    for f in ("take.bvh", "sub/run_03.npz", "x/y/z.bvh"):
        got = {file_splits.hashed_split(f"{f}#{k}") for k in range(5)}
        assert got == {file_splits.hashed_split(f)}
    counts = Counter(file_splits.hashed_split(f"s{i}/t{i}.npz") for i in range(5000))
    for name, frac in RANDOM_FRACTIONS:
        assert abs(counts[name] / 5000 - frac) < 0.02


def test_hashed_splits_stamp_segments_together_and_never_leave_no_train():
    walk = turning_walk(num_frames=10)
    names = [f"f{i:02d}.bvh" for i in range(40)]
    clips = [make_clip(walk, 20.0, source_id=f"{n}#{k}") for n in names for k in range(3)]
    stamped, note = file_splits.hashed_splits(clips)
    assert note is None
    by_file: dict[str, set] = {}
    for c in stamped:
        by_file.setdefault(c.source_id.split("#")[0], set()).add(c.meta_dict["split_random"])
    assert all(len(s) == 1 for s in by_file.values())
    assert {s for (s,) in by_file.values()} == {"train", "val", "test"}
    held = next(n for n in names if file_splits.hashed_split(n) != "train")
    alone, note = file_splits.hashed_splits([make_clip(walk, 20.0, source_id=held)])
    assert alone[0].meta_dict["split_random"] == "train" and "all are kept as train" in note
    # A split the reader set itself is kept.
    own = make_clip(walk, 20.0, source_id=held, meta={"split_random": "val"})
    assert file_splits.hashed_splits([own])[0][0].meta_dict["split_random"] == "val"


def test_amass_and_bvh_folder_builds_hold_out_files_by_path(tmp_path):
    from tests.test_bvh import RIG, random_motion, write_bvh

    src = tmp_path / "amass"
    (src / "sub").mkdir(parents=True)
    walk = turning_walk(num_frames=60, fps=60.0)
    for i in range(12):
        np.savez(src / "sub" / f"m{i:02d}.npz", joints=walk[: 30 + i], mocap_framerate=60.0)
    out = tmp_path / "ds"
    assert _build("--source", "amass", "--path", str(src), "--out", str(out)) == 0
    ds = MotionDataset(out)
    for r in ds.index:
        assert r["meta"]["split_random"] == file_splits.hashed_split(r["source_id"])
    assert ds.info["splits"]["split_random"] == {"train": 10, "val": 2}  # for these names
    train = [r for r in ds.index if r["meta"]["split_random"] == "train"]
    assert 0 < len(train) < len(ds)
    assert ds.stats.count == sum(r["num_frames"] for r in train)
    assert ds.info["made_by"]["split_random"] == "file path hash"

    bsrc = tmp_path / "bvh"
    bsrc.mkdir()
    rng = np.random.default_rng(0)
    for i in range(6):
        write_bvh(bsrc / f"take{i}.bvh", RIG, random_motion(rng, 11, len(RIG)), frame_time=0.05)
    bout = tmp_path / "bds"
    assert _build("--source", "bvh", "--path", str(bsrc), "--out", str(bout)) == 0
    for r in MotionDataset(bout).index:
        assert r["meta"]["split_random"] == file_splits.hashed_split(r["source_id"])


def _custom_map(tmp_path, num_joints: int = 16):
    names = [f"j{k}" for k in range(num_joints)]
    mapping = {"name": "rig16", "joints": dict(zip(skeleton.JOINT_NAMES, names, strict=False)),
               "source_joints": names}  # fmt: skip
    path = tmp_path / "rig16.json"
    path.write_text(json.dumps(mapping))
    return path


def test_tfds_build_passes_joint_map_and_quality_and_honours_strict(tmp_path, capsys):
    pytest.importorskip("tensorflow_datasets")
    from data_pipelines import tfds_builders as tb

    src = tmp_path / "amass"
    src.mkdir()
    walk = turning_walk(num_frames=40, fps=20.0)
    odd = np.concatenate([walk, walk[:, :1]], axis=1)  # 16 joints: no built-in map fits
    np.savez(src / "odd.npz", joints=odd, fps=20.0)
    (src / "broken.npz").write_bytes(b"PK\x03\x04 truncated")
    jm = _custom_map(tmp_path)
    out = tmp_path / "tfds"
    args = ["--source", "amass", "--path", str(src), "--out", str(out), "--format", "tfds",
            "--joint-map", str(jm), "--quality", "video"]  # fmt: skip
    assert _build(*args, "--strict") == 1
    assert "broken.npz" in capsys.readouterr().out
    assert _build(*args) == 0  # the prepared dataset is reused; its bad files are remembered
    builder = tb.make_builder(
        "amass", data_dir=out, manual_dir=src, quality="video",
        reader_options={"skeleton_map": str(jm.resolve())},
    )  # fmt: skip
    ds = builder.as_data_source(split="train")
    (clip,) = [tb.clip_from_example(ds[i]) for i in range(len(ds))]
    assert clip.quality == "video" and clip.meta_dict["skeleton_map"] == "rig16"
    np.testing.assert_allclose(clip.joints, walk, atol=1e-5)


def test_synthetic_build_refuses_options_it_would_ignore(tmp_path, capsys):
    assert _build("--source", "synthetic", "--out", str(tmp_path / "s"), "--quality", "video") == 2
    assert "--quality: not used by --source synthetic" in capsys.readouterr().err
