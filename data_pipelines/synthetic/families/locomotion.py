"""Families that travel or turn on their feet: walk, run, walk backward, side-step, crouch-walk,
turn, spin.

Straight gaits use :func:`locomotion.plan_gait` (pelvis first, feet placed under it); turns and
side-steps place feet around the body and let the pelvis follow the support.
"""

from __future__ import annotations

import math

import numpy as np

from data_pipelines.synthetic import locomotion as loco
from data_pipelines.synthetic import timing
from data_pipelines.synthetic.body import Body
from data_pipelines.synthetic.families.base import (
    HELD_OUT_P,
    Params,
    Segment,
    int_held,
    integer,
    pick,
    register,
    set_arm_angles,
    side_sign,
    smooth_signal,
    stance_xy,
    start,
    swing_arms,
    uni,
    uni_held,
)
from data_pipelines.synthetic.kinematics import REST_ABD, REST_ELBOW, Channels, rotate_xy

FOOT = {"left": 0, "right": 1}
LR = ("left", "right")

# Held-out (parameter-split "test") ranges: a clip is in it when any segment's parameters are.
WALK_FAST = 1.5  # m/s: walks faster than this are held out (sampled 0.8-1.7)
RUN_FAST = 3.6  # m/s: runs faster than this are held out (sampled 2.0-4.2)
BACKWARD_MAX_STEPS = 8  # walk_backward with more steps is held out (sampled 3-10)
SIDE_STEP_MAX = 4  # side_step with more than this many side steps is held out (sampled 2-6)
CROUCH_MAX_STEPS = 7  # crouch_walk with more steps is held out (sampled 4-9)
TURN_MAX_DEG = 150.0  # turns sharper than this are held out (sampled 45-180 degrees)
SPIN_MAX_TURNS = 1  # spins of more full turns are held out (1 or 2)


def _gait_segment(
    p: Params,
    body: Body,
    fps: float,
    *,
    direction: tuple[float, float],
    step_length: float,
    swing: float,
    height: float,
    toe_off: float,
    touchdown: float,
    pre: float,
    post: float,
    accel: float = 1.6,
    decel: float = 1.6,
    under: float | None = None,
    land_speed: float = 0.0,
) -> tuple[np.ndarray, loco.Gait, Channels, np.ndarray]:
    """Shared body of the straight gaits: plan, tracks, pelvis path, arm-swing signal."""
    v = p["speed"]
    step_time = step_length / v
    gait = loco.plan_gait(
        body,
        speed=v,
        num_steps=p["steps"],
        step_time=step_time,
        swing=swing,
        first_foot=FOOT[p["first_foot"]],
        start_time=pre,
        direction=direction,
        width=0.8 * body.stance_w,
        height=height,
        toe_off=toe_off,
        touchdown=touchdown,
        under=under,
        land_speed=land_speed,
        accel_steps=accel,
        decel_steps=decel,
    )
    t, ch = start(body, gait.end_time + post, fps)
    air = loco.place_feet(ch, t, stance_xy(body), gait.steps, body)
    along = gait.progress(t)
    ch.pelvis[:, :2] = along[:, None] * gait.direction[None, :]
    ch.pelvis[:, 1] += loco.lateral_sway(ch.ankles, air, 0.25 * step_time * fps, 0.45)
    sep = loco.forward_separation(ch.ankles, ch.yaw)
    signal = smooth_signal(np.clip(sep / max(step_length, 1e-3), -1.0, 1.0), 0.1, fps)
    return t, gait, ch, signal


def _sway_torso(ch: Channels, signal: np.ndarray, hip_yaw: float, chest_twist: float) -> None:
    """Pelvis turns with the leading leg, the chest the other way (the counter-rotation that
    goes with arm swing)."""
    ch.yaw = ch.yaw - hip_yaw * signal
    ch.spine[:, 2] += (hip_yaw + chest_twist) * signal


# --------------------------------------------------------------------------------------------
# walk


def sample_walk(rng: np.random.Generator, body: Body) -> Params:
    return {
        "speed": uni_held(rng, 0.8, WALK_FAST, 1.7),
        "steps": integer(rng, 3, 10),
        "first_foot": pick(rng, LR),
        "arm_swing": uni(rng, 0.7, 1.3),
    }


