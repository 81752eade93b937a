"""Forward kinematics of a MuJoCo body tree in JAX (jit-, vmap- and grad-able).

Our own FK rather than ``mjx.kinematics``: retargeting evaluates it for every frame of a batch
of clips at every Adam step and needs only body frames, so it skips the geoms, sites, cameras
and Data plumbing mjx computes. It reproduces ``mujoco.mj_kinematics`` (tested to 1e-5 m) for
trees whose root has a free joint and whose other bodies have at most one hinge joint each
(the G1).

Speed: the tree is read once from an ``MjModel`` into a :class:`KinematicTree` of host
constants, and FK is written "structure of arrays": every rotation entry and coordinate is its
own ``[N]`` vector over the N poses, composed body by body with the constant entries known at
trace time (products with exact 0 or 1 are dropped, so unit hinge axes and identity body
rotations cost nothing). XLA fuses this into long vector loops; ``[N, nbody, 3, 3]`` arrays
with 3-wide minor dimensions ran ~30x slower on CPU. Reverse mode costs ~2-3 forward passes
(qpos is split into its columns in one op; see :func:`_columns`).

Conventions: quaternions (w, x, y, z) as MuJoCo; ``qpos [..., nq]`` with the free joint's
position and quaternion first (the quaternion need not be normalised: FK normalises it, as
MuJoCo does).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from hvla_jax.robot import g1


@dataclasses.dataclass(frozen=True, eq=False)
class KinematicTree:
    """A body tree read off an MjModel (all bodies, world = body 0), as host NumPy constants.

    Not a pytree: FK specialises on these values while tracing. Use it as a closure constant
    or a static argument (it hashes by identity).

    body_pos, body_quat: [nbody, 3], [nbody, 4] each body's frame in its parent's (at qpos0).
    jnt_axis, jnt_pos: [nbody, 3] the body's hinge axis and anchor in its own frame (zero for
      bodies without a joint).
    qpos_adr: [nbody] int32 the hinge's qpos address (-1: no hinge).
    qpos0: [nq] reference configuration (a hinge's angle is measured from it).
    keypoint_body, keypoint_offset: [K] int32, [K, 3] the points :func:`keypoints` returns.
    parent: each body's parent id. root: the free-joint body. free_adr: its qpos address.
    """

    body_pos: np.ndarray
    body_quat: np.ndarray
    jnt_axis: np.ndarray
    jnt_pos: np.ndarray
    qpos_adr: np.ndarray
    qpos0: np.ndarray
    keypoint_body: np.ndarray
    keypoint_offset: np.ndarray
    parent: tuple[int, ...]
    root: int
    free_adr: int = 0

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
    for b in range(1, nbody):  # MuJoCo orders bodies so that parents come first
        node = b
        while node not in (0, root):
            node = parent[node]
        if node != root:
            raise ValueError(f"body {model.body(b).name!r} is not below the free-joint root")
    if keypoint_body is None:
        keypoint_body, keypoint_offset = g1.keypoint_bodies(model)
    keypoint_body = np.asarray(keypoint_body).reshape(-1)
    if keypoint_offset is None:  # the bodies' origins
        keypoint_offset = np.zeros((len(keypoint_body), 3), np.float32)
    keypoint_offset = np.asarray(keypoint_offset, np.float32)
    if keypoint_offset.shape != (len(keypoint_body), 3):
        raise ValueError(
            f"keypoint_offset: expected [{len(keypoint_body)}, 3] (one per keypoint_body), "
            f"got {list(keypoint_offset.shape)}"
        )
    if ((keypoint_body < 1) | (keypoint_body >= nbody)).any():
        raise ValueError(
            f"keypoint_body: expected body ids in 1..{nbody - 1}, got {keypoint_body.tolist()}"
        )
    return KinematicTree(
        body_pos=np.asarray(model.body_pos, np.float64),
        body_quat=np.asarray(model.body_quat, np.float64),
        jnt_axis=jnt_axis,
        jnt_pos=jnt_pos,
        qpos_adr=qpos_adr,
        qpos0=np.asarray(model.qpos0, np.float32),
        keypoint_body=np.asarray(keypoint_body, np.int32),
        keypoint_offset=np.asarray(keypoint_offset, np.float32),
        parent=parent,
        root=root,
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


def yaw_quat(yaw: jax.Array) -> jax.Array:
    """Quaternion of a rotation about +z. [...] -> [..., 4]."""
    h = 0.5 * yaw
    z = jnp.zeros_like(h)
    return jnp.stack([jnp.cos(h), z, z, jnp.sin(h)], -1)


# --------------------------------------------------------------------------------------------
# Forward kinematics


# Symbolic-constant arithmetic: an entry is a Python float (known while tracing) or an [N]
# array. Exact zeros and ones are folded away.
def _mul(a, b):
    if isinstance(a, float) and isinstance(b, float):
        return a * b
    if isinstance(a, float):
        return 0.0 if a == 0.0 else (b if a == 1.0 else a * b)
    if isinstance(b, float):
        return 0.0 if b == 0.0 else (a if b == 1.0 else a * b)
    return a * b


def _add(*terms):
    consts = sum(t for t in terms if isinstance(t, float))
    arrays = [t for t in terms if not isinstance(t, float)]
    if not arrays:
        return float(consts)
    out = arrays[0]
    for t in arrays[1:]:
        out = out + t
    return out + consts if consts != 0.0 else out


def _mat_mul(a, b):
    """3x3 nested lists of entries: a @ b."""
    return [[_add(*(_mul(a[i][k], b[k][j]) for k in range(3))) for j in range(3)] for i in range(3)]


def _mat_vec(a, v):
    return [_add(*(_mul(a[i][k], v[k]) for k in range(3))) for i in range(3)]


def _const_mat(m: np.ndarray):
    # Round-off of an identity quaternion (1e-17 entries) would defeat the folding.
    return [[float(0.0 if abs(x) < 1e-12 else x) for x in row] for row in m]


def _np_quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Host NumPy (this runs while tracing, where jnp would stage the constants)."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _hinge_mat(axis: np.ndarray, c, s):
    """Rodrigues entries for a constant unit axis and [N] cos/sin: c I + s [a]x + (1-c) a a^T."""
    x, y, z = (float(v) for v in axis)
    k = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
    one_minus_c = 1.0 - c
    out = []
    for i in range(3):
        row = []
        for j in range(3):
            outer = float(axis[i] * axis[j])
            row.append(_add(c if i == j else 0.0, _mul(k[i][j], s), _mul(outer, one_minus_c)))
        out.append(row)
    return out


def _fk_soa(tree: KinematicTree, qpos: jax.Array) -> tuple[list, list]:
    """qpos [N, nq] -> (pos, rot): per body, 3 and 3x3 nested lists of [N] arrays or floats."""
    cols = _columns(qpos)
    a = tree.free_adr
    # A free joint sets its body's world frame directly (the body offset is ignored).
    r_root = _root_rotation(cols[a + 3 : a + 7])
    eye = [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]
    rot: list = [eye] * tree.nbody
    pos: list = [[0.0, 0.0, 0.0]] * tree.nbody
    rot[tree.root] = r_root
    pos[tree.root] = [cols[a], cols[a + 1], cols[a + 2]]
    for b in range(1, tree.nbody):
        if b == tree.root:
            continue
        r_body = _const_mat(_np_quat_to_mat(tree.body_quat[b]))
        t_local = [float(v) for v in tree.body_pos[b]]
        r_local = r_body
        adr = int(tree.qpos_adr[b])
        if adr >= 0:
            angle = cols[adr] - float(tree.qpos0[adr]) if tree.qpos0[adr] != 0 else cols[adr]
            r_joint = _hinge_mat(tree.jnt_axis[b], jnp.cos(angle), jnp.sin(angle))
            r_local = _mat_mul(r_body, r_joint)
            jp = [float(v) for v in tree.jnt_pos[b]]
            if any(jp):  # rotation about an anchor off the body origin
                rj_jp = _mat_vec(r_joint, jp)
                shift = [_add(jp[i], _mul(-1.0, rj_jp[i])) for i in range(3)]
                t_local = [_add(t_local[i], v) for i, v in enumerate(_mat_vec(r_body, shift))]
        p = tree.parent[b]
        rot[b] = _mat_mul(rot[p], r_local)
        pos[b] = [_add(pos[p][i], v) for i, v in enumerate(_mat_vec(rot[p], t_local))]
    return pos, rot


def _full(v, n: int, dtype) -> jax.Array:
    return jnp.full((n,), v, dtype) if isinstance(v, float) else v


def _fk_flat(tree: KinematicTree, qpos: jax.Array) -> tuple[jax.Array, jax.Array]:
    """qpos [N, nq] -> (xpos [N, nbody, 3], xmat [N, nbody, 3, 3])."""
    n, dt = qpos.shape[0], qpos.dtype
    pos, rot = _fk_soa(tree, qpos)
    xpos = jnp.stack([jnp.stack([_full(v, n, dt) for v in pb], -1) for pb in pos], 1)
    xmat = jnp.stack(
        [
            jnp.stack([jnp.stack([_full(v, n, dt) for v in row], -1) for row in rb], -2)
            for rb in rot
        ],
        1,
    )
    return xpos, xmat


def _world_points(tree, pos, rot, body, offset):
    return [
        [_add(pos[b][i], v) for i, v in enumerate(_mat_vec(rot[b], list(off)))]
        for b, off in zip(body, offset, strict=True)
    ]


def _stack_points(points, n: int, dt) -> jax.Array:
    return jnp.stack([jnp.stack([_full(v, n, dt) for v in p], -1) for p in points], 1)


def _points_flat(tree: KinematicTree, body: tuple, offset: tuple, qpos: jax.Array) -> jax.Array:
    """qpos [N, nq] -> [N, K, 3] points fixed in bodies (body: K ids, offset: K 3-tuples)."""
    pos, rot = _fk_soa(tree, qpos)
    return _stack_points(_world_points(tree, pos, rot, body, offset), qpos.shape[0], qpos.dtype)


def _check_nq(tree: KinematicTree, qpos: jax.Array) -> None:
    if qpos.ndim < 1 or qpos.shape[-1] != len(tree.qpos0):
        raise ValueError(
            f"qpos: expected [..., {len(tree.qpos0)}] (the tree's nq), got {list(qpos.shape)}"
        )


def _columns(qpos: jax.Array) -> list[jax.Array]:
    """[N, nq] -> nq vectors [N], split in one op: indexing columns one by one transposes (in
    reverse mode) into one zero-padded [nq, N] array per use, which dominated the gradient."""
    return [c[0] for c in jnp.split(qpos.T, qpos.shape[1], axis=0)]


def _root_rotation(quat):
    """Rotation entries (3x3 nested lists of [N]) of a free joint's quaternion (4 [N] vectors)."""
    w, x, y, z = quat
    norm = jnp.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def forward_kinematics(tree: KinematicTree, qpos: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World frames of all bodies.

    qpos: [..., nq] -> (xpos [..., nbody, 3], xmat [..., nbody, 3, 3]), as MuJoCo's
    ``data.xpos`` / ``data.xmat`` (body 0, the world, is the identity at the origin).
    """
    qpos = jnp.asarray(qpos, jnp.float32)
    _check_nq(tree, qpos)
    lead = qpos.shape[:-1]
    xpos, xmat = _fk_flat(tree, qpos.reshape((-1, qpos.shape[-1])))
    return xpos.reshape(lead + xpos.shape[1:]), xmat.reshape(lead + xmat.shape[1:])


def points_on_bodies(
    xpos: jax.Array, xmat: jax.Array, body: jax.Array, offset: jax.Array
) -> jax.Array:
    """World positions of points fixed in bodies.

    xpos, xmat: [..., nbody, 3], [..., nbody, 3, 3] body frames. body: [K] int ids.
    offset: [K, 3] the points in their bodies' frames. Returns [..., K, 3].
    """
    rot = xmat[..., body, :, :]
    return xpos[..., body, :] + jnp.sum(rot * jnp.asarray(offset, rot.dtype)[:, None, :], axis=-1)


def keypoints(tree: KinematicTree, qpos: jax.Array) -> jax.Array:
    """The tree's keypoints (for the G1: our 15 joints, skeleton order). [..., nq] -> [..., K, 3]."""
    return body_points(tree, qpos, tree.keypoint_body, tree.keypoint_offset)


def body_points(tree: KinematicTree, qpos: jax.Array, body, offset) -> jax.Array:
    """World positions of points fixed in bodies, straight from qpos (cheaper than
    :func:`forward_kinematics` + :func:`points_on_bodies` when only a few points are needed).

    qpos: [..., nq]; body: [K] ids and offset: [K, 3] (host constants). Returns [..., K, 3].
    """
    body = tuple(int(b) for b in np.asarray(body).reshape(-1))
    offset = tuple(
        tuple(float(v) for v in o) for o in np.asarray(offset, np.float64).reshape(-1, 3)
    )
    try:
        host = np.asarray(qpos, np.float32)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        host = None  # traced (inside a caller's jit): part of the caller's program
    if host is None:
        qpos = jnp.asarray(qpos, jnp.float32)
        _check_nq(tree, qpos)
        flat = qpos.reshape((-1, qpos.shape[-1]))
        pts = _points_flat(tree, body, offset, flat)
        return pts.reshape(qpos.shape[:-1] + pts.shape[1:])
    # Called eagerly (figures of a clip, a plot): one compiled program per power-of-two row
    # count, everything else on the host. Op by op, every new clip length compiled the whole FK
    # again (about 1 s a clip on the CPU), and a reshape or jnp.asarray of a new shape still
    # compiles a small program of its own: on an H100 (2026-12-24) 256 clips' figures ran for
    # over 100 s. The padding (the last row repeated) is added and cut off on the host, and the
    # result goes back by device_put, which compiles nothing.
    _check_nq(tree, host)
    lead = host.shape[:-1]
    flat = host.reshape((-1, host.shape[-1]))
    n = flat.shape[0]
    if n == 0:
        return jax.device_put(np.zeros(lead + (len(body), 3), np.float32))
    rows = max(64, 1 << (n - 1).bit_length())
    padded = np.pad(flat, ((0, rows - n), (0, 0)), mode="edge")
    pts = np.asarray(_points_flat_jit(tree, body, offset, padded))[:n]
    return jax.device_put(pts.reshape(lead + pts.shape[1:]))


_points_flat_jit = jax.jit(_points_flat, static_argnums=(0, 1, 2))


def keypoints_from_frames(tree: KinematicTree, xpos: jax.Array, xmat: jax.Array) -> jax.Array:
    """Keypoints from body frames already computed (e.g. an ``mjx.Data``'s ``xpos``/``xmat``).

    xpos: [..., nbody, 3]; xmat: [..., nbody, 3, 3] (or [..., nbody, 9]). Returns [..., K, 3].
    """
    xmat = xmat.reshape(xmat.shape[:-1] + (3, 3)) if xmat.shape[-1] == 9 else xmat
    return points_on_bodies(xpos, xmat, tree.keypoint_body, tree.keypoint_offset)
