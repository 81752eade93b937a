"""Footstep planning: ankle tracks from a list of steps, a gait planner, pelvis from the feet.

A step moves one ankle from where it stands to a new spot over [lift, land]. Between steps the
foot is flat and the ankle exactly still (planted feet cannot slide), except that the foot rolls
about the ball of the foot into lift-off (the heel rises, carrying the ankle up and a little
forward) and about the heel out of touchdown, as a real ankle does.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from data_pipelines.synthetic import timing
from data_pipelines.synthetic.body import Body
from data_pipelines.synthetic.kinematics import Channels


@dataclasses.dataclass
class Step:
    """One foot moving to a new spot (segment frame, metres, seconds, radians).

    foot: 0 left, 1 right. target: [2] ground position of the ankle once the foot is flat.
    height: extra ankle lift at mid-swing; fwd: [2] horizontal offset at mid-swing (a knee
    raised in front while marching). direction: [2] unit vector the foot points along once
    landed (its roll axis). toe_off: heel-rise angle reached at lift-off (the foot rolls about
    the ball, so the ankle rises and moves forward), over toe_time seconds before lift;
    touchdown: foot pitch at touchdown, settling flat over strike_time (negative: heel first,
    toes up; positive: on the balls of the feet, as when landing a hop).
    ballistic: parabolic lift (jumps, hops) instead of the smooth swing bump.
    land_speed: [2] horizontal ankle velocity just before touchdown (a running foot still moves
    forward when it lands; 0 eases it in).
    """

    foot: int
    lift: float
    land: float
    target: Sequence[float]
    height: float = 0.08
    fwd: Sequence[float] = (0.0, 0.0)
    direction: Sequence[float] = (1.0, 0.0)
    toe_off: float = 0.0
    toe_time: float = 0.0
    touchdown: float = 0.0
    strike_time: float = 0.0
    ballistic: bool = False
    land_speed: Sequence[float] = (0.0, 0.0)


def foot_roll(body: Body, angle: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Ankle offset [n, 3] from its flat position when the foot pitches by ``angle`` [n]:
    positive lifts the heel (pivot at the ball of the foot), negative lifts the toes (pivot at
    the back of the heel). direction: [n, 2] the way the foot points."""
    h = body.ankle_h
    b = np.maximum(angle, 0.0)
    g = np.maximum(-angle, 0.0)
    along = np.where(
        angle >= 0.0,
        body.toe * (1.0 - np.cos(b)) + h * np.sin(b),
        body.heel * (np.cos(g) - 1.0) - h * np.sin(g),
    )
    up = np.where(
        angle >= 0.0,
        body.toe * np.sin(b) + h * (np.cos(b) - 1.0),
        body.heel * np.sin(g) + h * (np.cos(g) - 1.0),
    )
    return np.concatenate([along[:, None] * direction, up[:, None]], -1)


