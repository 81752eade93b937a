"""The eight vision tasks: instructions, the scripted motion that solves a scene, and success.

The tasks mirror the seed paper's vision table: turn to an object (``turn_to``), hold an
object (``hold``), wave to a person (``wave``), avoid an obstacle (``avoid``), jump over an
object (``jump_over``), dance with a partner (``dance``), punch an obstacle (``punch``), kick a
ball (``kick``). Their scenes come from :func:`hvla_jax.vision.scenes.sample_scene`.

Instructions never say where the object is (no left/right, near/far, ahead...): the position
has to come from the image, so text alone cannot solve a scene.

Scripted motions are built from the synthetic generator's families
(:mod:`data_pipelines.synthetic.families`: turn, walk, kick, punch, jump_forward, wave,
dance_step) chained by its ``_assemble`` and solved by its kinematics, for a random subject;
only the holding pose is composed here (from the same channel tools). The subject starts at
the origin facing +x (the robot's pose in the scene); joints are in our 15-joint skeleton
(:mod:`hvla_jax.skeleton`), metres, z up. What each motion does:

=========  ================================================================================
turn_to    turns in place by the target's bearing
hold       turns and walks up to the box, then holds it with both hands on its sides
wave       turns to face the person, then waves one raised hand
avoid      turns off the line to the obstacle, on its free side, and walks past it
jump_over  turns and walks up to the hurdle, then jumps over it with both feet
dance      turns to face the partner, then dances step-touch
punch      turns and walks so that a fist lands on the obstacle, then punches it
kick       turns and walks so that the ball is in front of the nearer leg, then kicks it
=========  ================================================================================

:func:`success` judges any motion (scripted, generated, or tracked by the robot) against the
scene with one criterion per task (see its docstring and :data:`CRITERIA`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from data_pipelines.synthetic import timing
from data_pipelines.synthetic.body import NUM_SUBJECTS, Body, subject_body
from data_pipelines.synthetic.families import Segment, get_family
from data_pipelines.synthetic.families.base import blend_arm, start
from data_pipelines.synthetic.families.locomotion import walk_step_length
from data_pipelines.synthetic.generator import _assemble, _breathing
from data_pipelines.synthetic.kinematics import SIDES, pelvis_rotation, rot_y, solve
from hvla_jax import skeleton
from hvla_jax.clip import facing_angle
from hvla_jax.vision.scenes import HURDLE_HALF_DEPTH, LAYOUTS, Scene, SceneObject

TASKS: tuple[str, ...] = (
    "turn_to",
    "hold",
    "wave",
    "avoid",
    "jump_over",
    "dance",
    "punch",
    "kick",
)
if set(TASKS) != set(LAYOUTS):  # a task added to one module and not the other
    raise RuntimeError(f"TASKS and scenes.LAYOUTS differ: {sorted(set(TASKS) ^ set(LAYOUTS))}")

# --------------------------------------------------------------------------------------------
# Instructions

# Noun phrases per object kind (colours are fixed per kind, see scenes.RGBA).
NOUNS: Mapping[str, tuple[str, ...]] = {
    "ball": ("the ball", "the red ball", "the football", "the soccer ball"),
    "box": ("the box", "the brown box", "the package", "the cardboard box"),
    "obstacle": ("the obstacle", "the pillar", "the purple pillar", "the column", "the post"),
    "person": ("the person", "the man", "the woman", "that person", "the human"),
    "marker": ("the marker", "the green marker", "the flag", "the target marker"),
    "hurdle": ("the hurdle", "the yellow bar", "the barrier", "the low bar"),
}
PARTNER_NOUNS = ("your partner", "your dance partner", "the person", "the dancer")

# Templates per task; "{obj}" is replaced by a noun phrase of the target's kind.
PHRASINGS: Mapping[str, tuple[str, ...]] = {
    "turn_to": (
        "turn to {obj}",
        "turn towards {obj}",
        "face {obj}",
        "turn and face {obj}",
        "look at {obj}",
        "turn around to look at {obj}",
        "rotate until you face {obj}",
        "orient yourself towards {obj}",
        "point your body at {obj}",
        "turn your body to face {obj}",
        "please face {obj}",
        "find {obj} and turn to it",
    ),
    "hold": (
        "hold {obj}",
        "grab {obj}",
        "pick up {obj}",
        "go and hold {obj}",
        "walk over and grab {obj}",
        "take hold of {obj} with both hands",
        "get {obj}",
        "hold {obj} in your hands",
        "reach for {obj} and hold it",
        "go to {obj} and grasp it",
        "hug {obj}",
        "please hold {obj}",
    ),
    "wave": (
        "wave to {obj}",
        "wave at {obj}",
        "say hello to {obj}",
        "greet {obj} with a wave",
        "wave hello to {obj}",
        "turn to {obj} and wave",
        "give {obj} a wave",
        "wave your hand at {obj}",
        "say hi to {obj} by waving",
        "face {obj} and wave hello",
        "wave goodbye to {obj}",
        "greet {obj}",
    ),
    "avoid": (
        "avoid {obj}",
        "walk past {obj}",
        "walk around {obj}",
        "go around {obj}",
        "get past {obj} without touching it",
        "walk on without bumping into {obj}",
        "steer clear of {obj}",
        "keep walking and avoid {obj}",
        "walk by {obj} without hitting it",
        "dodge {obj}",
        "move past {obj} carefully",
        "make your way past {obj}",
    ),
    "jump_over": (
        "jump over {obj}",
        "hop over {obj}",
        "leap over {obj}",
        "clear {obj} with a jump",
        "go and jump over {obj}",
        "walk up to {obj} and jump over it",
        "jump across {obj}",
        "get over {obj} by jumping",
        "hurdle {obj}",
        "jump over {obj} with both feet",
        "make a jump over {obj}",
        "take a leap over {obj}",
    ),
    "dance": (
        "dance with {obj}",
        "dance for {obj}",
        "face {obj} and dance",
        "dance together with {obj}",
        "show {obj} your dance moves",
        "turn to {obj} and start dancing",
        "have a dance with {obj}",
        "dance facing {obj}",
        "do a little dance with {obj}",
        "join {obj} in a dance",
        "bust a move with {obj}",
        "groove with {obj}",
    ),
    "punch": (
        "punch {obj}",
        "hit {obj}",
        "strike {obj} with your fist",
        "go and punch {obj}",
        "throw a punch at {obj}",
        "box {obj}",
        "walk up to {obj} and hit it",
        "give {obj} a punch",
        "attack {obj} with a punch",
        "punch {obj} hard",
        "jab {obj}",
        "smack {obj} with your fist",
    ),
    "kick": (
        "kick {obj}",
        "kick {obj} away",
        "go and kick {obj}",
        "give {obj} a kick",
        "walk up to {obj} and kick it",
        "shoot {obj}",
        "boot {obj}",
        "kick {obj} hard",
        "take a shot with {obj}",
        "strike {obj} with your foot",
        "punt {obj}",
        "approach {obj} and kick it",
    ),
}
# Words that would give the object's place away; no phrasing or noun may contain them.
FORBIDDEN_WORDS = (
    "left", "right", "front", "ahead", "behind", "near", "far", "close", "side", "metre",
    "meter", "degree", "straight", "there", "here", "forward", "back", "clockwise",
)  # fmt: skip

if set(PHRASINGS) != set(TASKS):
    raise RuntimeError(f"PHRASINGS and TASKS differ: {sorted(set(PHRASINGS) ^ set(TASKS))}")


def target_kind(task: str) -> str | None:
    """The only kind a task's target can be, or None when several are possible (turn_to)."""
    _check_task(task)
    kinds = LAYOUTS[task].kinds
    return kinds[0] if len(kinds) == 1 else None