def walk_step_length(speed: float, body: Body) -> float:
    """Step length (m) of a comfortable walk: grows with speed and height (0.68 m at 1.3 m/s
    for 1.70 m)."""
    return 0.68 * body.scale * (speed / 1.3) ** 0.55


def build_walk(p: Params, body: Body, fps: float) -> Segment:
    v = p["speed"]
    sl = walk_step_length(v, body)
    sc = body.scale
    t, gait, ch, signal = _gait_segment(
        p, body, fps, direction=(1.0, 0.0), step_length=sl, swing=0.82,
        height=(0.045 + 0.02 * (v - 0.8)) * sc, toe_off=0.8 + 0.4 * (v - 0.8), touchdown=-0.3,
        pre=0.35, post=0.45,
    )  # fmt: skip
    sf = gait.speed_factor(t)
    # Vertical bob: lowest at each touchdown (double support), highest at mid-stance.
    lands = np.array([s.land for s in gait.steps])
    phase = np.interp(t, lands + 0.1 * sl / v, np.pi * np.arange(len(lands)))
    bob = 0.5 + 0.5 * np.cos(2.0 * phase)
    ch.pelvis[:, 2] = body.stand_z - (0.008 + 0.022 * v / 1.3 * bob) * sc * sf
    ch.tilt[:, 0] = (body.lean + 0.02 * v) * sf
    ch.spine[:, 0] = 0.02 * v * sf
    ch.head[:, 0] = 0.04 * sf
    _sway_torso(ch, signal, 0.06, 0.08)
    amp = (0.22 + 0.18 * (v - 0.8)) * p["arm_swing"] * body.arm_swing
    swing_arms(ch, body, signal, amp, sf, elbow=0.3, elbow_gain=0.35)
    return Segment(ch, (gait.distance, 0.0, 0.0))


