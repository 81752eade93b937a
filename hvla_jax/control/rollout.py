"""Rollout videos: the simulated G1 with the reference skeleton drawn into the same scene.

The reference's 15 keypoints are drawn as green spheres joined by bones (extra geoms added to
MuJoCo's scene with ``mujoco.mjv_initGeom`` / ``mjv_connector``) over the robot rendered by
MuJoCo (primitive shapes, or meshes when the assets package is installed), so tracking errors
show as the gap between the two. Rendering needs an OpenGL context: ``MUJOCO_GL=egl`` is set
when unset, before MuJoCo's renderer is first imported.
"""

from __future__ import annotations

import os

import numpy as np

from hvla_jax import skeleton

REF_RGBA = (0.1, 0.85, 0.2, 0.9)
ROBOT_KP_RGBA = (0.95, 0.6, 0.1, 0.9)


def _ensure_gl() -> None:
    from hvla_jax.robot import g1

    g1.ensure_gl()


def _add_skeleton(scene, points: np.ndarray, rgba, radius: float = 0.025) -> None:
    import mujoco

    parents = skeleton.PARENTS
    identity = np.eye(3).reshape(-1)
    for j, p in enumerate(points):
        if scene.ngeom >= scene.maxgeom:
            return
        mujoco.mjv_initGeom(
            scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
            np.array([radius, 0, 0]), np.asarray(p, np.float64), identity,
            np.asarray(rgba, np.float32),
        )  # fmt: skip
        scene.ngeom += 1
        parent = parents[j]
        if parent < 0 or scene.ngeom >= scene.maxgeom:
            continue
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(
            g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), identity,
            np.asarray(rgba, np.float32),
        )  # fmt: skip
        mujoco.mjv_connector(
            g, mujoco.mjtGeom.mjGEOM_CAPSULE, radius * 0.5,
            np.asarray(points[parent], np.float64), np.asarray(p, np.float64),
        )  # fmt: skip
        scene.ngeom += 1


def render_tracking(
    qpos: np.ndarray,
    reference_keypoints: np.ndarray,
    *,
    robot_keypoints: np.ndarray | None = None,
    height: int = 240,
    width: int = 320,
    camera: str | int = "track",
) -> np.ndarray:
    """Frames uint8 [T, H, W, 3] of the robot (qpos [T, 36]) with the reference keypoints
    [T, 15, 3] drawn as a green skeleton (and, if given, the robot's own keypoints in orange)."""
    _ensure_gl()
    import mujoco

    from hvla_jax.robot import g1

    qpos = np.asarray(qpos, np.float64)
    ref = np.asarray(reference_keypoints, np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != g1.NQ:
        raise ValueError(f"qpos: expected [T, {g1.NQ}], got {list(qpos.shape)}")
    if ref.shape != (len(qpos), skeleton.NUM_JOINTS, 3):
        raise ValueError(
            f"reference_keypoints: expected [{len(qpos)}, {skeleton.NUM_JOINTS}, 3], "
            f"got {list(ref.shape)}"
        )
    model = g1.render_model()
    data = mujoco.MjData(model)
    frames = []
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        for t, q in enumerate(qpos):
            data.qpos[:] = np.where(np.isfinite(q), q, 0.0)
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=camera)
            _add_skeleton(renderer.scene, ref[t], REF_RGBA)
            if robot_keypoints is not None:
                _add_skeleton(renderer.scene, robot_keypoints[t], ROBOT_KP_RGBA, radius=0.015)
            frames.append(renderer.render().copy())
    return np.stack(frames)


def write_video(path: str, frames: np.ndarray, fps: float) -> str:
    """MP4 (imageio-ffmpeg) or GIF by the extension of ``path``."""
    import imageio.v2 as imageio

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if path.lower().endswith(".gif"):
        imageio.mimsave(path, list(frames), duration=1.0 / fps, loop=0)
    else:
        imageio.mimsave(path, list(frames), fps=fps, macro_block_size=1)
    return path


def save_rollout_video(
    path: str,
    rollout: dict,
    references,
    index: int = 0,
    *,
    fps: float | None = None,
    stride: int = 2,
    height: int = 240,
    width: int = 320,
) -> str:
    """Video of clip ``index`` of a rollout (:func:`hvla_jax.control.evaluate.rollout_mjx` or
    ``rollout_mujoco``) beside its reference; ``stride`` keeps every n-th control step
    (an int >= 1; ValueError naming ``--stride`` otherwise)."""
    check_stride(stride)
    clip = int(rollout["clips"][index])
    n = int(rollout["lengths"][index])
    failed = rollout["fall"][index] | rollout["lost"][index] | rollout["nan"][index]
    if failed[:n].any():  # show a second past the termination, then stop
        n = min(n, int(np.argmax(failed[:n])) + int(1.0 / references.dt))
    sel = slice(0, n, stride)
    qpos = rollout["qpos"][index][sel]
    ref = np.asarray(references.keypoints)[clip][sel]
    frames = render_tracking(
        qpos, ref, robot_keypoints=rollout["keypoints"][index][sel], height=height, width=width
    )
    fps = fps or 1.0 / (references.dt * stride)
    return write_video(path, frames, fps)


def check_stride(stride) -> int:
    """``stride`` (``--stride`` of ``hvla controller rollout``): an int >= 1."""
    if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
        raise ValueError(f"--stride {stride!r}: expected an integer >= 1 (keep every n-th step)")
    return int(stride)