def instruction(task: str, rng: np.random.Generator, kind: str | None = None) -> str:
    """A random phrasing of ``task`` about an object of ``kind`` (default: the task's only
    target kind; required for turn_to, whose target may be any kind)."""
    _check_task(task)
    kind = kind if kind is not None else target_kind(task)
    if kind is None:
        raise ValueError(f"kind: task {task!r} targets several kinds {LAYOUTS[task].kinds}; "
                         f"give the target's kind")  # fmt: skip
    if kind not in NOUNS:
        raise ValueError(f"kind: unknown object kind {kind!r}; expected one of {tuple(NOUNS)}")
    nouns = PARTNER_NOUNS if task == "dance" else NOUNS[kind]
    template = PHRASINGS[task][int(rng.integers(len(PHRASINGS[task])))]
    return template.format(obj=nouns[int(rng.integers(len(nouns)))])


def scene_instruction(scene: Scene, rng: np.random.Generator) -> str:
    """A random instruction for a scene (about its target)."""
    return instruction(scene.task, rng, scene.target.kind)


_DETERMINERS = ("the", "a", "an", "that", "this", "your")


def noun_phrases(text: str) -> list[tuple[int, int, str]]:
    """The object noun phrases in ``text``: (first word, one past the last word, kind), word
    indices into ``re.findall("[a-z]+", text.lower())``. A phrase is a head noun of
    :data:`NOUNS` after a determiner and up to two other words ("the ball", "a red ball",
    "that big yellow bar"); so "box the pillar" holds one phrase, the obstacle's."""
    import re

    heads: dict[str, str] = {}
    for kind, nouns in NOUNS.items():
        for n in nouns:
            heads.setdefault(n.split()[-1], kind)
    words = re.findall(r"[a-z]+", text.lower())
    spans: list[tuple[int, int, str]] = []
    for i, w in enumerate(words):
        if w not in heads:
            continue
        dets = [j for j in range(max(0, i - 3), i) if words[j] in _DETERMINERS]
        if dets and (not spans or spans[-1][1] <= dets[-1]):
            spans.append((dets[-1], i + 1, heads[w]))
    return spans


def mentioned_kinds(text: str) -> list[str]:
    """The object kinds that ``text`` names (:func:`noun_phrases`), in order of first mention."""
    found: list[str] = []
    for _, _, kind in noun_phrases(text):
        if kind not in found:
            found.append(kind)
    return found


def _check_task(task: str) -> None:
    if task not in TASKS:
        raise ValueError(f"task: unknown task {task!r}; expected one of {TASKS}")


