"""Whole-body movements that stay (roughly) in place: squat, kick, bow, lunge, side bend,
march in place, a dance step, stand idle."""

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
    hands_on_hips,
    int_held,
    integer,
    pick,
    register,
    set_arm_angles,
    side_index,
    side_sign,
    stance_xy,
    start,
    swing_arms,
    uni,
    uni_held,
)
from data_pipelines.synthetic.kinematics import (
    REST_ABD,
    REST_ELBOW,
    SIDES,
    hip_positions,
    rest_arms,
    rot_y,
)

SQUAT_MAX = 4  # squat with more repetitions is held out (sampled 1-5)
KICK_MAX = 2  # kick with more kicks is held out (sampled 1-3)
BOW_MAX_DEG = 55.0  # bows deeper than this are held out (sampled 15-70 degrees)
LUNGE_MAX = 2  # lunge with more repetitions is held out (sampled 1-3)
SIDE_BEND_MAX_DEG = 35.0  # side bends beyond this are held out (sampled 15-40 degrees)
MARCH_MAX_STEPS = 10  # march_in_place with more steps is held out (sampled 4-12)
DANCE_MAX_MOVES = 6  # dance_step with more moves is held out (sampled 2-8)
IDLE_MAX_S = 5.5  # stand_idle longer than this (s) is held out (sampled 2-7)

LR = ("left", "right")


def _reps_profile(t: np.ndarray, starts: list[float], length: float, rise: float) -> np.ndarray:
    """Sum of windows (one per repetition), each rising over ``rise`` s and falling at its end."""
    out = np.zeros(len(t))
    for s0 in starts:
        out += timing.window(t, s0, s0 + length, rise)
    return out


# --------------------------------------------------------------------------------------------
# squat


def sample_squat(rng: np.random.Generator, body: Body) -> Params:
    reps = int_held(rng, 1, SQUAT_MAX, 5)
    return {
        "reps": reps,
        "depth": uni(rng, 0.25, 0.55),  # pelvis drop as a fraction of leg length
        "period": uni(rng, 1.2, min(2.2, 8.5 / reps - 0.25)),  # seconds per squat
        "arms": pick(rng, ("forward", "relaxed", "hips")),
    }


def build_squat(p: Params, body: Body, fps: float) -> Segment:
    per, pause, pre = p["period"], 0.25, 0.3
    starts = [pre + j * (per + pause) for j in range(p["reps"])]
    end = starts[-1] + per + 0.35
    t, ch = start(body, end, fps)
    prof = _reps_profile(t, starts, per, 0.42 * per)
    q = p["depth"]
    drop = q * body.leg
    ch.pelvis[:, 2] = body.stand_z - drop * prof
    ch.pelvis[:, 0] = -0.32 * drop * prof  # sit back
    lean = (0.2 + 0.75 * q) * prof
    ch.tilt[:, 0] = 0.6 * lean
    ch.spine[:, 0] = 0.4 * lean
    ch.head[:, 0] = -0.7 * lean
    act = timing.window(t, pre - 0.1, end - 0.25, 0.4)
    if p["arms"] == "forward":
        arm = np.maximum(prof, 0.0)
        for k in (0, 1):
            set_arm_angles(
                ch,
                body,
                k,
                (1.5 - 0.5 * lean) * arm,
                REST_ABD,
                0.0,
                REST_ELBOW + (0.05 - REST_ELBOW) * arm,
            )
    elif p["arms"] == "hips":
        for k in (0, 1):
            blend_arm(ch, k, act, *hands_on_hips(body, k))
    return Segment(ch, (0.0, 0.0, 0.0))


register("squat", sample_squat, build_squat, lambda p: p["reps"] > SQUAT_MAX, f"reps > {SQUAT_MAX}")


# --------------------------------------------------------------------------------------------
# kick


def sample_kick(rng: np.random.Generator, body: Body) -> Params:
    return {
        "side": pick(rng, LR),
        "count": int_held(rng, 1, KICK_MAX, 3),
        "height_deg": uni(rng, 35.0, 85.0, 1),  # leg angle from vertical at full extension
        "snap": uni(rng, 0.13, 0.2),  # seconds to extend
    }