def foot_tracks(
    t: np.ndarray, start: np.ndarray, steps: Sequence[Step], body: Body
) -> tuple[np.ndarray, np.ndarray]:
    """Ankle positions for both feet. t: [n]; start: [2, 2] ground xy of (left, right), both
    feet pointing +x.

    Steps of one foot must not overlap in time. Between steps an ankle is exactly still except
    for the roll of the foot into lift-off and out of touchdown. Returns ankles [n, 2, 3] and
    swing activity [n, 2] (0 when on the ground, 1 at mid-swing; used to weight support).
    """
    n = len(t)
    ankles = np.empty((n, 2, 3))
    air = np.zeros((n, 2))
    h0 = body.ankle_h
    for f in (0, 1):
        mine = sorted((s for s in steps if s.foot == f), key=lambda s: s.lift)
        if not mine:
            ankles[:, f, :2] = start[f]
            ankles[:, f, 2] = h0
            continue
        k = len(mine)
        lift = np.array([s.lift for s in mine])
        land = np.array([s.land for s in mine])
        flat = np.concatenate([start[f][None], np.array([s.target for s in mine], np.float64)])
        dirs = np.concatenate([[[1.0, 0.0]], np.array([s.direction for s in mine], np.float64)])
        height = np.array([s.height for s in mine])
        fwd = np.array([s.fwd for s in mine], np.float64)
        toe = np.array([s.toe_off for s in mine])
        toe_t = np.maximum([s.toe_time for s in mine], 1e-6)
        land_a = np.array([s.touchdown for s in mine])
        heel_t = np.maximum([s.strike_time for s in mine], 1e-6)
        bal = np.array([s.ballistic for s in mine])
        vland = np.array([s.land_speed for s in mine], np.float64)

        idx = np.searchsorted(lift, t, side="right") - 1  # latest step begun; -1 before any
        i = np.maximum(idx, 0)
        swinging = (idx >= 0) & (t < land[i])
        # On the ground on spot idx + 1 (flat index; 0 = start): settle from the last touchdown,
        # roll onto the toes before the next lift-off.
        j = idx + 1
        nxt = np.minimum(j, k - 1)
        settle = np.where(
            idx >= 0, land_a[i] * (1.0 - timing.minjerk((t - land[i]) / heel_t[i])), 0.0
        )
        rise = np.where(
            j < k, toe[nxt] * timing.minjerk((t - lift[nxt] + toe_t[nxt]) / toe_t[nxt]), 0.0
        )
        ground = np.concatenate([flat[j], np.full((n, 1), h0)], -1)
        ground += foot_roll(body, settle + rise, dirs[j])

        # In the air: from the rolled lift-off pose to the touchdown pose of step i.
        tau = np.clip((t - lift[i]) / np.maximum(land[i] - lift[i], 1e-6), 0.0, 1.0)
        off = np.concatenate([flat[i], np.full((n, 1), h0)], -1) + foot_roll(body, toe[i], dirs[i])
        on = np.concatenate([flat[i + 1], np.full((n, 1), h0)], -1) + foot_roll(
            body, land_a[i], dirs[i + 1]
        )
        s = timing.minjerk(tau)[:, None]
        pos = off + s * (on - off)
        # Hermite end slope for a foot landing on the move: shift the path by h11 * T * v.
        dur = (land[i] - lift[i])[:, None]
        h11 = (tau**3 - tau**2)[:, None]
        pos[:, :2] += timing.bump(tau)[:, None] * fwd[i] + h11 * dur * vland[i]
        pos[:, 2] += height[i] * np.where(bal[i], timing.parabola(tau), timing.bump(tau))
        ankles[:, f] = np.where(swinging[:, None], pos, ground)
        air[:, f] = np.where(swinging, np.sin(np.pi * tau), 0.0)
    return ankles, air


def place_feet(
    ch: Channels, t: np.ndarray, start: np.ndarray, steps: Sequence[Step], body: Body
) -> np.ndarray:
    """Set the channels' ankle targets and contact flags from steps; returns swing activity
    [n, 2] (see :func:`foot_tracks`)."""
    ch.ankles, air = foot_tracks(t, start, steps, body)
    ch.contact = (air == 0.0).astype(np.float64)
    return air


def support_sway(
    ankles: np.ndarray, air: np.ndarray, sigma_frames: float, gain: float = 0.5
) -> np.ndarray:
    """Pelvis xy [n, 2] following the feet, shifted toward the supporting foot.

    The plain mid-point of the ankles, low-passed, plus ``gain`` times the pull of a
    support-weighted mid-point (a swinging foot carries little weight): the side-to-side sway
    of a person shifting weight from foot to foot.
    """
    w = 1.0 - 0.85 * air  # [n, 2]
    mid = ankles[..., :2].mean(1)
    weighted = (w[..., None] * ankles[..., :2]).sum(1) / w.sum(1)[:, None]
    smid = timing.gaussian_smooth(mid, sigma_frames)
    return smid + gain * (timing.gaussian_smooth(weighted, sigma_frames) - smid)


def lateral_sway(
    ankles: np.ndarray, air: np.ndarray, sigma_frames: float, gain: float
) -> np.ndarray:
    """Only the sideways (segment y) part of :func:`support_sway`'s pull: [n]."""
    w = 1.0 - 0.85 * air
    weighted = (w * ankles[..., 1]).sum(1) / w.sum(1)
    return gain * timing.gaussian_smooth(weighted - ankles[..., 1].mean(1), sigma_frames)


