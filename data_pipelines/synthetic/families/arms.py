"""Arm gestures made standing: punch, wave, raise arms, clap, reach forward.

Arms are posed either by angles (wave, raise) or by wrist targets in the chest frame (punch, clap,
reach), always blended from and back to the relaxed pose.
"""

from __future__ import annotations

import math

import numpy as np

from data_pipelines.synthetic import locomotion as loco
from data_pipelines.synthetic import timing
from data_pipelines.synthetic.body import Body
from data_pipelines.synthetic.families.base import (
    Params,
    Segment,
    blend_arm,
    chest_point_to_wrist,
    int_held,
    pick,
    register,
    set_arm_angles,
    side_index,
    stance_xy,
    start,
    uni,
    uni_held,
)
from data_pipelines.synthetic.kinematics import REST_ABD, REST_ELBOW, SIDES

PUNCH_MAX = 4  # punch with more punches is held out (sampled 1-6)
WAVE_MAX = 4  # wave with more back-and-forth waves is held out (sampled 2-6)
RAISE_HOLD_MAX = 2.5  # raise_arms held longer than this (s) is held out (sampled 0.5-3.0)
CLAP_MAX = 6  # clap with more claps is held out (sampled 2-8)
REACH_HIGH_DEG = 35.0  # reach_forward aimed higher than this is held out (sampled -30 to 45)

LRB = ("left", "right", "both")


def _arm_sides(which: str) -> tuple[int, ...]:
    return (0, 1) if which == "both" else (side_index(which),)


# --------------------------------------------------------------------------------------------
# punch


def sample_punch(rng: np.random.Generator, body: Body) -> Params:
    return {
        "side": pick(rng, ("left", "right", "alternate")),
        "count": int_held(rng, 1, PUNCH_MAX, 6),
        "interval": uni(rng, 0.45, 0.75),
        "stance": bool(rng.random() < 0.5),  # step into a fighting stance first
    }


def build_punch(p: Params, body: Body, fps: float) -> Segment:
    sc = body.scale
    pre, guard_in = 0.3, 0.45
    t_first = pre + guard_in + 0.1
    hands = [
        (j % 2 if p["side"] == "alternate" else side_index(p["side"])) for j in range(p["count"])
    ]
    if p["side"] == "alternate":
        hands = [1 - h for h in hands]  # right-handed fighters lead with the left jab
    times = [t_first + j * p["interval"] for j in range(p["count"])]
    t_end_punch = times[-1] + 0.4
    end = t_end_punch + guard_in + 0.35
    t, ch = start(body, end, fps)

    guard = timing.window(t, pre, t_end_punch + guard_in, guard_in)
    twist = np.zeros(len(t))
    for k, s in enumerate(SIDES):
        g_pt = np.array([0.26 * sc, s * 0.07 * sc, body.shoulder_up + 0.04 * sc])
        g_wrist = chest_point_to_wrist(body, k, g_pt)
        g_pole = np.array([-0.2, s * 0.35, -1.0])
        aim = np.array([1.0, -s * 0.14, 0.03])
        hit = aim / np.linalg.norm(aim) * 0.985 * body.arm
        ext = np.zeros(len(t))
        for h, tj in zip(hands, times, strict=True):
            if h == k:
                w = timing.window(t, tj, tj + 0.4, 0.14, 0.22)
                ext += w
                twist += -s * 0.28 * w  # the punching shoulder drives forward
        wrist = g_wrist + ext[:, None] * (hit - g_wrist)
        pole = g_pole + ext[:, None] * (np.array([0.0, s * 0.5, -1.0]) - g_pole)
        blend_arm(ch, k, guard, wrist, pole)
    ch.spine[:, 2] = 0.7 * twist
    ch.yaw = 0.3 * twist
    ch.spine[:, 0] = 0.08 * guard
    ch.head[:, 0] = -0.05 * guard

    if p["stance"]:
        # Lead foot (opposite the dominant right hand, unless only the left punches) steps
        # forward into the stance and back out of it.
        lead = 1 if p["side"] == "left" else 0
        base = stance_xy(body)
        fwd = base[lead] + np.array([0.28 * sc, -0.3 * base[lead][1]])
        steps = [
            loco.Step(lead, pre, pre + 0.35, fwd, 0.05 * sc, toe_off=0.15, toe_time=0.1),
            loco.Step(lead, t_end_punch + 0.05, t_end_punch + 0.4, base[lead], 0.05 * sc),
        ]
        air = loco.place_feet(ch, t, base, steps, body)
        ch.pelvis[:, :2] = loco.support_sway(ch.ankles, air, 0.1 * fps, 0.2)
    ch.pelvis[:, 2] = body.stand_z - 0.04 * sc * guard
    return Segment(ch, (0.0, 0.0, 0.0))


