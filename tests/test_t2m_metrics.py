"""Text-to-motion and conditional-task metrics on hand-made embeddings and motions."""

from __future__ import annotations

import numpy as np
import pytest

from hvla_jax import skeleton, tasks
from hvla_jax.eval import t2m
from tests.conftest import turning_walk


def _unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


# ---------------------------------------------------------------------------- R-precision


def test_r_precision_is_one_when_text_equals_motion():
    e = _unit(np.random.default_rng(0).normal(size=(96, 16)))
    for query in ("motion", "text"):
        np.testing.assert_allclose(t2m.r_precision(e, e, query=query), [1.0, 1.0, 1.0])


def test_r_precision_of_collapsed_embeddings_is_exactly_chance():
    # ties count at their expected value: identical embeddings earn k/32, not a free hit
    e = np.ones((64, 8))
    np.testing.assert_allclose(t2m.r_precision(e, e), [1 / 32, 2 / 32, 3 / 32])


def test_r_precision_of_unrelated_embeddings_is_near_chance():
    r = np.random.default_rng(1)
    t, m = r.normal(size=(3200, 16)), r.normal(size=(3200, 16))
    top = t2m.r_precision(t, m)
    assert abs(top[0] - 1 / 32) < 0.01 and abs(top[2] - 3 / 32) < 0.02


def test_r_precision_counts_ranks_on_a_hand_made_batch():
    # 1-D: text i at i, motion i at i + 0.6: each motion's nearest caption is the next one
    # (0.4 away), its own second (0.6); the last motion has no next caption, so it hits.
    t = np.arange(32.0)[:, None]
    m = t + 0.6
    np.testing.assert_allclose(t2m.r_precision(t, m, query="motion"), [1 / 32, 1.0, 1.0])
    # captions ranking motions: motion i-1 (0.4 away) beats motion i (0.6) except for i = 0
    np.testing.assert_allclose(t2m.r_precision(t, m, query="text"), [1 / 32, 1.0, 1.0])


def test_mm_dist_and_matching_metrics():
    t = np.zeros((64, 3))
    m = np.zeros((64, 3))
    m[:, 0] = 2.0
    assert t2m.mm_dist(t, m) == pytest.approx(2.0)
    d = t2m.matching_metrics(t, m, rng=0)
    assert set(d) == {"r_precision_top1", "r_precision_top2", "r_precision_top3", "mm_dist"}
    assert d["mm_dist"] == pytest.approx(2.0)


# ---------------------------------------------------------------------------- FID, diversity


def test_fid_of_a_mean_shift_is_its_squared_norm():
    x = np.random.default_rng(2).normal(size=(500, 6))
    shift = np.array([0.3, -0.4, 0, 0, 0, 0])
    assert t2m.fid(x, x) == pytest.approx(0.0, abs=1e-8)
    assert t2m.fid(x, x + shift) == pytest.approx(0.25, rel=1e-6)


def test_diversity_scales_with_the_embeddings_and_is_zero_for_one_point():
    x = np.random.default_rng(3).normal(size=(700, 8))
    assert t2m.diversity(np.ones((10, 4))) == 0.0
    assert t2m.diversity(2 * x, rng=5) == pytest.approx(2 * t2m.diversity(x, rng=5), rel=1e-5)
    # standard normal in 8-d: E|a - b| = sqrt(2) * E|N(0, I_8)| ~ 3.9
    assert 3.6 < t2m.diversity(x) < 4.2


def test_multimodality():
    e = np.zeros((5, 4, 3))
    assert t2m.multimodality(e) == 0.0
    two = np.zeros((7, 2, 3))
    two[:, 1, 2] = 1.5  # two generations 1.5 apart: every pair is that pair
    assert t2m.multimodality(two) == pytest.approx(1.5)