def build_kick(p: Params, body: Body, fps: float) -> Segment:
    """Weight onto the standing leg, chamber the knee, snap the leg out, retract, put it down."""
    sc = body.scale
    f = side_index(p["side"])
    stand = 1 - f
    pre, shift = 0.3, 0.4
    th = math.radians(p["height_deg"])
    cycle = 0.22 + p["snap"] + 0.04 + 0.2 + 0.24  # lift, snap, hold, retract, put down
    gap = 0.3
    starts = [pre + shift + j * (cycle + gap) for j in range(p["count"])]
    end_k = starts[-1] + cycle
    end = end_k + shift + 0.35
    t, ch = start(body, end, fps)
    base = stance_xy(body)

    on_leg = timing.window(t, pre, end_k + shift, shift)
    ch.pelvis[:, 1] = on_leg * 0.85 * base[stand][1]
    lean_back = np.zeros(len(t))
    rel_keys_t, rel_keys = [], []
    lat = base[f][1] - SIDES[f] * body.hip_lat  # keep the foot under its hip sideways
    drop = body.stand_z - body.hip_drop - body.ankle_h
    rest_rel = np.array([0.0, lat, -drop])
    th_c = min(th * 0.9 + 0.45, 1.55)  # thigh angle when chambered
    chamber = np.array(
        [
            body.thigh * math.sin(th_c) - 0.05 * sc,
            lat,
            -body.thigh * math.cos(th_c) - body.shin * 0.95,
        ]
    )
    ext = np.array([0.985 * body.leg * math.sin(th), lat, -0.985 * body.leg * math.cos(th)])
    lift_w = np.zeros(len(t))
    for s0 in starts:
        t_ch = s0 + 0.22
        t_ex = t_ch + p["snap"]
        t_rt = t_ex + 0.04 + 0.2
        t_dn = t_rt + 0.24
        rel_keys_t += [s0, t_ch, t_ex, t_ex + 0.04, t_rt, t_dn]
        rel_keys += [rest_rel, chamber, ext, ext, chamber, rest_rel]
        lift_w += timing.window(t, s0, t_dn, 0.14)
        lean_back += timing.window(t, t_ch - 0.1, t_rt + 0.1, 0.15)
    ch.tilt[:, 0] = -0.2 * th / 1.5 * lean_back
    ch.spine[:, 0] = -0.12 * th / 1.5 * lean_back
    ch.spine[:, 1] = SIDES[stand] * 0.04 * on_leg
    ch.head[:, 0] = 0.1 * lean_back
    rel = timing.hermite(t, np.array(rel_keys_t), np.array(rel_keys))
    hips = hip_positions(body, ch.pelvis, ch.yaw, ch.tilt)[:, f]
    kick_pos = hips + rel
    kick_pos[:, 2] = np.maximum(kick_pos[:, 2], body.ankle_h + 0.02 * sc * lift_w)
    ch.ankles[:, f] = (1 - lift_w[:, None]) * ch.ankles[:, f] + lift_w[:, None] * kick_pos
    ch.contact[:, f] = (lift_w <= 0.0).astype(np.float64)
    # Arms come up for balance.
    for k in (0, 1):
        set_arm_angles(
            ch, body, k, 0.5 * on_leg, REST_ABD + 0.3 * on_leg, 0.0, REST_ELBOW + 1.1 * on_leg
        )
    return Segment(ch, (0.0, 0.0, 0.0))


register(
    "kick", sample_kick, build_kick, lambda p: p["count"] > KICK_MAX, f"count > {KICK_MAX} kicks"
)


# --------------------------------------------------------------------------------------------
# bow


def sample_bow(rng: np.random.Generator, body: Body) -> Params:
    return {
        "angle_deg": uni_held(rng, 15.0, BOW_MAX_DEG, 70.0, 1),
        "down_time": uni(rng, 0.8, 1.3),
        "hold": uni(rng, 0.3, 1.5, 2),
        "up_time": uni(rng, 0.8, 1.2),
    }


def build_bow(p: Params, body: Body, fps: float) -> Segment:
    pre = 0.3
    end = pre + p["down_time"] + p["hold"] + p["up_time"] + 0.3
    t, ch = start(body, end, fps)
    b = timing.ramp(t, pre, pre + p["down_time"]) - timing.ramp(
        t, end - 0.3 - p["up_time"], end - 0.3
    )
    th = math.radians(p["angle_deg"]) * b
    ch.tilt[:, 0] = 0.55 * th
    ch.spine[:, 0] = 0.45 * th
    ch.head[:, 0] = 0.12 * th
    ch.pelvis[:, 0] = -0.14 * body.scale * np.sin(th)  # hips go back as the chest goes forward
    ch.pelvis[:, 2] = body.stand_z - 0.01 * body.scale * b
    # Arms hang mostly with gravity: counter-rotate the relaxed pose against the lean.
    wr, el = rest_arms(body, len(t))
    r = rot_y(-0.8 * th)
    ch.wrists = np.einsum("nij,nkj->nki", r, wr)
    ch.elbows = np.einsum("nij,nkj->nki", r, el)
    return Segment(ch, (0.0, 0.0, 0.0))