# --------------------------------------------------------------------------------------------
# Scripted motions

SUBJECT_POOL_SEED = 0  # subjects come from the synthetic dataset's seed-0 pool
MIN_TURN_DEG = 5.0  # smaller turns are skipped where only the facing matters
MIN_APPROACH_TURN_DEG = 0.5  # and where a walk follows (0.5 deg: 2 cm off after 2.4 m)
KICK_TOUCH = 0.0  # the ankle at full extension touches the ball's surface (metres inside)
PUNCH_DEPTH = 0.03  # the fist lands this far inside the obstacle's surface
AVOID_CLEARANCE = 0.5  # the path passes this far from the obstacle's surface
AVOID_BEYOND = 0.6  # and ends this far past its far side (along x)
HOLD_GAP = 0.03  # wrists this far outside the box's side faces
JUMP_DISTANCE = (0.85, 1.0)  # take-off to landing (m)
MAX_SECONDS = 8.0

_L_ANKLE, _R_ANKLE = skeleton.JOINT_INDEX["left_ankle"], skeleton.JOINT_INDEX["right_ankle"]
_L_WRIST, _R_WRIST = skeleton.JOINT_INDEX["left_wrist"], skeleton.JOINT_INDEX["right_wrist"]
_L_SHOULDER = skeleton.JOINT_INDEX["left_shoulder"]
_R_SHOULDER = skeleton.JOINT_INDEX["right_shoulder"]
_HEAD, _PELVIS = skeleton.JOINT_INDEX["head"], skeleton.ROOT

Chosen = list[tuple[str, dict[str, Any], Segment]]


def _uni(rng: np.random.Generator, lo: float, hi: float) -> float:
    return round(float(rng.uniform(lo, hi)), 3)


def _seg(name: str, params: dict[str, Any], body: Body, fps: float):
    return (name, params, get_family(name).build(params, body, fps))


def _turn(
    rng: np.random.Generator,
    body: Body,
    fps: float,
    angle: float,
    min_deg: float = MIN_TURN_DEG,
    hurry: float = 0.0,
) -> Chosen:
    """A turn in place by ``angle`` radians (+ left); nothing under ``min_deg`` degrees;
    quicker steps when hurrying (``hurry`` in [0, 1])."""
    deg = math.degrees(angle)
    if abs(deg) < min_deg:
        return []
    params = {
        "direction": "left" if deg > 0 else "right",
        "angle_deg": abs(deg),
        "step_time": _uni(rng, 0.4, 0.55 - 0.15 * hurry),
    }
    return [_seg("turn", params, body, fps)]


def _walk(
    rng: np.random.Generator, body: Body, fps: float, distance: float, pace: float = 1.1
) -> Chosen:
    """A straight walk of exactly ``distance`` metres (stance centre to stance centre).

    A nominal speed is drawn from [pace, pace + 0.3] m/s; of the step counts around the one
    that speed suggests, the one whose solved speed is nearest it wins (a walk's length grows
    as speed ** 0.55 at a fixed step count, so the speed for a distance is solved for)."""
    if distance < 0.02:
        return []
    v0 = _uni(rng, pace, pace + 0.3)
    first = "left" if rng.random() < 0.5 else "right"
    swing = _uni(rng, 0.7, 1.3)
    fam = get_family("walk")
    guess = distance / walk_step_length(v0, body) + 1.48
    best = None
    for steps in sorted(
        {int(np.clip(math.floor(guess), 3, 10)), int(np.clip(math.ceil(guess), 3, 10))}
    ):
        params = {"speed": v0, "steps": steps, "first_foot": first, "arm_swing": swing}
        for _ in range(8):
            seg = fam.build(params, body, fps)
            got = seg.end[0]
            if abs(got - distance) < 1e-4:
                break
            params["speed"] = params["speed"] * (distance / got) ** (1.0 / 0.55)
        if best is None or abs(params["speed"] - v0) < abs(best[0]["speed"] - v0):
            best = (params, seg)
    return [("walk", *best)]


def _approach(target: SceneObject, ox: float, oy: float) -> tuple[float, float]:
    """(turn, walk): turning by ``turn`` radians then walking ``walk`` metres straight puts the
    target's centre at (ox, oy) in the body frame of the final stance."""
    r = target.distance
    if r * r <= oy * oy:
        return target.bearing, 0.0
    walk = max(math.sqrt(r * r - oy * oy) - ox, 0.0)
    return target.bearing - math.atan2(oy, walk + ox), walk


def _solo_joints(body: Body, seg, fps: float) -> np.ndarray:
    """Joints [T, 15, 3] of one segment on its own, from the origin facing +x."""
    ch, _ = _assemble(body, [seg], fps, (0.0, 0.0, 0.0))
    return solve(body, ch, fps)


def _finish(rng: np.random.Generator, body: Body, chosen: Chosen, fps: float) -> np.ndarray:
    ch, _ = _assemble(body, chosen, fps, (0.0, 0.0, 0.0))
    _breathing(rng, ch, fps)
    joints = solve(body, ch, fps)
    low = joints[..., 2].min()
    if low < 0.0:  # as the generator does: a safety net only
        joints[..., 2] -= low
    return joints.astype(np.float32)