register(
    "punch", sample_punch, build_punch, lambda p: p["count"] > PUNCH_MAX,
    f"count > {PUNCH_MAX} punches",
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# wave


def sample_wave(rng: np.random.Generator, body: Body) -> Params:
    return {
        "side": pick(rng, ("left", "right")),
        "count": int_held(rng, 2, WAVE_MAX, 6),
        "frequency": uni(rng, 1.4, 2.4),  # waves per second
        "amplitude_deg": uni(rng, 15.0, 32.0, 1),
        "raise_deg": uni(rng, 65.0, 100.0, 1),
    }


def build_wave(p: Params, body: Body, fps: float) -> Segment:
    k = side_index(p["side"])
    pre, up = 0.3, 0.55
    t_w = pre + up
    dur = p["count"] / p["frequency"]
    end = t_w + dur + up + 0.3
    t, ch = start(body, end, fps)
    b = timing.window(t, pre, t_w + dur + up, up)
    waving = timing.window(t, t_w - 0.1, t_w + dur + 0.1, 0.15)
    osc = math.radians(p["amplitude_deg"]) * np.sin(2 * np.pi * p["frequency"] * (t - t_w))
    abd = REST_ABD + (math.radians(p["raise_deg"]) - REST_ABD) * b + 0.25 * osc * waving
    elbow = REST_ELBOW + (1.75 - REST_ELBOW) * b + osc * waving
    set_arm_angles(ch, body, k, 0.3 * b, abd, 1.5 * b, elbow)
    s = SIDES[k]
    ch.spine[:, 1] = -s * 0.03 * b  # lean away a touch from the raised arm
    ch.head[:, 1] = s * 0.12 * b
    return Segment(ch, (0.0, 0.0, 0.0))


register(
    "wave", sample_wave, build_wave, lambda p: p["count"] > WAVE_MAX, f"count > {WAVE_MAX} waves"
)


# --------------------------------------------------------------------------------------------
# raise_arms

RAISE_POSES = {  # (flex, abd, twist, elbow) in radians
    "overhead": (2.85, 0.25, 0.0, 0.15),
    "forward": (1.55, 0.08, 0.0, 0.08),
    "sideways": (0.05, 1.57, 0.0, 0.1),
}


def sample_raise_arms(rng: np.random.Generator, body: Body) -> Params:
    return {
        "which": pick(rng, LRB),
        "pose": pick(rng, tuple(RAISE_POSES)),
        "hold": uni_held(rng, 0.5, RAISE_HOLD_MAX, 3.0, 2),
        "raise_time": uni(rng, 0.6, 1.0),
    }


def build_raise_arms(p: Params, body: Body, fps: float) -> Segment:
    pre, rt = 0.3, p["raise_time"]
    end = pre + 2 * rt + p["hold"] + 0.3
    t, ch = start(body, end, fps)
    b = timing.window(t, pre, end - 0.3, rt)
    fl, ab, tw, el = RAISE_POSES[p["pose"]]
    for k in _arm_sides(p["which"]):
        set_arm_angles(
            ch, body, k, fl * b, REST_ABD + (ab - REST_ABD) * b, tw * b,
            REST_ELBOW + (el - REST_ELBOW) * b,
        )  # fmt: skip
    if p["pose"] == "overhead":
        ch.head[:, 0] = -0.15 * b  # look up at the hands
    if p["which"] != "both":
        ch.spine[:, 1] = -SIDES[side_index(p["which"])] * 0.03 * b
    return Segment(ch, (0.0, 0.0, 0.0))


register(
    "raise_arms", sample_raise_arms, build_raise_arms, lambda p: p["hold"] > RAISE_HOLD_MAX,
    f"hold > {RAISE_HOLD_MAX} s",
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# clap


def sample_clap(rng: np.random.Generator, body: Body) -> Params:
    return {
        "count": int_held(rng, 2, CLAP_MAX, 8),
        "rate": uni(rng, 1.5, 3.0),  # claps per second
        "height": uni(rng, -0.02, 0.16),  # clap point above the chest joint (m at 1.70 m)
        "distance": uni(rng, 0.24, 0.34),  # clap point in front of the chest joint
    }


def build_clap(p: Params, body: Body, fps: float) -> Segment:
    sc = body.scale
    pre, bring = 0.3, 0.5
    t_c = pre + bring
    dur = p["count"] / p["rate"]
    end = t_c + dur + bring + 0.3
    t, ch = start(body, end, fps)
    b = timing.window(t, pre, t_c + dur + bring, bring)
    gmin, gmax = 0.055 * sc, 0.36 * sc
    inside = (t > t_c) & (t < t_c + dur)
    gap = np.where(
        inside, gmin + (gmax - gmin) * (0.5 + 0.5 * np.cos(2 * np.pi * p["rate"] * (t - t_c))), gmax
    )
    for k, s in enumerate(SIDES):
        pt = np.stack(
            [np.full(len(t), p["distance"] * sc), s * gap / 2, np.full(len(t), p["height"] * sc)],
            -1,
        )
        blend_arm(ch, k, b, chest_point_to_wrist(body, k, pt), np.array([-0.3, s * 1.0, -0.5]))
    ch.head[:, 0] = 0.08 * b
    return Segment(ch, (0.0, 0.0, 0.0))


register(
    "clap", sample_clap, build_clap, lambda p: p["count"] > CLAP_MAX, f"count > {CLAP_MAX} claps"
)


# --------------------------------------------------------------------------------------------
# reach_forward


def sample_reach_forward(rng: np.random.Generator, body: Body) -> Params:
    return {
        "which": pick(rng, LRB),
        "elevation_deg": uni_held(rng, -30.0, REACH_HIGH_DEG, 45.0, 1),
        "extent": uni(rng, 0.85, 1.0),
        "lean_deg": uni(rng, 0.0, 20.0, 1),
        "reach_time": uni(rng, 0.6, 1.0),
        "hold": uni(rng, 0.3, 1.5, 2),
    }


def build_reach_forward(p: Params, body: Body, fps: float) -> Segment:
    pre, rt = 0.3, p["reach_time"]
    end = pre + 2 * rt + p["hold"] + 0.3
    t, ch = start(body, end, fps)
    b = timing.window(t, pre, end - 0.3, rt)
    lean = math.radians(p["lean_deg"])
    ch.tilt[:, 0] = 0.45 * lean * b
    ch.spine[:, 0] = 0.55 * lean * b
    ch.pelvis[:, 0] = -0.12 * math.sin(lean) * body.scale * b  # hips back to balance
    ch.head[:, 0] = -0.5 * lean * b
    e = math.radians(p["elevation_deg"]) + lean  # aim in the chest frame so the world aim is e
    for k in _arm_sides(p["which"]):
        s = SIDES[k]
        d = np.array([math.cos(e), -s * 0.12, math.sin(e)])
        target = d / np.linalg.norm(d) * p["extent"] * 0.985 * body.arm
        blend_arm(ch, k, b, target, np.array([-0.1, s * 0.6, -1.0]))
    if p["which"] != "both":
        ch.spine[:, 2] = -SIDES[side_index(p["which"])] * 0.18 * b
    return Segment(ch, (0.0, 0.0, 0.0))


register(
    "reach_forward", sample_reach_forward, build_reach_forward,
    lambda p: p["elevation_deg"] > REACH_HIGH_DEG, f"elevation_deg > {REACH_HIGH_DEG:g}",
)  # fmt: skip