def test_fid_noise_floor_is_small_but_positive_for_one_distribution():
    x = np.random.default_rng(4).normal(size=(400, 4))
    floor = t2m.fid_noise_floor(x, repeats=10)
    assert 0 < floor.mean < 0.2 and floor.n == 10
    # the floor is of N/2 against N/2: a perfect generator's FID of N against N sits near
    # half of it, so a FID of N against N is compared with the halves FID, not the floor
    rng = np.random.default_rng(5)
    perfect = [rng.normal(size=x.shape) for _ in range(10)]  # another draw of the same law
    full = np.mean([t2m.fid(x, g) for g in perfect])
    assert full < 0.7 * floor.mean
    halves = t2m.fid_noise_floor(x, gen=perfect, repeats=10)
    assert abs(halves.mean - floor.mean) < 3 * max(halves.ci95, floor.ci95)
    # the same halves with and without gen: gen = the real rows gives the floor exactly
    assert t2m.fid_noise_floor(x, gen=x, repeats=10).mean == floor.mean
    shifted = t2m.fid_noise_floor(x, gen=x + 0.5, repeats=10)
    assert shifted.mean > floor.mean + 4 * 0.25 * 0.9  # 4 dims x 0.5^2, less sampling slack
    with pytest.raises(ValueError, match="gen: 3 arrays for 10 repeats"):
        t2m.fid_noise_floor(x, gen=perfect[:3], repeats=10)
    with pytest.raises(ValueError, match=r"gen: each array must have emb's shape \[400, 4\]"):
        t2m.fid_noise_floor(x, gen=x[:10], repeats=10)


# ---------------------------------------------------------------------------- repeats and CIs


def test_confidence_interval_formula():
    est = t2m.confidence_interval([1.0, 2.0, 3.0])
    assert est.mean == 2.0 and est.n == 3
    assert est.ci95 == pytest.approx(1.96 * np.sqrt(2 / 3) / np.sqrt(3))
    assert t2m.confidence_interval([5.0]).ci95 == 0.0
    assert "±" in str(est)


def test_confidence_intervals_shrink_with_more_repeats():
    r = np.random.default_rng(5)
    text = _unit(r.normal(size=(320, 8)))
    real = _unit(r.normal(size=(320, 8)))
    gens = [_unit(text + 0.8 * r.normal(size=text.shape)) for _ in range(80)]
    few = t2m.evaluate_t2m(text, gens[:5], real, repeats=5)
    many = t2m.evaluate_t2m(text, gens, real, repeats=80)
    for k in ("fid", "diversity", "r_precision_top1", "mm_dist"):
        assert many[k].ci95 < few[k].ci95, k
        assert many[k].ci95 > 0
    # the estimate itself is stable: both within a few CIs of each other
    assert abs(many["r_precision_top1"].mean - few["r_precision_top1"].mean) < 0.05


def test_evaluate_t2m_with_real_motion_as_the_generation():
    r = np.random.default_rng(6)
    text = _unit(r.normal(size=(128, 8)))
    motion = _unit(text + 0.1 * r.normal(size=text.shape))
    out = t2m.evaluate_t2m(text, motion, motion, mm_emb=np.stack([motion[:10]] * 3, 1), repeats=4)
    assert out["fid"].mean == pytest.approx(0.0, abs=1e-8)  # the same set: no variation
    assert out["r_precision_top1"].mean > 0.9
    assert out["multimodality"].mean == pytest.approx(0.0, abs=1e-7)


# ---------------------------------------------------------------------------- bad input


