import json

import numpy as np
import pytest

from hvla_jax import skeleton as S


def test_parts_cover_every_joint_once_in_token_order():
    flat = sorted(j for part in S.PART_JOINTS for j in part)
    assert flat == list(range(S.NUM_JOINTS))
    assert S.PART_NAMES == ("left_leg", "right_leg", "torso", "left_arm", "right_arm")
    assert [S.JOINT_NAMES[j] for j in S.PART_JOINTS[2]] == ["pelvis", "spine", "head"]
    assert all(S.PART_OF_JOINT[j] == p for p, js in enumerate(S.PART_JOINTS) for j in js)


def test_parents_form_a_tree_rooted_at_pelvis():
    assert S.PARENTS[S.ROOT] == -1
    for j, p in enumerate(S.PARENTS):
        if j != S.ROOT:
            assert 0 <= p < j  # parents come first: a single forward pass does FK
    assert len(S.BONES) == S.NUM_JOINTS - 1


def test_mirror_swaps_sides_and_is_an_involution():
    m = np.array(S.MIRROR)
    assert (m[m] == np.arange(S.NUM_JOINTS)).all()
    assert S.JOINT_NAMES[S.MIRROR[S.JOINT_INDEX["left_wrist"]]] == "right_wrist"
    assert S.MIRROR[S.ROOT] == S.ROOT


def test_smpl_maps_pick_the_right_indices():
    # HumanML3D new_joints: spine3 is 9, head 15, left wrist 20.
    idx = S.SMPL22.indices()
    assert idx[S.JOINT_INDEX["spine"]] == 9
    assert idx[S.JOINT_INDEX["head"]] == 15
    assert idx[S.JOINT_INDEX["left_wrist"]] == 20
    assert idx[S.JOINT_INDEX["right_ankle"]] == 8
    # SMPL-H / SMPL-X share the body joints' indices.
    np.testing.assert_array_equal(S.SMPLH.indices(), idx)
    np.testing.assert_array_equal(S.SMPLX.indices(), idx)
    assert len(S.SMPLH_JOINTS) == 52 and len(S.SMPLX_JOINTS) == 55
    src = np.arange(52 * 3, dtype=np.float32).reshape(52, 3)
    assert S.SMPLH.select(src).shape == (15, 3)
    np.testing.assert_array_equal(S.SMPLH.select(src)[8], src[15])


def test_bvh_map_detection_prefers_the_highest_spine_and_strips_namespaces():
    lafan = (
        "Hips LeftUpLeg LeftLeg LeftFoot RightUpLeg RightLeg RightFoot Spine Spine1 Spine2 Neck "
        "Head LeftShoulder LeftArm LeftForeArm LeftHand RightShoulder RightArm RightForeArm "
        "RightHand"
    ).split()
    assert S.detect_bvh_map(lafan).name == "lafan1_bvh"
    cmu = [n for n in lafan if n != "Spine2"] + ["LowerBack", "Neck1"]  # no Spine2 in CMU
    assert S.detect_bvh_map(cmu).name == "cmu_bvh"
    mixamo = ["mixamorig:" + n for n in lafan]
    assert S.detect_bvh_map(mixamo).joints["spine"] == "Spine2"
    with pytest.raises(ValueError, match="missing"):
        S.detect_bvh_map(["Hips", "Spine"])


def test_user_map_from_json(tmp_path):
    joints = {n: f"J_{n}" for n in S.JOINT_NAMES}
    p = tmp_path / "rig.json"
    p.write_text(json.dumps(joints))
    m = S.get_skeleton_map(str(p))
    assert m.joints["head"] == "J_head"
    bad = dict(joints)
    del bad["head"]
    p.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"rig.json.*missing \['head'\]"):
        S.load_skeleton_map(p)
    with pytest.raises(ValueError, match="unknown skeleton map"):
        S.get_skeleton_map("no_such_rig")


def test_bone_lengths(walk_joints):
    lengths = S.bone_lengths(walk_joints)
    assert lengths.shape == (walk_joints.shape[0], 14)
    assert (lengths > 0.05).all()


def test_user_map_with_name_and_joints_names_the_file_on_errors(tmp_path):
    names = [f"j{k}" for k in range(15)]
    joints = dict(zip(S.JOINT_NAMES, names, strict=True))
    p = tmp_path / "idx.json"
    p.write_text(json.dumps({"name": "idx", "joints": joints, "source_joints": names}))
    assert S.load_skeleton_map(p).indices().tolist() == list(range(15))
    p.write_text(json.dumps({"name": "idx", "joints": {**joints, "head": "nope"},
                             "source_joints": names}))  # fmt: skip
    with pytest.raises(ValueError, match=r"idx.json: .*\['nope'\] not among its source_joints"):
        S.load_skeleton_map(p)
    for bad in (["pelvis", "Hips"], "Hips", {"pelvis": 3}):
        p.write_text(json.dumps({"joints": bad}))
        with pytest.raises(ValueError, match=r'idx.json: "joints" must be an object'):
            S.load_skeleton_map(p)
    p.write_text(json.dumps({"joints": joints, "source_joints": "j0 j1"}))
    with pytest.raises(ValueError, match=r'idx.json: "source_joints" must be a list'):
        S.load_skeleton_map(p)
    del joints["head"]
    p.write_text(json.dumps({"joints": joints}))
    with pytest.raises(ValueError, match=r"idx.json: .*missing \['head'\]"):
        S.load_skeleton_map(p)
