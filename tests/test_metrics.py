"""Metrics against values computed by hand."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.ndimage import uniform_filter1d
from scipy.spatial.transform import Rotation

from hvla_jax import metrics, skeleton

J = skeleton.NUM_JOINTS


def random_motion(t=8, batch=(), seed=0):
    """[*batch, t, 15, 3] random, non-planar joint positions (metres)."""
    rng = np.random.default_rng(seed)
    return rng.normal(0.0, 0.3, size=(*batch, t, J, 3)).astype(np.float32)


# --------------------------------------------------------------------------------------------
# MPJPE


def test_constant_offset_mpjpe_30mm_root_relative_zero():
    target = random_motion()
    pred = target + np.array([0.03, 0.0, 0.0], np.float32)
    assert float(metrics.mpjpe(pred, target)) == pytest.approx(30.0, abs=1e-3)
    assert float(metrics.mpjpe(pred, target, root_relative=True)) == pytest.approx(0.0, abs=1e-3)
    # A 3-4-5 offset: 50 mm.
    pred = target + np.array([0.03, 0.04, 0.0], np.float32)
    assert float(metrics.mpjpe(pred, target)) == pytest.approx(50.0, abs=1e-3)


def test_root_relative_counts_non_root_errors():
    target = random_motion()
    pred = target.copy()
    pred[..., skeleton.HEAD, 2] += 0.15  # one joint of 15 off by 150 mm
    assert float(metrics.mpjpe(pred, target)) == pytest.approx(10.0, abs=1e-3)
    assert float(metrics.mpjpe(pred, target, root_relative=True)) == pytest.approx(10.0, abs=1e-3)
    pred = target.copy()
    pred[..., skeleton.ROOT, 2] += 0.15  # moving the root shifts every other joint relative to it
    assert float(metrics.mpjpe(pred, target, root_relative=True)) == pytest.approx(140.0, abs=1e-2)


def test_mpjpe_masks_and_per_sequence():
    target = random_motion(t=4, batch=(2,))
    pred = target.copy()
    pred[0, 3] += np.array([1.0, 0.0, 0.0])  # a padded frame with a huge error
    pred[1] += np.array([0.0, 0.0, 0.01])  # 10 mm everywhere in sequence 1
    frame_mask = np.array([[1, 1, 1, 0], [1, 1, 1, 1]], bool)
    per_seq = metrics.mpjpe(pred, target, mask=frame_mask, reduce=False)
    np.testing.assert_allclose(np.asarray(per_seq), [0.0, 10.0], atol=1e-3)
    # Pooled over 3 + 4 valid frames: (0 * 3 + 10 * 4) / 7.
    assert float(metrics.mpjpe(pred, target, mask=frame_mask)) == pytest.approx(40 / 7, abs=1e-3)
    # Unmasked, the padded frame dominates sequence 0.
    assert float(metrics.mpjpe(pred, target, reduce=False)[0]) == pytest.approx(250.0, abs=1e-2)
    # Per-joint mask: only the head counts.
    joint_mask = np.zeros((2, 4, J), bool)
    joint_mask[..., skeleton.HEAD] = True
    pred2 = target.copy()
    pred2[..., skeleton.HEAD, 0] += 0.02
    assert float(metrics.mpjpe(pred2, target, mask=joint_mask)) == pytest.approx(20.0, abs=1e-3)
    # Nothing valid: 0, not NaN.
    assert float(metrics.mpjpe(pred, target, mask=np.zeros((2, 4)))) == 0.0


def test_mpjpe_shape_errors():
    with pytest.raises(ValueError, match="differ"):
        metrics.mpjpe(np.zeros((4, J, 3)), np.zeros((5, J, 3)))
    with pytest.raises(ValueError, match="mask"):
        metrics.mpjpe(np.zeros((4, J, 3)), np.zeros((4, J, 3)), mask=np.ones(3))


# --------------------------------------------------------------------------------------------
# PA-MPJPE


def test_similarity_copy_has_zero_pa_mpjpe():
    target = random_motion(t=5, batch=(3,))
    rots = Rotation.random(15, random_state=1).as_matrix().reshape(3, 5, 3, 3)
    scale = 1.7
    shift = np.array([0.5, -1.0, 0.2])
    # pred = (R target) * s + t, a different transform in every frame.
    pred = np.einsum("btij,btnj->btni", rots, target) * scale + shift
    assert float(metrics.mpjpe(pred, target)) > 100.0
    assert float(metrics.pa_mpjpe(pred, target)) == pytest.approx(0.0, abs=0.05)


def test_pa_mpjpe_does_not_reflect():
    """A mirror image is not a similarity transform: its PA-MPJPE must stay large."""
    target = random_motion(t=3)
    pred = target * np.array([1.0, -1.0, 1.0], np.float32)
    assert float(metrics.pa_mpjpe(pred, target)) > 50.0
    aligned = np.asarray(metrics.procrustes_align(pred, target))

    # Still a mirror image after alignment: the signed volume spanned by 3 bones flips sign.
    def vol(x):
        return np.linalg.det(x[..., 1:4, :] - x[..., :1, :])

    assert np.all(np.sign(vol(aligned)) == np.sign(vol(pred)))


def test_pa_mpjpe_noise_reduced_but_not_zero():
    target = random_motion(t=4)
    noise = np.random.default_rng(3).normal(0, 0.01, target.shape).astype(np.float32)
    pred = target + noise + 0.1
    pa = float(metrics.pa_mpjpe(pred, target))
    assert 0.0 < pa < float(metrics.mpjpe(pred, target))


def test_procrustes_degenerate_pred_is_finite():
    target = random_motion(t=1)[0]
    pred = np.zeros_like(target)
    aligned = np.asarray(metrics.procrustes_align(pred, target))
    np.testing.assert_allclose(aligned, np.broadcast_to(target.mean(0), target.shape), atol=1e-5)


# --------------------------------------------------------------------------------------------
# Velocity / acceleration


def test_known_displacement_velocity_and_acceleration():
    target = random_motion(t=3)
    pred = target.copy()
    pred[1, skeleton.ROOT, 0] += 0.01  # 1 cm on one joint in the middle frame
    fps = 10.0
    # Velocity error of that joint: 0.01 m * 10 / s = 100 mm/s in both frame pairs, 0 elsewhere.
    assert float(metrics.velocity_error(pred, target, fps)) == pytest.approx(100.0 / J, rel=1e-4)
    # Acceleration: |0 - 2 * 0.01 + 0| * 100 = 2 m/s^2 = 2000 mm/s^2 at one joint, one frame.
    assert float(metrics.acceleration_error(pred, target, fps)) == pytest.approx(
        2000.0 / J, rel=1e-4
    )
    # fps=1 gives per-frame units (mm/frame, mm/frame^2).
    assert float(metrics.velocity_error(pred, target, 1.0)) == pytest.approx(10.0 / J, rel=1e-4)
    assert float(metrics.acceleration_error(pred, target, 1.0)) == pytest.approx(20.0 / J, rel=1e-4)


def test_constant_offset_and_constant_velocity_have_no_higher_errors():
    target = random_motion(t=6)
    t = np.arange(6, dtype=np.float32)[:, None, None]
    pred_offset = target + 0.05
    pred_drift = target + t * np.array([0.01, 0.0, 0.0], np.float32)  # constant 0.2 m/s at 20 fps
    assert float(metrics.velocity_error(pred_offset, target, 20.0)) == pytest.approx(0, abs=1e-3)
    assert float(metrics.velocity_error(pred_drift, target, 20.0)) == pytest.approx(200, rel=1e-4)
    assert float(metrics.acceleration_error(pred_drift, target, 20.0)) == pytest.approx(0, abs=1e-2)


def test_velocity_mask_drops_pairs_touching_padding():
    target = random_motion(t=4)
    pred = target.copy()
    pred[3] += 1.0  # a padded last frame
    mask = np.array([1, 1, 1, 0])
    assert float(metrics.velocity_error(pred, target, 30.0, mask=mask)) == pytest.approx(
        0, abs=1e-3
    )
    assert float(metrics.acceleration_error(pred, target, 30.0, mask=mask)) == pytest.approx(
        0, abs=1e-3
    )
    assert float(metrics.velocity_error(pred, target, 30.0)) > 1000.0


def test_too_few_frames():
    x = np.zeros((2, J, 3))
    with pytest.raises(ValueError, match="3 frames"):
        metrics.acceleration_error(x, x, 20.0)
    with pytest.raises(ValueError, match="2 frames"):
        metrics.velocity_error(x[:1], x[:1], 20.0)


# --------------------------------------------------------------------------------------------
# Foot skating


def standing_with_feet(t, left_xy_speed=0.0, right_xy_speed=0.0, foot_z=0.0, fps=20.0):
    """[t, 15, 3]: body joints at 1 m height, feet at foot_z sliding along x at given speeds."""
    joints = np.zeros((t, J, 3), np.float32)
    joints[..., 2] = 1.0
    time = np.arange(t) / fps
    joints[:, skeleton.LEFT_FOOT] = np.stack(
        [left_xy_speed * time, np.full(t, 0.1), np.full(t, foot_z)], -1
    )
    joints[:, skeleton.RIGHT_FOOT] = np.stack(
        [right_xy_speed * time, np.full(t, -0.1), np.full(t, foot_z)], -1
    )
    return joints


def test_sliding_foot_on_ground_skates_at_its_speed():
    j = standing_with_feet(20, left_xy_speed=1.0, right_xy_speed=1.0)
    s = metrics.foot_skating(j, 20.0, floor=0.0)
    assert float(s.mean_speed) == pytest.approx(1000.0, rel=1e-4)
    assert float(s.weighted_speed) == pytest.approx(1000.0, rel=1e-4)
    assert float(s.ratio) == pytest.approx(1.0)
    # One foot sliding, one planted: speeds pooled over both feet, every pair still skates.
    j = standing_with_feet(20, left_xy_speed=1.0)
    s = metrics.foot_skating(j, 20.0, floor=0.0)
    assert float(s.mean_speed) == pytest.approx(500.0, rel=1e-4)
    assert float(s.ratio) == pytest.approx(1.0)


def test_slow_slide_has_speed_but_no_skating_ratio():
    j = standing_with_feet(20, left_xy_speed=0.2, right_xy_speed=0.2)  # below 0.5 m/s
    s = metrics.foot_skating(j, 20.0, floor=0.0)
    assert float(s.mean_speed) == pytest.approx(200.0, rel=1e-4)
    assert float(s.ratio) == 0.0


def test_lifted_foot_does_not_skate():
    j = standing_with_feet(20, left_xy_speed=1.0, right_xy_speed=1.0, foot_z=0.2)
    s = metrics.foot_skating(j, 20.0, floor=0.0)
    assert float(s.ratio) == 0.0
    assert float(s.mean_speed) == 0.0
    assert float(s.weighted_speed) == 0.0
    # Half-way to the threshold, the weight is 2 - sqrt(2).
    j = standing_with_feet(20, left_xy_speed=1.0, right_xy_speed=1.0, foot_z=0.025)
    s = metrics.foot_skating(j, 20.0, floor=0.0, height_thresh=0.05)
    assert float(s.weighted_speed) == pytest.approx(1000.0 * (2 - np.sqrt(2)), rel=1e-4)


def test_auto_floor_is_the_lowest_foot_height():
    # Ankles resting 8 cm up (a real floor at 0): with the auto floor they are in contact.
    j = standing_with_feet(20, left_xy_speed=1.0, right_xy_speed=1.0, foot_z=0.08)
    assert float(metrics.foot_skating(j, 20.0, floor=0.0).ratio) == 0.0
    assert float(metrics.foot_skating(j, 20.0).ratio) == pytest.approx(1.0)


def gmd_skating_ratio(joints, fps, thresh_height=0.05, thresh_vel=0.5, avg_window=5):
    """GMD's calculate_skating_ratio, re-written for our layout [B, T, J, 3] (z up)."""
    feet = joints[:, :, list(skeleton.FEET), :]  # [B, T, 2, 3]
    feet = feet - feet[..., 2].min(axis=(1, 2))[:, None, None, None] * np.array([0, 0, 1])
    vel = np.linalg.norm(feet[:, 1:, :, :2] - feet[:, :-1, :, :2], axis=-1) * fps
    vel_avg = uniform_filter1d(vel, axis=1, size=avg_window, mode="constant", origin=0)
    h = feet[..., 2]
    contact = (h[:, :-1] < thresh_height) & (h[:, 1:] < thresh_height)
    skating = contact & (vel > thresh_vel) & (vel_avg > thresh_vel)
    skating = skating.any(axis=-1)
    return skating.sum(axis=1) / skating.shape[1]