def test_bad_embedding_input_names_the_argument():
    e = np.zeros((64, 8))
    with pytest.raises(ValueError, match="text_emb and motion_emb"):
        t2m.r_precision(e, e[:40])
    with pytest.raises(ValueError, match="batch_size = 32"):
        t2m.r_precision(e[:20], e[:20])
    with pytest.raises(ValueError, match="motion_emb: expected embeddings"):
        t2m.mm_dist(e, np.zeros(64))
    bad = e.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="text_emb: holds NaN"):
        t2m.r_precision(bad, e)
    with pytest.raises(ValueError, match="query"):
        t2m.r_precision(e, e, query="both")
    with pytest.raises(ValueError, match="gen_emb: 3 arrays for 5 repeats"):
        t2m.evaluate_t2m(e, [e] * 3, e, repeats=5)
    with pytest.raises(ValueError, match=r"gen_emb\[0\] has shape"):
        t2m.evaluate_t2m(e, [e[:40]], e, repeats=1)
    with pytest.raises(ValueError, match="real_emb: need at least 2"):
        t2m.fid(e[:1], e)
    with pytest.raises(ValueError, match="emb: need >= 1 caption and >= 2 generations"):
        t2m.multimodality(np.zeros((3, 1, 4)))
    with pytest.raises(ValueError, match=r"draws\[1\]"):
        t2m.summarize([{"a": 1.0}, {"b": 2.0}])
    # one JAX array is one set for every repeat, as a NumPy one (it was read as 64 sets)
    import jax.numpy as jnp

    real = np.random.default_rng(1).normal(size=(64, 8))
    shared = t2m.evaluate_t2m(real, jnp.asarray(real), real, repeats=4)
    assert shared["fid"].n == 4 and shared["fid"].mean == pytest.approx(0.0, abs=1e-8)
    from hvla_jax import metrics

    with pytest.raises(ValueError, match="features_b: expected features"):
        metrics.fid(real, real[:1])
    assert float(metrics.diversity(real, 10, np.int64(3))) == float(metrics.diversity(real, 10, 3))


# ---------------------------------------------------------------------------- conditional tasks


@pytest.fixture(scope="module")
def walk():
    return turning_walk(80).astype(np.float64)


def test_trajectory_error(walk):
    track = tasks.compute_tracks(walk, 4)
    np.testing.assert_allclose(t2m.trajectory_error([walk], [track[0]], "root"), [0.0], atol=1e-3)
    # the root track is relative to its frame-0 ground point, heights absolute: 10 cm higher
    # is 100 mm off; a planar shift of the whole clip is no error at all
    higher = walk + np.array([0.0, 0.0, 0.1])
    assert t2m.trajectory_error([higher], [track[0]], "root")[0] == pytest.approx(100.0, rel=1e-4)
    shifted = walk + np.array([0.3, -0.2, 0.0])
    np.testing.assert_allclose(t2m.trajectory_error([shifted], [track[0]]), [0.0], atol=1e-3)
    # a drift that grows along the clip: the mean of 0, 2, ..., 38 mm over the 20 steps
    drift = walk.copy()
    drift[:, :, 0] += np.arange(80)[:, None] * 0.0005
    assert t2m.trajectory_error([drift], [track[0]])[0] == pytest.approx(19.0, rel=1e-3)
    # hand tracks are relative to the pelvis: moving the whole body does not move them
    err = t2m.trajectory_error([higher], [track[1]], "left hand")
    np.testing.assert_allclose(err, [0.0], atol=1e-3)
    with pytest.raises(ValueError, match=r"generated\[0\] spans 20 token steps"):
        t2m.trajectory_error([walk], [track[0][:10]], "root")
    with pytest.raises(ValueError, match="joint"):
        t2m.trajectory_error([walk], [track[0]], "left foot")
    with pytest.raises(ValueError, match="generated and tracks"):
        t2m.trajectory_error([walk, walk], [track[0]])


def test_duration_error():
    err = t2m.duration_error([40, 60, np.zeros((70, 15, 3))], [50, 60, 60], fps=20.0)
    np.testing.assert_allclose(err.frames, [10, 0, 10])
    np.testing.assert_allclose(err.seconds, [0.5, 0.0, 0.5])
    with pytest.raises(ValueError, match="generated_frames and target_frames"):
        t2m.duration_error([40], [50, 60], fps=20.0)


