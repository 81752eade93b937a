"""The vision tasks' success criteria against motions that ignore the scene, the fixed-motion
floor, and how ``hvla run --scene`` reads the instruction."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hvla_jax.vision import scenes, tasks


def _motion(task: str, seed: int):
    sc = scenes.sample_scene(task, seed)
    return sc, tasks.scripted_motion(sc, np.random.default_rng([11, seed])).astype(np.float64)


def _scene_at(task: str, xy, yaw: float | None = None):
    sc = scenes.sample_scene(task, 0)
    yaw = math.atan2(xy[1], xy[0]) if yaw is None else yaw
    return dataclasses.replace(sc, objects=(dataclasses.replace(sc.target, xy=xy, yaw=yaw),))


def _rotated(j: np.ndarray, deg: float) -> np.ndarray:
    a = math.radians(deg)
    r = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    out = j.copy()
    out[..., :2] = j[..., :2] @ r.T
    return out


def test_jump_over_must_cross_the_bar_within_its_length():
    for seed in range(6):
        sc, j = _motion("jump_over", seed)
        ok, d = tasks.success(sc, j)
        assert ok and d["feet_over_bar"] == 1.0 and d["crossing_off_centre"] <= sc.target.size
        along = np.array([-math.sin(sc.target.yaw), math.cos(sc.target.yaw)])  # the bar's axis
        for shift in (1.5, -1.5, sc.target.size + 0.15):
            moved = j.copy()
            moved[..., :2] += shift * along  # the same jump, beside the bar
            ok, d = tasks.success(sc, moved)
            assert not ok, (seed, shift, d)
            assert math.isfinite(d["foot_clearance"]) or d["feet_over_bar"] == 0.0


def test_a_fixed_straight_jump_fails_most_hurdles():
    j = tasks.scripted_motion(_scene_at("jump_over", (1.9, 0.0)), np.random.default_rng(3))
    wins = sum(tasks.success(scenes.sample_scene("jump_over", s), j)[0] for s in range(1, 80, 2))
    assert wins <= 0.25 * 40, wins  # 38% before the bar's length was checked


def test_avoid_must_pass_close_by():
    for seed in range(6):
        sc, j = _motion("avoid", seed)
        ok, d = tasks.success(sc, j)
        assert ok and d["pelvis_clearance"] <= tasks.AVOID_MARGIN + tasks.AVOID_PASS_BY
    # one motion for every scene: the scripted walk past (2.3, 0.15), turned 20 deg right
    j = _rotated(tasks.scripted_motion(_scene_at("avoid", (2.3, 0.15), 0.0),
                                       np.random.default_rng(3)).astype(np.float64), -20.0)  # fmt: skip
    wins = sum(tasks.success(scenes.sample_scene("avoid", s), j)[0] for s in range(1, 80, 2))
    assert wins <= 0.4 * 40, wins  # 97% before the upper bound


def test_fixed_motion_floor():
    held = [scenes.sample_scene(t, s) for t in ("turn_to", "kick") for s in (1, 3, 5, 7)]
    own = [tasks.scripted_motion(sc, np.random.default_rng(sc.seed)) for sc in held]
    # each scene's own motion among the candidates: at least that scene is solved
    by_task = {
        t: [m for sc, m in zip(held, own, strict=True) if sc.task == t] for t in ("turn_to", "kick")
    }
    floor = tasks.fixed_motion_floor(held, by_task)
    assert set(floor) == {"turn_to", "kick"}
    for t, f in floor.items():
        assert f["trials"] == 4 and 0.25 <= f["rate"] <= 1.0 and f["mean_rate"] <= f["rate"]
        assert f["successes"] == round(f["rate"] * 4)
        best = by_task[t][f["best"]]
        assert sum(tasks.success(sc, best)[0] for sc in held if sc.task == t) == f["successes"]
    # leave-one-out: a motion is never scored on its own scene
    loo = tasks.fixed_motion_floor(held, own, paired=True)
    for t in ("turn_to", "kick"):
        assert loo[t]["trials"] == 3 and loo[t]["rate"] <= floor[t]["rate"]
        assert held[loo[t]["best"]].task == t
    # standing still solves no kick; a shared candidate list serves every task
    stand = np.repeat(own[0][:1], 40, axis=0)
    assert tasks.fixed_motion_floor(held[4:], [stand])["kick"]["rate"] == 0.0
    with pytest.raises(ValueError, match="paired"):
        tasks.fixed_motion_floor(held, own[:3], paired=True)
    with pytest.raises(ValueError, match="candidate"):
        tasks.fixed_motion_floor(held, {"turn_to": own[:1]})
    with pytest.raises(ValueError, match="scenes"):
        tasks.fixed_motion_floor([held[0].to_dict()], own[:1])


def test_noun_phrases():
    assert tasks.mentioned_kinds("box the pillar") == ["obstacle"]  # "box" is the verb here
    assert tasks.mentioned_kinds("kick a red ball") == ["ball"]
    assert tasks.mentioned_kinds("hurdle the low bar") == ["hurdle"]
    assert tasks.mentioned_kinds("dance with your partner") == []
    assert tasks.mentioned_kinds("walk past the post to the man") == ["obstacle", "person"]
    for phrasings in tasks.PHRASINGS.values():
        for p in phrasings:
            for kind, nouns in tasks.NOUNS.items():
                assert tasks.mentioned_kinds(p.format(obj=nouns[-1])) == [kind], p


def test_infer_task_prefers_the_last_act():
    from hvla_jax.run_commands import infer_task

    assert infer_task("look at the person and wave") == "wave"
    assert infer_task("turn to the ball and kick it") == "kick"
    assert infer_task("face the person and dance") == "dance"
    assert infer_task("find the ball and turn to it") == "turn_to"
    assert infer_task("turn to the ball") == "turn_to"
    assert infer_task("please face the hurdle") == "turn_to"  # the hurdle is the object
    assert infer_task("hurdle the low bar") == "jump_over"
    assert infer_task("strike the ball with your foot") == "kick"
    assert infer_task("kick the ball") == "kick"
    assert infer_task("please wave to the person over there") == "wave"
    for task, phrasings in tasks.PHRASINGS.items():  # every instruction the data can hold
        for p in phrasings:
            for kind in scenes.LAYOUTS[task].kinds:
                nouns = tasks.PARTNER_NOUNS if task == "dance" else tasks.NOUNS[kind]
                for n in nouns:
                    assert infer_task(p.format(obj=n)) == task, p.format(obj=n)
    with pytest.raises(ValueError, match="--task"):
        infer_task("sing a song")


def test_run_scene_refuses_a_target_the_instruction_does_not_name():
    from hvla_jax.run_commands import check_scene_kind

    sc = scenes.sample_scene("turn_to", 0)
    assert sc.target.kind == "marker"
    check_scene_kind("turn to the marker", sc)
    check_scene_kind("turn around", sc)  # names nothing: nothing to check
    with pytest.raises(ValueError, match="--scene") as e:
        check_scene_kind("turn to the ball", sc)
    seeds = [int(s) for s in str(e.value).split("(e.g. ")[1].split(")")[0].split(", ")]
    assert seeds and all(scenes.sample_scene("turn_to", s).target.kind == "ball" for s in seeds)
    with pytest.raises(ValueError, match="--task"):
        check_scene_kind("kick the box", scenes.sample_scene("kick", 0))


def test_an_empty_split_names_its_path():
    from hvla_jax.vision.runner import prepare_data

    class Empty:
        path, info = "/data/vision/test", {"split": "test", "fps": 20.0}

        def __len__(self):
            return 0

    with pytest.raises(ValueError, match="/data/vision/test.*'test'.*empty"):
        prepare_data(None, None, Empty())
