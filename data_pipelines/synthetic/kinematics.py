"""Pose channels and their solution into 15 joint positions (forward kinematics + two-bone IK).

A motion is described per frame by :class:`Channels`: where the pelvis is and how it is turned,
how the chest and head are turned relative to it, where the ankles should be (world) and where
the wrists should be (relative to the shoulders, in the chest frame). :func:`solve` turns that
into joints by rigid offsets (hips, chest, head, shoulders) and analytic two-bone IK for each limb
(hip-knee-ankle, shoulder-elbow-wrist), so every bone keeps its exact length and a planted ankle
target is reached exactly. Where a leg could not reach its ankle target the pelvis is lowered
(smoothly) instead of moving the foot.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from data_pipelines.synthetic import timing
from data_pipelines.synthetic.body import MAX_REACH, Body

LEFT, RIGHT = 0, 1
SIDES = (1, -1)  # lateral sign of the left and right limb


# --------------------------------------------------------------------------------------------
# Rotations (batched over frames)


def rot_x(a: np.ndarray) -> np.ndarray:
    """[n] -> [n, 3, 3] rotation about +x (positive tilts +z toward -y)."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], -1).reshape(a.shape + (3, 3))


def rot_y(a: np.ndarray) -> np.ndarray:
    """[n] -> [n, 3, 3] rotation about +y (positive tilts +z toward +x: leaning forward)."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(a.shape + (3, 3))


def rot_z(a: np.ndarray) -> np.ndarray:
    """[n] -> [n, 3, 3] rotation about +z (positive turns left)."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(a.shape + (3, 3))


def rotate_xy(xy: np.ndarray, angle: float) -> np.ndarray:
    """Rotate 2-D points [..., 2] by a scalar angle."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], -1)


# --------------------------------------------------------------------------------------------
# Channels


@dataclasses.dataclass
class Channels:
    """Per-frame controls of one body over n frames (angles in radians).

    pelvis: [n, 3] pelvis joint position.
    yaw: [n] heading about +z; the body faces (cos yaw, sin yaw).
    tilt: [n, 2] pelvis pitch (forward +) and roll (+ raises the left hip).
    spine: [n, 3] chest relative to pelvis: bend forward +, bend left +, twist left +.
    head: [n, 2] head relative to chest: pitch (look down +), yaw (look left +).
    ankles: [n, 2, 3] ankle targets (left, right).
    wrists: [n, 2, 3] wrist targets relative to each shoulder, in the chest frame.
    elbows: [n, 2, 3] directions the elbows bend toward (IK pole), in the chest frame.
    contact: [n, 2] 1 where a foot bears weight (its ankle target must be reached exactly, by
    lowering the pelvis if need be), 0 where it is in the air (out of reach: the leg stretches
    toward it instead).

    While a family builds a segment, positions are in the segment's frame: the start stance
    centred at the origin on the ground, facing +x.
    """

    pelvis: np.ndarray
    yaw: np.ndarray
    tilt: np.ndarray
    spine: np.ndarray
    head: np.ndarray
    ankles: np.ndarray
    wrists: np.ndarray
    elbows: np.ndarray
    contact: np.ndarray

    @property
    def n(self) -> int:
        return len(self.yaw)

    @staticmethod
    def neutral(body: Body, n: int) -> Channels:
        """Standing still at the origin facing +x, arms relaxed: the pose every segment starts
        and ends in (shifted and turned)."""
        ankles = np.zeros((n, 2, 3))
        ankles[:, LEFT] = (0.0, body.stance_w, body.ankle_h)
        ankles[:, RIGHT] = (0.0, -body.stance_w, body.ankle_h)
        wr, el = rest_arms(body, n)
        return Channels(
            pelvis=np.tile([0.0, 0.0, body.stand_z], (n, 1)),
            yaw=np.zeros(n),
            tilt=np.zeros((n, 2)),
            spine=np.zeros((n, 3)),
            head=np.zeros((n, 2)),
            ankles=ankles,
            wrists=wr,
            elbows=el,
            contact=np.ones((n, 2)),
        )

    def transformed(self, x: float, y: float, yaw: float) -> Channels:
        """The channels moved from the segment frame to a world placement (turn, then shift)."""
        out = dataclasses.replace(self)
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        off = np.array([x, y, 0.0])
        out.pelvis = self.pelvis @ rot.T + off
        out.ankles = self.ankles @ rot.T + off
        out.yaw = self.yaw + yaw
        return out

    @staticmethod
    def concat(parts: list[Channels]) -> Channels:
        fields = [f.name for f in dataclasses.fields(Channels)]
        return Channels(**{f: np.concatenate([getattr(p, f) for p in parts], 0) for f in fields})

    def take(self, idx: np.ndarray | slice) -> Channels:
        fields = [f.name for f in dataclasses.fields(Channels)]
        return Channels(**{f: getattr(self, f)[idx] for f in fields})


# --------------------------------------------------------------------------------------------
# Arms


def arm_pose(
    body: Body,
    side: int,
    flex: np.ndarray | float,
    abd: np.ndarray | float,
    twist: np.ndarray | float,
    elbow: np.ndarray | float,
    n: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Wrist target and elbow pole (chest frame, relative to the shoulder) from arm angles.

    side: +1 left, -1 right. flex raises the arm forward (90 deg: pointing forward, 180: up);
    abd raises it sideways (90 deg: out to the side); twist turns the upper arm about its own axis
    (with the arm out to the side, 90 deg makes the bent forearm point up); elbow bends the
    forearm (0: straight). Angles broadcast to [n]. Returns ([n, 3], [n, 3]).
    """
    shape = np.broadcast(flex, abd, twist, elbow).shape
    n = n if n is not None else (shape[0] if shape else 1)
    flex, abd, twist, elbow = (
        np.broadcast_to(np.asarray(a, np.float64), (n,)) for a in (flex, abd, twist, elbow)
    )
    r = rot_y(-flex) @ rot_x(side * abd) @ rot_z(side * twist)
    upper = -r[:, :, 2]
    bend = r[:, :, 0]
    fore = np.cos(elbow)[:, None] * upper + np.sin(elbow)[:, None] * bend
    elbow_pos = body.upper_arm * upper
    return elbow_pos + body.forearm * fore, elbow_pos