register(
    "walk", sample_walk, build_walk, lambda p: p["speed"] > WALK_FAST,
    f"speed > {WALK_FAST} m/s",
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# run


def sample_run(rng: np.random.Generator, body: Body) -> Params:
    return {
        "speed": uni_held(rng, 2.0, RUN_FAST, 4.2),
        "steps": integer(rng, 6, 14),
        "first_foot": pick(rng, LR),
        "arm_swing": uni(rng, 0.8, 1.2),
    }


def build_run(p: Params, body: Body, fps: float) -> Segment:
    v = p["speed"]
    sc = body.scale
    cadence = (2.6 + 0.18 * (v - 2.0)) / math.sqrt(sc)  # steps per second
    step_time = 1.0 / cadence
    sl = v * step_time
    # Short contact: the ankle is held fixed through stance, so contact length stays modest.
    stance = float(np.clip(0.6 * sc / v, 0.14, 0.30))
    swing = (2.0 * step_time - stance) / step_time
    t, gait, ch, signal = _gait_segment(
        p, body, fps, direction=(1.0, 0.0), step_length=sl, swing=swing,
        height=(0.14 + 0.06 * (v - 2.0)) * sc, toe_off=0.6, touchdown=-0.08,
        pre=0.4, post=0.55, accel=3.0, decel=3.0, under=0.5 * stance,
        land_speed=0.6 * v,
    )  # fmt: skip
    sf = gait.speed_factor(t)
    # Vertical bob: lowest at mid-stance, highest in flight.
    mids = np.array([s.land + 0.5 * stance for s in gait.steps])
    phase = np.interp(t, mids, np.pi * np.arange(len(mids)))
    ch.pelvis[:, 2] = body.stand_z - (0.06 + 0.03 * np.cos(2.0 * phase)) * sc * sf
    engage = timing.window(t, gait.a0 - 0.1, gait.d1 + 0.3, 0.5)
    ch.tilt[:, 0] = (body.lean + 0.06 + 0.02 * (v - 2.0)) * sf
    ch.spine[:, 0] = 0.05 * sf
    ch.head[:, 0] = 0.03 * sf
    _sway_torso(ch, signal, 0.08, 0.12)
    amp = (0.45 + 0.1 * (v - 2.0)) * p["arm_swing"] * body.arm_swing
    swing_arms(ch, body, signal, amp * sf, engage, elbow=1.55, elbow_gain=0.2, abd=0.18)
    return Segment(ch, (gait.distance, 0.0, 0.0))


register("run", sample_run, build_run, lambda p: p["speed"] > RUN_FAST, f"speed > {RUN_FAST} m/s")


# --------------------------------------------------------------------------------------------
# walk_backward


def sample_walk_backward(rng: np.random.Generator, body: Body) -> Params:
    return {
        "speed": uni(rng, 0.4, 1.0),
        "steps": int_held(rng, 3, BACKWARD_MAX_STEPS, 10),
        "first_foot": pick(rng, LR),
        "look_back": bool(rng.random() < 0.4),
    }


def build_walk_backward(p: Params, body: Body, fps: float) -> Segment:
    v = p["speed"]
    sc = body.scale
    sl = 0.42 * sc * (v / 0.7) ** 0.5
    t, gait, ch, signal = _gait_segment(
        p, body, fps, direction=(-1.0, 0.0), step_length=sl, swing=0.75,
        height=0.06 * sc, toe_off=0.2, touchdown=0.1, pre=0.35, post=0.45,
    )  # fmt: skip
    sf = gait.speed_factor(t)
    ch.pelvis[:, 2] = body.stand_z - 0.015 * sc * sf
    ch.tilt[:, 0] = (body.lean + 0.03) * sf  # people lean slightly forward when backing up
    ch.head[:, 0] = 0.06 * sf
    if p["look_back"]:
        look = timing.window(t, gait.a1 - 0.2, gait.d0 + 0.4, 0.5)
        ch.head[:, 1] = 0.75 * look
        ch.spine[:, 2] += 0.2 * look
    _sway_torso(ch, signal, 0.04, 0.05)
    swing_arms(ch, body, signal, 0.18 * body.arm_swing * sf, sf, elbow=0.35)
    return Segment(ch, (-gait.distance, 0.0, 0.0))


register(
    "walk_backward", sample_walk_backward, build_walk_backward,
    lambda p: p["steps"] > BACKWARD_MAX_STEPS, f"steps > {BACKWARD_MAX_STEPS}",
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# crouch_walk


def sample_crouch_walk(rng: np.random.Generator, body: Body) -> Params:
    return {
        "speed": uni(rng, 0.35, 0.7),
        "steps": int_held(rng, 4, CROUCH_MAX_STEPS, 9),
        "first_foot": pick(rng, LR),
        "depth": uni(rng, 0.15, 0.30),  # pelvis drop, fraction of leg length
        "lean_deg": uni(rng, 18.0, 38.0, 1),
    }


def build_crouch_walk(p: Params, body: Body, fps: float) -> Segment:
    v = p["speed"]
    sc = body.scale
    sl = 0.32 * sc * (v / 0.5) ** 0.5
    down = 0.8  # seconds to crouch before the first step (and to rise after the last)
    t, gait, ch, signal = _gait_segment(
        p, body, fps, direction=(1.0, 0.0), step_length=sl, swing=0.75,
        height=0.05 * sc, toe_off=0.35, touchdown=-0.04, pre=0.3 + down,
        post=0.25 + down,
    )  # fmt: skip
    crouch = timing.window(t, 0.3, gait.end_time + 0.1 + down, down)
    ch.pelvis[:, 2] = body.stand_z - p["depth"] * body.leg * crouch
    lean = math.radians(p["lean_deg"])
    ch.tilt[:, 0] = 0.55 * lean * crouch
    ch.spine[:, 0] = 0.45 * lean * crouch
    ch.head[:, 0] = -0.6 * lean * crouch  # keep looking ahead
    _sway_torso(ch, signal, 0.03, 0.04)
    swing_arms(ch, body, signal, 0.12, crouch, elbow=0.9, flex0=0.35, abd=0.2)
    return Segment(ch, (gait.distance, 0.0, 0.0))


register(
    "crouch_walk", sample_crouch_walk, build_crouch_walk,
    lambda p: p["steps"] > CROUCH_MAX_STEPS, f"steps > {CROUCH_MAX_STEPS}",
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# side_step


def sample_side_step(rng: np.random.Generator, body: Body) -> Params:
    return {
        "direction": pick(rng, LR),
        "count": int_held(rng, 2, SIDE_STEP_MAX, 6),
        "width": uni(rng, 0.2, 0.4),  # metres each side step travels (for a 1.70 m subject)
        "step_time": uni(rng, 0.42, 0.6),
    }


def build_side_step(p: Params, body: Body, fps: float) -> Segment:
    s = side_sign(p["direction"])
    lead, trail = (0, 1) if s > 0 else (1, 0)
    wid = p["width"] * body.scale
    st = p["step_time"] * body.pace
    pre = 0.45
    base = stance_xy(body)
    steps = []
    for j in range(p["count"]):
        for foot, k in ((lead, 2 * j), (trail, 2 * j + 1)):
            tgt = base[foot] + np.array([0.0, s * wid * (j + 1)])
            t0 = pre + k * st
            steps.append(
                loco.Step(foot, t0, t0 + 0.7 * st, tgt, 0.05 * body.scale, toe_off=0.25,
                          toe_time=0.12, touchdown=0.1, strike_time=0.1)
            )  # fmt: skip
    last = steps[-1].land
    t, ch = start(body, last + 0.65, fps)
    air = loco.place_feet(ch, t, base, steps, body)
    ch.pelvis[:, :2] = loco.support_sway(ch.ankles, air, 0.3 * st * fps, 0.35)
    act = timing.window(t, pre - 0.2, last + 0.3, 0.35)
    ch.pelvis[:, 2] = body.stand_z - 0.02 * body.scale * act
    ch.spine[:, 1] = 0.03 * s * act
    ch.head[:, 1] = 0.1 * s * act
    for k in (0, 1):
        set_arm_angles(ch, body, k, 0.05 * act, REST_ABD + 0.12 * act, 0.0, REST_ELBOW + 0.2 * act)
    return Segment(ch, (0.0, s * wid * p["count"], 0.0))


register(
    "side_step", sample_side_step, build_side_step,
    lambda p: p["count"] > SIDE_STEP_MAX, f"count > {SIDE_STEP_MAX} side steps",
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# turn


def sample_turn(rng: np.random.Generator, body: Body) -> Params:
    return {
        "direction": pick(rng, LR),
        "angle_deg": uni_held(rng, 45.0, TURN_MAX_DEG, 180.0, 1),
        "step_time": uni(rng, 0.4, 0.55),
    }


def _turn_steps(body: Body, s: int, angle: float, pairs: int, t0: float, st: float) -> list:
    """Alternating steps that re-place the stance around the centre at growing headings; the
    foot on the turning side leads."""
    lead, trail = (0, 1) if s > 0 else (1, 0)
    base = stance_xy(body)
    steps = []
    for j in range(pairs):
        heading = s * angle * (j + 1) / pairs
        for foot, k in ((lead, 2 * j), (trail, 2 * j + 1)):
            tgt = rotate_xy(base[foot], heading)
            d = (math.cos(heading), math.sin(heading))
            steps.append(
                loco.Step(foot, t0 + k * st, t0 + (k + 0.75) * st, tgt, 0.05 * body.scale,
                          direction=d, toe_off=0.25, toe_time=0.12, touchdown=0.08,
                          strike_time=0.1)
            )  # fmt: skip
    return steps


def build_turn(p: Params, body: Body, fps: float) -> Segment:
    s = side_sign(p["direction"])
    angle = math.radians(p["angle_deg"])
    pairs = max(1, math.ceil(p["angle_deg"] / 70.0))
    st = p["step_time"] * body.pace
    pre = 0.3
    steps = _turn_steps(body, s, angle, pairs, pre, st)
    last = steps[-1].land
    t, ch = start(body, last + 0.5, fps)
    air = loco.place_feet(ch, t, stance_xy(body), steps, body)
    ch.pelvis[:, :2] = loco.support_sway(ch.ankles, air, 0.25 * st * fps, 0.3)
    t0, t1 = pre - 0.05, last + 0.1
    u = (t - t0) / (t1 - t0)
    ch.yaw = s * angle * timing.minjerk(u)
    rate = s * angle * timing.minjerk_rate(u) / (t1 - t0)
    # The head and chest lead the turn a little.
    ch.head[:, 1] = np.clip(0.15 * rate, -0.35, 0.35)
    ch.spine[:, 2] = np.clip(0.06 * rate, -0.15, 0.15)
    act = timing.window(t, pre - 0.2, last + 0.3, 0.3)
    ch.pelvis[:, 2] = body.stand_z - 0.015 * body.scale * act
    return Segment(ch, (0.0, 0.0, s * angle))


register(
    "turn", sample_turn, build_turn, lambda p: p["angle_deg"] > TURN_MAX_DEG,
    f"angle_deg > {TURN_MAX_DEG:g}",
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# spin


def sample_spin(rng: np.random.Generator, body: Body) -> Params:
    return {
        "direction": pick(rng, LR),
        "turns": SPIN_MAX_TURNS + 1 if rng.random() < HELD_OUT_P else 1,
        "seconds_per_turn": uni(rng, 0.8, 1.4),
    }


def build_spin(p: Params, body: Body, fps: float) -> Segment:
    """Pivot on the inside foot: shift the weight onto it, tuck the other foot, rotate the body
    about the planted ankle, put the foot down beside it, centre again."""
    s = side_sign(p["direction"])
    total = s * 2.0 * math.pi * p["turns"]
    pivot, free = (0, 1) if s > 0 else (1, 0)
    base = stance_xy(body)
    sc = body.scale
    pre, shift, lift, put = 0.3, 0.35, 0.25, 0.3
    spin_time = p["seconds_per_turn"] * p["turns"]
    t_lift = pre + shift
    t_spin0 = t_lift + 0.1
    t_spin1 = t_spin0 + spin_time
    t_down = t_spin1 - 0.05
    end_t = t_down + put + shift + 0.35
    t, ch = start(body, end_t, fps)
    ch.yaw = total * timing.ramp(t, t_spin0, t_spin1)
    piv = base[pivot]
    # Free ankle: tucked beside the pivot calf, carried round with the body.
    tuck = np.array([0.06 * sc, -s * (2.0 * body.stance_w - 0.04 * sc)])
    carried = piv[None, :] + rotate_xy(np.broadcast_to(tuck, (len(t), 2)), ch.yaw)
    final = piv + rotate_xy(base[free] - piv, total)
    b_up = timing.ramp(t, t_lift, t_lift + lift)[:, None]
    b_dn = timing.ramp(t, t_down, t_down + put)[:, None]
    free_xy = (1.0 - b_up) * base[free] + b_up * ((1.0 - b_dn) * carried + b_dn * final)
    ch.ankles[:, free, :2] = free_xy
    ch.ankles[:, free, 2] = body.ankle_h + 0.2 * sc * (b_up[:, 0] - b_dn[:, 0])
    ch.ankles[:, pivot, :2] = piv
    ch.contact[:, free] = (b_up[:, 0] - b_dn[:, 0] <= 0.0).astype(np.float64)
    # Pelvis: the pivot hip over the pivot ankle while on one foot.
    over = piv[None, :] + rotate_xy(
        np.broadcast_to([0.0, -s * 0.9 * body.hip_lat], (len(t), 2)), ch.yaw
    )
    centre_end = 0.5 * (piv + final)
    w_on = timing.ramp(t, pre, pre + shift) - timing.ramp(t, t_down + put, t_down + put + shift)
    after = timing.ramp(t, t_down, t_down + put)[:, None]
    centre = after * centre_end
    ch.pelvis[:, :2] = (1.0 - w_on[:, None]) * centre + w_on[:, None] * over
    ch.pelvis[:, 2] = body.stand_z - 0.03 * sc * w_on
    # Arms pulled in during the spin; the head turns with the body.
    tuck_arms = timing.window(t, t_lift - 0.1, t_down + put, 0.3)
    for k in (0, 1):
        set_arm_angles(
            ch, body, k, 0.55 * tuck_arms, REST_ABD + 0.35 * tuck_arms, 0.0,
            REST_ELBOW + 1.35 * tuck_arms,
        )  # fmt: skip
    ch.spine[:, 1] = s * 0.04 * w_on
    return Segment(ch, (float(centre_end[0]), float(centre_end[1]), total))


register(
    "spin", sample_spin, build_spin, lambda p: p["turns"] > SPIN_MAX_TURNS,
    f"turns > {SPIN_MAX_TURNS}",
)  # fmt: skip
