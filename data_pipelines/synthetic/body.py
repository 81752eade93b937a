"""Synthetic subjects: a parametric body (bone lengths from height and jittered proportions).

Proportions are fractions of standing height, read off the SMPL neutral template's joint
regressor (pelvis ~0.56 H above the ground, thigh ~0.22 H, shin ~0.24 H, ...). A subject is drawn
from a pool per dataset seed, so the same subject (identical bone lengths) recurs across clips,
as in a motion-capture dataset; bone lengths never change within a clip.

Conventions (as :mod:`hvla_jax.skeleton`): metres, z up, x forward, y to the subject's left.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import numpy as np

# Height range of the subjects (metres) and the size of each seed's subject pool.
MIN_HEIGHT, MAX_HEIGHT = 1.50, 1.95
NUM_SUBJECTS = 512
# Per-proportion jitter (relative standard deviation, clipped at 2 sigma).
PROPORTION_JITTER = 0.03
# Legs are never solved to full extension (a knee locked straight flips its bend direction under
# tiny changes); standing uses this fraction of thigh + shin, reach limits a little more.
STAND_REACH = 0.997
MAX_REACH = 0.999

# Fractions of standing height (SMPL neutral template, ~1.70 m).
RATIOS: dict[str, float] = {
    "hip_lat": 0.036,  # pelvis -> hip, sideways
    "hip_drop": 0.052,  # pelvis -> hip, down
    "thigh": 0.222,  # hip -> knee
    "shin": 0.240,  # knee -> ankle
    "ankle_h": 0.044,  # ankle above the ground when the foot is flat
    "spine": 0.183,  # pelvis -> spine3 (chest)
    "neck": 0.185,  # spine3 -> head joint
    "shoulder_lat": 0.101,  # spine3 -> shoulder, sideways
    "shoulder_up": 0.098,  # spine3 -> shoulder, up
    "upper_arm": 0.152,  # shoulder -> elbow
    "forearm": 0.144,  # elbow -> wrist
    "stance_w": 0.051,  # half the distance between the ankles when standing
    "toe": 0.08,  # ankle -> ball of the foot, along the ground (the pivot of a heel rise)
    "heel": 0.03,  # ankle -> back of the heel, along the ground (the pivot at heel strike)
}


@dataclasses.dataclass(frozen=True)
class Body:
    """One subject: segment lengths (metres) and a little personal style.

    The skeleton's bones pelvis->hip and spine->shoulder are rigid offsets (hip_lat, hip_drop) and
    (shoulder_lat, shoulder_up); the rest are single lengths.
    """

    subject_id: int
    height: float
    hip_lat: float
    hip_drop: float
    thigh: float
    shin: float
    ankle_h: float
    spine: float
    neck: float
    shoulder_lat: float
    shoulder_up: float
    upper_arm: float
    forearm: float
    stance_w: float
    toe: float
    heel: float
    # Style: arm-swing gain, forward posture lean (rad), preferred pace factor.
    arm_swing: float = 1.0
    lean: float = 0.03
    pace: float = 1.0

    @property
    def leg(self) -> float:
        return self.thigh + self.shin

    @property
    def arm(self) -> float:
        return self.upper_arm + self.forearm

    @property
    def scale(self) -> float:
        """Height relative to the 1.70 m template (time and length scales of motions use it)."""
        return self.height / 1.70

    def hip_offset(self, side: int) -> np.ndarray:
        """Pelvis -> hip in the pelvis frame; side +1 left, -1 right. [3]"""
        return np.array([0.0, side * self.hip_lat, -self.hip_drop])

    def shoulder_offset(self, side: int) -> np.ndarray:
        """Spine3 -> shoulder in the torso frame. [3]"""
        return np.array([-0.01 * self.scale, side * self.shoulder_lat, self.shoulder_up])

    @functools.cached_property
    def stand_z(self) -> float:
        """Pelvis height when standing with feet at +-stance_w, knees almost straight."""
        off = self.stance_w - self.hip_lat
        return self.ankle_h + math.sqrt((STAND_REACH * self.leg) ** 2 - off**2) + self.hip_drop

    def bone_lengths(self) -> dict[str, float]:
        """Length of the bone ending at each joint (skeleton child names), metres."""
        hip = math.hypot(self.hip_lat, self.hip_drop)
        sh = float(np.linalg.norm(self.shoulder_offset(1)))
        out: dict[str, float] = {}
        for s in ("left", "right"):
            out.update(
                {
                    f"{s}_hip": hip,
                    f"{s}_knee": self.thigh,
                    f"{s}_ankle": self.shin,
                    f"{s}_shoulder": sh,
                    f"{s}_elbow": self.upper_arm,
                    f"{s}_wrist": self.forearm,
                }
            )
        out["spine"] = self.spine
        out["head"] = self.neck
        return {k: round(v, 6) for k, v in out.items()}

    def to_meta(self) -> dict[str, Any]:
        """JSON-ready description for a clip's meta."""
        return {
            "id": self.subject_id,
            "height": round(self.height, 4),
            "scale": round(self.scale, 4),
            "bone_lengths": self.bone_lengths(),
            "ankle_height": round(self.ankle_h, 5),
            "stance_half_width": round(self.stance_w, 5),
        }


@functools.lru_cache(maxsize=4096)
def subject_body(seed: int, subject_id: int) -> Body:
    """The subject ``subject_id`` of dataset ``seed`` (depends on nothing else)."""
    rng = np.random.default_rng([0x5B0D7, int(seed), int(subject_id)])
    # A broad hump over the range rather than a clipped normal (no pile-up at the bounds).
    height = MIN_HEIGHT + (MAX_HEIGHT - MIN_HEIGHT) * rng.beta(2.2, 2.2)
    jitter = np.clip(rng.normal(0.0, 1.0, len(RATIOS)), -2.0, 2.0) * PROPORTION_JITTER
    lengths = {k: r * height * (1.0 + j) for (k, r), j in zip(RATIOS.items(), jitter, strict=True)}
    return Body(
        subject_id=int(subject_id),
        height=float(height),
        arm_swing=float(rng.uniform(0.75, 1.25)),
        lean=float(rng.uniform(0.0, 0.06)),
        pace=float(rng.uniform(0.92, 1.08)),
        **{k: float(v) for k, v in lengths.items()},
    )