def test_skating_ratio_matches_gmd_reference():
    rng = np.random.default_rng(7)
    t = 40
    j = np.zeros((4, t, J, 3))
    # Feet random-walk horizontally with bursts; heights hop between ground and air.
    j[:, :, list(skeleton.FEET), :2] = np.cumsum(rng.normal(0, 0.03, (4, t, 2, 2)), axis=1)
    j[:, :, list(skeleton.FEET), 2] = rng.choice([0.0, 0.02, 0.04, 0.1], size=(4, t, 2))
    ref = gmd_skating_ratio(j, 20.0)
    ours = np.asarray(metrics.foot_skating(j, 20.0, reduce=False).ratio)
    np.testing.assert_allclose(ours, ref, atol=1e-6)
    assert 0.0 < ref.mean() < 1.0  # the data exercise both outcomes
    # Even window sizes are centred the same way as scipy's.
    ref4 = gmd_skating_ratio(j, 20.0, avg_window=4)
    ours4 = np.asarray(metrics.foot_skating(j, 20.0, avg_window=4, reduce=False).ratio)
    np.testing.assert_allclose(ours4, ref4, atol=1e-6)


def test_skating_mask():
    j = standing_with_feet(10, left_xy_speed=1.0, right_xy_speed=1.0)
    still = standing_with_feet(10)
    batch = np.stack([j, still])
    mask = np.ones((2, 10), bool)
    s = metrics.foot_skating(batch, 20.0, floor=0.0, mask=mask, reduce=False)
    np.testing.assert_allclose(np.asarray(s.mean_speed), [1000.0, 0.0], rtol=1e-4)
    # Pooled: 9 skating pairs of 18.
    assert float(metrics.foot_skating(batch, 20.0, floor=0.0).ratio) == pytest.approx(0.5)
    mask[1, 3:] = False  # the still clip is padded after 3 frames: 9 of 11 valid pairs skate
    assert float(metrics.foot_skating(batch, 20.0, floor=0.0, mask=mask).ratio) == pytest.approx(
        9 / 11
    )


