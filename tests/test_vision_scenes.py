"""Vision scenes, tasks and their dataset: layouts, head-camera images, instructions, scripted
motions and their success tests, the dataset folder round trip."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo's renderer is first imported

import dataclasses
import json
import math
import re
import shutil

import numpy as np
import pytest

from data_pipelines import vision_data
from data_pipelines.dataset import MotionDataset
from hvla_jax.clip import facing_angle
from hvla_jax.vision import scenes, tasks
from hvla_jax.vision.scenes import Scene, SceneObject

SEEDS = range(20)
POSITION_TASKS = ("turn_to", "kick", "punch", "avoid")


@pytest.fixture(scope="module")
def renderer():
    with scenes.Renderer(48, 48) as r:
        yield r


def _hidden() -> Scene:
    """A scene whose only object is behind the robot: the empty view."""
    return Scene("turn_to", 0, (SceneObject("ball", (-5.0, 0.0), 0.12, 0.24),))


# --------------------------------------------------------------------------------------------
# Scenes


def test_sample_scene_is_deterministic_and_round_trips():
    for task in tasks.TASKS:
        a, b = scenes.sample_scene(task, 3), scenes.sample_scene(task, 3)
        assert a == b
        assert scenes.sample_scene(task, 4) != a
        assert Scene.from_dict(json.loads(json.dumps(a.to_dict()))) == a


def test_scene_layouts():
    for task in tasks.TASKS:
        lay = scenes.LAYOUTS[task]
        bearings = []
        for seed in range(60):
            sc = scenes.sample_scene(task, seed)
            assert sc.task == task and sc.seed == seed
            assert sc.target.kind in lay.kinds
            assert len(sc.distractors) <= scenes.MAX_DISTRACTORS
            kinds = [o.kind for o in sc.objects]
            assert len(set(kinds)) == len(kinds)
            for i, o in enumerate(sc.objects):  # nothing overlaps, nothing on the robot
                assert o.distance > 0.8
                for p in sc.objects[i + 1 :]:
                    gap = np.linalg.norm(np.subtract(o.xy, p.xy)) - o.footprint - p.footprint
                    assert gap > 0.0
            bearings.append(math.degrees(sc.target.bearing))
            if lay.lateral is None:
                assert abs(bearings[-1]) <= lay.bearing_deg + 1e-6
                assert lay.distance[0] - 1e-3 <= sc.target.distance <= lay.distance[1] + 1e-3
        # both sides, widely spread
        assert min(bearings) < -0.5 * max(abs(b) for b in bearings) < 0 < max(bearings)


def test_targets_are_in_view(renderer):
    for task in tasks.TASKS:
        pts = []
        for seed in range(200):
            t = scenes.sample_scene(task, seed).target
            pts += [[*t.xy, 0.0], [*t.xy, min(t.height / 2, 0.5)]]
        px, front = renderer.project(np.array(pts))
        assert front.all()
        assert (px >= 0).all() and (px[:, 0] < renderer.width).all()
        assert (px[:, 1] < renderer.height).all()


def test_scene_errors():
    with pytest.raises(ValueError, match="task"):
        scenes.sample_scene("juggle", 0)
    with pytest.raises(ValueError, match="seed"):
        scenes.sample_scene("kick", -1)
    with pytest.raises(ValueError, match="kind"):
        SceneObject("unicorn", (1.0, 0.0), 0.1, 0.2)
    with pytest.raises(ValueError, match="size"):
        SceneObject("ball", (1.0, 0.0), -0.1, 0.2)
    with pytest.raises(ValueError, match="kind"):
        Scene.from_dict({"task": "kick", "seed": 0, "objects": [{"xy": [1, 0], "size": 1}]})
    ball = SceneObject("ball", (1.0, 0.0), 0.1, 0.2)
    with pytest.raises(ValueError, match="once"):
        Scene("kick", 0, (ball, ball))


# --------------------------------------------------------------------------------------------
# Rendering


def _column_centroid(image: np.ndarray, empty: np.ndarray) -> float:
    diff = np.abs(image.astype(int) - empty.astype(int)).sum(-1) > 30
    assert diff.sum() > 0, "the object is not visible"
    return float(np.nonzero(diff)[1].mean())


def test_render_shape_and_target_side(renderer):
    empty = renderer.render(_hidden())
    assert empty.shape == (48, 48, 3) and empty.dtype == np.uint8
    for kind in ("ball", "obstacle", "person", "box"):
        sc = scenes.sample_scene("turn_to", 0)
        obj = dataclasses.replace(sc.target, kind=kind, size=0.15, height=1.2, rgba=None)
        cols = {}
        for side, deg in (("left", 30.0), ("right", -30.0)):
            xy = (2.0 * math.cos(math.radians(deg)), 2.0 * math.sin(math.radians(deg)))
            img = renderer.render(Scene("turn_to", 0, (dataclasses.replace(obj, xy=xy),)))
            assert not np.array_equal(img, empty)
            cols[side] = _column_centroid(img, empty)
        assert cols["left"] < 24 < cols["right"], (kind, cols)
    # moving the target changes the image; rendering is repeatable
    sc = scenes.sample_scene("kick", 5)
    moved = dataclasses.replace(sc.target, xy=(sc.target.xy[0] + 0.3, -sc.target.xy[1]))
    a = renderer.render(sc)
    assert np.array_equal(a, renderer.render(sc))
    assert not np.array_equal(a, renderer.render(dataclasses.replace(sc, objects=(moved,))))
    with pytest.raises(ValueError, match="scene"):
        renderer.render({"task": "kick"})


# --------------------------------------------------------------------------------------------
# Instructions


def test_phrasings():
    forbidden = re.compile(r"\b(" + "|".join(tasks.FORBIDDEN_WORDS) + r")", re.IGNORECASE)
    for task in tasks.TASKS:
        phr = tasks.PHRASINGS[task]
        assert len(set(phr)) >= 10 and len(set(phr)) == len(phr)
        for p in phr:
            assert "{obj}" in p and not forbidden.search(p), p
    for nouns in (*tasks.NOUNS.values(), tasks.PARTNER_NOUNS):
        for n in nouns:
            assert not forbidden.search(n), n
    rng = np.random.default_rng(0)
    seen = {tasks.instruction("kick", rng) for _ in range(200)}
    assert len(seen) >= 20 and all("{" not in s for s in seen)
    a = tasks.instruction("wave", np.random.default_rng(5))
    assert a == tasks.instruction("wave", np.random.default_rng(5))
    assert any(n in tasks.instruction("turn_to", rng, "marker") for n in tasks.NOUNS["marker"])
    with pytest.raises(ValueError, match="kind"):
        tasks.instruction("turn_to", rng)
    with pytest.raises(ValueError, match="task"):
        tasks.instruction("fly", rng)


# --------------------------------------------------------------------------------------------
# Scripted motions and success


def _motion(task: str, seed: int) -> tuple[Scene, np.ndarray]:
    sc = scenes.sample_scene(task, seed)
    return sc, tasks.scripted_motion(sc, np.random.default_rng([11, seed]))


@pytest.mark.parametrize("task", tasks.TASKS)
def test_scripted_motions_succeed(task):
    ok = 0
    for seed in SEEDS:
        sc, j = _motion(task, seed)
        assert j.dtype == np.float32 and j.ndim == 3 and j.shape[1:] == (15, 3)
        assert 2.0 <= (len(j) - 1) / 20.0 <= tasks.MAX_SECONDS
        assert np.abs(j[0, 0, :2]).max() < 0.05 and abs(float(facing_angle(j[0]))) < 0.1
        good, details = tasks.success(sc, j)
        assert all(isinstance(v, float) for v in details.values())
        ok += good
    assert ok >= 0.95 * len(SEEDS), f"{task}: {ok}/{len(SEEDS)}"


@pytest.mark.parametrize("task", POSITION_TASKS)
def test_motion_for_a_mirrored_scene_fails(task):
    tried = failed = 0
    for seed in SEEDS:
        sc, j = _motion(task, seed)
        if task != "avoid" and abs(math.degrees(sc.target.bearing)) < 15.0:
            continue  # a target straight ahead is the same when mirrored
        tried += 1
        failed += not tasks.success(sc.mirrored(), j)[0]
    assert tried >= 10 and failed >= 0.9 * tried, f"{task}: {failed}/{tried} failed"


def test_standing_still_fails_and_bad_inputs():
    stand = np.repeat(_motion("turn_to", 0)[1][:1], 60, axis=0)
    for task in tasks.TASKS:
        sc = scenes.sample_scene(task, 1)
        if task == "turn_to":  # standing still does face a target straight ahead
            sc = dataclasses.replace(sc, objects=(dataclasses.replace(sc.target, xy=(1.0, 1.5)),))
        assert not tasks.success(sc, stand)[0], task
    sc = scenes.sample_scene("kick", 0)
    with pytest.raises(ValueError, match="joints"):
        tasks.success(sc, np.zeros((10, 14, 3)))
    with pytest.raises(ValueError, match="joints"):
        tasks.success(sc, np.full((10, 15, 3), np.nan))
    with pytest.raises(ValueError, match="scene"):
        tasks.scripted_motion(sc.to_dict(), np.random.default_rng(0))


# --------------------------------------------------------------------------------------------
# The dataset folder


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("vision") / "train"
    info = vision_data.build_vision_dataset(out, 2, seed=0, split="train", image_size=32,
                                            progress=False)  # fmt: skip
    return out, info


def test_dataset_round_trip(tiny_dataset):
    out, info = tiny_dataset
    n = 2 * len(tasks.TASKS)
    assert info["num_items"] == n and info["image_size"] == [32, 32]
    assert info["counts"] == {t: 2 for t in tasks.TASKS}
    ds = vision_data.VisionDataset(out)
    assert len(ds) == n and ds.images.shape == (n, 32, 32, 3)
    assert sorted({ds[i]["task"] for i in range(n)}) == sorted(tasks.TASKS)
    with scenes.Renderer(32, 32) as r:
        for i in (0, 5, n - 1):
            item = ds[i]
            assert item["image"].dtype == np.uint8 and item["split"] == "train"
            assert np.array_equal(item["image"], r.render(item["scene"]))
            made = vision_data.make_item(item["task"], item["scene"].seed)
            assert made["instruction"] == item["instruction"]
            np.testing.assert_allclose(item["joints"], made["joints"], atol=1e-6)
    # the motions are a regular motion dataset, the instruction its caption
    motions = MotionDataset(out / "motions")
    assert len(motions) == n and motions[3].captions == (ds[3]["instruction"],)
    joints, lengths = ds.padded_joints()
    assert joints.shape[0] == n and (lengths == [r["num_frames"] for r in ds.rows]).all()
    assert all(r["success"] for r in ds.rows)
    with pytest.raises(IndexError):
        ds[n]


def test_splits_use_disjoint_scene_seeds():
    train = {vision_data.scene_seed("train", s, i) for s in range(3) for i in range(100)}
    test = {vision_data.scene_seed("test", s, i) for s in range(3) for i in range(100)}
    assert not train & test and len(train) == len(test) == 300


def test_dataset_errors(tiny_dataset, tmp_path):
    out, _ = tiny_dataset
    with pytest.raises(ValueError, match="split"):
        vision_data.build_vision_dataset(tmp_path / "x", 1, split="val")
    with pytest.raises(ValueError, match="tasks"):
        vision_data.build_vision_dataset(tmp_path / "x", 1, tasks=("kick", "fly"))
    with pytest.raises(ValueError, match="num_scenes_per_task"):
        vision_data.build_vision_dataset(tmp_path / "x", 0)
    with pytest.raises(ValueError, match="does not exist"):
        vision_data.VisionDataset(tmp_path / "nowhere")

    def broken(name: str, change) -> str:
        bad = tmp_path / name
        shutil.copytree(out, bad)
        change(bad)
        return str(bad)

    missing = broken("missing", lambda d: os.remove(d / "images.npy"))
    with pytest.raises(ValueError, match="images.npy"):
        vision_data.VisionDataset(missing)
    wrong = broken("wrong", lambda d: np.save(d / "images.npy", np.zeros((3, 32, 32, 3), np.uint8)))
    with pytest.raises(ValueError, match=r"images\.npy: images"):
        vision_data.VisionDataset(wrong)

    def drop_row(d):
        lines = (d / "instructions.jsonl").read_text().splitlines()
        (d / "instructions.jsonl").write_text("\n".join(lines[:-1]) + "\n")

    with pytest.raises(ValueError, match=r"instructions\.jsonl: rows"):
        vision_data.VisionDataset(broken("short", drop_row))

    def no_field(d):
        lines = (d / "instructions.jsonl").read_text().splitlines()
        row = json.loads(lines[0])
        del row["instruction"]
        (d / "instructions.jsonl").write_text("\n".join([json.dumps(row), *lines[1:]]) + "\n")

    with pytest.raises(ValueError, match=r"instructions\.jsonl: instruction"):
        vision_data.VisionDataset(broken("field", no_field))


def test_renders_headless_when_mujoco_was_imported_first():
    """``import mujoco`` picks the GL backend; a process that imported it with MUJOCO_GL unset
    (GLFW, no display) and set the variable only later (as a test module's setdefault does
    after another module imported mujoco) still renders: ensure_gl switches to EGL."""
    import subprocess
    import sys

    code = (
        "import os, mujoco\n"
        "os.environ['MUJOCO_GL'] = 'egl'\n"
        "from hvla_jax.vision import scenes\n"
        "with scenes.Renderer(16, 16) as r:\n"
        "    print(r.render(scenes.sample_scene('kick', 0)).shape)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert "(16, 16, 3)" in out.stdout