def _hold_segment(
    body: Body, fps: float, box_x: float, box_z: float, half: float, reach: float, hold: float
) -> Segment:
    """Reach both hands to the side faces of a box centred at (box_x, 0, box_z) in the stance
    frame and keep holding it until the end. The subject bends the knees and leans forward as
    much as the box's height needs (the arm reaching at most 0.9 of its length)."""
    pre = 0.3
    t, ch = start(body, pre + reach + hold, fps)
    b = timing.ramp(t, pre, pre + reach)
    sc = body.scale
    # Smallest lean, then knee bend, that brings both shoulders within reach of the faces.
    target = [np.array([box_x, s * (half + HOLD_GAP), box_z]) for s in SIDES]
    best = None
    for lean_deg in (0.0, 8.0, 16.0, 24.0, 32.0):
        lean = math.radians(lean_deg)
        tilt = np.array([[0.45 * lean, 0.0]])
        rot_p = pelvis_rotation(np.zeros(1), tilt)
        rot_s = (rot_p @ rot_y(np.array([0.55 * lean])))[0]
        px = -0.12 * math.sin(lean) * sc  # hips back to balance
        for drop in np.linspace(0.0, 0.35 * body.leg, 36):
            pelvis = np.array([px, 0.0, body.stand_z - drop])
            chest = pelvis + body.spine * rot_s[:, 2]
            rel = [
                rot_s.T @ (target[k] - (chest + rot_s @ body.shoulder_offset(s)))
                for k, s in enumerate(SIDES)
            ]
            if max(np.linalg.norm(r) for r in rel) <= 0.9 * body.arm:
                best = (lean, px, drop, rel)
                break
        if best is not None and best[2] <= 0.22 * body.leg:
            break
    if best is None:  # out of reach: stretch as far as the arms go (success will tell)
        best = (lean, px, drop, rel)
    lean, px, drop, rel = best
    ch.tilt[:, 0] = 0.45 * lean * b
    ch.spine[:, 0] = 0.55 * lean * b
    ch.pelvis[:, 0] = px * b
    ch.pelvis[:, 2] = body.stand_z - drop * b
    ch.head[:, 0] = -0.3 * lean * b
    for k, s in enumerate(SIDES):
        blend_arm(ch, k, b, rel[k], np.array([-0.3, s * 1.0, -0.6]))
    return Segment(ch, (0.0, 0.0, 0.0))


def _go(rng: np.random.Generator, body: Body, fps: float, turn: float, walk: float, hurry: float):
    """Turn by ``turn`` radians, then walk ``walk`` metres (faster when hurrying)."""
    return _turn(rng, body, fps, turn, MIN_APPROACH_TURN_DEG, hurry) + _walk(
        rng, body, fps, walk, 1.1 + 0.4 * hurry
    )


def _plan(scene: Scene, body: Body, rng: np.random.Generator, fps: float, hurry: float) -> Chosen:
    """The segments of a scene's scripted motion; ``hurry`` in [0, 1] trades variety (more
    repetitions, slower walks) for a shorter clip."""
    tgt = scene.target
    task = scene.task
    side = "left" if tgt.xy[1] >= 0 else "right"
    most = lambda lo, hi: int(rng.integers(lo, max(lo, round(hi - hurry * (hi - lo))) + 1))
    if task == "turn_to":
        chosen = _turn(rng, body, fps, tgt.bearing)
        if not chosen:
            idle = {"duration": 2.0, "variant": "still", "look_deg": 30.0, "first": "left"}
            chosen = [_seg("stand_idle", idle, body, fps)]
        return chosen
    if task == "wave":
        params = {
            "side": "left" if rng.random() < 0.5 else "right",
            "count": most(2, 4),
            "frequency": _uni(rng, 1.4, 2.4),
            "amplitude_deg": _uni(rng, 15.0, 32.0),
            "raise_deg": _uni(rng, 85.0, 100.0),
        }
        return _turn(rng, body, fps, tgt.bearing, hurry=hurry) + [_seg("wave", params, body, fps)]
    if task == "dance":
        moves = most(2, 5)
        params = {
            "moves": moves,
            "bpm": _uni(rng, max(90.0, 14.5 * moves), 132.0),
            "width": _uni(rng, 0.2, 0.32),
            "first": "left" if rng.random() < 0.5 else "right",
            "bounce": _uni(rng, 0.015, 0.045),
        }
        return _turn(rng, body, fps, tgt.bearing, hurry=hurry) + [
            _seg("dance_step", params, body, fps)
        ]
    if task == "kick":
        params = {
            "side": side,
            "count": 1,
            "height_deg": _uni(rng, 18.0, 30.0),
            "snap": _uni(rng, 0.13, 0.2),
        }
        kick = _seg("kick", params, body, fps)
        ankle = _solo_joints(body, kick, fps)[:, _L_ANKLE if side == "left" else _R_ANKLE]
        a = ankle[int(np.argmax(ankle[:, 0]))]  # full extension
        turn, walk = _approach(tgt, a[0] + tgt.size - KICK_TOUCH, a[1])
        return _go(rng, body, fps, turn, walk, hurry) + [kick]
    if task == "punch":
        params = {
            "side": side,
            "count": most(1, 3),
            "interval": _uni(rng, 0.45, 0.75),
            "stance": bool(rng.random() < 0.5),
        }
        punch = _seg("punch", params, body, fps)
        wrist = _solo_joints(body, punch, fps)[:, _L_WRIST if side == "left" else _R_WRIST]
        w = wrist[int(np.argmax(wrist[:, 0]))]  # full extension
        turn, walk = _approach(tgt, w[0] + tgt.size - PUNCH_DEPTH, w[1])
        return _go(rng, body, fps, turn, walk, hurry) + [punch]
    if task == "hold":
        box_x = tgt.size + 0.22 * body.scale
        reach, secs = _uni(rng, 0.7, 1.0), _uni(rng, 1.5, 2.0 - 0.5 * hurry)
        hold = _hold_segment(body, fps, box_x, tgt.height - tgt.size, tgt.size, reach, secs)
        turn, walk = _approach(tgt, box_x, 0.0)
        return _go(rng, body, fps, turn, walk, hurry) + [("hold", {}, hold)]
    if task == "jump_over":
        jump = _seg("jump_forward", {"distance": _uni(rng, *JUMP_DISTANCE)}, body, fps)
        feet = _solo_joints(body, jump, fps)[:, [_L_ANKLE, _R_ANKLE]]
        apex = int(np.argmax(feet[:, :, 2].min(1)))  # the feet's highest point: over the bar
        turn, walk = _approach(tgt, float(feet[apex, :, 0].mean()), 0.0)
        return _go(rng, body, fps, turn, walk, hurry) + [jump]
    # avoid: a straight line from the start that passes the obstacle on its free side
    ox, oy = tgt.xy
    s = 1.0 if oy >= 0 else -1.0
    rho = math.hypot(ox, oy)
    clearance = min(tgt.size + AVOID_CLEARANCE, 0.95 * rho)
    heading = math.atan2(oy, ox) - s * math.asin(clearance / rho)
    walk = (ox + tgt.size + AVOID_BEYOND) / math.cos(heading)
    return _go(rng, body, fps, heading, walk, hurry)