register(
    "bow", sample_bow, build_bow, lambda p: p["angle_deg"] > BOW_MAX_DEG,
    f"angle_deg > {BOW_MAX_DEG:g}",
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# lunge


def sample_lunge(rng: np.random.Generator, body: Body) -> Params:
    return {
        "side": pick(rng, LR),  # leading leg
        "reps": int_held(rng, 1, LUNGE_MAX, 3),
        "depth": uni(rng, 0.2, 0.36),  # pelvis drop, fraction of leg length
        "step": uni(rng, 0.7, 0.95),  # step length, fraction of leg length
        "hold": uni(rng, 0.2, 0.6, 2),
        "hands_on_hips": bool(rng.random() < 0.5),
    }


def build_lunge(p: Params, body: Body, fps: float) -> Segment:
    sc = body.scale
    f = side_index(p["side"])
    rear = 1 - f
    base = stance_xy(body)
    out_t, down_t = 0.5, 0.6
    rep_len = out_t + 2 * down_t + p["hold"] + out_t
    pre = 0.35
    starts = [pre + j * (rep_len + 0.2) for j in range(p["reps"])]
    steps = []
    front = base[f] + np.array([p["step"] * body.leg, 0.0])
    for s0 in starts:
        steps.append(
            loco.Step(f, s0, s0 + out_t, front, 0.08 * sc, toe_off=0.2, toe_time=0.15,
                      touchdown=-0.2, strike_time=0.12)
        )  # fmt: skip
        back = s0 + rep_len - out_t
        steps.append(
            loco.Step(f, back, back + out_t, base[f], 0.08 * sc, toe_off=0.25, toe_time=0.15)
        )
    end = starts[-1] + rep_len + 0.45
    t, ch = start(body, end, fps)
    air = loco.place_feet(ch, t, base, steps, body)
    ch.pelvis[:, :2] = loco.support_sway(ch.ankles, air, 0.12 * fps, 0.25)
    prof = _reps_profile(t, [s0 + out_t for s0 in starts], 2 * down_t + p["hold"], down_t)
    ch.pelvis[:, 2] = body.stand_z - p["depth"] * body.leg * prof
    # The rear heel comes up: the foot rolls onto its ball.
    ch.ankles[:, rear] += loco.foot_roll(body, 0.7 * prof, np.tile([1.0, 0.0], (len(t), 1)))
    ch.tilt[:, 0] = 0.04 * prof
    ch.head[:, 0] = 0.05 * prof
    if p["hands_on_hips"]:
        act = timing.window(t, 0.1, end - 0.1, 0.35)
        for k in (0, 1):
            blend_arm(ch, k, act, *hands_on_hips(body, k))
    else:
        for k in (0, 1):  # arms drift out a little for balance at the bottom
            set_arm_angles(ch, body, k, 0.0, REST_ABD + 0.1 * prof, 0.0, REST_ELBOW)
    return Segment(ch, (0.0, 0.0, 0.0))


register("lunge", sample_lunge, build_lunge, lambda p: p["reps"] > LUNGE_MAX, f"reps > {LUNGE_MAX}")


# --------------------------------------------------------------------------------------------
# side_bend


def sample_side_bend(rng: np.random.Generator, body: Body) -> Params:
    side = pick(rng, ("left", "right", "both"))
    reps = integer(rng, 1, 2 if side == "both" else 3)  # "both": pairs of bends
    bends = reps * (2 if side == "both" else 1)
    return {
        "side": side,
        "reps": reps,
        "angle_deg": uni_held(rng, 15.0, SIDE_BEND_MAX_DEG, 40.0, 1),
        "period": uni(rng, 1.5, min(2.6, 8.5 / bends - 0.2)),
        "arm_over": bool(rng.random() < 0.6),  # reach the opposite arm over the head
    }


def build_side_bend(p: Params, body: Body, fps: float) -> Segment:
    pre, per, pause = 0.3, p["period"], 0.2
    n = p["reps"] * (2 if p["side"] == "both" else 1)
    first = 1 if p["side"] in ("left", "both") else -1
    dirs = [first * (-1) ** j if p["side"] == "both" else first for j in range(n)]
    starts = [pre + j * (per + pause) for j in range(n)]
    end = starts[-1] + per + 0.3
    t, ch = start(body, end, fps)
    th = math.radians(p["angle_deg"])
    bend = np.zeros(len(t))
    arm_up = np.zeros((len(t), 2))
    for s0, d in zip(starts, dirs, strict=True):
        w = timing.window(t, s0, s0 + per, 0.42 * per)
        bend += d * w
        arm_up[:, 0 if d < 0 else 1] += w  # the arm on the far side goes over
    ch.spine[:, 1] = 0.8 * th * bend
    ch.tilt[:, 1] = -0.2 * th * bend  # hips tilt so the chest leans further
    ch.pelvis[:, 1] = -0.03 * body.scale * bend  # hips shift away from the lean
    ch.head[:, 1] = 0.0
    act = timing.window(t, pre - 0.2, end - 0.1, 0.35)
    for k in (0, 1):
        if p["arm_over"]:
            up = arm_up[:, k]
            set_arm_angles(ch, body, k, 0.25 * up, REST_ABD + 2.45 * up, 0.0, REST_ELBOW + 0.4 * up)
        else:
            blend_arm(ch, k, act, *hands_on_hips(body, k))
    return Segment(ch, (0.0, 0.0, 0.0))


register(
    "side_bend", sample_side_bend, build_side_bend, lambda p: p["angle_deg"] > SIDE_BEND_MAX_DEG,
    f"angle_deg > {SIDE_BEND_MAX_DEG:g}",
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# march_in_place


def sample_march_in_place(rng: np.random.Generator, body: Body) -> Params:
    return {
        "steps": int_held(rng, 4, MARCH_MAX_STEPS, 12),
        "step_time": uni(rng, 0.42, 0.65),
        "knee_deg": uni(rng, 35.0, 85.0, 1),  # thigh angle at the top of each step
        "first_foot": pick(rng, LR),
    }


def build_march_in_place(p: Params, body: Body, fps: float) -> Segment:
    sc = body.scale
    st = p["step_time"]
    pre = 0.35
    th = math.radians(p["knee_deg"])
    up = body.thigh * (1.0 - math.cos(th))
    fwd = body.thigh * math.sin(th) * 0.9
    base = stance_xy(body)
    f0 = side_index(p["first_foot"])
    steps = []
    for k in range(p["steps"]):
        f = (f0 + k) % 2
        t0 = pre + k * st
        steps.append(
            loco.Step(f, t0, t0 + 0.85 * st, base[f], up, fwd=(fwd, 0.0), toe_off=0.3,
                      toe_time=0.12, touchdown=0.15, strike_time=0.1)
        )  # fmt: skip
    last = steps[-1].land
    t, ch = start(body, last + 0.45, fps)
    air = loco.place_feet(ch, t, base, steps, body)
    ch.pelvis[:, :2] = loco.support_sway(ch.ankles, air, 0.2 * st * fps, 0.55)
    act = timing.window(t, pre - 0.2, last + 0.2, 0.3)
    ch.pelvis[:, 2] = body.stand_z - 0.015 * sc * act
    # Opposite arm to the raised knee; the signal is +1 while the left knee is up.
    signal = air[:, 0] - air[:, 1]
    swing_arms(ch, body, signal, 0.35 + 0.25 * th / 1.5, act, elbow=1.2, elbow_gain=0.1)
    ch.spine[:, 0] = -0.03 * act
    return Segment(ch, (0.0, 0.0, 0.0))


register(
    "march_in_place", sample_march_in_place, build_march_in_place,
    lambda p: p["steps"] > MARCH_MAX_STEPS, f"steps > {MARCH_MAX_STEPS}",
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# dance_step


def sample_dance_step(rng: np.random.Generator, body: Body) -> Params:
    moves = int_held(rng, 2, DANCE_MAX_MOVES, 8)
    return {
        "moves": moves,
        # Faster tempos for long routines keep clips under 10 s.
        "bpm": uni(rng, max(90.0, 14.5 * moves), 132.0, 1),
        "width": uni(rng, 0.2, 0.32),
        "first": pick(rng, LR),
        "bounce": uni(rng, 0.015, 0.045),
    }


def build_dance_step(p: Params, body: Body, fps: float) -> Segment:
    """Step-touch: step to one side, bring the other foot in, then the other way; bounce on
    the beat, hips and arms swaying with the steps."""
    sc = body.scale
    beat = 60.0 / p["bpm"]
    wid = p["width"] * sc
    pre = 0.35
    base = stance_xy(body)
    d0 = side_sign(p["first"])
    steps, dir_keys_t, dir_keys = [], [0.0, pre], [0.0, 0.0]
    offset = 0.0
    for j in range(p["moves"]):
        d = d0 * (-1) ** j
        lead, trail = (0, 1) if d > 0 else (1, 0)
        offset += d * wid
        for foot, k in ((lead, 2 * j), (trail, 2 * j + 1)):
            t0 = pre + k * beat
            tgt = base[foot] + np.array([0.0, offset])
            steps.append(
                loco.Step(foot, t0, t0 + 0.65 * beat, tgt, 0.06 * sc, toe_off=0.25, toe_time=0.1,
                          touchdown=0.1, strike_time=0.08)
            )  # fmt: skip
        dir_keys_t.append(pre + (2 * j + 0.8) * beat)
        dir_keys.append(float(d))
    last = steps[-1].land
    end = last + 0.5
    dir_keys_t += [last + 0.2, end]
    dir_keys += [0.0, 0.0]
    t, ch = start(body, end, fps)
    air = loco.place_feet(ch, t, base, steps, body)
    ch.pelvis[:, :2] = loco.support_sway(ch.ankles, air, 0.2 * beat * fps, 0.5)
    act = timing.window(t, pre - 0.25, last + 0.3, 0.3)
    phase = 2 * np.pi * (t - pre) / beat
    ch.pelvis[:, 2] = (
        body.stand_z - (0.02 * sc + p["bounce"] * sc * (0.5 - 0.5 * np.cos(phase))) * act
    )
    sway = timing.hermite(t, np.array(dir_keys_t), np.array(dir_keys), "smooth")
    ch.tilt[:, 1] = 0.07 * sway * act
    ch.spine[:, 1] = -0.05 * sway * act
    ch.spine[:, 2] = 0.12 * sway * act
    ch.head[:, 0] = 0.04 * np.sin(phase) * act
    for k, s in enumerate(SIDES):
        lead_arm = np.maximum(s * sway, 0.0)
        set_arm_angles(
            ch, body, k, (0.45 + 0.35 * lead_arm) * act, REST_ABD + 0.2 * act, 0.0,
            REST_ELBOW + (1.35 - 0.3 * lead_arm) * act,
        )  # fmt: skip
    return Segment(ch, (0.0, offset, 0.0))


register(
    "dance_step", sample_dance_step, build_dance_step, lambda p: p["moves"] > DANCE_MAX_MOVES,
    f"moves > {DANCE_MAX_MOVES}",
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# stand_idle


def sample_stand_idle(rng: np.random.Generator, body: Body) -> Params:
    return {
        "duration": uni_held(rng, 2.0, IDLE_MAX_S, 7.0, 2),
        "variant": pick(rng, ("still", "shift_weight", "look_around")),
        "look_deg": uni(rng, 25.0, 55.0, 1),
        "first": pick(rng, LR),
    }


def build_stand_idle(p: Params, body: Body, fps: float) -> Segment:
    dur = p["duration"]
    t, ch = start(body, dur, fps)
    s = side_sign(p["first"])
    base = stance_xy(body)
    if p["variant"] == "shift_weight":
        w = timing.window(t, 0.3, dur - 0.3, min(1.0, 0.3 * dur))
        ch.pelvis[:, 1] = 0.65 * base[0][1] * s * w
        ch.tilt[:, 1] = -0.05 * s * w  # the unloaded hip drops
        ch.spine[:, 1] = 0.03 * s * w
        ch.pelvis[:, 2] -= 0.015 * body.scale * w
    elif p["variant"] == "look_around":
        a = math.radians(p["look_deg"])
        keys_t = np.array(
            [0.0, 0.3, 0.3 + 0.3 * (dur - 0.6), 0.3 + 0.7 * (dur - 0.6), dur - 0.3, dur]
        )
        yaw = timing.hermite(t, keys_t, np.array([0.0, 0.0, s * a, -s * a, 0.0, 0.0]))
        ch.head[:, 1] = 0.75 * yaw
        ch.spine[:, 2] = 0.25 * yaw
    else:
        # Still, but alive: a slow, small sway (the whole clip also breathes).
        ch.pelvis[:, 1] = (
            0.008 * body.scale * np.sin(2 * np.pi * t / dur) * timing.window(t, 0, dur, 0.5)
        )
    return Segment(ch, (0.0, 0.0, 0.0))


register(
    "stand_idle", sample_stand_idle, build_stand_idle, lambda p: p["duration"] > IDLE_MAX_S,
    f"duration > {IDLE_MAX_S} s",
)  # fmt: skip