@dataclasses.dataclass
class Gait:
    """A planned straight walk/run: steps plus the pelvis progress along the travel direction."""

    steps: list[Step]
    direction: np.ndarray  # [2] unit travel direction in the segment frame
    speed: float
    a0: float
    a1: float
    d0: float
    d1: float
    end_time: float  # last touchdown

    @property
    def distance(self) -> float:
        return self.speed * (
            0.5 * (self.a1 - self.a0) + (self.d0 - self.a1) + 0.5 * (self.d1 - self.d0)
        )

    def progress(self, t: np.ndarray) -> np.ndarray:
        """Distance travelled by the pelvis at times t [n] (speed eases up, cruises, eases down)."""
        up = (self.a1 - self.a0) * timing.minjerk_integral((t - self.a0) / (self.a1 - self.a0))
        up = up + np.maximum(t - self.a1, 0.0)
        dn = (self.d1 - self.d0) * timing.minjerk_integral((t - self.d0) / (self.d1 - self.d0))
        dn = dn + np.maximum(t - self.d1, 0.0)
        return self.speed * (up - dn)

    def speed_factor(self, t: np.ndarray) -> np.ndarray:
        """Current speed / cruise speed, [n] in [0, 1]."""
        return timing.ramp(t, self.a0, self.a1) - timing.ramp(t, self.d0, self.d1)


def plan_gait(
    body: Body,
    *,
    speed: float,
    num_steps: int,
    step_time: float,
    swing: float,
    first_foot: int,
    start_time: float,
    direction: Sequence[float] = (1.0, 0.0),
    width: float | None = None,
    height: float = 0.08,
    toe_off: float = 0.0,
    touchdown: float = 0.0,
    under: float | None = None,
    land_speed: float = 0.0,
    accel_steps: float = 1.6,
    decel_steps: float = 1.6,
) -> Gait:
    """Footsteps for ``num_steps`` alternating steps along ``direction`` (the body keeps facing +x).

    The pelvis moves first (a smooth speed profile) and every foot lands where the pelvis will be
    ``under`` seconds after touchdown (default 0.4 of a step: at touchdown the pelvis is a
    little nearer the front foot, since the rear foot is rolling onto its toes), so the legs always straddle the body; the last two steps bring the feet
    side by side at the end. Step k lifts at start_time + k * step_time and swings for
    ``swing * step_time``. The last step is the closing step (it counts as a step).
    """
    under = 0.4 * step_time if under is None else under
    direction = np.asarray(direction, np.float64)
    lateral = np.array([-direction[1], direction[0]]) * (1.0 if direction[0] >= 0 else -1.0)
    n = max(int(num_steps), 3)
    lifts = start_time + step_time * np.arange(n)
    lands = lifts + swing * step_time
    a0 = start_time - 0.3 * step_time
    a1 = start_time + accel_steps * step_time
    d1 = lands[-1] + 0.15 * step_time
    d0 = d1 - decel_steps * step_time
    if d0 < a1:  # too few steps to reach cruise speed: meet in the middle
        a1 = d0 = 0.5 * (a1 + d0)
    gait = Gait([], direction, float(speed), a0, a1, d0, d1, float(lands[-1]))
    total = gait.distance
    along = np.concatenate([gait.progress(lands[: n - 2] + under), [total, total]])
    gw = body.stance_w if width is None else width
    feet_side = [(first_foot + k) % 2 for k in range(n)]
    for k in range(n):
        f = feet_side[k]
        w = body.stance_w if k >= n - 2 else gw
        pos = along[k] * direction + (w if f == 0 else -w) * lateral
        # Gait initiation and the closing step roll the foot less.
        roll = 0.4 if k == 0 else 0.7 if k == 1 else 0.8 if k == n - 1 else 1.0
        closing = k == n - 1
        gait.steps.append(
            Step(
                foot=f,
                lift=float(lifts[k]),
                land=float(lands[k]),
                target=pos,
                height=height * (0.6 if closing else 1.0),
                direction=(1.0, 0.0),
                toe_off=toe_off * roll,
                toe_time=0.45 * step_time,
                touchdown=0.0 if closing else touchdown,
                strike_time=0.2 * step_time,
                land_speed=tuple(
                    land_speed * float(gait.speed_factor(np.array([lands[k]]))[0]) * direction
                ),
            )
        )
    return gait


def forward_separation(ankles: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """How far the left ankle is ahead of the right along the heading: [n] (metres)."""
    d = ankles[:, 0, :2] - ankles[:, 1, :2]
    return d[:, 0] * np.cos(yaw) + d[:, 1] * np.sin(yaw)