def scripted_motion(scene: Scene, rng: np.random.Generator, fps: float = 20.0) -> np.ndarray:
    """The motion that solves ``scene``: joints [T, 15, 3] float32, 2-8 s at ``fps``, starting
    at the origin facing +x. The subject and the motion's free parameters come from ``rng``."""
    if not isinstance(scene, Scene):
        raise ValueError(f"scene: expected a Scene, got {type(scene).__name__}")
    _check_task(scene.task)
    if not 1.0 <= float(fps) <= 1000.0:
        raise ValueError(f"fps: expected a frame rate in [1, 1000], got {fps}")
    fps = float(fps)
    body = subject_body(SUBJECT_POOL_SEED, int(rng.integers(NUM_SUBJECTS)))
    max_frames = int(math.floor(MAX_SECONDS * fps + 1e-6)) + 1
    for hurry in (0.0, 0.5, 1.0):  # shorten the plan until it fits in MAX_SECONDS
        chosen = _plan(scene, body, rng, fps, hurry)
        frames = 1 + sum(seg.channels.n - 1 for _, _, seg in chosen)
        if frames <= max_frames:
            break
    joints = _finish(rng, body, chosen, fps)
    return joints[:max_frames]


# --------------------------------------------------------------------------------------------
# Success

TURN_TOLERANCE_DEG = 20.0
FACE_TOLERANCE_DEG = 30.0  # wave and dance
KICK_REACH = 0.12  # an ankle this close to the ball's surface...
KICK_SPEED = 1.0  # ...moving at least this fast (m/s) just before
PUNCH_REACH = 0.08
PUNCH_SPEED = 1.5
PUNCH_EXTENSION = 0.9  # shoulder-wrist distance / arm length at contact
BODY_CLEARANCE = 0.15  # the pelvis keeps this far from a punched obstacle
AVOID_MARGIN = 0.25  # the pelvis keeps this far from an avoided obstacle's surface...
AVOID_PASS_BY = 0.5  # ...and comes within AVOID_MARGIN + this of it (passes close by)
HOLD_REACH = 0.10  # both wrists this close to the box...
HOLD_SECONDS = 1.0  # ...for this long
SOLE = 0.04  # the sole is about this far below the ankle joint
JUMP_FOOTPRINT_MARGIN = 0.10
WAVE_SECONDS = 0.5
DANCE_SECONDS = 2.0
DANCE_SPEED = 0.16  # mean joint speed (m/s) while dancing (waving: ~0.1)
DANCE_TRAVEL = 0.6  # dancing in place: the pelvis ends within this of where it started (m)
DANCE_STEPS = 2  # each foot leaves the ground at least this often while dancing
FOOT_LIFT = 0.03  # an ankle this far above its lowest point is off the ground (m)
APPROACH_WINDOW = 0.3  # seconds before contact in which the striking limb must be fast