def test_skating_of_a_zero_padded_clip_equals_the_clip_alone():
    rng = np.random.default_rng(3)
    j = np.zeros((30, J, 3))
    j[:, list(skeleton.FEET), :2] = np.cumsum(rng.normal(0, 0.03, (30, 2, 2)), axis=0)
    j[:, list(skeleton.FEET), 2] = 0.3 + rng.choice([0.0, 0.02, 0.1], size=(30, 2))
    padded = np.concatenate([j, np.zeros((10, J, 3))])[None]
    mask = (np.arange(40) < 30)[None]
    alone = metrics.foot_skating(j[None], 20.0, reduce=False)
    masked = metrics.foot_skating(padded, 20.0, mask=mask, reduce=False)
    for a, b in zip(alone, masked, strict=True):  # the padding sets no floor and no speed
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-6)
    assert float(alone.ratio[0]) > 0


# --------------------------------------------------------------------------------------------
# Ground penetration


def test_penetration_20mm():
    j = random_motion(t=5)
    j[..., 2] = -0.02
    p = metrics.ground_penetration(j)
    assert float(p.mean_depth) == pytest.approx(20.0, abs=1e-3)
    assert float(p.max_depth) == pytest.approx(20.0, abs=1e-3)
    assert float(p.frame_ratio) == 1.0