def test_state_error(walk):
    poses = walk[[0, -1]]
    np.testing.assert_allclose(t2m.state_error([walk], [poses], [[0, -1]]), [0.0], atol=1e-9)
    off = poses + np.array([0.0, 0.0, 0.01])  # 1 cm higher
    assert t2m.state_error([walk], [off], [[0, -1]])[0] == pytest.approx(10.0)
    assert t2m.state_error([walk], [off], [[0, -1]], root_relative=True)[0] == pytest.approx(
        0.0, abs=1e-9
    )
    # one pose [15, 3] for the first frame
    assert t2m.state_error([walk], [walk[0]], [0])[0] == pytest.approx(0.0)
    with pytest.raises(ValueError, match=r"frames\[0\]: \[80\] out of range"):
        t2m.state_error([walk], [walk[0]], [80])
    with pytest.raises(ValueError, match=r"frames\[0\]: 1 frame indices for 2 poses"):
        t2m.state_error([walk], [poses], [[0]])


def test_heading_aligned_state_error_ignores_where_the_body_faces(walk):
    from hvla_jax.clip import rotate_z

    root = walk[-1, skeleton.ROOT]
    turned = rotate_z(walk[-1] - root, np.deg2rad(30.0)) + root + np.array([0.5, -0.2, 0.0])
    # a <State> token holds the pose, not its heading: the same pose turned 30 degrees is exact
    assert t2m.state_error([walk], [turned], [-1], heading_aligned=True)[0] == pytest.approx(
        0.0, abs=1e-6
    )
    assert t2m.state_error([walk], [turned], [-1], root_relative=True)[0] > 50.0
    # but the pose itself still counts: one joint 15 cm higher is 10 mm over 15 joints
    raised = turned.copy()
    raised[skeleton.NUM_JOINTS - 1, 2] += 0.15
    assert t2m.state_error([walk], [raised], [-1], heading_aligned=True)[0] == pytest.approx(
        10.0, abs=1e-6
    )


class _JointStatsEvaluator:
    """A stand-in for the trained evaluator (unit test only): motion embedded as its mean pose
    and length, text as a fixed random vector per caption."""

    fps = 20.0

    def embed_motion(self, joints):
        return np.stack([np.r_[np.mean(j, 0).ravel(), len(j) / 100.0] for j in joints])

    def embed_text(self, texts):
        return np.stack([np.random.default_rng(sum(map(ord, t))).normal(size=46) for t in texts])


def test_tables_report_multimodality_and_the_models_own_duration_error():
    from hvla_jax import shipped
    from hvla_jax.eval import t2m_tables
    from hvla_jax.lm.runner import load_lm
    from hvla_jax.tokenizer import api
    from hvla_jax.tokenizer.runner import load_tokenizer

    lm, tok = load_lm(shipped.path("lm")), load_tokenizer(shipped.path("tokenizer"))
    captions = ["a person walks forward", "a person waves", "a person jumps", "a person turns"]
    lengths = [24 + 4 * (i % 5) + i % 3 for i in range(32)]  # not all whole tokens
    held = t2m_tables.HeldOut([turning_walk(n) for n in lengths],
                              [captions[i % 4] for i in range(32)], 20.0)  # fmt: skip
    res = t2m_tables.run_tables({"m": (lm, tok)}, _JointStatsEvaluator(), held, tiers=("D", "T"),
                                repeats=2, batch=32, mm_captions=4, mm_generations=8,
                                progress=lambda m: None)  # fmt: skip
    mm = res["m"]["D"]["multimodality"]
    assert np.isfinite(mm["mean"]) and mm["mean"] > 0
    assert "multimodality" not in res["m"]["T"]
    assert np.isfinite(res["m"]["T"]["duration_error_frames"]["mean"])
    # forced lengths (as `hvla generate --time` decodes): the asked duration in whole tokens
    clip_tokens = api.encode_many(tok, held.joints)
    gen, conds = t2m_tables.generate_for_tier(lm, tok, held, clip_tokens, "T", seed=0, batch=32,
                                              time_length="forced")  # fmt: skip
    assert [len(g) for g in gen] == [4 * t.shape[0] for t in clip_tokens]
    assert [c["frames"] for c in conds] == lengths


