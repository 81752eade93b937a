"""Families that leave the ground: jump in place, jump forward, jumping jacks.

A jump is keyframed on the pelvis height with cubic Hermite pieces: crouch, push off to a
take-off height at which the legs are just extended (heels raised), a flight piece whose end
slopes are +-v0 so the Hermite cubic is exactly the ballistic parabola, touchdown at the same
height, absorb, recover. The feet stay planted until take-off and ride with the pelvis in the air.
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
    int_held,
    register,
    set_arm_angles,
    stance_xy,
    start,
    uni,
    uni_held,
)
from data_pipelines.synthetic.kinematics import REST_ABD, REST_ELBOW, Channels, max_pelvis_z

G = 9.81
JUMP_MAX_REPS = 2  # jump_in_place with more jumps is held out (sampled 1-3)
JUMP_FAR = 1.0  # jump_forward farther than this (m) is held out (sampled 0.3-1.2)
JACKS_MAX_REPS = 6  # jumping_jacks with more repetitions are held out (sampled 2-8)


TOE_ROLL = 0.6  # heel-rise angle (rad) at take-off and touchdown


def _takeoff_z(body: Body, feet_xy: np.ndarray, pelvis_xy: np.ndarray, pitch: float) -> float:
    """Pelvis height at which both legs are just extended, up on the balls of the feet."""
    roll = loco.foot_roll(body, np.full(2, TOE_ROLL), np.tile([1.0, 0.0], (2, 1)))
    ank = (np.concatenate([feet_xy, np.full((2, 1), body.ankle_h)], 1) + roll)[None]
    return float(
        max_pelvis_z(body, ank, pelvis_xy[None], np.zeros(1), np.array([[pitch, 0.0]]), 0.99)[0]
    )


def _jumps(
    body: Body,
    fps: float,
    *,
    reps: int,
    height: float,
    distance: float,
    crouch: float,
    pre: float = 0.3,
) -> tuple[np.ndarray, Channels, float]:
    """One or more two-footed jumps, each covering ``distance`` forward. Returns times, channels
    and the total distance."""
    sc = body.scale
    v0 = math.sqrt(2.0 * G * height)
    flight = 2.0 * v0 / G
    lead = min(0.14 * sc, 0.22 * distance)  # pelvis ahead of the feet at take-off
    vx = (distance - 2.0 * lead) / flight
    lean_to, lean_land = 0.06 + 0.1 * distance, 0.12 + 0.1 * distance
    z_s = body.stand_z
    base = stance_xy(body)

    # Keys: (time, x, dx, z, dz, torso pitch, arm flex)
    keys = [(0.0, 0.0, 0.0, z_s, 0.0, 0.0, 0.0), (pre, 0.0, 0.0, z_s, 0.0, 0.0, 0.0)]
    t = pre + 0.42  # first crouch
    flights = []
    x0 = 0.0
    for j in range(reps):
        keys.append((t, x0 - 0.05 * sc, 0.0, z_s - crouch, 0.0, 0.3 + 0.15 * distance, -0.7))
        z_to = _takeoff_z(body, base + [x0, 0.0], np.array([x0 + lead, 0.0]), 0.5 * lean_to)
        t_to = t + 0.22
        keys.append((t_to, x0 + lead, vx, z_to, v0, lean_to, 1.75))
        t_land = t_to + flight
        keys.append(
            (
                t_to + 0.5 * flight,
                x0 + 0.5 * distance,
                vx,
                z_to + height,
                0.0,
                0.5 * (lean_to + lean_land),
                1.35,
            )
        )
        keys.append((t_land, x0 + distance - lead, vx, z_to, -v0, lean_land, 0.6))
        flights.append((t_to, t_land, x0, z_to))
        x0 += distance
        t = t_land + 0.24
        last = j == reps - 1
        absorb = (0.6 if last else 1.0) * crouch
        keys.append(
            (
                t,
                x0 - (0.02 if last else 0.05) * sc,
                0.0,
                z_s - absorb,
                0.0,
                0.3,
                0.15 if last else -0.55,
            )
        )
        if not last:
            t += 0.05  # a short rebound at the bottom
    keys.append((t + 0.5, x0, 0.0, z_s, 0.0, 0.0, 0.0))
    end = t + 0.5 + 0.3
    keys.append((end, x0, 0.0, z_s, 0.0, 0.0, 0.0))
    k = np.array(keys)

    tt, ch = start(body, end, fps)
    ch.pelvis[:, 0] = timing.hermite(tt, k[:, 0], k[:, 1], k[:, 2])
    ch.pelvis[:, 2] = timing.hermite(tt, k[:, 0], k[:, 3], k[:, 4])
    pitch = timing.hermite(tt, k[:, 0], k[:, 5], "smooth")
    ch.tilt[:, 0] = 0.5 * pitch
    ch.spine[:, 0] = 0.5 * pitch
    ch.head[:, 0] = -0.4 * pitch
    flex = timing.hermite(tt, k[:, 0], k[:, 6], "smooth")
    for a in (0, 1):
        set_arm_angles(
            ch, body, a, flex, REST_ABD + 0.08 * np.abs(flex), 0.0, REST_ELBOW + 0.15 * np.abs(flex)
        )

    # Feet: roll onto the balls into take-off and back flat after touchdown; in the air they
    # ride with the pelvis (plus a little tuck) and travel forward with a smooth ease.
    lift = np.zeros(len(tt))
    fx = np.zeros(len(tt))
    angle = np.zeros(len(tt))
    for t_to, t_land, _, z_to in flights:
        angle += TOE_ROLL * (
            timing.ramp(tt, t_to - 0.14, t_to) - timing.ramp(tt, t_land, t_land + 0.12)
        )
        air = (tt > t_to) & (tt < t_land)
        u = (tt - t_to) / (t_land - t_to)
        lift += np.where(air, ch.pelvis[:, 2] - z_to + 0.25 * height * timing.parabola(u), 0.0)
        fx += np.where(tt >= t_to, distance * timing.minjerk(u), 0.0)
        ch.contact[air] = 0.0
    roll = loco.foot_roll(body, angle, np.tile([1.0, 0.0], (len(tt), 1)))
    ch.ankles[:, :, 0] = fx[:, None]
    ch.ankles[:, :, 2] = body.ankle_h + lift[:, None]
    ch.ankles += roll[:, None, :]
    return tt, ch, x0


def sample_jump_in_place(rng: np.random.Generator, body: Body) -> Params:
    return {"reps": int_held(rng, 1, JUMP_MAX_REPS, 3), "height": uni(rng, 0.08, 0.35)}


def build_jump_in_place(p: Params, body: Body, fps: float) -> Segment:
    h = p["height"] * body.scale
    crouch = float(np.clip(0.1 + 0.4 * h, 0.1, 0.24)) * body.scale
    _, ch, _ = _jumps(body, fps, reps=p["reps"], height=h, distance=0.0, crouch=crouch)
    return Segment(ch, (0.0, 0.0, 0.0))


register(
    "jump_in_place", sample_jump_in_place, build_jump_in_place,
    lambda p: p["reps"] > JUMP_MAX_REPS, f"reps > {JUMP_MAX_REPS}",
)  # fmt: skip


def sample_jump_forward(rng: np.random.Generator, body: Body) -> Params:
    return {"distance": uni_held(rng, 0.3, JUMP_FAR, 1.2)}


def build_jump_forward(p: Params, body: Body, fps: float) -> Segment:
    d = p["distance"]
    h = (0.1 + 0.12 * d / 1.2) * body.scale
    crouch = (0.14 + 0.06 * d) * body.scale
    _, ch, dist = _jumps(body, fps, reps=1, height=h, distance=d, crouch=crouch)
    return Segment(ch, (dist, 0.0, 0.0))


register(
    "jump_forward", sample_jump_forward, build_jump_forward,
    lambda p: p["distance"] > JUMP_FAR, f"distance > {JUMP_FAR} m",
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# jumping_jacks


def sample_jumping_jacks(rng: np.random.Generator, body: Body) -> Params:
    return {
        "reps": int_held(rng, 2, JACKS_MAX_REPS, 8),
        "period": uni(rng, 0.75, 1.1),  # seconds per out-and-in
        "spread": uni(rng, 0.16, 0.28),  # extra half-width of the feet when out (m at 1.70 m)
    }


def build_jumping_jacks(p: Params, body: Body, fps: float) -> Segment:
    sc = body.scale
    per = p["period"]
    hop = 0.05 * sc
    flight = 2.0 * math.sqrt(2.0 * 0.05 / G) + 0.04
    pre = 0.4
    base = stance_xy(body)
    wide = base * np.array([1.0, 1.0 + p["spread"] * sc / body.stance_w])
    steps, hops = [], []
    for j in range(p["reps"]):
        for k, tgt in ((0, wide), (1, base)):
            t0 = pre + j * per + k * per / 2
            hops.append(t0)
            for f in (0, 1):
                steps.append(
                    loco.Step(f, t0, t0 + flight, tgt[f], hop, toe_off=0.5, toe_time=0.1,
                              touchdown=0.4, strike_time=0.08, ballistic=True)
                )  # fmt: skip
    last = hops[-1] + flight
    t, ch = start(body, last + 0.6, fps)
    loco.place_feet(ch, t, base, steps, body)
    z = np.full(len(t), body.stand_z)
    out = np.zeros(len(t))  # 0 feet together / arms down, 1 feet apart / arms up
    for i, t0 in enumerate(hops):
        u = (t - t0) / flight
        z += hop * timing.parabola(u)
        nxt = hops[i + 1] if i + 1 < len(hops) else last + 0.45
        z -= 0.05 * sc * np.sin(np.pi * np.clip((t - t0 - flight) / (nxt - t0 - flight), 0, 1))
        out += (1 if i % 2 == 0 else -1) * timing.ramp(t, t0 - 0.05, t0 + flight + 0.05)
    act = timing.window(t, pre - 0.25, last + 0.35, 0.25)
    ch.pelvis[:, 2] = z + 0.03 * sc * act
    abd = REST_ABD + (2.75 - REST_ABD) * out
    for k in (0, 1):
        set_arm_angles(ch, body, k, 0.15 * out, abd, 0.0, REST_ELBOW + 0.1 * out)
    ch.head[:, 0] = -0.05 * out
    return Segment(ch, (0.0, 0.0, 0.0))


register(
    "jumping_jacks", sample_jumping_jacks, build_jumping_jacks,
    lambda p: p["reps"] > JACKS_MAX_REPS, f"reps > {JACKS_MAX_REPS}",
)  # fmt: skip
