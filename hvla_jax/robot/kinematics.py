"""Forward kinematics of a MuJoCo body tree in JAX (jit-, vmap- and grad-able).

Our own FK rather than ``mjx.kinematics``: retargeting evaluates it for every frame of a batch
of clips at every Adam step and needs only body frames, so it skips the geoms, sites, cameras
and Data plumbing mjx computes. It reproduces ``mujoco.mj_kinematics`` (tested to 1e-5 m) for
trees whose root has a free joint and whose other bodies have at most one hinge joint each
(the G1).

The tree is read once from an ``MjModel`` into a :class:`KinematicTree` (arrays plus a static
order of depth levels); FK then composes per-body local transforms level by level, so one
vectorised gather/matmul handles all bodies at the same depth (11 levels for the G1's 31 bodies).

Conventions: quaternions (w, x, y, z) as MuJoCo; ``qpos [..., nq]`` with the free joint's
position and quaternion first (the quaternion need not be normalised: FK normalises it, as
MuJoCo does).
"""

from __future__ import annotations

import functools

import flax.struct
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from hvla_jax.robot import g1


@flax.struct.dataclass
class KinematicTree:
    """A body tree read off an MjModel (all bodies, world = body 0).

    :func:`tree_from_model` fills it with host NumPy arrays, so a cached tree used inside a
    traced function is folded in as constants (never a leaked tracer); passed as a jit argument
    it is an ordinary pytree.

    body_pos, body_quat: [nbody, 3], [nbody, 4] each body's frame in its parent's (at qpos0).
    jnt_axis, jnt_pos: [nbody, 3] the body's hinge axis and anchor in its own frame (zero for
      bodies without a joint).
    qpos_adr: [nbody] int32 the hinge's qpos address (-1: no hinge).
    qpos0: [nq] reference configuration (a hinge's angle is measured from it).
    keypoint_body, keypoint_offset: [K] int32, [K, 3] the points :func:`keypoints` returns.
    parent: static tuple, each body's parent id.
    levels: static tuple of tuples of body ids, by depth (level 0: the free-joint root).
    free_adr: static qpos address of the root's free joint.
    """

    body_pos: jax.Array
    body_quat: jax.Array
    jnt_axis: jax.Array
    jnt_pos: jax.Array
    qpos_adr: jax.Array
    qpos0: jax.Array
    keypoint_body: jax.Array
    keypoint_offset: jax.Array
    parent: tuple[int, ...] = flax.struct.field(pytree_node=False)
    levels: tuple[tuple[int, ...], ...] = flax.struct.field(pytree_node=False)
    free_adr: int = flax.struct.field(pytree_node=False, default=0)

    @property
    def nbody(self) -> int:
        return len(self.parent)


def tree_from_model(
    model: mujoco.MjModel, keypoint_body=None, keypoint_offset=None
) -> KinematicTree:
    """Read the body tree of ``model``; keypoints default to the G1's 15 (see :mod:`g1`).

    Raises ValueError for trees this FK does not cover (joints other than one hinge per body
    below a free-joint root).
    """
    nbody = model.nbody
    parent = tuple(int(p) for p in model.body_parentid)
    jnt_axis = np.zeros((nbody, 3), np.float32)
    jnt_pos = np.zeros((nbody, 3), np.float32)
    qpos_adr = np.full((nbody,), -1, np.int32)
    root, free_adr = None, 0
    for b in range(1, nbody):
        n, adr = int(model.body_jntnum[b]), int(model.body_jntadr[b])
        if n == 0:
            continue
        jtype = model.jnt_type[adr]
        if n == 1 and jtype == mujoco.mjtJoint.mjJNT_FREE and parent[b] == 0 and root is None:
            root, free_adr = b, int(model.jnt_qposadr[adr])
        elif n == 1 and jtype == mujoco.mjtJoint.mjJNT_HINGE:
            jnt_axis[b] = model.jnt_axis[adr]
            jnt_pos[b] = model.jnt_pos[adr]
            qpos_adr[b] = model.jnt_qposadr[adr]
        else:
            raise ValueError(
                f"body {model.body(b).name!r}: FK supports one hinge per body below a free-joint "
                f"root, got {n} joint(s) of type {int(jtype)}"
            )
    if root is None:
        raise ValueError("FK needs a root body with a free joint under the world body")
    depth = np.full(nbody, -1)
    depth[root] = 0
    for b in range(1, nbody):  # MuJoCo orders bodies so that parents come first
        if b != root:
            if depth[parent[b]] < 0:
                raise ValueError(f"body {model.body(b).name!r} is not below the free-joint root")
            depth[b] = depth[parent[b]] + 1
    levels = tuple(
        tuple(int(b) for b in np.flatnonzero(depth == d)) for d in range(depth.max() + 1)
    )
    if keypoint_body is None:
        keypoint_body, keypoint_offset = g1.keypoint_bodies(model)
    return KinematicTree(
        body_pos=np.asarray(model.body_pos, np.float32),
        body_quat=np.asarray(model.body_quat, np.float32),
        jnt_axis=jnt_axis,
        jnt_pos=jnt_pos,
        qpos_adr=qpos_adr,
        qpos0=np.asarray(model.qpos0, np.float32),
        keypoint_body=np.asarray(keypoint_body, np.int32),
        keypoint_offset=np.asarray(keypoint_offset, np.float32),
        parent=parent,
        levels=levels,
        free_adr=free_adr,
    )