def test_completion_mpjpe_reads_only_the_completed_parts(walk):
    gen = walk.copy()
    left_arm = list(skeleton.PART_JOINTS[skeleton.PART_NAMES.index("left_arm")])
    gen[:, left_arm, 1] += 0.02
    assert t2m.completion_mpjpe([gen], [walk], "left arm")[0] == pytest.approx(20.0)
    assert t2m.completion_mpjpe([gen], [walk], "left_arm")[0] == pytest.approx(20.0)
    assert t2m.completion_mpjpe([gen], [walk], "legs")[0] == pytest.approx(0.0)
    # "left arm and left leg": 3 of its 6 joints are 20 mm off
    assert t2m.completion_mpjpe([gen], [walk], "left arm and left leg")[0] == pytest.approx(10.0)
    with pytest.raises(ValueError, match="parts: unknown"):
        t2m.completion_mpjpe([gen], [walk], "tail")
    with pytest.raises(ValueError, match="differ in length"):
        t2m.completion_mpjpe([gen[:40]], [walk], "legs")


def test_the_tiers_score_a_completed_torso_with_its_trajectory(walk):
    # the torso's tokens carry the root trajectory: scored root-relative, a torso that walks
    # 1 m off course (and whose pelvis is 0 by construction) looked 1/3 better than it was
    from hvla_jax.eval import t2m_tables

    held = t2m_tables.HeldOut([walk, walk], ["a", "b"], 20.0)
    drift = walk.copy()
    drift[:, :, 0] += np.linspace(0.0, 1.0, len(walk))[:, None]  # the whole body drifts 1 m
    spine = walk.copy()
    torso = list(skeleton.PART_JOINTS[skeleton.PART_NAMES.index("torso")])
    spine[:, [j for j in torso if j != skeleton.ROOT], 2] += 0.03  # spine and head 30 mm off
    torso_err = t2m_tables.conditional_metric(
        "A", [drift, spine], [{"part": "torso"}, {"part": "torso"}], held
    )["completion_mpjpe_mm"]
    want = (500.0 + 30.0 * (len(torso) - 1) / len(torso)) / 2  # the drift's mean, the spine's
    assert torso_err == pytest.approx(want, rel=1e-6)
    # a limb is still scored relative to the root: the drift alone costs it nothing
    one = t2m_tables.HeldOut([walk], ["a"], 20.0)
    arm = t2m_tables.conditional_metric("A", [drift], [{"part": "left arm"}], one)
    assert arm["completion_mpjpe_mm"] == pytest.approx(0.0, abs=1e-6)


def test_t2m_warns_when_held_out_clips_are_evaluator_training_clips(tmp_path, capsys):
    import argparse
    import types

    from hvla_jax import eval_commands
    from hvla_jax.cli import main

    ds = str(tmp_path / "ds")
    assert main(["data", "synth", "--num-clips", "24", "--seed", "1", "--out", ds,
                 "--workers", "1"]) == 0  # fmt: skip
    from data_pipelines.dataset import MotionDataset

    data = MotionDataset(ds)
    test, train = data.indices("test", "split_random"), data.indices("train", "split_random")
    ev = types.SimpleNamespace(cfg=types.SimpleNamespace(split="train", split_key="split_random"))
    args = argparse.Namespace(data=ds, split="test", split_key="split_random")
    capsys.readouterr()
    eval_commands._warn_if_evaluator_trained_on(args, ev, test)
    assert capsys.readouterr().err == ""
    args.split = "train"
    eval_commands._warn_if_evaluator_trained_on(args, ev, train[:5])
    assert "5 of the 5 clips of --split train" in capsys.readouterr().err