def test_penetration_mixed_frames():
    j = np.full((4, J, 3), 0.5, np.float32)
    j[2, 5, 2] = -0.05  # one joint 50 mm under in one of 4 frames
    j[2, 6, 2] = -0.01  # a shallower one in the same frame: the deepest counts
    p = metrics.ground_penetration(j)
    assert float(p.mean_depth) == pytest.approx(12.5, abs=1e-3)
    assert float(p.max_depth) == pytest.approx(50.0, abs=1e-3)
    assert float(p.frame_ratio) == pytest.approx(0.25)
    # A raised floor puts everything under it.
    assert float(metrics.ground_penetration(j, floor=0.6).frame_ratio) == 1.0
    above = np.full((4, J, 3), 0.5, np.float32)
    p = metrics.ground_penetration(above)
    assert float(p.mean_depth) == 0.0 and float(p.max_depth) == 0.0 and float(p.frame_ratio) == 0


# --------------------------------------------------------------------------------------------
# FID, diversity


def test_activation_statistics_by_hand():
    f = np.array([[0, 0], [2, 0], [0, 2], [2, 2]], float)
    mu, sigma = metrics.calculate_activation_statistics(f)
    np.testing.assert_allclose(mu, [1, 1])
    np.testing.assert_allclose(sigma, np.eye(2) * 4 / 3)  # unbiased: 4 / (n - 1)


