import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hvla_jax import clip as C
from hvla_jax import features as F
from hvla_jax import skeleton as S
from tests.conftest import REST_POSE, turning_walk


def test_layout():
    assert F.FEATURE_DIM == sum(F.PART_DIMS) == 93
    assert len(F.FEATURE_NAMES) == F.FEATURE_DIM
    torso = F.FEATURE_NAMES[F.PART_SLICES[2]]
    assert torso[:4] == ("root.yaw_rate", "root.vel_x", "root.vel_y", "root.height")
    assert F.FEATURE_NAMES[F.PART_SLICES[0]][-1] == "left_foot.contact"
    # each part's slice only names that part's joints (besides the root channels)
    for p, js in enumerate(S.PART_JOINTS):
        names = {S.JOINT_NAMES[j] for j in js}
        for n in F.FEATURE_NAMES[F.PART_SLICES[p]]:
            joint = n.split(".")[0]
            assert joint in names or joint in ("root", "left_foot", "right_foot")


@pytest.mark.parametrize("fps", [20.0, 30.0])
def test_round_trip_under_0_1_mm(walk_joints, fps):
    canon = C.canonicalize(walk_joints)
    feats = F.extract_features(canon, fps)
    assert feats.shape == (walk_joints.shape[0], 93) and feats.dtype == np.float32
    back = np.asarray(F.recover_joints(feats, fps))
    assert np.abs(back - canon).max() < 1e-4


def test_features_ignore_where_the_clip_starts_and_faces(walk_joints):
    moved = C.rotate_z(walk_joints, 1.1) + np.array([3.0, -7.0, 0.0], np.float32)
    np.testing.assert_allclose(
        F.extract_features(walk_joints, 20.0), F.extract_features(moved, 20.0), atol=2e-4
    )


def test_recover_gives_the_canonical_clip_from_a_non_canonical_one(walk_joints):
    back = np.asarray(F.recover_joints(F.extract_features(walk_joints, 20.0), 20.0))
    assert np.abs(back - C.canonicalize(walk_joints)).max() < 1e-4


def test_root_channels_have_physical_units():
    joints = turning_walk(num_frames=80, fps=20.0)
    f = F.extract_features(joints, 20.0)
    torso = f[:, F.PART_SLICES[2]]
    np.testing.assert_allclose(torso[:-1, 0], 0.6, atol=1e-3)  # yaw rate rad/s
    speed = np.linalg.norm(torso[1:-1, 1:3], axis=-1)
    np.testing.assert_allclose(speed, 1.2, atol=0.05)  # m/s along the path
    assert (torso[:, 1] > 1.0).all()  # moving forward in its own heading frame
    np.testing.assert_allclose(torso[:, 3], joints[:, S.ROOT, 2], atol=1e-6)


def test_foot_contacts():
    T = 20
    j = np.repeat(REST_POSE[None], T, 0).copy()
    j[:, S.RIGHT_FOOT, 0] = np.linspace(0, 1.9, T)  # right foot slides at 2 m/s
    j[10:, S.LEFT_FOOT, 2] = 0.4  # left foot lifted in the second half
    c = F.foot_contacts(j, 20.0)
    assert c.shape == (T, 2)
    assert (c[:9, 0] == 1).all() and (c[10:, 0] == 0).all()
    assert (c[:, 1] == 0).all()


def test_jit_and_batch_recover(walk_joints):
    f = jax.jit(F.extract_features, static_argnums=1)(jnp.asarray(walk_joints), 20.0)
    np.testing.assert_allclose(np.asarray(f), F.extract_features(walk_joints, 20.0), atol=1e-4)
    batch = jnp.stack([f, f])
    out = jax.jit(F.recover_joints, static_argnums=1)(batch, 20.0)
    assert out.shape == (2, 120, 15, 3)


def test_parts_split_join_stack():
    f = np.random.default_rng(0).normal(size=(7, 93)).astype(np.float32)
    parts = F.split_parts(f)
    assert [p.shape[-1] for p in parts] == list(F.PART_DIMS)
    np.testing.assert_array_equal(F.join_parts(parts), f)
    st = F.stack_parts(f)
    assert st.shape == (7, 5, 19)
    np.testing.assert_array_equal(F.unstack_parts(st), f)
    assert float((np.asarray(st) * (1 - np.asarray(F.part_mask()))).__abs__().max()) == 0.0
    with pytest.raises(ValueError, match="part left_arm: expected width 18"):
        F.join_parts([parts[0], parts[1], parts[2], parts[0], parts[4]])


def test_bad_shapes():
    with pytest.raises(ValueError, match=r"expected \[T, 15, 3\]"):
        F.extract_features(np.zeros((5, 22, 3)), 20.0)
    with pytest.raises(ValueError, match="at least 2 frames"):
        F.extract_features(np.zeros((1, 15, 3)), 20.0)


def test_stats_normalise_to_zero_mean_unit_std():
    rng = np.random.default_rng(1)
    arrays = [rng.normal(3.0, 2.0, size=(n, 93)) for n in (50, 70, 30)]
    st = F.compute_stats(arrays)
    assert st.count == 150
    allf = np.concatenate(arrays)
    np.testing.assert_allclose(st.mean, allf.mean(0), atol=1e-5)
    np.testing.assert_allclose(st.std, allf.std(0), rtol=1e-4)
    z = np.asarray(F.normalize(allf, st))
    np.testing.assert_allclose(z.mean(0), 0, atol=1e-4)
    np.testing.assert_allclose(z.std(0), 1, atol=1e-3)
    np.testing.assert_allclose(np.asarray(F.denormalize(z, st)), allf, atol=1e-4)
    const = F.compute_stats([np.ones((10, 93))])
    assert (const.std == F.MIN_STD).all()
    with pytest.raises(ValueError, match="zero frames"):
        F.compute_stats([])
