"""Retargeting 15-joint human motion to the G1: root pose + 29 joint angles by batched Adam IK.

Pipeline (all of it jitted and ``vmap``ped over a batch of padded clips)::

    human joints [T, 15, 3] --scale_to_g1--> targets [T, 15, 3] (+ foot contacts [T, 2])
        --per-frame Adam, warm-started frame to frame (lax.scan)--> qpos init [T, 36]
        --whole-clip Adam (keypoints + limits + smoothness + feet)--> qpos [T, 36]

Scale normalisation (per subject, i.e. per clip): the human skeleton is rebuilt with the G1's
bone lengths (measured between the G1 keypoints of :mod:`hvla_jax.robot.g1` at the zero pose),
keeping the human's bone directions; the root trajectory is scaled by G1 leg length / human leg
length (so strides fit the shorter legs), and the whole target moves vertically so that the
lowest ankle of the clip stands at the G1's ankle height over a flat foot. Keypoint errors are
reported against these targets (mm).

Why two stages: per-frame IK warm-started from the previous frame's solution converges fast and
stays in the right basin (the first frame starts from the default pose turned to the human's
facing and gets more steps); it cannot see velocities or accelerations, so a second Adam pass
over the whole clip adds the smoothness terms and keeps planted feet still, starting from the
per-frame solution. Every Adam step is projected: joint angles clipped to the hard limits and the
root quaternion renormalised, so the output never leaves the joint ranges; the loss also
penalises entering the outer ``1 - soft_limit_factor`` of each range.

Foot-ground contact: a human foot is planted in a frame when its ankle is within
``contact_height`` of the clip's lowest ankle height and moves slower than ``contact_speed``
horizontally. The four sole corners of every G1 foot are kept above the floor (z = 0) in every
frame; planted feet are pulled flat onto the floor and, across frames, kept from sliding.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence

import flax.struct
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import optax

from hvla_jax import skeleton
from hvla_jax.clip import Clip, facing_angle, validate_joints
from hvla_jax.robot import g1
from hvla_jax.robot import kinematics as kin


@dataclasses.dataclass(frozen=True)
class RetargetConfig:
    """Retargeting hyper-parameters (hashable: a static argument of the jitted solver).

    Steps and learning rates of the three Adam phases (cosine-decayed to ``lr_final_frac``):
      first_frame_steps / first_frame_lr: frame 0, from the default pose.
      frame_steps / frame_lr: every later frame, from the previous frame's solution.
      clip_steps / clip_lr: all frames at once, from the per-frame solution (0 skips it).
    Loss weights (the loss is a weighted sum of means; units in brackets):
      keypoint: squared keypoint error, mean over the 15 joints [m^2].
      joint_limit: squared excursion past the soft limits [rad^2], summed over joints.
      rest: squared deviation from the default pose for every joint [rad^2]; joints that no
        keypoint determines (ankles, wrists: g1.UNDERDETERMINED_JOINTS) get ``rest_free``.
      velocity / acceleration: squared finite-difference velocity [(unit/s)^2] and acceleration
        [(unit/s^2)^2] of the whole qpos (root metres, quaternion, joint radians), mean.
      floor: squared depth of sole corners below the floor [m^2].
      foot_flat: squared height of a planted foot's sole corners [m^2].
      foot_slide: squared horizontal speed of a planted ankle [(m/s)^2].
    soft_limit_factor: the soft range is this fraction of each joint's range, centred (as
      Playground's G1).
    contact_height [m], contact_speed [m/s]: the human foot-planted test (human units).
    """

    first_frame_steps: int = 300
    first_frame_lr: float = 0.05
    frame_steps: int = 60
    frame_lr: float = 0.02
    clip_steps: int = 300
    clip_lr: float = 0.005
    lr_final_frac: float = 0.05
    keypoint: float = 1.0
    joint_limit: float = 1.0
    rest: float = 1e-5
    rest_free: float = 1e-3
    velocity: float = 1e-7
    acceleration: float = 1e-9
    floor: float = 10.0
    foot_flat: float = 1.0
    foot_slide: float = 1e-3
    soft_limit_factor: float = 0.95
    contact_height: float = 0.03
    contact_speed: float = 0.3

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"RetargetConfig.{f.name}: expected a finite value >= 0, got {v}")
        for name in ("first_frame_steps", "frame_steps", "clip_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"RetargetConfig.{name}: expected an int, got {v!r}")
        if self.first_frame_steps < 1 or self.frame_steps < 1:
            raise ValueError("RetargetConfig: first_frame_steps and frame_steps must be >= 1")
        if not 0 < self.soft_limit_factor <= 1:
            raise ValueError(
                f"RetargetConfig.soft_limit_factor: expected (0, 1], got {self.soft_limit_factor}"
            )


@flax.struct.dataclass
class RetargetResult:
    """Retargeted motion (a batch adds a leading [B] to every array).

    qpos: [T, 36] G1 root position, root quaternion (w, x, y, z), 29 joint angles.
    keypoints: [T, 15, 3] the G1's keypoints (FK of qpos), metres.
    targets: [T, 15, 3] the scale-normalised human keypoints they were fitted to.
    contact: [T, 2] bool, human left/right foot planted.
    mask: [T] bool, valid (unpadded) frames.
    scale: [] root-trajectory scale (G1 leg / human leg).
    error_mm: [T] per-frame mean keypoint error |keypoints - targets| (mm; 0 on padding).
    fps: frames per second.
    soft_limit_factor: the config's soft range the motion was solved with (what
      :func:`summarize` counts soft-limit violations against).
    """

    qpos: jax.Array
    keypoints: jax.Array
    targets: jax.Array
    contact: jax.Array
    mask: jax.Array
    scale: jax.Array
    error_mm: jax.Array
    fps: float = flax.struct.field(pytree_node=False, default=20.0)
    soft_limit_factor: float = flax.struct.field(
        pytree_node=False, default=RetargetConfig.soft_limit_factor
    )


# --------------------------------------------------------------------------------------------
# Constants of the G1 used by the solver (host numpy, folded into the compiled program)


@functools.lru_cache(maxsize=1)
def _g1_constants() -> dict[str, np.ndarray]:
    # Host side with MuJoCo (this runs while the solver is being traced).
    model = g1.load_model()
    data = mujoco.MjData(model)
    data.qpos[:] = 0.0
    data.qpos[3] = 1.0
    mujoco.mj_kinematics(model, data)
    kp0 = np.array([data.site(g1.KEYPOINT_SITE_PREFIX + k.joint).xpos for k in g1.KEYPOINTS])
    bones = np.array(skeleton.BONES)
    lengths = np.linalg.norm(kp0[bones[:, 1]] - kp0[bones[:, 0]], axis=-1)
    lo, hi = g1.joint_limits()
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    rest_free = np.zeros(g1.NUM_JOINTS, np.float32)
    rest_free[list(g1.UNDERDETERMINED_JOINTS)] = 1.0
    leg = [skeleton.JOINT_INDEX[n] for n in ("left_knee", "left_ankle")]
    leg_bones = [i for i, (_, c) in enumerate(skeleton.BONES) if c in leg]
    out = {
        "bone_lengths": lengths.astype(np.float32),  # [14], skeleton.BONES order
        "leg_length": np.float32(lengths[leg_bones].sum()),
        "lower": lo,
        "upper": hi,
        "centre": centre,
        "half": half,
        "rest": g1.default_pose(),
        "rest_free": rest_free,
        "foot_body": np.repeat(g1.body_ids(g1.FOOT_BODIES), len(g1.SOLE_CORNERS)),  # [8]
        "sole": np.tile(g1.SOLE_CORNERS, (len(g1.FOOT_BODIES), 1)),  # [8, 3]
    }
    tree = kin.g1_tree()
    out["point_body"] = np.concatenate([tree.keypoint_body, out["foot_body"]])  # [23]
    out["point_offset"] = np.concatenate([tree.keypoint_offset, out["sole"]])  # [23, 3]
    return out


def g1_bone_lengths() -> np.ndarray:
    """The G1's 14 bone lengths between keypoints at the zero pose (skeleton.BONES order). [14]"""
    return _g1_constants()["bone_lengths"].copy()