@pytest.mark.parametrize("method", ["eigh", "sqrtm"])
def test_frechet_distance_closed_form(method):
    mu1, s1 = np.zeros(2), np.diag([1.0, 4.0])
    mu2, s2 = np.array([1.0, 2.0]), np.diag([4.0, 9.0])
    # |mu1 - mu2|^2 = 5; tr(S1 + S2) = 18; tr (S1 S2)^{1/2} = 2 + 6.
    assert metrics.frechet_distance(mu1, s1, mu2, s2, method=method) == pytest.approx(7.0)
    assert metrics.frechet_distance(mu1, s1, mu1, s1, method=method) == pytest.approx(0, abs=1e-9)


def test_frechet_methods_agree_on_full_covariances():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 6))
    b = rng.normal(size=(6, 6))
    s1, s2 = a @ a.T + 0.1 * np.eye(6), b @ b.T + 0.1 * np.eye(6)
    mu1, mu2 = rng.normal(size=6), rng.normal(size=6)
    d_eigh = metrics.frechet_distance(mu1, s1, mu2, s2, method="eigh")
    d_sqrtm = metrics.frechet_distance(mu1, s1, mu2, s2, method="sqrtm")
    assert d_eigh == pytest.approx(d_sqrtm, rel=1e-8)
    assert d_eigh > 0
    with pytest.raises(ValueError, match="method"):
        metrics.frechet_distance(mu1, s1, mu2, s2, method="svd")


def test_fid_identical_and_shifted_features():
    rng = np.random.default_rng(1)
    f = rng.normal(size=(500, 8))
    assert metrics.fid(f, f) == pytest.approx(0.0, abs=1e-6)
    # A shift by c in every dimension moves only the means: FID = D * c^2 exactly.
    assert metrics.fid(f, f + 0.5) == pytest.approx(8 * 0.25, rel=1e-6)
    # Fewer samples than dims (singular covariances) still gives a finite, non-negative value.
    small = rng.normal(size=(5, 16))
    d = metrics.fid(small, rng.normal(size=(6, 16)))
    assert np.isfinite(d) and d >= -1e-9
    with pytest.raises(ValueError, match="dims"):
        metrics.fid(f, f[:, :4])


def test_fid_of_sampled_gaussians_near_closed_form():
    rng = np.random.default_rng(2)
    n = 200_000
    a = rng.normal(size=(n, 2)) * np.array([1.0, 2.0])
    b = rng.normal(size=(n, 2)) * np.array([2.0, 3.0]) + np.array([1.0, 2.0])
    assert metrics.fid(a, b) == pytest.approx(7.0, abs=0.05)


def test_diversity_equidistant_points():
    # Scaled basis vectors: every pair of distinct points is sqrt(2) * 3 apart.
    f = np.eye(600) * 3.0
    assert float(metrics.diversity(f)) == pytest.approx(3.0 * np.sqrt(2.0), rel=1e-6)
    # S clipped to N // 2 for small N; still never pairs a point with itself.
    assert float(metrics.diversity(np.eye(5), rng=3)) == pytest.approx(np.sqrt(2.0), rel=1e-6)
    # Independent draws (Guo et al.'s code) can pair a point with itself, lowering the mean.
    assert float(metrics.diversity(np.eye(20), num_pairs=20, disjoint=False)) < np.sqrt(2.0)


def test_diversity_two_clusters():
    # Half the points at 0, half at (3, 4): pairs drawn at random across the whole set.
    f = np.concatenate([np.zeros((300, 2)), np.tile([3.0, 4.0], (300, 1))])
    # With S = N / 2 = 300 disjoint pairs the second subset is the complement of the first; the
    # mean distance is 5 * (fraction of pairs split across clusters), between 0 and 5.
    d = float(metrics.diversity(f, rng=jax.random.key(1)))
    assert 0.0 < d < 5.0
    # Two points only: the one pair is 5 apart.
    assert float(metrics.diversity(np.array([[0.0, 0.0], [3.0, 4.0]]))) == pytest.approx(5.0)
    with pytest.raises(ValueError):
        metrics.diversity(np.zeros((1, 3)))


