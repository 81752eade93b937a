"""The 15-joint skeleton shared by humans and humanoids, its 5 parts, and maps from other skeletons.

This module is the only place that names joints. Everything else asks it for indices.

Conventions: positions in metres, z up, x forward, y to the subject's left (right-handed).

Joint order (index: name, parent)::

    0 pelvis          -1     7 spine (SMPL spine3)  0
    1 left_hip         0     8 head                 7
    2 left_knee        1     9 left_shoulder        7
    3 left_ankle       2    10 left_elbow           9
    4 right_hip        0    11 left_wrist          10
    5 right_knee       4    12 right_shoulder       7
    6 right_ankle      5    13 right_elbow         12
                            14 right_wrist         13

Body parts, in token order: left_leg, right_leg, torso (which also carries the root trajectory),
left_arm, right_arm.

Adding a map from another skeleton
----------------------------------
A :class:`SkeletonMap` names, for each of our 15 joints, the source joint it is read from::

    MY_RIG = SkeletonMap(
        name="my_rig",
        joints={"pelvis": "Root", "left_hip": "L_Thigh", ..., "right_wrist": "R_Hand"},
    )

For index-based sources (``.npy``/``.npz`` arrays) also give ``source_joints``, the source's full
joint order, so names become indices (``MY_RIG.indices()``). Pass the map to a reader
(``read_bvh(path, skeleton_map=MY_RIG)``), or write the same ``joints`` dictionary as a JSON file
and give it to the CLI with ``--joint-map FILE`` (see :func:`load_skeleton_map`). BVH files whose
joint names match a built-in map are recognised automatically by :func:`detect_bvh_map`.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping, Sequence

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "left_knee",
    "left_ankle",
    "right_hip",
    "right_knee",
    "right_ankle",
    "spine",
    "head",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
)
NUM_JOINTS = len(JOINT_NAMES)
JOINT_INDEX: Mapping[str, int] = {n: i for i, n in enumerate(JOINT_NAMES)}

PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 7, 9, 10, 7, 12, 13)

PART_NAMES: tuple[str, ...] = ("left_leg", "right_leg", "torso", "left_arm", "right_arm")
NUM_PARTS = len(PART_NAMES)
PART_JOINTS: tuple[tuple[int, ...], ...] = (
    (1, 2, 3),  # left leg: hip, knee, ankle
    (4, 5, 6),  # right leg
    (0, 7, 8),  # torso: pelvis, spine, head (+ root trajectory)
    (9, 10, 11),  # left arm: shoulder, elbow, wrist
    (12, 13, 14),  # right arm
)
PART_OF_JOINT: tuple[int, ...] = tuple(
    next(p for p, js in enumerate(PART_JOINTS) if j in js) for j in range(NUM_JOINTS)
)

ROOT = JOINT_INDEX["pelvis"]
LEFT_FOOT = JOINT_INDEX["left_ankle"]
RIGHT_FOOT = JOINT_INDEX["right_ankle"]
FEET = (LEFT_FOOT, RIGHT_FOOT)
LEFT_HAND = JOINT_INDEX["left_wrist"]
RIGHT_HAND = JOINT_INDEX["right_wrist"]
HEAD = JOINT_INDEX["head"]
# Pairs used to find which way the body faces (left minus right points to the subject's left).
FACING_PAIRS = (
    (JOINT_INDEX["left_hip"], JOINT_INDEX["right_hip"]),
    (JOINT_INDEX["left_shoulder"], JOINT_INDEX["right_shoulder"]),
)
# Left/right mirror permutation of joint indices.
MIRROR: tuple[int, ...] = tuple(
    JOINT_INDEX[n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")]
    for n in JOINT_NAMES
)
BONES: tuple[tuple[int, int], ...] = tuple((p, c) for c, p in enumerate(PARENTS) if p >= 0)


def part_index(name: str) -> int:
    """Index of a body part in token order; raises ValueError naming the valid parts."""
    if name not in PART_NAMES:
        raise ValueError(f"unknown body part {name!r}; expected one of {', '.join(PART_NAMES)}")
    return PART_NAMES.index(name)


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    """Lengths of the 14 bones (child order of BONES). joints: [..., 15, 3] -> [..., 14]."""
    joints = np.asarray(joints)
    p = np.array([b[0] for b in BONES])
    c = np.array([b[1] for b in BONES])
    return np.linalg.norm(joints[..., c, :] - joints[..., p, :], axis=-1)


@dataclasses.dataclass(frozen=True)
class SkeletonMap:
    """Where each of our 15 joints comes from in another skeleton.

    name: a short identifier.
    joints: our joint name -> source joint name (all 15 required).
    source_joints: the source's joint order, for array formats read by index (optional).
    """

    name: str
    joints: Mapping[str, str]
    source_joints: tuple[str, ...] | None = None

    def __post_init__(self):
        missing = [j for j in JOINT_NAMES if j not in self.joints]
        extra = [j for j in self.joints if j not in JOINT_INDEX]
        if missing or extra:
            raise ValueError(
                f"skeleton map {self.name!r}: every one of our 15 joints must be mapped; "
                f"missing {missing}, unknown {extra}; our joints are {', '.join(JOINT_NAMES)}"
            )
        if self.source_joints is not None:
            absent = [s for s in self.joints.values() if s not in self.source_joints]
            if absent:
                raise ValueError(
                    f"skeleton map {self.name!r}: {absent} not among its source_joints"
                )

    def indices(self) -> np.ndarray:
        """[15] indices into ``source_joints`` (index-based sources)."""
        if self.source_joints is None:
            raise ValueError(f"skeleton map {self.name!r} has no source_joints order")
        return np.array([self.source_joints.index(self.joints[j]) for j in JOINT_NAMES])

    def source_names(self) -> tuple[str, ...]:
        """Source joint name for each of our joints, in our order."""
        return tuple(self.joints[j] for j in JOINT_NAMES)

    def select(self, source_positions: np.ndarray) -> np.ndarray:
        """Pick our joints out of an index-ordered source array [..., J_src, 3] -> [..., 15, 3]."""
        src = np.asarray(source_positions)
        n = len(self.source_joints or ())
        if src.shape[-2] < n:
            raise ValueError(
                f"skeleton map {self.name!r} expects at least {n} source joints, "
                f"got {src.shape[-2]}"
            )
        return src[..., self.indices(), :]


# SMPL body joints; SMPL-H (52) and SMPL-X (55) share these first 22 in the same order.
SMPL22_JOINTS: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
)  # fmt: skip
_HAND = ("index1", "index2", "index3", "middle1", "middle2", "middle3", "pinky1", "pinky2",
         "pinky3", "ring1", "ring2", "ring3", "thumb1", "thumb2", "thumb3")  # fmt: skip
SMPL24_JOINTS = SMPL22_JOINTS + ("left_hand", "right_hand")
SMPLH_JOINTS = (
    SMPL22_JOINTS + tuple(f"left_{h}" for h in _HAND) + tuple(f"right_{h}" for h in _HAND)
)
SMPLX_JOINTS = (
    SMPL22_JOINTS
    + ("jaw", "left_eye_smplhf", "right_eye_smplhf")
    + tuple(f"left_{h}" for h in _HAND)
    + tuple(f"right_{h}" for h in _HAND)
)

_SMPL_TO_OURS = {
    "pelvis": "pelvis", "left_hip": "left_hip", "left_knee": "left_knee",
    "left_ankle": "left_ankle", "right_hip": "right_hip", "right_knee": "right_knee",
    "right_ankle": "right_ankle", "spine": "spine3", "head": "head",
    "left_shoulder": "left_shoulder", "left_elbow": "left_elbow", "left_wrist": "left_wrist",
    "right_shoulder": "right_shoulder", "right_elbow": "right_elbow", "right_wrist": "right_wrist",
}  # fmt: skip

SMPL22 = SkeletonMap("smpl22", _SMPL_TO_OURS, SMPL22_JOINTS)  # HumanML3D new_joints order
SMPL24 = SkeletonMap("smpl24", _SMPL_TO_OURS, SMPL24_JOINTS)
SMPLH = SkeletonMap("smplh", _SMPL_TO_OURS, SMPLH_JOINTS)
SMPLX = SkeletonMap("smplx", _SMPL_TO_OURS, SMPLX_JOINTS)


def _bvh_map(name: str, spine: str, **overrides: str) -> SkeletonMap:
    joints = {
        "pelvis": "Hips", "left_hip": "LeftUpLeg", "left_knee": "LeftLeg",
        "left_ankle": "LeftFoot", "right_hip": "RightUpLeg", "right_knee": "RightLeg",
        "right_ankle": "RightFoot", "spine": spine, "head": "Head", "left_shoulder": "LeftArm",
        "left_elbow": "LeftForeArm", "left_wrist": "LeftHand", "right_shoulder": "RightArm",
        "right_elbow": "RightForeArm", "right_wrist": "RightHand",
    }  # fmt: skip
    joints.update(overrides)
    return SkeletonMap(name, joints)


# CMU mocap as BVH (cgspeed conversion): Hips, LowerBack, Spine, Spine1, Neck, Neck1, Head, ...
CMU_BVH = _bvh_map("cmu_bvh", spine="Spine1")
# LAFAN1 (Ubisoft): Hips, Spine, Spine1, Spine2, Neck, Head, LeftShoulder, LeftArm, ...
LAFAN1_BVH = _bvh_map("lafan1_bvh", spine="Spine2")
# Mixamo rigs: the same names after the "mixamorig:" prefix is stripped; Spine, Spine1, Spine2.
MIXAMO_BVH = _bvh_map("mixamo_bvh", spine="Spine2")
# Rigs with a single spine joint above the hips.
SIMPLE_BVH = _bvh_map("simple_bvh", spine="Spine")

BUILTIN_MAPS: Mapping[str, SkeletonMap] = {
    m.name: m for m in (SMPL22, SMPL24, SMPLH, SMPLX, CMU_BVH, LAFAN1_BVH, MIXAMO_BVH, SIMPLE_BVH)
}
# Order in which BVH maps are tried: the one naming the highest spine joint present wins.
_BVH_PREFERENCE = (LAFAN1_BVH, CMU_BVH, SIMPLE_BVH)


def strip_namespace(name: str) -> str:
    """'mixamorig:LeftArm' -> 'LeftArm'; 'mixamorig_LeftArm' -> 'LeftArm'."""
    name = name.split(":")[-1]
    if name.lower().startswith("mixamorig") and "_" in name:
        name = name.split("_", 1)[1]
    return name


def detect_bvh_map(joint_names: Sequence[str]) -> SkeletonMap:
    """Pick the built-in map whose source names all occur in a BVH's joints (namespaces ignored).

    Raises ValueError listing what is missing for the closest map.
    """
    present = {strip_namespace(n) for n in joint_names}
    best, best_missing = None, None
    for m in _BVH_PREFERENCE:
        missing = [s for s in m.source_names() if s not in present]
        if not missing:
            return m
        if best_missing is None or len(missing) < len(best_missing):
            best, best_missing = m, missing
    raise ValueError(
        f"no built-in skeleton map fits these joints (closest: {best.name}, missing "
        f"{best_missing}); pass a map with --joint-map FILE (a JSON object from our 15 joint "
        f"names to yours)"
    )


def load_skeleton_map(path: str | os.PathLike) -> SkeletonMap:
    """Read a JSON map file.

    Either ``{"pelvis": "Hips", ...}`` (all 15 of our joints) or
    ``{"name": ..., "joints": {...}, "source_joints": [...]}`` for index-based sources.
    """
    try:
        with open(path) as f:
            obj = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: cannot read skeleton map JSON: {e}") from None
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: expected a JSON object mapping our joint names to yours")
    try:
        if "joints" not in obj:
            return SkeletonMap(
                os.path.basename(str(path)), {str(k): str(v) for k, v in obj.items()}
            )
        joints, src = obj["joints"], obj.get("source_joints")
        if not isinstance(joints, dict) or not all(isinstance(v, str) for v in joints.values()):
            raise ValueError(
                f'"joints" must be an object from our joint names to yours (names as '
                f"strings), got {json.dumps(joints)[:80]}"
            )
        if src is not None and (
            not isinstance(src, list) or not all(isinstance(n, str) for n in src)
        ):
            raise ValueError(
                f'"source_joints" must be a list of joint names, got {json.dumps(src)[:80]}'
            )
        return SkeletonMap(
            str(obj.get("name", os.path.basename(str(path)))),
            dict(joints),
            tuple(src) if src is not None else None,
        )
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def get_skeleton_map(name_or_path: str) -> SkeletonMap:
    """A built-in map by name, or a JSON map file by path."""
    if name_or_path in BUILTIN_MAPS:
        return BUILTIN_MAPS[name_or_path]
    if os.path.exists(name_or_path):
        return load_skeleton_map(name_or_path)
    raise ValueError(
        f"unknown skeleton map {name_or_path!r}: neither a built-in "
        f"({', '.join(BUILTIN_MAPS)}) nor an existing JSON file"
    )
