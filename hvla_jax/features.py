"""Per-part motion features, their inverse back to joint positions, and normalisation.

Each frame t of a clip becomes a 93-dim feature vector, laid out part by part in token order so
each body part's tokenizer reads one contiguous slice:

=========  ===============================================================  =====
part       contents (in this order)                                          width
=========  ===============================================================  =====
left_leg   local positions of hip, knee, ankle (9); their velocities (9);     19
           left foot contact (1)
right_leg  the same for the right leg                                          19
torso      root yaw rate (1); root planar velocity (2); root height (1);       19
           local positions of spine, head (6); velocities of pelvis, spine,
           head (9)
left_arm   local positions of shoulder, elbow, wrist (9); velocities (9)      18
right_arm  the same for the right arm                                          18
=========  ===============================================================  =====

"Local" is the heading frame of frame t: translated so the root is at x = y = 0 (heights stay
absolute, the floor at z = 0) and turned by minus the body's facing angle, so that the body
faces +x. Velocities are finite differences (p[t+1] - p[t]) * fps expressed in the heading frame
of frame t (m/s); the root yaw rate is the wrapped heading change times fps (rad/s). The last
frame repeats the previous frame's differences, so a clip of T frames has T feature frames.

The torso carries the root trajectory (yaw rate, planar velocity, height): integrating it, then
placing the local positions, recovers the joints in the canonical frame of frame 0 (root at the
origin facing +x) — :func:`recover_joints` is the exact inverse of :func:`extract_features` on a
canonical clip, up to float32 rounding.

Free of I/O; ``fps`` is a static Python float. :func:`extract_features` and
:func:`foot_contacts` follow their input (NumPy in, NumPy out — the data pipelines call them per
clip on the host; JAX arrays or tracers in, JAX out); the inverse is ``jax.numpy``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import flax.struct
import jax.numpy as jnp
import numpy as np

from hvla_jax import skeleton
from hvla_jax.clip import array_module, facing_angle, rotate_z

# Foot contact: the ankle moves slower than this (m/s, horizontally) and is lower than this
# above the floor (m). Planted human ankles move well under 0.4 m/s; swinging ones far faster.
CONTACT_SPEED = 0.4
CONTACT_HEIGHT = 0.15
# Normalisation never divides by less than this (binary contacts, constant dims).
MIN_STD = 1e-2

_LEG_DIM = 9 + 9 + 1
_TORSO_DIM = 1 + 2 + 1 + 6 + 9
_ARM_DIM = 9 + 9
PART_DIMS: tuple[int, ...] = (_LEG_DIM, _LEG_DIM, _TORSO_DIM, _ARM_DIM, _ARM_DIM)
FEATURE_DIM = sum(PART_DIMS)
MAX_PART_DIM = max(PART_DIMS)
PART_SLICES: tuple[slice, ...] = tuple(
    slice(sum(PART_DIMS[:i]), sum(PART_DIMS[: i + 1])) for i in range(skeleton.NUM_PARTS)
)

_TORSO_LOCAL = (skeleton.JOINT_INDEX["spine"], skeleton.JOINT_INDEX["head"])


def _feature_names() -> tuple[str, ...]:
    names = []
    for part, joints in zip(skeleton.PART_NAMES, skeleton.PART_JOINTS, strict=True):
        xyz = lambda js, kind: [f"{skeleton.JOINT_NAMES[j]}.{kind}_{a}" for j in js for a in "xyz"]
        if part == "torso":
            names += ["root.yaw_rate", "root.vel_x", "root.vel_y", "root.height"]
            names += xyz(_TORSO_LOCAL, "pos") + xyz(joints, "vel")
        else:
            names += xyz(joints, "pos") + xyz(joints, "vel")
            if part.endswith("leg"):
                names.append(f"{part.split('_')[0]}_foot.contact")
    return tuple(names)


FEATURE_NAMES: tuple[str, ...] = _feature_names()
assert len(FEATURE_NAMES) == FEATURE_DIM


def _wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _forward_diff(x):
    """x[t+1] - x[t] along axis 0, the last frame repeating the previous difference. [T, ...]."""
    xp = array_module(x)
    d = x[1:] - x[:-1]
    return xp.concatenate([d, d[-1:]], axis=0)


def foot_contacts(
    joints, fps: float, *, speed: float = CONTACT_SPEED, height: float = CONTACT_HEIGHT
):
    """Binary contact of the left and right ankle. joints [T, 15, 3] -> [T, 2] float32.

    A foot is in contact when its horizontal speed (forward difference) is below ``speed`` m/s
    and its height above z = 0 is below ``height`` m.
    """
    xp = array_module(joints)
    joints = xp.asarray(joints, xp.float32)
    feet = joints[:, list(skeleton.FEET)]  # [T, 2, 3]
    v = xp.linalg.norm(_forward_diff(feet)[..., :2], axis=-1) * fps
    return ((v < speed) & (feet[..., 2] < height)).astype(xp.float32)


def extract_features(
    joints,
    fps: float,
    *,
    contact_speed: float = CONTACT_SPEED,
    contact_height: float = CONTACT_HEIGHT,
):
    """Joint positions to per-part features. joints [T, 15, 3] (T >= 2) -> [T, 93].

    The features do not depend on where the clip starts or which way it faces (planar
    translation and yaw at frame 0 are dropped); see the module docstring for the layout.
    """
    xp = array_module(joints)
    joints = xp.asarray(joints, xp.float32)
    if joints.ndim != 3 or joints.shape[1:] != (skeleton.NUM_JOINTS, 3):
        raise ValueError(f"joints: expected [T, 15, 3], got {list(joints.shape)}")
    if joints.shape[0] < 2:
        raise ValueError(f"joints: need at least 2 frames for velocities, got {joints.shape[0]}")
    root = joints[:, skeleton.ROOT]  # [T, 3]
    heading = facing_angle(joints)  # [T]
    planar = root * xp.array([1.0, 1.0, 0.0], xp.float32)
    local = rotate_z(joints - planar[:, None], -heading[:, None])  # [T, 15, 3]
    vel = rotate_z(_forward_diff(joints), -heading[:, None]) * fps  # [T, 15, 3]
    yaw_rate = _wrap(_forward_diff(heading)) * fps  # [T]
    root_vel = vel[:, skeleton.ROOT, :2]  # [T, 2]
    contacts = foot_contacts(joints, fps, speed=contact_speed, height=contact_height)

    def flat(x, js):
        return x[:, list(js)].reshape(x.shape[0], -1)

    parts = []
    for p, js in enumerate(skeleton.PART_JOINTS):
        name = skeleton.PART_NAMES[p]
        if name == "torso":
            parts.append(
                xp.concatenate(
                    [
                        yaw_rate[:, None],
                        root_vel,
                        root[:, 2:3],
                        flat(local, _TORSO_LOCAL),
                        flat(vel, js),
                    ],
                    axis=-1,
                )
            )
        else:
            cols = [flat(local, js), flat(vel, js)]
            if name == "left_leg":
                cols.append(contacts[:, 0:1])
            elif name == "right_leg":
                cols.append(contacts[:, 1:2])
            parts.append(xp.concatenate(cols, axis=-1))
    return xp.concatenate(parts, axis=-1).astype(xp.float32)


def recover_root(features, fps: float):
    """Integrate the torso's root channels.

    features [..., T, 93] -> (heading [..., T], root [..., T, 3]).

    Frame 0 has heading 0 and the root at x = y = 0.
    """
    features = jnp.asarray(features)
    torso = features[..., PART_SLICES[2]]
    yaw_rate, root_vel, height = torso[..., 0], torso[..., 1:3], torso[..., 3]
    zeros = jnp.zeros_like(yaw_rate[..., :1])
    heading = jnp.concatenate([zeros, jnp.cumsum(yaw_rate[..., :-1], axis=-1) / fps], axis=-1)
    v3 = jnp.concatenate([root_vel, jnp.zeros_like(root_vel[..., :1])], axis=-1)
    step = rotate_z(v3, heading) / fps  # world-frame root displacement t -> t+1
    xy = jnp.concatenate(
        [jnp.zeros_like(step[..., :1, :]), jnp.cumsum(step[..., :-1, :], axis=-2)], axis=-2
    )
    root = xy.at[..., 2].set(height)
    return heading, root


def recover_joints(features, fps: float):
    """Inverse of :func:`extract_features`. features [..., T, 93] -> joints [..., T, 15, 3].

    Joints come back in the canonical frame of frame 0 (root at x = y = 0, facing +x).
    Batched over leading axes.
    """
    features = jnp.asarray(features, jnp.float32)
    heading, root = recover_root(features, fps)
    batch = features.shape[:-1]
    local = jnp.zeros(batch + (skeleton.NUM_JOINTS, 3), features.dtype)
    for p, js in enumerate(skeleton.PART_JOINTS):
        part = features[..., PART_SLICES[p]]
        if skeleton.PART_NAMES[p] == "torso":
            local = local.at[..., list(_TORSO_LOCAL), :].set(
                part[..., 4:10].reshape(batch + (2, 3))
            )
            local = local.at[..., skeleton.ROOT, 2].set(part[..., 3])
        else:
            local = local.at[..., list(js), :].set(part[..., :9].reshape(batch + (3, 3)))
    planar = root * jnp.array([1.0, 1.0, 0.0])
    return rotate_z(local, heading[..., None]) + planar[..., None, :]


# --------------------------------------------------------------------------------------------
# Parts


def split_parts(features) -> tuple:
    """[..., 93] -> five arrays [..., PART_DIMS[p]] in token order."""
    return tuple(features[..., s] for s in PART_SLICES)


def join_parts(parts: Sequence) -> jnp.ndarray:
    """Inverse of :func:`split_parts`."""
    if len(parts) != skeleton.NUM_PARTS:
        raise ValueError(f"expected {skeleton.NUM_PARTS} parts, got {len(parts)}")
    for p, (x, d) in enumerate(zip(parts, PART_DIMS, strict=True)):
        if x.shape[-1] != d:
            raise ValueError(
                f"part {skeleton.PART_NAMES[p]}: expected width {d}, got {x.shape[-1]}"
            )
    return jnp.concatenate(list(parts), axis=-1)


def stack_parts(features):
    """[..., 93] -> [..., 5, 19]: parts zero-padded to one width, for vmapping over parts."""
    features = jnp.asarray(features)
    return jnp.stack(
        [
            jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(0, MAX_PART_DIM - x.shape[-1])])
            for x in split_parts(features)
        ],
        axis=-2,
    )


def unstack_parts(stacked):
    """Inverse of :func:`stack_parts`: [..., 5, 19] -> [..., 93] (padding dropped)."""
    stacked = jnp.asarray(stacked)
    return jnp.concatenate([stacked[..., p, :d] for p, d in enumerate(PART_DIMS)], axis=-1)


def part_mask():
    """[5, 19] float mask: 1 where a stacked part has a real feature, 0 on padding."""
    return jnp.asarray(
        [[1.0] * d + [0.0] * (MAX_PART_DIM - d) for d in PART_DIMS], dtype=jnp.float32
    )


# --------------------------------------------------------------------------------------------
# Normalisation


@flax.struct.dataclass
class FeatureStats:
    """Per-dimension mean and std of features over a dataset. mean, std: [93]; count: frames."""

    mean: jnp.ndarray
    std: jnp.ndarray
    count: int = flax.struct.field(pytree_node=False, default=0)


def compute_stats(feature_arrays: Iterable, *, min_std: float = MIN_STD) -> FeatureStats:
    """Mean/std over all frames of an iterable of [T, 93] arrays (streaming, float64 sums)."""
    total = np.zeros(FEATURE_DIM, np.float64)
    total_sq = np.zeros(FEATURE_DIM, np.float64)
    count = 0
    for f in feature_arrays:
        f = np.asarray(f, np.float64)
        if f.ndim != 2 or f.shape[1] != FEATURE_DIM:
            raise ValueError(f"features: expected [T, {FEATURE_DIM}], got {list(f.shape)}")
        total += f.sum(0)
        total_sq += (f * f).sum(0)
        count += f.shape[0]
    if count == 0:
        raise ValueError("cannot compute feature statistics from zero frames")
    mean = total / count
    var = np.maximum(total_sq / count - mean * mean, 0.0)
    std = np.maximum(np.sqrt(var), min_std)
    return FeatureStats(mean.astype(np.float32), std.astype(np.float32), count)


def normalize(features, stats: FeatureStats):
    return (jnp.asarray(features) - stats.mean) / stats.std


def denormalize(features, stats: FeatureStats):
    return jnp.asarray(features) * stats.std + stats.mean