# --------------------------------------------------------------------------------------------
# NaN padding


def test_nan_in_masked_padding_does_not_reach_any_metric():
    """Masked entries are left out of every mean: a NaN (or Inf) there, as a diverged
    simulation leaves in the frames after its termination, must not turn a result into NaN
    (``NaN * 0`` is NaN, so masking by a product is not enough)."""
    rng = np.random.default_rng(5)
    target = random_motion(t=8, batch=(2,), seed=5)
    pred = target + rng.normal(0, 0.02, target.shape).astype(np.float32)
    mask = np.ones((2, 8), bool)
    mask[1, 5:] = False
    bad = pred.copy()
    bad[1, 5:] = np.nan
    bad[1, 6, 3] = np.inf
    for fn in (metrics.mpjpe, metrics.pa_mpjpe):
        a, b = fn(pred, target, mask=mask), fn(bad, target, mask=mask)
        assert np.isfinite(float(b)), fn.__name__
        assert float(b) == pytest.approx(float(a), rel=1e-5), fn.__name__
    for fn in (metrics.velocity_error, metrics.acceleration_error):
        a, b = fn(pred, target, 20.0, mask=mask), fn(bad, target, 20.0, mask=mask)
        assert float(b) == pytest.approx(float(a), rel=1e-5), fn.__name__
    # per-joint masks too
    jmask = np.broadcast_to(mask[..., None], mask.shape + (J,))
    assert float(metrics.mpjpe(bad, target, mask=jmask)) == pytest.approx(
        float(metrics.mpjpe(pred, target, mask=mask)), rel=1e-5
    )
    for fn in (
        lambda j: metrics.foot_skating(j, 20.0, mask=mask, reduce=False),
        lambda j: metrics.ground_penetration(j, 0.0, mask=mask, reduce=False),
    ):
        for a, b in zip(fn(pred), fn(bad), strict=True):
            assert np.isfinite(np.asarray(b)).all()
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-6)


def test_rollouts_name_clip_indices_out_of_range_before_running():
    """MJX clamps an index past the end (it would track the last clip under clip 5's number);
    both rollouts and the replay refuse such ``clips`` before compiling or stepping anything."""
    from types import SimpleNamespace

    from hvla_jax.control import evaluate

    env = SimpleNamespace(references=SimpleNamespace(num_clips=3))
    for fn in (evaluate.rollout_mjx, evaluate.rollout_mujoco):
        for clips in ([5], [0, 3], [-1], [1.0], [], [[0]]):
            with pytest.raises(ValueError, match=r"clips: expected .* clip indices in 0\.\.2"):
                fn(env, None, clips)
    with pytest.raises(ValueError, match="clips: expected"):
        evaluate.reference_metrics(env, [3])
    np.testing.assert_array_equal(evaluate._clip_indices(env.references, None), [0, 1, 2])
    np.testing.assert_array_equal(evaluate._clip_indices(env.references, (2, 0)), [2, 0])


# --------------------------------------------------------------------------------------------
# jit and NumPy input


def test_metrics_jit():
    target = jnp.asarray(random_motion(t=6, batch=(2,)))
    pred = target + 0.01
    f = jax.jit(metrics.mpjpe, static_argnames=("root_relative", "reduce"))
    assert float(f(pred, target)) == pytest.approx(10 * np.sqrt(3), rel=1e-4)
    g = jax.jit(metrics.pa_mpjpe)
    assert float(g(pred, target)) == pytest.approx(0.0, abs=0.05)
    v = jax.jit(metrics.velocity_error)
    assert float(v(pred, target, 20.0)) == pytest.approx(0.0, abs=1e-3)
    a = jax.jit(metrics.acceleration_error)
    assert float(a(pred, target, 20.0)) == pytest.approx(0.0, abs=0.1)  # float32 round-off
    s = jax.jit(metrics.foot_skating, static_argnames=("floor", "avg_window", "feet", "reduce"))
    out = s(target, 20.0)
    assert out.ratio.shape == ()
    p = jax.jit(metrics.ground_penetration)(target)
    assert p.max_depth.shape == ()
    d = jax.jit(metrics.diversity, static_argnames=("num_pairs", "disjoint"))
    assert float(d(jnp.eye(10), rng=jax.random.key(0))) == pytest.approx(np.sqrt(2), rel=1e-6)