@functools.lru_cache(maxsize=1)
def g1_tree() -> KinematicTree:
    """The G1's tree with its 15 keypoints (cached; immutable)."""
    return tree_from_model(g1.load_model())


# --------------------------------------------------------------------------------------------
# Rotation helpers ((w, x, y, z) quaternions)


def quat_to_mat(q: jax.Array) -> jax.Array:
    """Rotation matrices of (not necessarily unit) quaternions. [..., 4] -> [..., 3, 3]."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def axis_angle_to_mat(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """Rodrigues: rotation about unit ``axis`` [..., 3] by ``angle`` [...] -> [..., 3, 3]."""
    c, s = jnp.cos(angle)[..., None, None], jnp.sin(angle)[..., None, None]
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = jnp.zeros_like(x)
    k = jnp.stack(
        [jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1), jnp.stack([-y, x, zero], -1)],
        -2,
    )
    outer = axis[..., :, None] * axis[..., None, :]
    return c * jnp.eye(3) + s * k + (1 - c) * outer


def mat_to_quat(m: jax.Array) -> jax.Array:
    """Unit quaternions (w >= 0) of rotation matrices. [..., 3, 3] -> [..., 4].

    Branch-free (Shepperd's four candidates, the best-conditioned one picked), so it is safe
    under jit and vmap.
    """
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    cands = jnp.stack(
        [
            jnp.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                       m[..., 1, 0] - m[..., 0, 1]], -1),
            jnp.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22,
                       m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            jnp.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                       1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1]], -1),
            jnp.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                       m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        -2,
    )  # fmt: skip
    diag = jnp.stack([tr, m00, m11, m22], -1)
    best = jnp.argmax(diag, axis=-1)
    q = jnp.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return q * jnp.where(q[..., :1] < 0, -1.0, 1.0)


def yaw_quat(yaw: jax.Array) -> jax.Array:
    """Quaternion of a rotation about +z. [...] -> [..., 4]."""
    h = 0.5 * yaw
    z = jnp.zeros_like(h)
    return jnp.stack([jnp.cos(h), z, z, jnp.sin(h)], -1)


def quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product a * b. [..., 4] x [..., 4] -> [..., 4]."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


# --------------------------------------------------------------------------------------------
# Forward kinematics


# 3x3 products as broadcast multiply-adds rather than dot_general: for tiny matrices under
# several vmaps this is as fast on CPU, and it sidesteps an XLA CPU layout bug (an HLO verifier
# failure on the batched dot) seen with jax 0.10 when FK runs inside vmap(scan(fori_loop)).
def _matmul(a: jax.Array, b: jax.Array) -> jax.Array:
    """[..., 3, 3] @ [..., 3, 3]."""
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def _matvec(a: jax.Array, v: jax.Array) -> jax.Array:
    """[..., 3, 3] @ [..., 3]."""
    return jnp.sum(a * v[..., None, :], axis=-1)


def _fk_single(tree: KinematicTree, qpos: jax.Array) -> tuple[jax.Array, jax.Array]:
    """qpos [nq] -> (xpos [nbody, 3], xmat [nbody, 3, 3])."""
    nbody = tree.nbody
    adr = jnp.maximum(jnp.asarray(tree.qpos_adr), 0)
    angle = jnp.where(tree.qpos_adr >= 0, qpos[adr] - jnp.asarray(tree.qpos0)[adr], 0.0)
    # Local transform of each body in its parent: the body offset, then the hinge rotation
    # about its anchor (MuJoCo: xanchor = x + R jnt_pos; R <- R Ra; x <- xanchor - R jnt_pos).
    r_body = quat_to_mat(tree.body_quat)  # [nbody, 3, 3]
    r_joint = axis_angle_to_mat(tree.jnt_axis, angle)
    r_local = _matmul(r_body, r_joint)
    anchor_shift = tree.jnt_pos - _matvec(r_joint, tree.jnt_pos)
    t_local = tree.body_pos + _matvec(r_body, anchor_shift)

    xpos = jnp.zeros((nbody, 3), qpos.dtype)
    xmat = jnp.broadcast_to(jnp.eye(3, dtype=qpos.dtype), (nbody, 3, 3))
    root = tree.levels[0][0]
    a = tree.free_adr
    # A free joint sets its body's world frame directly (the body offset is ignored).
    xpos = xpos.at[root].set(qpos[a : a + 3])
    xmat = xmat.at[root].set(quat_to_mat(qpos[a + 3 : a + 7]))
    for level in tree.levels[1:]:
        ids = np.asarray(level)
        par = np.asarray([tree.parent[b] for b in level])
        rp, pp = xmat[par], xpos[par]
        xmat = xmat.at[ids].set(_matmul(rp, r_local[ids]))
        xpos = xpos.at[ids].set(pp + _matvec(rp, t_local[ids]))
    return xpos, xmat


def forward_kinematics(tree: KinematicTree, qpos: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World frames of all bodies.

    qpos: [..., nq] -> (xpos [..., nbody, 3], xmat [..., nbody, 3, 3]), as MuJoCo's
    ``data.xpos`` / ``data.xmat`` (body 0, the world, is the identity at the origin).
    """
    qpos = jnp.asarray(qpos, jnp.float32)
    lead = qpos.shape[:-1]
    flat = qpos.reshape((-1, qpos.shape[-1]))
    xpos, xmat = jax.vmap(functools.partial(_fk_single, tree))(flat)
    return xpos.reshape(lead + xpos.shape[1:]), xmat.reshape(lead + xmat.shape[1:])


def points_on_bodies(
    xpos: jax.Array, xmat: jax.Array, body: jax.Array, offset: jax.Array
) -> jax.Array:
    """World positions of points fixed in bodies.

    xpos, xmat: [..., nbody, 3], [..., nbody, 3, 3] body frames. body: [K] int ids.
    offset: [K, 3] the points in their bodies' frames. Returns [..., K, 3].
    """
    return xpos[..., body, :] + _matvec(xmat[..., body, :, :], jnp.asarray(offset))


def keypoints(tree: KinematicTree, qpos: jax.Array) -> jax.Array:
    """The tree's keypoints (for the G1: our 15 joints, skeleton order). [..., nq] -> [..., K, 3]."""
    xpos, xmat = forward_kinematics(tree, qpos)
    return points_on_bodies(xpos, xmat, tree.keypoint_body, tree.keypoint_offset)


def keypoints_from_frames(tree: KinematicTree, xpos: jax.Array, xmat: jax.Array) -> jax.Array:
    """Keypoints from body frames already computed (e.g. an ``mjx.Data``'s ``xpos``/``xmat``).

    xpos: [..., nbody, 3]; xmat: [..., nbody, 3, 3] (or [..., nbody, 9]). Returns [..., K, 3].
    """
    xmat = xmat.reshape(xmat.shape[:-1] + (3, 3)) if xmat.shape[-1] == 9 else xmat
    return points_on_bodies(xpos, xmat, tree.keypoint_body, tree.keypoint_offset)
