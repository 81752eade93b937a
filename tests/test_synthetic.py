"""The synthetic motion generator: determinism, validity, physical plausibility, captions, splits."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from data_pipelines.synthetic import (
    FAMILIES,
    HELD_OUT_RULES,
    RESERVED_TEMPLATES,
    clip_segments,
    generate_clip,
    generate_clips,
    splits,
)
from data_pipelines.synthetic import captions as cap
from data_pipelines.synthetic.body import MAX_HEIGHT, MIN_HEIGHT, subject_body
from data_pipelines.synthetic.families import get_family
from data_pipelines.synthetic.kinematics import Channels, solve
from hvla_jax import skeleton
from hvla_jax.clip import facing_angle

FPS = 20.0
WORDS = {w: i for i, w in enumerate(cap.NUMBER_WORDS)}


def clips_of(family: str, n: int, seed: int = 0) -> list:
    return [generate_clip(i, seed, FPS, families=[family]) for i in range(n)]


def params(clip) -> dict:
    return clip_segments(clip)[0]["params"]


def subject(clip) -> dict:
    return dict(clip.meta_dict["subject"])


def planted_runs(ankle: np.ndarray, rest: float, fps: float) -> list[np.ndarray]:
    """Runs of consecutive frames where an ankle [T, 3] is near the ground and (almost) still."""
    speed = np.linalg.norm(np.diff(ankle, axis=0), axis=-1) * fps
    still = np.concatenate([[False], speed < 0.1]) & (ankle[:, 2] < rest + 0.02)
    runs, start = [], None
    for i, s in enumerate(np.append(still, False)):
        if s and start is None:
            start = i
        elif not s and start is not None:
            runs.append(np.arange(start, i))
            start = None
    return runs


def yaw_change(joints: np.ndarray) -> float:
    yaw = np.unwrap(np.asarray(facing_angle(joints)))
    return float(yaw[-1] - yaw[0])


def number_before(text: str, noun: str) -> list[int]:
    """Counts written before a noun ('4 steps', 'four steps')."""
    out = []
    for m in re.finditer(r"(\w+) " + noun, text):
        w = m.group(1)
        if w.isdigit():
            out.append(int(w))
        elif w in WORDS:
            out.append(WORDS[w])
    return out


# --------------------------------------------------------------------------------------------
# Determinism and API


def test_same_seed_same_clip_bitwise():
    a, b = generate_clip(7, seed=3), generate_clip(7, seed=3)
    assert a.joints.dtype == np.float32
    assert a.joints.tobytes() == b.joints.tobytes()
    assert a.captions == b.captions and a.meta == b.meta and a.source_id == b.source_id


def test_different_seeds_and_indices_differ():
    a, b, c = generate_clip(7, seed=3), generate_clip(7, seed=4), generate_clip(8, seed=3)
    for other in (b, c):
        assert a.joints.shape != other.joints.shape or not np.array_equal(a.joints, other.joints)


def test_generate_clips_matches_generate_clip_in_any_order():
    batch = list(generate_clips(5, seed=2, start_index=10))
    assert [c.source_id for c in batch] == [f"synthetic/2/{i:06d}" for i in range(10, 15)]
    for i, c in zip(range(10, 15), batch, strict=True):
        assert np.array_equal(c.joints, generate_clip(i, seed=2).joints)


def test_worker_processes_give_identical_clips():
    serial = list(generate_clips(6, seed=5))
    parallel = list(generate_clips(6, seed=5, num_workers=2, chunk_size=2))
    assert [c.source_id for c in parallel] == [c.source_id for c in serial]
    for a, b in zip(serial, parallel, strict=True):
        assert a.joints.tobytes() == b.joints.tobytes() and a.captions == b.captions


def test_unknown_family_is_named():
    with pytest.raises(ValueError, match="unknown motion family 'moonwalk'"):
        generate_clip(0, families=["moonwalk"])


# --------------------------------------------------------------------------------------------
# Validity


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_makes_valid_clips(family):
    for clip in clips_of(family, 3):
        j = clip.joints
        assert j.shape[1:] == (15, 3) and j.dtype == np.float32
        assert np.isfinite(j).all()
        assert 40 <= clip.num_frames <= 200 and clip.fps == FPS
        assert 1 <= len(clip.captions) <= 3 and len(set(clip.captions)) == len(clip.captions)
        assert clip.quality == "synthetic"
        assert re.fullmatch(r"synthetic/0/\d{6}", clip.source_id)
        meta = clip.meta_dict
        assert meta["family"] == family
        assert [s["family"] for s in clip_segments(clip)] == [family]
        # Nothing moves faster than a fast punch or a running foot (no teleporting).
        assert np.linalg.norm(np.diff(j, axis=0), axis=-1).max() * FPS < 12.0


def test_clip_lengths_and_sequences():
    lengths, counts = [], []
    for clip in generate_clips(150, seed=1):
        segs = clip_segments(clip)
        lengths.append(clip.num_frames)
        counts.append(len(segs))
        assert clip.meta_dict["family"] == "+".join(s["family"] for s in segs)
        assert segs[0]["start_frame"] == 0
        for a, b in zip(segs, segs[1:], strict=False):
            assert a["end_frame"] == b["start_frame"] and a["family"] != b["family"]
        assert segs[-1]["end_frame"] <= clip.num_frames
    assert min(lengths) >= 40 and max(lengths) <= 200
    assert set(counts) == {1, 2, 3}


def test_other_frame_rates_keep_duration_limits():
    for i in range(10):
        clip = generate_clip(i, seed=0, fps=30.0)
        assert clip.fps == 30.0 and clip.num_frames >= 60
        assert clip.duration <= 10.0 + 1e-6


def test_segments_join_without_jumps():
    for clip in generate_clips(60, seed=9):
        segs = clip_segments(clip)
        if len(segs) < 2:
            continue
        step = np.linalg.norm(np.diff(clip.joints, axis=0), axis=-1).max(-1)  # [T-1]
        for s in segs[1:]:
            b = s["start_frame"]
            # A standing rest pose joins the segments: almost nothing moves there.
            assert step[b - 2 : b + 1].max() < 0.02, (clip.source_id, s["family"])


def test_every_family_appears_in_a_few_hundred_clips():
    seen = set()
    for clip in generate_clips(300, seed=0):
        seen.update(s["family"] for s in clip_segments(clip))
    assert seen == set(FAMILIES)


def test_at_least_twenty_families_with_held_out_rules():
    assert len(FAMILIES) >= 20
    assert set(HELD_OUT_RULES) == set(FAMILIES) and all(HELD_OUT_RULES.values())


def test_meta_is_json_ready():
    clip = generate_clip(3, seed=0)
    meta = clip.meta_dict
    for key in ("family", "segments", "subject", "split_random", "split_param", "split_phrasing"):
        assert key in meta
    seg = clip_segments(clip)[0]
    assert {"family", "params", "start_frame", "end_frame"} <= set(seg)
    json.dumps({"segments": clip_segments(clip), "subject": subject(clip)})


def test_params_in_meta_rebuild_the_segment():
    clip = generate_clip(4, seed=0, families=["walk"])
    body = subject_body(0, subject(clip)["id"])
    seg = get_family("walk").build(params(clip), body, FPS)
    assert seg.channels.n >= clip_segments(clip)[0]["end_frame"] - 1


# --------------------------------------------------------------------------------------------
# Bodies


def test_bone_lengths_constant_within_and_varied_between_subjects():
    per_subject = {}
    for clip in generate_clips(60, seed=0):
        bl = skeleton.bone_lengths(clip.joints.astype(np.float64))
        assert bl.std(0).max() < 1e-5, clip.source_id
        per_subject.setdefault(subject(clip)["id"], bl.mean(0))
    assert len(per_subject) > 20
    lengths = np.stack(list(per_subject.values()))
    assert lengths.std(0).min() > 0.005  # every bone varies across subjects


def test_subject_heights_and_same_subject_same_bones():
    heights = [subject_body(0, i).height for i in range(300)]
    assert MIN_HEIGHT <= min(heights) and max(heights) <= MAX_HEIGHT
    assert max(heights) - min(heights) > 0.3
    assert subject_body(0, 5) == subject_body(0, 5) and subject_body(0, 5) != subject_body(1, 5)


# --------------------------------------------------------------------------------------------
# Contact with the ground


def test_nothing_below_ground_and_feet_rest_on_it():
    for clip in generate_clips(120, seed=4):
        z = clip.joints[..., 2]
        assert z.min() >= -1e-4, clip.source_id
        # Every clip starts standing: the lowest ankle is at its flat-foot height, not floating
        # above the ground or sunk into it.
        rest = subject(clip)["ankle_height"]
        assert abs(z[:, list(skeleton.FEET)].min() - rest) < 2e-3, clip.source_id


@pytest.mark.parametrize(
    "family",
    ["walk", "run", "walk_backward", "crouch_walk", "side_step", "turn", "dance_step",
     "march_in_place", "lunge", "jumping_jacks", "spin"],
)  # fmt: skip
def test_planted_feet_do_not_slide(family):
    n_runs = 0
    for clip in clips_of(family, 6, seed=1):
        rest = subject(clip)["ankle_height"]
        for foot in skeleton.FEET:
            ankle = clip.joints[:, foot].astype(np.float64)
            for run in planted_runs(ankle, rest, FPS):
                drift = np.linalg.norm(ankle[run, :2] - ankle[run[0], :2], axis=-1).max()
                assert drift < 0.01, (clip.source_id, foot, run[0], drift)
                n_runs += 1
    assert n_runs >= 12  # the check saw many stance phases


def test_planted_ankle_targets_are_reached_exactly():
    """Where a leg cannot reach a planted ankle target, the pelvis comes down, not the foot."""
    body = subject_body(0, 1)
    ch = Channels.neutral(body, 30)
    ch.pelvis[:, 2] += np.linspace(0.0, 0.15, 30)  # lift the pelvis beyond leg reach
    ch.ankles[:, 0, 0] += np.linspace(0.0, 0.3, 30)  # and move one target forward
    joints = solve(body, ch, FPS)
    np.testing.assert_allclose(joints[:, list(skeleton.FEET)], ch.ankles, atol=1e-9)
    assert joints[-1, 0, 2] < body.stand_z
    ch.contact[:, 0] = 0.0  # a foot in the air is not held: the pelvis keeps its height
    free = solve(body, ch, FPS)
    assert free[-1, 0, 2] > joints[-1, 0, 2]


@pytest.mark.parametrize("family", FAMILIES)
def test_segments_start_and_end_in_the_neutral_stance(family):
    """Sequences join without jumps because every segment begins in the neutral stance and
    ends in it at the placement it reports."""
    body = subject_body(0, 2)
    fam = get_family(family)
    rng = np.random.default_rng(1)
    for _ in range(4):
        seg = fam.build(fam.sample(rng, body), body, FPS)
        first, last = seg.channels.take(slice(0, 1)), seg.channels.take(slice(-1, None))
        start, end = Channels.neutral(body, 1), Channels.neutral(body, 1).transformed(*seg.end)
        for a, b in ((first, start), (last, end)):
            j0, j1 = solve(body, a, FPS), solve(body, b, FPS)
            np.testing.assert_allclose(j0, j1, atol=2e-3)


def test_feet_actually_step_while_walking():
    clip = generate_clip(0, seed=0, families=["walk"])
    for foot in skeleton.FEET:
        travel = np.ptp(clip.joints[:, foot, :2], axis=0).max()
        assert travel > 1.0


def test_jump_is_ballistic_with_both_feet_off_the_ground():
    clip = next(c for c in clips_of("jump_in_place", 10) if params(c)["height"] > 0.15)
    rest = subject(clip)["ankle_height"]
    feet = clip.joints[:, list(skeleton.FEET), 2].astype(np.float64)
    airborne = (feet > rest + 0.12).all(1)
    assert airborne.sum() >= 3
    # Inside a flight, the pelvis falls with gravity: constant second difference of -g / fps^2.
    pz = clip.joints[:, skeleton.ROOT, 2].astype(np.float64)
    idx = np.flatnonzero(airborne)
    run = idx[: np.argmax(np.diff(np.append(idx, 10**9)) > 1) + 1]
    acc = np.diff(pz[run], 2) * FPS**2
    assert acc.size >= 1 and np.allclose(acc, -9.81, atol=0.5)


# --------------------------------------------------------------------------------------------
# Direction of travel and facing


def _travel_vs_facing(clip) -> float:
    j = clip.joints.astype(np.float64)
    d = j[-1, 0, :2] - j[0, 0, :2]
    face = np.asarray(facing_angle(j))
    mid = float(np.angle(np.exp(1j * face).mean()))
    return float(np.angle(np.exp(1j * (math.atan2(d[1], d[0]) - mid))))


def test_walk_travels_where_the_body_faces():
    for clip in clips_of("walk", 5) + clips_of("run", 3) + clips_of("crouch_walk", 2):
        j = clip.joints
        assert np.linalg.norm(j[-1, 0, :2] - j[0, 0, :2]) > 0.5
        assert abs(_travel_vs_facing(clip)) < math.radians(10), clip.source_id
        assert abs(yaw_change(j)) < math.radians(5)


def test_walk_backward_travels_opposite_the_facing():
    for clip in clips_of("walk_backward", 5):
        assert abs(abs(_travel_vs_facing(clip)) - math.pi) < math.radians(10), clip.source_id


def test_side_step_moves_to_the_named_side():
    for clip in clips_of("side_step", 6):
        sign = 1 if params(clip)["direction"] == "left" else -1
        assert abs(_travel_vs_facing(clip) - sign * math.pi / 2) < math.radians(15)


def test_turn_ends_facing_the_named_side_by_the_named_angle():
    for clip in clips_of("turn", 12):
        p = params(clip)
        sign = 1 if p["direction"] == "left" else -1
        change = math.degrees(yaw_change(clip.joints))
        assert sign * change > 0
        assert abs(abs(change) - p["angle_deg"]) < 10.0, (p, change)
        for text in clip.captions:
            for m in re.finditer(r"(\d+) degrees", text):
                assert abs(int(m.group(1)) - abs(change)) < 10.0, (text, change)
            assert (p["direction"] in text) or ("around" in text) or ("degrees" not in text)


def test_spin_turns_full_circles():
    for clip in clips_of("spin", 6):
        p = params(clip)
        sign = 1 if p["direction"] == "left" else -1
        change = math.degrees(yaw_change(clip.joints))
        assert abs(change - sign * 360 * p["turns"]) < 10.0


def test_arms_swing_opposite_the_legs():
    for clip in clips_of("walk", 4) + clips_of("run", 2):
        j = clip.joints.astype(np.float64)
        face = np.asarray(facing_angle(j))
        fwd = np.stack([np.cos(face), np.sin(face)], -1)
        legs = ((j[:, 3, :2] - j[:, 6, :2]) * fwd).sum(-1)
        arms = ((j[:, 11, :2] - j[:, 14, :2]) * fwd).sum(-1)
        assert np.corrcoef(legs, arms)[0, 1] < -0.6, clip.source_id


# --------------------------------------------------------------------------------------------
# Captions


@pytest.mark.parametrize(
    "family,key,always",
    [("wave", "side", True), ("kick", "side", True), ("side_step", "direction", True),
     ("lunge", "side", False), ("reach_forward", "which", False)],
)  # fmt: skip
def test_captions_name_the_right_side(family, key, always):
    for clip in clips_of(family, 10):
        side = params(clip)[key]
        for text in clip.captions:
            if side in ("left", "right"):
                other = "right" if side == "left" else "left"
                assert other not in text, text
                assert side in text or not always, text
            else:
                assert "left" not in text and "right" not in text, text


def test_punch_captions_follow_the_hand():
    for clip in clips_of("punch", 12):
        side = params(clip)["side"]
        for text in clip.captions:
            if side != "alternate":
                assert ("left" if side == "right" else "right") not in text, text


def test_caption_counts_match_the_motion():
    checks = [("walk", "steps", "steps"), ("clap", "count", "claps"), ("squat", "reps", "squats"),
              ("march_in_place", "steps", "steps"), ("jumping_jacks", "reps", "jumping jacks")]  # fmt: skip
    seen = 0
    for family, key, noun in checks:
        for clip in clips_of(family, 12):
            n = params(clip)[key]
            for text in clip.captions:
                for k in number_before(text, noun):
                    assert k == n, (text, n)
                    seen += 1
    assert seen > 5


def test_walk_speed_words_only_when_they_fit():
    for clip in clips_of("walk", 30) + clips_of("run", 30):
        v = params(clip)["speed"]
        for text in clip.captions:
            if re.search(r"\b(quickly|briskly|sprints|dashes|hurries|races)\b", text):
                assert v > 1.35 if clip.meta_dict["family"] == "walk" else v > 3.3, (text, v)
            if re.search(r"\b(slowly|strolls)\b", text):
                assert v < 1.0, (text, v)


def test_multi_segment_captions_join_the_segments():
    clip = next(c for c in generate_clips(40, seed=3) if len(clip_segments(c)) == 2)
    for text in clip.captions:
        assert "then" in text


def test_templates_per_family_and_both_groups_always_fit():
    rng = np.random.default_rng(0)
    body = subject_body(0, 0)
    for family in FAMILIES:
        assert len(cap.TRAIN[family]) + len(cap.RESERVED[family]) >= 10
        fam = get_family(family)
        for _ in range(200):
            p = fam.sample(rng, body)
            _, flags = cap.caption_fields(family, p, (1.0, 0.0, 0.0))
            assert any(t.fits(flags) for t in cap.TRAIN[family]), (family, flags)
            assert any(t.fits(flags) for t in cap.RESERVED[family]), (family, flags)


def test_imperative_conversion():
    assert cap._imperative("walks") == "walk"
    assert cap._imperative("reaches") == "reach"
    assert cap._imperative("side-steps") == "side-step"
    assert cap._imperative("does") == "do"
    assert cap._imperative("tiptoes") == "tiptoe"


# --------------------------------------------------------------------------------------------
# Splits


def test_split_fractions_from_the_hash():
    r = [splits.split_random(0, i) for i in range(5000)]
    for name, frac in splits.RANDOM_FRACTIONS:
        assert abs(r.count(name) / len(r) - frac) < 0.02
    ph = [splits.split_phrasing(0, i) for i in range(5000)]
    assert abs(ph.count("test") / len(ph) - 0.1) < 0.02


def test_phrasing_test_clips_use_only_reserved_templates():
    test_idx = [i for i in range(400) if splits.split_phrasing(0, i) == "test"][:12]
    train_idx = [i for i in range(60) if splits.split_phrasing(0, i) == "train"][:30]
    reserved = set().union(*RESERVED_TEMPLATES.values())
    for i in test_idx + train_idx:
        clip = generate_clip(i, seed=0)
        meta = clip.meta_dict
        ids = [t for per_caption in meta["caption_templates"] for t in per_caption]
        assert len(meta["caption_templates"]) == len(clip.captions)
        if meta["split_phrasing"] == "test":
            assert i in test_idx and ids and all(t in reserved for t in ids)
        else:
            assert not any(t in reserved for t in ids)


def test_split_param_marks_held_out_ranges():
    for clip in clips_of("walk", 25):
        held = params(clip)["speed"] > 1.5
        assert clip.meta_dict["split_param"] == ("test" if held else "train")
    for clip in clips_of("turn", 25):
        held = params(clip)["angle_deg"] > 150.0
        assert clip.meta_dict["split_param"] == ("test" if held else "train")
    fractions = [c.meta_dict["split_param"] == "test" for c in generate_clips(200, seed=2)]
    assert 0.1 < np.mean(fractions) < 0.6
    for clip in generate_clips(20, seed=2):
        assert clip.meta_dict["split_random"] in ("train", "val", "test")