CRITERIA: Mapping[str, str] = {
    "turn_to": f"final facing within {TURN_TOLERANCE_DEG:g} deg of the direction to the target",
    "hold": f"both wrists within {HOLD_REACH} m of the box, on opposite sides, for "
    f">= {HOLD_SECONDS} s",
    "wave": f"finally facing the person (<= {FACE_TOLERANCE_DEG:g} deg) and a wrist above the "
    f"head for >= {WAVE_SECONDS} s, moving side to side (>= 2 reversals)",
    "avoid": f"the pelvis ends past the obstacle (along x), never comes within "
    f"{AVOID_MARGIN} m of its surface, and passes it within {AVOID_MARGIN + AVOID_PASS_BY:g} m",
    "jump_over": "the pelvis crosses the bar within its length; each foot passes over the bar "
    "within its length and above its top, and no foot touches it; both feet are above its top "
    "when the pelvis crosses it; both land beyond it",
    "dance": f"faces the partner (<= {FACE_TOLERANCE_DEG:g} deg) for >= {DANCE_SECONDS} s at the "
    f"end, in place (pelvis travel <= {DANCE_TRAVEL} m), each foot stepping >= {DANCE_STEPS} "
    f"times, moving (mean joint speed >= {DANCE_SPEED} m/s)",
    "punch": f"a wrist within {PUNCH_REACH} m of the obstacle, faster than {PUNCH_SPEED} m/s "
    f"just before, the arm stretched (>= {PUNCH_EXTENSION} of its length), the pelvis never "
    f"within {BODY_CLEARANCE} m of it",
    "kick": f"an ankle within {KICK_REACH} m of the ball's surface, faster than {KICK_SPEED} m/s "
    f"just before, the other foot on the ground",
}


def _wrap(a: np.ndarray | float) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _speeds(joints: np.ndarray, fps: float) -> np.ndarray:
    """Per-joint speeds [T, 15] (m/s; frame 0 repeats frame 1)."""
    v = np.linalg.norm(np.diff(joints, axis=0), axis=-1) * fps
    return np.concatenate([v[:1], v], 0)


def _facing_error(joints: np.ndarray, xy: tuple[float, float]) -> np.ndarray:
    """[T] angle (radians, >= 0) between the facing and the direction from pelvis to xy."""
    p = joints[:, _PELVIS, :2]
    to = np.arctan2(xy[1] - p[:, 1], xy[0] - p[:, 0])
    return np.abs(_wrap(facing_angle(joints) - to))


def _strike(dist: np.ndarray, speed: np.ndarray, fps: float) -> tuple[float, float, int, int]:
    """The closest approach over limbs: dist, speed [T, L] -> (distance, peak speed in the
    APPROACH_WINDOW before it, frame, limb)."""
    t, k = np.unravel_index(int(np.argmin(dist)), dist.shape)
    lo = max(0, t - int(round(APPROACH_WINDOW * fps)))
    return float(dist[t, k]), float(speed[lo : t + 1, k].max()), int(t), int(k)


def _lifts(z: np.ndarray, ground: float) -> int:
    """How many times a foot leaves the ground: z [T] of its ankle."""
    up = z > ground + FOOT_LIFT
    return int((up[1:] & ~up[:-1]).sum() + up[0])


def _to_local(points: np.ndarray, obj: SceneObject) -> np.ndarray:
    """World xy [..., 2] -> the object's frame (its yaw)."""
    d = points - np.asarray(obj.xy)
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def _crossing(u: np.ndarray, values: np.ndarray) -> np.ndarray | None:
    """``values`` [T, K] linearly interpolated where ``u`` [T] last goes from below 0 to 0 or
    above (a point's last passage over a line), or None if it never does."""
    up = np.flatnonzero((u[:-1] < 0.0) & (u[1:] >= 0.0))
    if not len(up):
        return None
    t = int(up[-1])
    w = float(-u[t] / (u[t + 1] - u[t]))
    return (1.0 - w) * values[t] + w * values[t + 1]


def _longest_run(mask: np.ndarray) -> int:
    best = run = 0
    for m in mask:
        run = run + 1 if m else 0
        best = max(best, run)
    return best


