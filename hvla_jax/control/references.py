"""Reference motions for the tracking environment: G1 qpos clips as padded device arrays.

A :class:`ReferenceSet` holds N clips resampled to the controller's rate (one frame per control
step), padded to a common length L by repeating each clip's last frame:

    qpos [N, L, 36]        root position, root quaternion (w, x, y, z), 29 joint angles
    qvel [N, L, 35]        MuJoCo's convention: root linear velocity (world), root angular
                           velocity (root frame), 29 joint velocities; finite differences
    keypoints [N, L, 15, 3] the G1's 15 skeleton keypoints (FK of qpos), world, metres
    lengths [N]            valid frames per clip

Build one from retargeting output (:func:`from_retarget`) or from qpos arrays
(:func:`make_reference_set`); :func:`standing_reference` gives the default pose held still, the
environment's fallback when it is given no motions. Inputs are checked on the host: NaN/Inf,
joint angles outside the G1's limits and clips shorter than the environment needs raise a
ValueError that names the argument and what was expected.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from hvla_jax.clip import validate_fps
from hvla_jax.robot import g1
from hvla_jax.robot import kinematics as kin

# Slack on the joint limits (radians): retargeting projects onto them exactly; float32 round-off
# and interpolation stay far inside this.
LIMIT_TOLERANCE = 1e-3


@flax.struct.dataclass
class ReferenceSet:
    """N reference clips at one frame per control step (see the module docstring for shapes)."""

    qpos: jax.Array
    qvel: jax.Array
    keypoints: jax.Array
    lengths: jax.Array
    dt: float = flax.struct.field(pytree_node=False, default=0.02)

    @property
    def num_clips(self) -> int:
        return int(self.qpos.shape[0])

    @property
    def max_length(self) -> int:
        return int(self.qpos.shape[1])


def _check_qpos(q: np.ndarray, i: int, name: str | None = None) -> np.ndarray:
    name = name or f"qpos[{i}]"
    if q.ndim != 2 or q.shape[-1] != g1.NQ:
        raise ValueError(f"{name}: expected a G1 trajectory [T, {g1.NQ}], got {list(q.shape)}")
    bad = ~np.isfinite(q)
    if bad.any():
        t, j = np.argwhere(bad)[0]
        raise ValueError(
            f"{name}: {int(bad.sum())} non-finite values (NaN/Inf), first at frame {t}, "
            f"coordinate {j}; expected finite root poses and joint angles"
        )
    if (np.linalg.norm(q[:, 3:7], axis=-1) < 1e-6).any():
        raise ValueError(
            f"{name}: a root quaternion (columns 3:7) is zero; expected unit (w,x,y,z)"
        )
    lo, hi = g1.joint_limits()
    angles = q[:, g1.ROOT_QPOS :]
    out = (angles < lo - LIMIT_TOLERANCE) | (angles > hi + LIMIT_TOLERANCE)
    if out.any():
        t, j = np.argwhere(out)[0]
        raise ValueError(
            f"{name}: {int(out.sum())} joint angles outside the G1's limits, first "
            f"{g1.JOINT_NAMES[j]} = {angles[t, j]:.4f} rad at frame {t}; expected within "
            f"[{lo[j]:.4f}, {hi[j]:.4f}] (retarget with hvla_jax.robot.retarget, which respects them)"
        )
    return q


def _align_quats(quat: np.ndarray) -> np.ndarray:
    """Flip signs so consecutive quaternions lie in one hemisphere (q and -q are one rotation)."""
    quat = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    out = quat.copy()
    for t in range(1, len(out)):
        if np.dot(out[t], out[t - 1]) < 0:
            out[t] = -out[t]
    return out


def resample_qpos(qpos: np.ndarray, fps: float, dt: float) -> np.ndarray:
    """Resample a [T, 36] trajectory from ``fps`` to one frame every ``dt`` seconds.

    Positions and joint angles interpolate linearly, the root quaternion by normalised linear
    interpolation (after aligning signs). The span (T - 1) / fps is kept.
    """
    qpos = np.asarray(qpos, np.float64)
    n_out = int(np.floor((len(qpos) - 1) / fps / dt + 1e-6)) + 1
    t = np.arange(n_out) * dt * fps
    i0 = np.clip(np.floor(t).astype(int), 0, len(qpos) - 1)
    i1 = np.clip(i0 + 1, 0, len(qpos) - 1)
    w = (t - i0)[:, None]
    quat = _align_quats(qpos[:, 3:7])
    out = qpos[i0] * (1 - w) + qpos[i1] * w
    q = quat[i0] * (1 - w) + quat[i1] * w
    out[:, 3:7] = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return out


def _quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def qpos_to_qvel(qpos: np.ndarray, dt: float) -> np.ndarray:
    """Velocities [T, 35] of a [T, 36] trajectory by central differences (one-sided at the ends).

    Root angular velocity is in the root frame, as MuJoCo's free joint: 2 log(q_a^-1 q_b) / dt.
    """
    qpos = np.asarray(qpos, np.float64)
    if len(qpos) < 2:
        return np.zeros((len(qpos), g1.NV))
    nxt = np.concatenate([qpos[1:], qpos[-1:]])
    prv = np.concatenate([qpos[:1], qpos[:-1]])
    span = np.full((len(qpos), 1), 2 * dt)
    span[0] = span[-1] = dt
    lin = (nxt[:, :3] - prv[:, :3]) / span
    joints = (nxt[:, 7:] - prv[:, 7:]) / span
    quat = _align_quats(qpos[:, 3:7])
    qn = np.concatenate([quat[1:], quat[-1:]])
    qp = np.concatenate([quat[:1], quat[:-1]])
    rel = _quat_mul(_quat_conj(qp), qn)
    rel *= np.where(rel[:, :1] < 0, -1.0, 1.0)
    sin = np.linalg.norm(rel[:, 1:], axis=-1, keepdims=True)
    angle = 2 * np.arctan2(sin, rel[:, :1])
    axis = np.where(sin > 1e-9, rel[:, 1:] / np.maximum(sin, 1e-12), 0.0)
    ang = axis * angle / span
    return np.concatenate([lin, ang, joints], axis=-1)


def make_reference_set(
    qpos: Sequence[np.ndarray],
    fps: float,
    *,
    dt: float = 0.02,
    min_frames: int = 2,
) -> ReferenceSet:
    """Reference clips from G1 trajectories.

    qpos: N trajectories [T_i, 36] at ``fps`` frames/s (e.g. ``RetargetResult.qpos``).
    dt: the environment's control step (clips are resampled to 1/dt).
    min_frames: the fewest frames a clip may have after resampling (the environment passes its
      largest lookahead + 2).
    Raises ValueError naming ``qpos[i]`` (NaN, limits, shape, too short), ``fps`` or ``dt``.
    """
    fps = validate_fps(fps, path=None)
    if not (isinstance(dt, (int, float)) and 0 < dt < 1):
        raise ValueError(f"dt: expected a control step in (0, 1) seconds, got {dt!r}")
    if len(qpos) == 0:
        raise ValueError("qpos: expected at least one reference trajectory, got none")
    clips = []
    for i, q in enumerate(qpos):
        q = _check_qpos(np.asarray(q, np.float64), i)
        q = resample_qpos(q, fps, dt)
        if len(q) < min_frames:
            raise ValueError(
                f"qpos[{i}]: {len(q)} frames at the control rate ({1 / dt:g} Hz, from "
                f"{len(qpos[i])} at {fps:g} fps); expected at least {min_frames} (the "
                f"environment's lookahead needs that many)"
            )
        clips.append(q)
    lengths = np.array([len(q) for q in clips], np.int32)
    L = int(lengths.max())
    pad = np.stack([np.concatenate([q, np.repeat(q[-1:], L - len(q), 0)]) for q in clips])
    qvel = np.stack(
        [
            np.concatenate([v, np.zeros((L - len(v), g1.NV))])
            for v in (qpos_to_qvel(q, dt) for q in clips)
        ]
    )
    pad32 = pad.astype(np.float32)
    kp = np.asarray(kin.keypoints(kin.g1_tree(), pad32))
    return ReferenceSet(
        qpos=jnp.asarray(pad32),
        qvel=jnp.asarray(qvel, jnp.float32),
        keypoints=jnp.asarray(kp),
        lengths=jnp.asarray(lengths),
        dt=float(dt),
    )


def from_retarget(results, *, dt: float = 0.02, min_frames: int = 2) -> ReferenceSet:
    """A ReferenceSet from retargeting output: a list of single results or one batched result."""
    from hvla_jax.robot.retarget import unbatch  # retarget pulls in optax; only needed here

    if not isinstance(results, (list, tuple)):
        results = unbatch(results) if np.ndim(results.mask) == 2 else [results]
    fps = {float(r.fps) for r in results}
    if len(fps) != 1:
        raise ValueError(f"results: expected one frame rate, got {sorted(fps)}")
    qpos = [np.asarray(r.qpos)[np.asarray(r.mask, bool)] for r in results]
    return make_reference_set(qpos, fps.pop(), dt=dt, min_frames=min_frames)


def standing_reference(num_frames: int = 250, *, dt: float = 0.02) -> ReferenceSet:
    """One clip of the G1's default pose held still for ``num_frames`` control steps."""
    q = np.repeat(g1.default_qpos()[None], num_frames, 0)
    return make_reference_set([q], 1.0 / dt, dt=dt, min_frames=1)