def test_a_clip_shorter_than_two_frames_is_refused_by_name(walk):
    with pytest.raises(ValueError, match=r"generated\[1\]: need at least 2 frames, got 1"):
        t2m.completion_mpjpe([walk, walk[:1]], [walk, walk[:1]], "legs")
    with pytest.raises(ValueError, match=r"generated\[0\]: expected \[T, 15, 3\]"):
        t2m.state_error([walk[:, :10]], [walk[0]], [0])


def test_t2m_refuses_a_negative_guidance_before_loading_anything(tmp_path, capsys):
    from hvla_jax.cli import main

    nowhere = str(tmp_path / "nowhere")
    assert main(["eval", "t2m", "--evaluator", nowhere, "--data", nowhere, "--model",
                 f"m={nowhere}:{nowhere}", "--guidance", "-0.5", "--out", nowhere]) == 2  # fmt: skip
    assert "--guidance -0.5: expected a weight of at least 0" in capsys.readouterr().err
    assert main(["eval", "t2m", "--evaluator", nowhere, "--data", nowhere, "--model",
                 f"m={nowhere}:{nowhere}", "--guidance", "3", "--guidance-steps", "-2",
                 "--out", nowhere]) == 2  # fmt: skip
    assert "--guidance-steps -2: expected >= 0" in capsys.readouterr().err


def test_guidance_steps_count_the_open_tag_and_whole_token_steps():
    import types

    from hvla_jax.lm.generation import guidance_tokens
    from hvla_jax.vocab import Vocabulary

    lm = types.SimpleNamespace(vocab=Vocabulary(text_size=100, num_parts=5))
    assert guidance_tokens(lm, "motion", 0) == 0  # every token
    assert guidance_tokens(lm, "motion", 2) == 1 + 2 * 5
    assert guidance_tokens(lm, "track", 4) == 1 + 4 * 3
    with pytest.raises(ValueError, match="guidance_steps -1"):
        guidance_tokens(lm, "motion", -1)
    with pytest.raises(ValueError, match="not 'caption'"):
        guidance_tokens(lm, "caption", 1)


def test_track_tiers_prompt_the_root_trajectory_and_score_the_generated_one():
    """Tr and D+Tr: the prompt holds the clip's root track, the answer has its token steps
    (one per track point) and the condition error is the generated root's distance from it."""
    from hvla_jax import shipped
    from hvla_jax.eval import t2m_tables
    from hvla_jax.lm.runner import load_lm
    from hvla_jax.tokenizer import api
    from hvla_jax.tokenizer.runner import load_tokenizer

    lm, tok = load_lm(shipped.path("lm")), load_tokenizer(shipped.path("tokenizer"))
    held = t2m_tables.HeldOut([turning_walk(n) for n in (40, 57, 64)],
                              ["a person walks and turns"] * 3, 20.0)  # fmt: skip
    clip_tokens = api.encode_many(tok, held.joints)
    for tier in ("Tr", "D+Tr"):
        gen, conds = t2m_tables.generate_for_tier(lm, tok, held, clip_tokens, tier, seed=0)
        assert [len(g) for g in gen] == [4 * t.shape[0] for t in clip_tokens]
        for c, j in zip(conds, held.joints, strict=True):
            np.testing.assert_array_equal(c["track"], tasks.compute_tracks(j, 4)[0])
        err = t2m_tables.conditional_metric(tier, gen, conds, held)["trajectory_error_mm"]
        assert np.isfinite(err) and err > 0
    # the metric itself: the real motion scores 0, one shifted 10 cm up 100 mm
    real = [np.asarray(api.decode(tok, t)) for t in clip_tokens]
    conds = [{"track": tasks.compute_tracks(r, 4)[0], "frames_per_token": 4} for r in real]
    assert t2m_tables.conditional_metric("Tr", real, conds, held)[
        "trajectory_error_mm"
    ] == pytest.approx(0.0, abs=1e-6)
    up = [r + np.array([0.0, 0.0, 0.1]) for r in real]
    assert t2m_tables.conditional_metric("Tr", up, conds, held)[
        "trajectory_error_mm"
    ] == pytest.approx(100.0, rel=1e-5)