# --------------------------------------------------------------------------------------------
# Scale normalisation


def _masked_mean(x: jax.Array, mask: jax.Array, axis: int = 0) -> jax.Array:
    m = mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)).astype(x.dtype)
    return (x * m).sum(axis) / jnp.maximum(m.sum(axis), 1.0)


def scale_to_g1(
    joints: jax.Array, mask: jax.Array, fps: float, config: RetargetConfig = RetargetConfig()
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Human keypoints -> G1-sized targets, foot contacts and the trajectory scale.

    joints: [T, 15, 3] metres, z up (floor anywhere). mask: [T] valid frames.
    Returns (targets [T, 15, 3], contact [T, 2] bool, scale []). Jittable.
    """
    scale = _trajectory_scale(joints, mask)
    targets = _g1_sized(joints, scale)
    # Stand the lowest ankle of the clip at the G1's flat-foot ankle height.
    feet = np.array(skeleton.FEET)
    big = jnp.where(mask[:, None], targets[:, feet, 2], jnp.inf)
    targets = targets.at[..., 2].add(g1.ANKLE_HEIGHT - big.min())
    low = jnp.where(mask[:, None], joints[:, feet, 2], jnp.inf).min()
    last = jnp.maximum(mask.sum() - 1, 0)  # valid frames are a prefix
    return targets, _planted(joints, low, last, fps, config) & mask[:, None], scale


def _trajectory_scale(joints: jax.Array, mask: jax.Array) -> jax.Array:
    """G1 leg length / the subject's (mean bone lengths over the valid frames)."""
    c = _g1_constants()
    bones = np.array(skeleton.BONES)
    length = jnp.linalg.norm(joints[:, bones[:, 1]] - joints[:, bones[:, 0]], axis=-1)
    mean_len = _masked_mean(length, mask)  # [14] per subject (bone lengths are constant)
    leg = [i for i, (_, ch) in enumerate(skeleton.BONES) if ch in (2, 3, 5, 6)]
    return c["leg_length"] * 2 / jnp.maximum(mean_len[np.array(leg)].sum(), 1e-6)


def _g1_sized(joints: jax.Array, scale: jax.Array) -> jax.Array:
    """The skeleton rebuilt with the G1's bone lengths along the human bone directions, the
    root trajectory times ``scale`` (heights not yet shifted). [T, 15, 3]."""
    c = _g1_constants()
    bones = np.array(skeleton.BONES)
    vec = joints[:, bones[:, 1]] - joints[:, bones[:, 0]]  # [T, 14, 3]
    direction = vec / jnp.maximum(jnp.linalg.norm(vec, axis=-1), 1e-6)[..., None]
    out = [None] * skeleton.NUM_JOINTS
    out[skeleton.ROOT] = joints[:, skeleton.ROOT] * scale
    for i, (p, ch) in enumerate(skeleton.BONES):  # parents precede children
        out[ch] = out[p] + c["bone_lengths"][i] * direction[:, i]
    return jnp.stack(out, axis=1)


def _planted(
    joints: jax.Array, low: jax.Array, last: jax.Array, fps: float, config: RetargetConfig
) -> jax.Array:
    """Planted human feet [T, 2]: near the lowest ankle height ``low`` and (almost) still.

    ``last``: the index of the last valid frame (frames after it are padding, ignored): the
    speed is a central difference inside frames 0..last and a one-sided one at either end, so a
    clip's contacts do not depend on how far (or with what) it is padded."""
    ankle = joints[:, np.array(skeleton.FEET)]  # [T, 2, 3]
    near = ankle[..., 2] - low < config.contact_height
    vel = _valid_gradient(ankle[..., :2], last) * fps
    return near & (jnp.linalg.norm(vel, axis=-1) < config.contact_speed)


def _valid_gradient(x: jax.Array, last: jax.Array) -> jax.Array:
    """``np.gradient(x[:last + 1], axis=0)`` (0 for a single frame), padded to x's length with
    the last valid frame's value. x [T, ...], last [] int (traced)."""
    if x.shape[0] < 2:
        return jnp.zeros_like(x)
    d = jnp.diff(x, axis=0)  # d[t] = x[t + 1] - x[t]
    forward = jnp.concatenate([d, d[-1:]])  # x[t + 1] - x[t]
    backward = jnp.concatenate([d[:1], d])  # x[t] - x[t - 1]
    t = jnp.arange(x.shape[0]).reshape((-1,) + (1,) * (x.ndim - 1))
    inner = jnp.where(t == 0, forward, 0.5 * (forward + backward))
    end = jnp.where(last > 0, backward, jnp.zeros_like(x))
    out = jnp.where(t < last, inner, end)
    # frames past ``last`` copy its value (padding; masked by the callers)
    return jnp.take(out, jnp.minimum(jnp.arange(x.shape[0]), last), axis=0)


# --------------------------------------------------------------------------------------------
# The objective


def _project(qpos: jax.Array) -> jax.Array:
    """Joint angles into their hard limits, root quaternion to unit length. [..., 36]."""
    c = _g1_constants()
    quat = qpos[..., 3:7]
    quat = quat / jnp.maximum(jnp.linalg.norm(quat, axis=-1, keepdims=True), 1e-6)
    q = jnp.clip(qpos[..., g1.ROOT_QPOS :], c["lower"], c["upper"])
    return jnp.concatenate([qpos[..., :3], quat, q], axis=-1)


def _pose_terms(qpos: jax.Array, targets: jax.Array, contact: jax.Array, config: RetargetConfig):
    """Per-frame loss terms. qpos [..., 36], targets [..., 15, 3], contact [..., 2].

    Returns (loss [...], keypoints [..., 15, 3]).
    """
    c = _g1_constants()
    # One FK pass for the 15 keypoints and the 8 sole corners.
    points = kin.body_points(kin.g1_tree(), qpos, c["point_body"], c["point_offset"])
    kp, corners = points[..., : skeleton.NUM_JOINTS, :], points[..., skeleton.NUM_JOINTS :, :]
    e_kp = jnp.sum((kp - targets) ** 2, axis=-1).mean(-1)
    q = qpos[..., g1.ROOT_QPOS :]
    soft = config.soft_limit_factor * c["half"]
    excess = jnp.maximum(jnp.abs(q - c["centre"]) - soft, 0.0)
    e_limit = jnp.sum(excess**2, axis=-1)
    rest_w = config.rest + config.rest_free * c["rest_free"]
    e_rest = jnp.sum(rest_w * (q - c["rest"]) ** 2, axis=-1)
    z = corners[..., 2].reshape(corners.shape[:-2] + (len(g1.FOOT_BODIES), -1))  # [..., 2, 4]
    e_floor = jnp.sum(jnp.minimum(z, 0.0) ** 2, axis=(-2, -1))
    e_flat = jnp.sum(contact[..., None] * z**2, axis=(-2, -1))
    loss = (
        config.keypoint * e_kp
        + config.joint_limit * e_limit
        + e_rest
        + config.floor * e_floor
        + config.foot_flat * e_flat
    )
    return loss, kp


def _clip_loss(qpos, targets, contact, mask, fps: float, config: RetargetConfig) -> jax.Array:
    """Whole-clip objective. qpos [T, 36], targets [T, 15, 3], contact [T, 2], mask [T]."""
    m = mask.astype(jnp.float32)
    pose, kp = _pose_terms(qpos, targets, contact, config)
    loss = jnp.sum(pose * m) / jnp.maximum(m.sum(), 1.0)
    if qpos.shape[0] >= 2:
        m2 = m[1:] * m[:-1]
        vel = jnp.sum((jnp.diff(qpos, axis=0) * fps) ** 2, axis=-1)
        loss += config.velocity * jnp.sum(vel * m2) / jnp.maximum(m2.sum(), 1.0)
        ankle = kp[:, np.array(skeleton.FEET), :2]  # [T, 2, 2]
        planted = (contact[1:] & contact[:-1]).astype(jnp.float32) * m2[:, None]
        slide = jnp.sum((jnp.diff(ankle, axis=0) * fps) ** 2, axis=-1)
        loss += config.foot_slide * jnp.sum(slide * planted) / jnp.maximum(m2.sum(), 1.0)
    if qpos.shape[0] >= 3:
        m3 = m[2:] * m[1:-1] * m[:-2]
        acc = jnp.sum((jnp.diff(qpos, n=2, axis=0) * fps**2) ** 2, axis=-1)
        loss += config.acceleration * jnp.sum(acc * m3) / jnp.maximum(m3.sum(), 1.0)
    return loss


def _adam(loss_fn, x0: jax.Array, steps, lr, final_frac: float) -> jax.Array:
    """``steps`` projected Adam steps on loss_fn from x0, learning rate cosine-decayed from
    ``lr`` to ``final_frac * lr``. steps and lr may be traced (frame 0 of the per-frame scan
    gets more and larger steps in the same compiled loop)."""
    opt = optax.scale_by_adam()
    grad_fn = jax.grad(loss_fn)

    def body(i, carry):
        x, state = carry
        direction, state = opt.update(grad_fn(x), state, x)
        cosine = 0.5 * (1 + jnp.cos(jnp.pi * i / jnp.maximum(steps, 1)))
        rate = lr * (final_frac + (1 - final_frac) * cosine)
        return _project(x - rate * direction), state

    return jax.lax.fori_loop(0, steps, body, (x0, opt.init(x0)))[0]


# --------------------------------------------------------------------------------------------
# The solver


def _initial_qpos(targets0: jax.Array) -> jax.Array:
    """Frame 0's start: the default pose at the target pelvis, turned to the target's facing."""
    c = _g1_constants()
    yaw = facing_angle(targets0)
    root = targets0[skeleton.ROOT]
    return jnp.concatenate([root, kin.yaw_quat(yaw), jnp.asarray(c["rest"])])


def _frame_pass(targets, contact, shifts, first, init, fps: float, config: RetargetConfig):
    """The per-frame solve: each frame's Adam from the previous frame's solution (``init``
    before the first) moved by ``shifts`` (the target pelvis's step); frames flagged ``first``
    start over with the first-frame budget. targets [T, 15, 3], contact [T, 2], shifts [T, 3],
    first [T] bool, init [36] -> qpos [T, 36]."""

    def frame_loss(x, tgt, con, prev, w_vel):
        pose, _ = _pose_terms(x, tgt, con, config)
        # The velocity term, against the previous frame: keeps the per-frame path smooth.
        return pose + w_vel * jnp.sum(((x - prev) * fps) ** 2)

    def step(prev, inputs):
        tgt, con, shift, first = inputs
        # Warm start: the previous solution, moved with the target pelvis; frame 0 starts from
        # the default pose and gets more, larger steps.
        start = jnp.where(first, _initial_qpos(tgt), prev.at[:3].add(shift))
        x = _adam(
            lambda x: frame_loss(x, tgt, con, prev, jnp.where(first, 0.0, config.velocity)),
            start,
            jnp.where(first, config.first_frame_steps, config.frame_steps),
            jnp.where(first, config.first_frame_lr, config.frame_lr),
            config.lr_final_frac,
        )
        return x, x

    return jax.lax.scan(step, init, (targets, contact, shifts, first))[1]


# XLA:CPU's fusion emitters (its default) compile this solver about twice as slowly as its
# older loop emitters, for no faster a program: the default 60-frame retarget compiled in
# 31-38 s with them and in 15-22 s without, and ran in 0.25-0.48 s either way (2-core CPU,
# 2026-12-18). The solver is jitted with the option on the CPU only; other backends keep their
# defaults.
_CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


@functools.cache
def _cpu_accepts(options: tuple) -> bool:
    """Whether this XLA:CPU knows every compiler option of ``options`` ((name, value) pairs):
    jax 0.11's has no ``xla_cpu_use_fusion_emitters`` (its fusion emitters are the only ones)
    and refuses a compile that names it. Probed once per process on a one-op program."""
    try:
        jax.jit(lambda x: x + 1, compiler_options=dict(options)).lower(jnp.float32(0)).compile()
    except jax.errors.JaxRuntimeError as e:
        if "No such compile option" not in str(e):
            raise
        return False
    return True


def _solver_jit(**jit_kwargs):
    """``jax.jit(**jit_kwargs)`` as a decorator, with :data:`_CPU_COMPILER_OPTIONS` when the
    default backend is the CPU and its XLA knows them (else a plain jit)."""

    def decorate(fn):
        options = tuple(sorted(_CPU_COMPILER_OPTIONS.items()))
        cpu = jax.jit(fn, compiler_options=dict(options), **jit_kwargs)
        other = jax.jit(fn, **jit_kwargs)

        @functools.wraps(fn)
        def call(*args, **kwargs):
            if jax.default_backend() == "cpu" and _cpu_accepts(options):
                return cpu(*args, **kwargs)
            return other(*args, **kwargs)

        return call

    return decorate


def _solve_clip(joints, mask, fps: float, config: RetargetConfig) -> RetargetResult:
    """One padded clip: joints [T, 15, 3], mask [T] -> RetargetResult."""
    targets, contact, scale = scale_to_g1(joints, mask, fps, config)
    # Padding repeats the last valid frame, so the warm start carries through it unchanged.
    last = jnp.maximum(mask.sum() - 1, 0)
    idx = jnp.minimum(jnp.arange(joints.shape[0]), last)
    targets, contact = targets[idx], contact[idx]

    root = targets[:, skeleton.ROOT]
    shifts = jnp.concatenate([jnp.zeros((1, 3)), jnp.diff(root, axis=0)])
    first = jnp.arange(joints.shape[0]) == 0
    qpos = _frame_pass(targets, contact, shifts, first, _initial_qpos(targets[0]), fps, config)
    if config.clip_steps > 0:
        qpos = _adam(
            lambda x: _clip_loss(x, targets, contact, mask, fps, config),
            qpos,
            config.clip_steps,
            config.clip_lr,
            config.lr_final_frac,
        )
    kp = kin.keypoints(kin.g1_tree(), qpos)
    err = jnp.linalg.norm(kp - targets, axis=-1).mean(-1) * 1000.0 * mask
    return RetargetResult(
        qpos=qpos,
        keypoints=kp,
        targets=targets,
        contact=contact & mask[:, None],  # the solver saw the last frame's on the padding
        mask=mask,
        scale=scale,
        error_mm=err,
        fps=fps,
        soft_limit_factor=config.soft_limit_factor,
    )


@_solver_jit(static_argnames=("fps", "config"))
def _solve_batch(joints, mask, fps: float, config: RetargetConfig) -> RetargetResult:
    return jax.vmap(lambda j, m: _solve_clip(j, m, fps, config))(joints, mask)


def retarget_batch(
    joints, lengths, fps: float = 20.0, config: RetargetConfig = RetargetConfig()
) -> RetargetResult:
    """Retarget a padded batch of clips in one compiled call.

    joints: [B, T, 15, 3] metres, z up; frames at or past ``lengths[b]`` are padding (any
      values, NaN included: they are replaced by the clip's last frame before solving).
      lengths: [B] ints in [2, T]. fps: frame rate (static: one compile each).
    Returns a batched :class:`RetargetResult` ([B, T, ...] arrays, padding masked).
    """
    joints = np.asarray(joints, dtype=np.float32)
    lengths = np.asarray(lengths)
    if joints.ndim != 4 or joints.shape[2:] != (skeleton.NUM_JOINTS, 3) or not joints.shape[0]:
        raise ValueError(
            f"joints: expected [B, T, {skeleton.NUM_JOINTS}, 3] with B >= 1, "
            f"got {list(joints.shape)}"
        )
    if (
        lengths.shape != joints.shape[:1]
        or not np.issubdtype(lengths.dtype, np.number)
        or np.issubdtype(lengths.dtype, np.complexfloating)
        or not np.isfinite(lengths).all()
        or (lengths != np.round(lengths)).any()
        or (lengths < 2).any()
        or (lengths > joints.shape[1]).any()
    ):
        raise ValueError(
            f"lengths: expected {joints.shape[0]} whole frame counts in [2, {joints.shape[1]}], "
            f"got {lengths.tolist()}"
        )
    lengths = lengths.astype(np.int64)
    mask = np.arange(joints.shape[1])[None] < lengths[:, None]
    for b in range(joints.shape[0]):
        validate_joints(joints[b, : lengths[b]], fps, path=f"clip {b}")
    # Padding never reaches a result, but a NaN in it would (NaN * 0 in the masked means).
    last = joints[np.arange(len(lengths)), lengths - 1]
    joints = np.where(mask[..., None, None], joints, last[:, None])
    return _solve_batch(jnp.asarray(joints), jnp.asarray(mask), float(fps), config)


def retarget(
    joints, fps: float = 20.0, config: RetargetConfig = RetargetConfig()
) -> RetargetResult:
    """Retarget one clip. joints: [T, 15, 3] (T >= 2) -> RetargetResult with [T, ...] arrays.

    Raises ValueError (naming ``joints`` or ``fps``) for NaN/Inf, wrong shapes, too few frames
    or an absurd frame rate.
    """
    arr = validate_joints(joints, fps, min_frames=2)
    out = retarget_batch(arr[None], np.array([arr.shape[0]]), fps, config)
    return jax.tree.map(lambda x: x[0], out)


# --------------------------------------------------------------------------------------------
# Streaming: frames retargeted as they arrive


@flax.struct.dataclass
class StreamState:
    """What the streaming retargeter carries from chunk to chunk (see :func:`stream_start`)."""

    scale: jax.Array  # [] root-trajectory scale, from the first chunk's bone lengths
    z_shift: jax.Array  # [] height shift putting the first chunk's lowest ankle on the G1's
    ankle_low: jax.Array  # [] the first chunk's lowest human ankle (the planted-foot test)
    qpos: jax.Array  # [36] the last frame's solution
    root: jax.Array  # [3] the last frame's target pelvis
    frames: jax.Array  # [] int32 frames retargeted so far


STREAM_PAD = 8  # chunks are padded to a multiple of this many frames (few compiled shapes)


def stream_start(joints, fps: float = 20.0, config: RetargetConfig = RetargetConfig()):
    """The streaming state for a motion whose first chunk is ``joints`` [n, 15, 3] (n >= 2):
    the trajectory scale and the floor height are fixed from it (the whole-clip solver of
    :func:`retarget` takes them from the whole clip)."""
    arr = validate_joints(joints, fps, min_frames=2)
    j = jnp.asarray(arr)
    mask = jnp.ones(len(arr), bool)
    scale = _trajectory_scale(j, mask)
    feet = np.array(skeleton.FEET)
    z_shift = g1.ANKLE_HEIGHT - _g1_sized(j, scale)[:, feet, 2].min()
    return StreamState(
        scale=scale, z_shift=z_shift, ankle_low=j[:, feet, 2].min(),
        qpos=jnp.zeros(g1.NQ), root=jnp.zeros(3), frames=jnp.zeros((), jnp.int32),
    )  # fmt: skip


@_solver_jit(static_argnames=("fps", "config"))
def _stream_chunk(state: StreamState, joints, valid, fps: float, config: RetargetConfig):
    targets = _g1_sized(joints, state.scale)
    targets = targets.at[..., 2].add(state.z_shift)
    contact = _planted(joints, state.ankle_low, valid - 1, fps, config)
    root = targets[:, skeleton.ROOT]
    shifts = jnp.diff(jnp.concatenate([state.root[None], root]), axis=0)
    first = (jnp.arange(joints.shape[0]) == 0) & (state.frames == 0)
    qpos = _frame_pass(targets, contact, shifts, first, state.qpos, fps, config)
    kp = kin.keypoints(kin.g1_tree(), qpos)
    err = jnp.linalg.norm(kp - targets, axis=-1).mean(-1) * 1000.0
    last = valid - 1
    new = state.replace(qpos=qpos[last], root=root[last], frames=state.frames + valid)
    return new, qpos, err


def stream_retarget(state: StreamState, joints, fps: float = 20.0,
                    config: RetargetConfig = RetargetConfig()):  # fmt: skip
    """Retarget the next chunk of a streamed motion: (new state, qpos [n, 36], error_mm [n]).

    Each frame is solved from the previous one, as :func:`retarget`'s per-frame pass (without
    its whole-clip pass, which needs every frame), so chunk after chunk gives the frames one
    per-frame pass over the concatenation would, up to the planted-foot test at chunk edges.
    """
    arr = validate_joints(joints, fps, min_frames=1)
    n = len(arr)
    padded = -(-n // STREAM_PAD) * STREAM_PAD
    arr = np.concatenate([arr, np.repeat(arr[-1:], padded - n, 0)])
    new, qpos, err = _stream_chunk(state, jnp.asarray(arr), jnp.int32(n), float(fps), config)
    return new, np.asarray(qpos[:n]), np.asarray(err[:n])


def pad_clips(
    clips: Sequence[Clip | np.ndarray], length: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Stack clips of different lengths: -> (joints [B, L, 15, 3], lengths [B]).

    Padding repeats each clip's last frame. length: L (default the longest clip).
    """
    arrays = [np.asarray(c.joints if isinstance(c, Clip) else c, np.float32) for c in clips]
    if not arrays:
        raise ValueError("clips: expected at least one clip, got none")
    for i, a in enumerate(arrays):
        if a.ndim != 3 or a.shape[1:] != (skeleton.NUM_JOINTS, 3) or not len(a):
            raise ValueError(
                f"clips[{i}]: expected joints [T >= 1, {skeleton.NUM_JOINTS}, 3], "
                f"got {list(a.shape)}"
            )
    lengths = np.array([a.shape[0] for a in arrays])
    L = int(lengths.max()) if length is None else int(length)
    if (lengths > L).any():
        raise ValueError(f"length: {L} is shorter than the longest clip ({lengths.max()} frames)")
    out = np.stack([np.concatenate([a, np.repeat(a[-1:], L - len(a), 0)]) for a in arrays])
    return out, lengths


def unbatch(result: RetargetResult) -> list[RetargetResult]:
    """A batched result -> one host (NumPy) result per clip, padding cut off."""
    host = jax.tree.map(np.asarray, result)
    out = []
    for b, n in enumerate(host.mask.sum(-1)):
        n = int(n)
        out.append(
            jax.tree.map(lambda x, b=b, n=n: x[b, :n] if x.ndim > 1 else x[b], host)  # noqa: B023
        )
    return out


# --------------------------------------------------------------------------------------------
# Quality figures


def limit_violations(qpos, mask=None, *, tol: float = 1e-6, soft_limit_factor: float | None = None):
    """Count (frame, joint) entries outside the joint limits.

    qpos: [..., T, 36]; mask: optional [..., T] valid frames. tol: radians of slack.
    soft_limit_factor: count against the centred soft range instead of the hard one.
    Returns an int.
    """
    c = _g1_constants()
    q = np.asarray(qpos)[..., g1.ROOT_QPOS :]
    half = c["half"] * (1.0 if soft_limit_factor is None else soft_limit_factor)
    bad = np.abs(q - c["centre"]) > half + tol
    if mask is not None:
        bad &= np.asarray(mask, bool)[..., None]
    return int(bad.sum())


def summarize(result: RetargetResult, soft_limit_factor: float | None = None) -> dict[str, float]:
    """Figures of a (batched or single) result over its valid frames.

    keypoint error mean / 95th percentile over frames (mm), hard- and soft-limit violation
    counts, deepest sole corner below the floor (mm), planted-ankle slide (mm/s).
    soft_limit_factor: the soft range to count against (default: the one the result was solved
      with, ``result.soft_limit_factor``).
    """
    if soft_limit_factor is None:
        soft_limit_factor = result.soft_limit_factor
    r = jax.tree.map(np.asarray, result)
    mask = r.mask.astype(bool)
    err = r.error_mm[mask]
    c = _g1_constants()
    corners = np.asarray(kin.body_points(kin.g1_tree(), r.qpos, c["foot_body"], c["sole"]))
    depth = np.maximum(-corners[..., 2], 0.0).max(-1)[mask]
    ankle = r.keypoints[..., np.array(skeleton.FEET), :2]
    planted = r.contact[..., 1:, :] & r.contact[..., :-1, :] & mask[..., 1:, None]
    speed = np.linalg.norm(np.diff(ankle, axis=-3), axis=-1) * r.fps
    return {
        "frames": int(mask.sum()),
        "keypoint_error_mm_mean": float(err.mean()),
        "keypoint_error_mm_p95": float(np.percentile(err, 95)),
        "keypoint_error_mm_max": float(err.max()),
        "limit_violations": limit_violations(r.qpos, mask),
        "soft_limit_violations": limit_violations(
            r.qpos, mask, soft_limit_factor=soft_limit_factor
        ),
        "floor_penetration_mm_max": float(depth.max() * 1000.0),
        "planted_slide_mm_s_mean": float(speed[planted].mean() * 1000.0) if planted.any() else 0.0,
    }
