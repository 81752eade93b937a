import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hvla_jax import clip as C
from hvla_jax.errors import MotionDataError


def test_clip_is_a_pytree_with_joints_as_the_only_leaf(walk_joints):
    c = C.make_clip(walk_joints, 20, captions=["a person walks"], meta={"family": "walk"})
    leaves = jax.tree_util.tree_leaves(c)
    assert len(leaves) == 1 and leaves[0].shape == (120, 15, 3)
    doubled = jax.tree_util.tree_map(lambda x: x * 2, c)
    assert doubled.captions == ("a person walks",) and doubled.meta_dict == {"family": "walk"}
    out = jax.jit(lambda c: c.replace(joints=c.joints + 1))(c)
    np.testing.assert_allclose(out.joints, walk_joints + 1, atol=1e-6)
    assert c.duration == pytest.approx(119 / 20)


def test_canonicalize_puts_root_at_origin_facing_plus_x(walk_joints):
    assert abs(float(C.facing_angle(walk_joints[0]))) > 0.5  # the fixture starts turned
    out, (yaw, offset) = C.canonicalize(walk_joints, return_transform=True)
    np.testing.assert_allclose(out[0, 0, :2], 0.0, atol=1e-6)
    assert out[0, 0, 2] == pytest.approx(walk_joints[0, 0, 2])  # height kept
    assert abs(float(C.facing_angle(out[0]))) < 1e-5
    back = C.uncanonicalize(out, yaw, offset)
    np.testing.assert_allclose(back, walk_joints, atol=1e-5)
    # Lengths and heights are unchanged by a rigid planar motion.
    np.testing.assert_allclose(
        np.linalg.norm(out[:, 3] - out[:, 2], axis=-1),
        np.linalg.norm(walk_joints[:, 3] - walk_joints[:, 2], axis=-1),
        atol=1e-5,
    )


def test_canonicalize_numpy_and_jax_agree(walk_joints):
    a = C.canonicalize(walk_joints)
    b = jax.jit(C.canonicalize)(jnp.asarray(walk_joints))
    assert isinstance(a, np.ndarray) and isinstance(b, jax.Array)
    np.testing.assert_allclose(a, np.asarray(b), atol=1e-5)


def test_facing_angle_of_a_turned_pose():
    from tests.conftest import REST_POSE

    for yaw in (-2.5, -1.0, 0.0, 0.4, 3.0):
        turned = C.rotate_z(REST_POSE, yaw)
        assert float(C.facing_angle(turned)) == pytest.approx(yaw, abs=1e-5)


def test_resample_keeps_the_span_and_interpolates_linearly():
    t = np.arange(31) / 30.0  # 1 s at 30 fps
    joints = np.zeros((31, 15, 3), np.float32)
    joints[..., 0] = 2.0 * t[:, None]  # moves at 2 m/s
    out = C.resample(joints, 30.0, 20.0)
    assert out.shape == (21, 15, 3)
    np.testing.assert_allclose(out[:, 0, 0], 2.0 * np.arange(21) / 20.0, atol=1e-6)
    up = C.resample(joints, 30.0, 60.0)
    assert up.shape == (61, 15, 3)
    np.testing.assert_allclose(up[:, 3, 0], 2.0 * np.arange(61) / 60.0, atol=1e-6)
    assert C.num_resampled_frames(100, 120.0, 20.0) == 17
    c = C.resample_clip(C.make_clip(joints, 30.0, captions=["x"]), 20.0)
    assert c.fps == 20.0 and c.num_frames == 21 and c.captions == ("x",)


@pytest.mark.parametrize(
    "joints, fps, match",
    [
        (np.zeros((10, 14, 3)), 20, "expected 15 joints, got 14"),
        (np.zeros((10, 15)), 20, r"expected shape \[T, 15, 3\]"),
        (np.zeros((0, 15, 3)), 20, "at least 2 frames, got 0"),
        (np.zeros((1, 15, 3)), 20, "at least 2 frames, got 1"),
        (np.full((4, 15, 3), np.nan), 20, "non-finite values \\(NaN\\)"),
        (np.full((4, 15, 3), np.inf), 20, "non-finite values \\(Inf\\)"),
        (np.full((4, 15, 3), 5e4), 20, "expected metres"),
        (np.zeros((4, 15, 3)), None, "missing frame rate"),
        (np.zeros((4, 15, 3)), 0, "absurd frame rate"),
        (np.zeros((4, 15, 3)), -30, "absurd frame rate"),
        (np.zeros((4, 15, 3)), 1e6, "absurd frame rate"),
        (np.zeros((4, 15, 3)), float("nan"), "absurd frame rate"),
        (np.zeros((4, 15, 3)), "fast", "expected a number"),
    ],
)
def test_bad_clips_name_the_file_and_the_problem(joints, fps, match):
    with pytest.raises(MotionDataError, match=match) as e:
        C.make_clip(joints, fps, path="data/clip_7.npy")
    assert str(e.value).startswith("data/clip_7.npy")


def test_bad_captions_and_quality():
    j = np.zeros((4, 15, 3))
    with pytest.raises(MotionDataError, match="caption 1 is empty"):
        C.make_clip(j, 20, captions=["ok", "  "], path="f.npy")
    with pytest.raises(MotionDataError, match="quality"):
        C.make_clip(j, 20, quality="great")