def success(scene: Scene, joints: np.ndarray, fps: float = 20.0) -> tuple[bool, dict[str, float]]:
    """Whether ``joints`` [T, 15, 3] (the scene's frame: the robot starts at the origin facing
    +x) does the scene's task, and the measured quantities (see :data:`CRITERIA`)."""
    if not isinstance(scene, Scene):
        raise ValueError(f"scene: expected a Scene, got {type(scene).__name__}")
    _check_task(scene.task)
    joints = np.asarray(joints, np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (skeleton.NUM_JOINTS, 3) or len(joints) < 2:
        raise ValueError(f"joints: expected [T >= 2, 15, 3], got {list(joints.shape)}")
    if not np.all(np.isfinite(joints)):
        raise ValueError("joints: contains NaN or infinite values")
    fps = float(fps)
    tgt = scene.target
    task = scene.task
    speed = _speeds(joints, fps)
    pelvis = joints[:, _PELVIS]
    c = np.asarray(tgt.xy)

    if task == "turn_to":
        err = math.degrees(float(_facing_error(joints, tgt.xy)[-1]))
        return err <= TURN_TOLERANCE_DEG, {"facing_error_deg": err}

    if task == "kick":
        centre = np.array([*tgt.xy, tgt.size])
        feet = joints[:, [_L_ANKLE, _R_ANKLE]]
        dist = np.linalg.norm(feet - centre, axis=-1) - tgt.size
        d, v, t, k = _strike(dist, speed[:, [_L_ANKLE, _R_ANKLE]], fps)
        # the other foot stands (a kick, not a jump into the ball)
        stand = float(feet[t, 1 - k, 2] - feet[..., 2].min())
        ok = d <= KICK_REACH and v >= KICK_SPEED and stand <= FOOT_LIFT
        return ok, {"foot_distance": d, "foot_speed": v, "standing_foot_height": stand}

    if task == "punch":
        hands = joints[:, [_L_WRIST, _R_WRIST]]
        horiz = np.maximum(np.linalg.norm(hands[..., :2] - c, axis=-1) - tgt.size, 0.0)
        dist = horiz + np.maximum(hands[..., 2] - tgt.height, 0.0)
        d, v, t, k = _strike(dist, speed[:, [_L_WRIST, _R_WRIST]], fps)
        # the arm is stretched out at contact (a punch, not a hand bumping into it)
        sh, el, wr = ((_L_SHOULDER, _L_WRIST - 1, _L_WRIST), (_R_SHOULDER, _R_WRIST - 1, _R_WRIST))[
            k
        ]
        length = np.linalg.norm(joints[t, el] - joints[t, sh]) + np.linalg.norm(
            joints[t, wr] - joints[t, el]
        )
        ext = float(np.linalg.norm(joints[t, wr] - joints[t, sh]) / max(length, 1e-9))
        clear = float((np.linalg.norm(pelvis[:, :2] - c, axis=-1) - tgt.size).min())
        ok = d <= PUNCH_REACH and v >= PUNCH_SPEED and ext >= PUNCH_EXTENSION
        ok = ok and clear >= BODY_CLEARANCE
        return ok, {"hand_distance": d, "hand_speed": v, "arm_extension": ext,
                    "pelvis_clearance": clear}  # fmt: skip

    if task == "avoid":
        clear = float((np.linalg.norm(pelvis[:, :2] - c, axis=-1) - tgt.size).min())
        beyond = float(pelvis[-1, 0] - (c[0] + tgt.size))
        ok = AVOID_MARGIN <= clear <= AVOID_MARGIN + AVOID_PASS_BY and beyond > 0.0
        return ok, {"pelvis_clearance": clear, "final_beyond": beyond}

    if task == "jump_over":
        feet = joints[:, [_L_ANKLE, _R_ANKLE]]
        uv = _to_local(feet[..., :2], tgt)
        over = (np.abs(uv[..., 0]) <= HURDLE_HALF_DEPTH + JUMP_FOOTPRINT_MARGIN) & (
            np.abs(uv[..., 1]) <= tgt.size + 0.05
        )
        lift = feet[..., 2] - SOLE - tgt.height  # sole above the top (m)
        # each foot's last passage over the bar's line: within its length, above its top
        passes = [_crossing(uv[:, k, 0], np.stack([uv[:, k, 1], lift[:, k]], -1)) for k in (0, 1)]
        feet_over = all(p is not None and abs(p[0]) <= tgt.size for p in passes)
        pass_lift = min(p[1] if p is not None else -np.inf for p in passes)
        touch = min(float(lift[over].min()) if over.any() else np.inf, pass_lift)
        pl = _to_local(pelvis[:, :2], tgt)
        pu = pl[:, 0]
        crossed = bool(pu[0] < -HURDLE_HALF_DEPTH and pu[-1] > HURDLE_HALF_DEPTH)
        cross_t = int(np.argmax(pu >= 0.0)) if crossed else 0
        above = float(lift[cross_t].min()) if crossed else float("-inf")
        along = float(abs(pl[cross_t, 1])) if crossed else float("inf")
        crossed = crossed and along <= tgt.size
        landed = float(uv[-1, :, 0].min() - HURDLE_HALF_DEPTH)
        ok = touch > 0.0 and crossed and feet_over and above > 0.0 and landed > 0.0
        return ok, {
            "foot_clearance": float(touch),
            "feet_above_at_crossing": above,
            "landed_beyond": landed,
            "crossed": float(crossed),
            "crossing_off_centre": along,
            "feet_over_bar": float(feet_over),
        }

    if task == "hold":
        hands = joints[:, [_L_WRIST, _R_WRIST]]
        uv = _to_local(hands[..., :2], tgt)
        dz = hands[..., 2] - (tgt.height - tgt.size)
        q = np.concatenate([uv, dz[..., None]], -1)
        dist = np.linalg.norm(np.maximum(np.abs(q) - tgt.size, 0.0), axis=-1)  # [T, 2]
        apart = uv[:, 0, 1] - uv[:, 1, 1] >= tgt.size  # left hand on the box's left
        holding = (dist <= HOLD_REACH).all(1) & apart
        secs = _longest_run(holding) / fps
        return secs >= HOLD_SECONDS, {
            "hold_seconds": secs,
            "min_hand_distance": float(dist.max(1).min()),
        }

    err = np.degrees(_facing_error(joints, tgt.xy))
    if task == "wave":
        face = float(err[-1])
        best_raise, best_rev = 0.0, 0
        for w, sh in ((_L_WRIST, _L_SHOULDER), (_R_WRIST, _R_SHOULDER)):
            up = joints[:, w, 2] > joints[:, _HEAD, 2]
            raised = _longest_run(up) / fps
            yaw = facing_angle(joints)
            lat = -np.sin(yaw) * (joints[:, w, 0] - joints[:, sh, 0]) + np.cos(yaw) * (
                joints[:, w, 1] - joints[:, sh, 1]
            )
            x = lat[up] - lat[up].mean() if up.any() else np.zeros(0)
            signs = np.sign(x[np.abs(x) > 0.01])
            reversals = int((np.diff(signs) != 0).sum()) if len(signs) > 1 else 0
            if (raised, reversals) > (best_raise, best_rev):
                best_raise, best_rev = raised, reversals
        ok = face <= FACE_TOLERANCE_DEG and best_raise >= WAVE_SECONDS and best_rev >= 2
        return ok, {"facing_error_deg": face, "raised_seconds": best_raise,
                    "reversals": float(best_rev)}  # fmt: skip

    # dance: in the final stretch facing the partner, dancing in place, both feet stepping
    facing = err <= FACE_TOLERANCE_DEG
    bad = np.flatnonzero(~facing)
    first = min(int(bad[-1]) + 1 if len(bad) else 0, len(joints) - 1)
    secs = (len(joints) - first) / fps
    moving = float(speed[first:].mean())
    travel = float(np.linalg.norm(pelvis[-1, :2] - pelvis[first, :2]))
    feet = joints[:, [_L_ANKLE, _R_ANKLE], 2]
    steps = min(_lifts(feet[first:, k], float(feet.min())) for k in (0, 1))
    ok = secs >= DANCE_SECONDS and moving >= DANCE_SPEED and travel <= DANCE_TRAVEL
    ok = ok and steps >= DANCE_STEPS
    return ok, {
        "facing_seconds": secs,
        "mean_speed": moving,
        "travel": travel,
        "steps_per_foot": float(steps),
        "final_facing_error_deg": float(err[-1]),
    }


def fixed_motion_floor(
    scenes: Sequence[Scene],
    motions: Sequence[np.ndarray] | Mapping[str, Sequence[np.ndarray]],
    fps: float = 20.0,
    paired: bool = False,
) -> dict[str, dict[str, Any]]:
    """What ignoring the image can reach: per task of ``scenes``, the success rate on them of
    the best single motion among ``motions`` (the same motion whatever the scene).

    A model told the task but blind to the scene can at best learn one motion per task; if
    that motion solves a share of the scenes anyway (the target's range is inside the
    criterion's tolerance), that share is a floor the image-conditioned model must beat.

    scenes: the held-out scenes (any tasks). motions: the candidates, joints [T, 15, 3] each
    (e.g. the scripted motions of the training scenes), for every task or as a mapping task ->
    candidates. paired: ``motions`` is a sequence aligned with ``scenes`` (motion i solves
    scene i, e.g. the held-out scenes' own scripted motions): each candidate is scored on the
    other scenes of its task only (leave-one-out), never on its own.

    Returns per task: ``rate`` (the best candidate's success rate), ``successes``, ``trials``
    (scenes it was scored on), ``best`` (its index in that task's candidates; in ``motions``
    when paired), ``mean_rate`` (the average candidate's rate: a fixed motion picked at random).
    """
    scenes = list(scenes)
    for sc in scenes:
        if not isinstance(sc, Scene):
            raise ValueError(f"scenes: expected Scenes, got {type(sc).__name__}")
        _check_task(sc.task)
    if paired and (isinstance(motions, Mapping) or len(motions) != len(scenes)):
        raise ValueError(
            "motions: paired needs a sequence of one motion per scene, got "
            + (type(motions).__name__ if isinstance(motions, Mapping) else f"{len(motions)}")
            + f" for {len(scenes)} scenes"
        )
    out: dict[str, dict[str, Any]] = {}
    for task in TASKS:
        idx = [i for i, sc in enumerate(scenes) if sc.task == task]
        if not idx:
            continue
        if paired:
            cands = [(i, motions[i]) for i in idx]
        else:
            pool = motions.get(task, ()) if isinstance(motions, Mapping) else motions
            cands = list(enumerate(pool))
        if not cands:
            raise ValueError(f"motions: no candidate motion for task {task!r}")
        best, rates = None, []
        for ci, joints in cands:
            judged = [i for i in idx if not (paired and i == ci)]
            wins = sum(bool(success(scenes[i], joints, fps)[0]) for i in judged)
            rates.append(wins / max(len(judged), 1))
            if judged and (best is None or wins / len(judged) > best[0] / best[1]):
                best = (wins, len(judged), ci)
        wins, n, ci = best if best is not None else (0, 0, cands[0][0])
        out[task] = {"rate": wins / max(n, 1), "successes": wins, "trials": n, "best": ci,
                     "mean_rate": float(np.mean(rates))}  # fmt: skip
    return out