# Relaxed arms: hanging with the elbows a little bent, hands slightly out from the thighs.
REST_ABD = 0.12
REST_ELBOW = 0.22


def rest_arms(body: Body, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Relaxed arms for both sides: wrists [n, 2, 3] and poles [n, 2, 3]."""
    wrists, poles = np.zeros((n, 2, 3)), np.zeros((n, 2, 3))
    for k, s in enumerate(SIDES):
        wrists[:, k], poles[:, k] = arm_pose(body, s, 0.0, REST_ABD, 0.0, REST_ELBOW, n)
    return wrists, poles


# --------------------------------------------------------------------------------------------
# Solving


def pelvis_rotation(yaw: np.ndarray, tilt: np.ndarray) -> np.ndarray:
    """[n] yaw, [n, 2] (pitch, roll) -> [n, 3, 3] pelvis frame (columns: forward, left, up)."""
    return rot_z(yaw) @ rot_y(tilt[:, 0]) @ rot_x(tilt[:, 1])


def hip_offsets(body: Body, rot_p: np.ndarray) -> np.ndarray:
    """Pelvis -> hip vectors in the world for frames [n, 3, 3] -> [n, 2, 3]."""
    offs = np.stack([body.hip_offset(1), body.hip_offset(-1)])  # [2, 3]
    return np.einsum("nij,kj->nki", rot_p, offs)


def hip_positions(body: Body, pelvis: np.ndarray, yaw: np.ndarray, tilt: np.ndarray) -> np.ndarray:
    """Hip joints [n, 2, 3] for a pelvis path [n, 3] and orientation."""
    return pelvis[:, None, :] + hip_offsets(body, pelvis_rotation(yaw, tilt))


def max_pelvis_z(
    body: Body,
    ankles: np.ndarray,
    pelvis_xy: np.ndarray,
    yaw: np.ndarray,
    tilt: np.ndarray,
    reach: float = MAX_REACH,
    per_leg: bool = False,
) -> np.ndarray:
    """Highest pelvis height [n] at which both legs reach their ankle targets [n, 2, 3] with at
    most ``reach`` of full extension ([n, 2], one per leg, with per_leg). (Moving the pelvis up
    or down does not move the hips sideways, so this is exact in one step.)"""
    off = hip_offsets(body, pelvis_rotation(yaw, tilt))
    hip_xy = pelvis_xy[:, None, :] + off[..., :2]
    horiz2 = ((hip_xy - ankles[..., :2]) ** 2).sum(-1)
    lim = (reach * body.leg) ** 2
    vert = np.sqrt(np.maximum(lim - horiz2, 1e-4 * lim))
    z = ankles[..., 2] + vert - off[..., 2]
    return z if per_leg else z.min(-1)


def two_bone_ik(
    root: np.ndarray, target: np.ndarray, l1: float, l2: float, pole: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Middle and end joints of a two-bone chain: root, target, pole [..., 3] -> ([..., 3], [..., 3]).

    The end lands on the target when it is within reach (otherwise as near as the chain allows,
    along the same line); the middle joint bends toward the pole direction. Bone lengths are
    exactly l1 and l2.
    """
    d = target - root
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / np.maximum(dist, 1e-9)
    dc = np.clip(dist, abs(l1 - l2) + 1e-4, (l1 + l2) * (1.0 - 1e-7))
    cos_a = np.clip((l1 * l1 + dc * dc - l2 * l2) / (2.0 * l1 * dc), -1.0, 1.0)
    sin_a = np.sqrt(1.0 - cos_a * cos_a)
    p = pole - (pole * u).sum(-1, keepdims=True) * u
    pn = np.linalg.norm(p, axis=-1, keepdims=True)
    # A pole along the limb gives no bend plane; fall back to any perpendicular (rare).
    alt = np.cross(u, np.array([0.0, 1.0, 0.0]))
    p = np.where(
        pn > 1e-6,
        p / np.maximum(pn, 1e-12),
        alt / np.maximum(np.linalg.norm(alt, axis=-1, keepdims=True), 1e-9),
    )
    mid = root + l1 * (cos_a * u + sin_a * p)
    return mid, root + dc * u


def _soften_free_feet(body: Body, hips: np.ndarray, ch: Channels) -> np.ndarray:
    """Ankle targets [n, 2, 3] with those of feet in the air drawn softly within reach, so a
    swinging leg keeps a little knee bend instead of locking straight at the end of its reach."""
    d = ch.ankles - hips
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    a, b = 0.94 * body.leg, 0.985 * body.leg
    soft = np.where(dist > a, a + (b - a) * np.tanh((dist - a) / (b - a)), dist)
    pulled = hips + d * (soft / np.maximum(dist, 1e-9))
    free = 1.0 - ch.contact
    return ch.ankles + free[..., None] * (pulled - ch.ankles)


def solve(body: Body, ch: Channels, fps: float) -> np.ndarray:
    """Joint positions [n, 15, 3] (float64, skeleton order) from channels."""
    n = ch.n
    rot_p = pelvis_rotation(ch.yaw, ch.tilt)
    pelvis = ch.pelvis.copy()

    # Lower the pelvis (smoothly) wherever a leg cannot reach its ankle target: feet stay put.
    zmax = max_pelvis_z(body, ch.ankles, pelvis[:, :2], ch.yaw, ch.tilt, per_leg=True)
    excess = (np.maximum(pelvis[:, 2, None] - zmax, 0.0) * ch.contact).max(-1)
    pelvis[:, 2] -= timing.smooth_upper(excess, 0.06 * fps)

    hips = pelvis[:, None, :] + hip_offsets(body, rot_p)  # [n, 2, 3]
    # Knees bend forward and a little outward.
    fwd, left = rot_p[:, :, 0], rot_p[:, :, 1]
    knee_pole = fwd[:, None, :] + 0.12 * np.array(SIDES)[None, :, None] * left[:, None, :]
    knees, ankles = two_bone_ik(
        hips, _soften_free_feet(body, hips, ch), body.thigh, body.shin, knee_pole
    )

    rot_s = rot_p @ rot_z(ch.spine[:, 2]) @ rot_y(ch.spine[:, 0]) @ rot_x(-ch.spine[:, 1])
    chest = pelvis + body.spine * rot_s[:, :, 2]
    rot_h = rot_s @ rot_z(ch.head[:, 1]) @ rot_y(ch.head[:, 0])
    head = chest + rot_h @ np.array([0.03 * body.scale, 0.0, body.neck])

    sh_off = np.stack([body.shoulder_offset(1), body.shoulder_offset(-1)])  # [2, 3]
    shoulders = chest[:, None, :] + np.einsum("nij,kj->nki", rot_s, sh_off)
    wrist_target = shoulders + np.einsum("nij,nkj->nki", rot_s, ch.wrists)
    arm_pole = np.einsum("nij,nkj->nki", rot_s, ch.elbows)
    elbows, wrists = two_bone_ik(shoulders, wrist_target, body.upper_arm, body.forearm, arm_pole)

    out = np.empty((n, 15, 3))
    out[:, 0] = pelvis
    out[:, 1], out[:, 2], out[:, 3] = hips[:, 0], knees[:, 0], ankles[:, 0]
    out[:, 4], out[:, 5], out[:, 6] = hips[:, 1], knees[:, 1], ankles[:, 1]
    out[:, 7], out[:, 8] = chest, head
    out[:, 9], out[:, 10], out[:, 11] = shoulders[:, 0], elbows[:, 0], wrists[:, 0]
    out[:, 12], out[:, 13], out[:, 14] = shoulders[:, 1], elbows[:, 1], wrists[:, 1]
    return out
