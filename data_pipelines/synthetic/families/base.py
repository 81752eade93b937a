"""What a motion family is, the registry, and helpers the families share.

A family is three pure functions: ``sample(rng, body) -> params`` draws its continuous and
discrete parameters (a JSON-ready dict that fully determines the motion for a body),
``build(params, body, fps) -> Segment`` makes the motion, and ``held_out(params) -> bool`` says
whether the parameters fall in the range reserved for the parameter-generalisation test split
(``held_out_rule`` documents that range in words).

Every segment starts and ends standing still in the neutral stance (feet side by side, arms
relaxed), with every channel at rest velocity, so segments chain into sequences without jumps.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from data_pipelines.synthetic import timing
from data_pipelines.synthetic.body import Body
from data_pipelines.synthetic.kinematics import REST_ABD, REST_ELBOW, SIDES, Channels, arm_pose

Params = dict[str, Any]


@dataclasses.dataclass
class Segment:
    """One family's motion in its own frame (start stance at the origin facing +x).

    channels: n frames at the clip's fps; end: (x, y, yaw) of the final stance centre.
    """

    channels: Channels
    end: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class Family:
    name: str
    sample: Callable[[np.random.Generator, Body], Params]
    build: Callable[[Params, Body, float], Segment]
    held_out: Callable[[Params], bool]
    held_out_rule: str


REGISTRY: dict[str, Family] = {}


def register(
    name: str,
    sample: Callable[[np.random.Generator, Body], Params],
    build: Callable[[Params, Body, float], Segment],
    held_out: Callable[[Params], bool],
    rule: str,
) -> None:
    REGISTRY[name] = Family(name, sample, build, held_out, rule)


# --------------------------------------------------------------------------------------------
# Parameter sampling (rounded so that the params stored in meta rebuild the same motion)


def uni(rng: np.random.Generator, lo: float, hi: float, digits: int = 3) -> float:
    return round(float(rng.uniform(lo, hi)), digits)


def integer(rng: np.random.Generator, lo: int, hi: int) -> int:
    """Uniform integer in [lo, hi] inclusive."""
    return int(rng.integers(lo, hi + 1))


# Chance that a parameter with a held-out range is drawn from it (so roughly this fraction of
# each family's segments, and 10-20% of clips, land in the parameter-split test set).
HELD_OUT_P = 0.1


def uni_held(rng: np.random.Generator, lo: float, cut: float, hi: float, digits: int = 3) -> float:
    """Uniform over the train range [lo, cut], or with probability HELD_OUT_P over the held-out
    range (cut, hi]."""
    if rng.random() < HELD_OUT_P:
        return max(uni(rng, cut, hi, digits), round(cut + 10.0**-digits, digits))
    return uni(rng, lo, cut, digits)


def int_held(rng: np.random.Generator, lo: int, cut: int, hi: int) -> int:
    """Uniform over lo..cut, or with probability HELD_OUT_P over the held-out cut+1..hi."""
    if rng.random() < HELD_OUT_P:
        return integer(rng, cut + 1, hi)
    return integer(rng, lo, cut)


def pick(rng: np.random.Generator, options: tuple[str, ...]) -> str:
    return options[int(rng.integers(len(options)))]


def side_sign(side: str) -> int:
    """'left' -> +1, 'right' -> -1."""
    return 1 if side == "left" else -1


def side_index(side: str) -> int:
    """'left' -> 0, 'right' -> 1 (index into the channels' limb axis)."""
    return 0 if side == "left" else 1


# --------------------------------------------------------------------------------------------
# Shared motion pieces


def start(body: Body, duration: float, fps: float) -> tuple[np.ndarray, Channels]:
    """Frame times [n] covering ``duration`` and neutral channels for them."""
    t = timing.frame_times(duration, fps)
    return t, Channels.neutral(body, len(t))


def stance_xy(body: Body) -> np.ndarray:
    """[2, 2] ground positions of the (left, right) ankles in the neutral stance."""
    return np.array([[0.0, body.stance_w], [0.0, -body.stance_w]])


def set_arm_angles(
    ch: Channels,
    body: Body,
    k: int,
    flex: np.ndarray | float,
    abd: np.ndarray | float,
    twist: np.ndarray | float,
    elbow: np.ndarray | float,
) -> None:
    """Pose arm k (0 left, 1 right) from angles (see kinematics.arm_pose)."""
    ch.wrists[:, k], ch.elbows[:, k] = arm_pose(body, SIDES[k], flex, abd, twist, elbow, ch.n)


def swing_arms(
    ch: Channels,
    body: Body,
    signal: np.ndarray,
    amp: float,
    engage: np.ndarray,
    elbow: float = REST_ELBOW,
    elbow_gain: float = 0.25,
    flex0: float = 0.0,
    abd: float = REST_ABD,
) -> None:
    """Arm swing opposite the legs: ``signal`` [n] in [-1, 1] is +1 when the left foot is ahead
    (so the right arm is forward). ``engage`` [n] in [0, 1] blends from relaxed arms to the
    swinging posture (bent elbows of a runner, say) at the start and back at the end."""
    for k, s in enumerate(SIDES):
        flex = engage * flex0 - s * amp * signal  # left arm back when the left foot leads
        el = REST_ELBOW + engage * (elbow - REST_ELBOW) + elbow_gain * np.maximum(flex, 0.0)
        set_arm_angles(ch, body, k, flex, REST_ABD + engage * (abd - REST_ABD), 0.0, el)


def blend_arm(
    ch: Channels, k: int, weight: np.ndarray, wrist: np.ndarray, pole: np.ndarray
) -> None:
    """Blend arm k from its current targets toward wrist/pole [n, 3] (or [3]) by weight [n]."""
    w = weight[:, None]
    ch.wrists[:, k] = (1.0 - w) * ch.wrists[:, k] + w * wrist
    ch.elbows[:, k] = (1.0 - w) * ch.elbows[:, k] + w * pole


def chest_point_to_wrist(body: Body, k: int, point: np.ndarray) -> np.ndarray:
    """A point given relative to the chest joint (chest frame) as a target relative to
    shoulder k: [..., 3] -> [..., 3]."""
    return point - body.shoulder_offset(SIDES[k])


def hands_on_hips(body: Body, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Wrist target and pole (chest frame, relative to shoulder k) for a hand resting on the hip,
    elbow out to the side."""
    s = SIDES[k]
    sc = body.scale
    point = np.array([0.02 * sc, s * (body.hip_lat + 0.11 * sc), -body.spine + 0.06 * sc])
    return chest_point_to_wrist(body, k, point), np.array([-0.4, s * 1.0, 0.1])


def smooth_signal(x: np.ndarray, seconds: float, fps: float) -> np.ndarray:
    return timing.gaussian_smooth(x, seconds * fps)
