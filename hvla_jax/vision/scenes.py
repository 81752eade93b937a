"""Egocentric scenes: the G1 standing among task objects, seen by a camera on its head.

A :class:`Scene` is the task's target object plus 0-2 distractors, laid out in the robot's
frame (the G1 stands at the origin facing +x in its default ``knees_bent`` pose; metres, z up,
y to the robot's left). :func:`sample_scene` draws one deterministically from (task, seed);
:class:`Renderer` draws its RGB image from the head camera.

Object kinds (one instance of each at most per scene; ``size`` and ``height`` per kind)::

    ball      red sphere on the floor           size: radius              height: 2 * radius
    box       brown cube on a thin stand        size: half side           height: top of the cube
    obstacle  purple pillar (cylinder)          size: radius              height: top
    person    capsule legs + teal torso + head  size: torso radius        height: top of head
    marker    green disc with a pole and knob   size: disc radius         height: top of the pole
    hurdle    low yellow bar across the path    size: half length         height: top

``yaw`` turns an object about +z (boxes and hurdles face the robot: their local +x points
away from it). The target is ``objects[0]``.

The camera
----------
``head_cam`` is fixed to ``torso_link`` (the G1's head shell is part of that link) 8 cm in
front of the head's centre, looking forward and :data:`CAMERA_PITCH_DEG` down relative to the
torso (about 24 degrees below horizontal in the standing pose, the waist being pitched a
little), vertical field of view :data:`CAMERA_FOVY_DEG`. Image column 0 is the robot's left
side of view (+y), row 0 the top.

Rendering compiles one model holding every object kind once (as mocap bodies) and moves,
resizes and hides them per scene by editing ``data.mocap_pos``/``mocap_quat`` and
``model.geom_size``/``geom_pos``/``geom_rgba``, so one ``mujoco.Renderer`` serves every scene.
Shadows, reflections and multisample anti-aliasing are off (CPU rendering speed: MSAA alone
costs 10 of 16 ms per 96x96 image on llvmpipe). Headless machines need an OpenGL
backend: :func:`ensure_gl` sets ``MUJOCO_GL=egl`` when unset.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hvla_jax.config import NUM_OBJECT_KINDS

KINDS: tuple[str, ...] = ("ball", "box", "obstacle", "person", "marker", "hurdle")
if len(KINDS) != NUM_OBJECT_KINDS:  # the position head's per-kind outputs are sized by it
    raise RuntimeError(f"config.NUM_OBJECT_KINDS {NUM_OBJECT_KINDS} != len(KINDS) {len(KINDS)}")

CAMERA_NAME = "head_cam"
CAMERA_BODY = "torso_link"
CAMERA_POS = (0.09, 0.0, 0.40)  # torso_link frame: just in front of the head sphere
CAMERA_PITCH_DEG = 20.0  # down, relative to the torso
CAMERA_FOVY_DEG = 100.0
ROBOT_KEYFRAME = "knees_bent"

HURDLE_HALF_DEPTH = 0.05  # half thickness of the hurdle bar along the approach
STAND_RADIUS = 0.035  # the box's stand
_HIDDEN_POS = (-60.0, 0.0, -5.0)  # behind the camera and under the floor: never in view

RGBA: Mapping[str, tuple[float, float, float, float]] = {
    "ball": (0.85, 0.10, 0.10, 1.0),
    "box": (0.70, 0.48, 0.25, 1.0),
    "obstacle": (0.55, 0.30, 0.75, 1.0),
    "person": (0.15, 0.60, 0.55, 1.0),
    "marker": (0.10, 0.75, 0.20, 1.0),
    "hurdle": (0.95, 0.82, 0.10, 1.0),
}
_GREY = (0.35, 0.35, 0.38, 1.0)
_SKIN = (0.90, 0.74, 0.60, 1.0)
_TROUSERS = (0.20, 0.22, 0.32, 1.0)
_KNOB = (0.95, 0.95, 0.20, 1.0)


# --------------------------------------------------------------------------------------------
# Scenes


@dataclasses.dataclass(frozen=True)
class SceneObject:
    """One object on the floor (robot frame, metres, radians).

    kind: one of :data:`KINDS`. xy: centre on the floor. size, height: see the module table.
    yaw: rotation about +z. rgba: main colour (defaults to the kind's, :data:`RGBA`).
    """

    kind: str
    xy: tuple[float, float]
    size: float
    height: float
    yaw: float = 0.0
    rgba: tuple[float, float, float, float] | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind: unknown object kind {self.kind!r}; expected one of {KINDS}")
        object.__setattr__(self, "xy", tuple(float(v) for v in self.xy))
        if len(self.xy) != 2:
            raise ValueError(f"xy: expected 2 numbers, got {self.xy}")
        if not (self.size > 0 and self.height > 0):
            raise ValueError(f"size, height: expected > 0, got {self.size}, {self.height}")
        rgba = RGBA[self.kind] if self.rgba is None else tuple(float(v) for v in self.rgba)
        if len(rgba) != 4:
            raise ValueError(f"rgba: expected 4 numbers, got {rgba}")
        object.__setattr__(self, "rgba", rgba)

    @property
    def distance(self) -> float:
        """Distance of the centre from the robot (metres)."""
        return math.hypot(*self.xy)

    @property
    def bearing(self) -> float:
        """Direction of the centre from the robot (radians, + to the left)."""
        return math.atan2(self.xy[1], self.xy[0])

    @property
    def footprint(self) -> float:
        """Radius of a disc on the floor that covers the object (metres)."""
        if self.kind == "box":
            return self.size * math.sqrt(2.0)
        if self.kind == "hurdle":
            return math.hypot(self.size, HURDLE_HALF_DEPTH)
        return self.size

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "xy": list(self.xy),
            "size": self.size,
            "height": self.height,
            "yaw": self.yaw,
            "rgba": list(self.rgba),
        }

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> SceneObject:
        if not isinstance(d, Mapping):
            raise ValueError(f"object: expected a dict, got {type(d).__name__}")
        for key in ("kind", "xy", "size", "height"):
            if key not in d:
                raise ValueError(f"object: missing field {key!r} (has {sorted(d)})")
        return SceneObject(
            kind=str(d["kind"]),
            xy=tuple(d["xy"]),
            size=float(d["size"]),
            height=float(d["height"]),
            yaw=float(d.get("yaw", 0.0)),
            rgba=None if d.get("rgba") is None else tuple(d["rgba"]),
        )


@dataclasses.dataclass(frozen=True)
class Scene:
    """A task's layout: ``objects[0]`` is the target, the rest distractors (distinct kinds)."""

    task: str
    seed: int
    objects: tuple[SceneObject, ...]

    def __post_init__(self):
        object.__setattr__(self, "objects", tuple(self.objects))
        if not self.objects:
            raise ValueError("objects: a scene needs at least its target object")
        kinds = [o.kind for o in self.objects]
        if len(set(kinds)) != len(kinds):
            raise ValueError(f"objects: each kind may appear once, got {kinds}")

    @property
    def target(self) -> SceneObject:
        return self.objects[0]

    @property
    def distractors(self) -> tuple[SceneObject, ...]:
        return self.objects[1:]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``from_dict`` inverts it exactly)."""
        return {
            "task": self.task,
            "seed": int(self.seed),
            "objects": [o.to_dict() for o in self.objects],
        }

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> Scene:
        if not isinstance(d, Mapping):
            raise ValueError(f"scene: expected a dict, got {type(d).__name__}")
        for key in ("task", "seed", "objects"):
            if key not in d:
                raise ValueError(f"scene: missing field {key!r} (has {sorted(d)})")
        return Scene(
            str(d["task"]), int(d["seed"]), tuple(SceneObject.from_dict(o) for o in d["objects"])
        )

    def mirrored(self) -> Scene:
        """The same scene reflected left-right (y -> -y, yaw -> -yaw)."""
        objs = tuple(
            dataclasses.replace(o, xy=(o.xy[0], -o.xy[1]), yaw=-o.yaw) for o in self.objects
        )
        return dataclasses.replace(self, objects=objs)


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where a task's target goes: its kinds and a polar range (degrees, metres), or for
    ``lateral`` layouts a box in x and |y| (the obstacle to walk past)."""

    kinds: tuple[str, ...]
    bearing_deg: float = 45.0  # uniform in [-bearing_deg, +bearing_deg]
    distance: tuple[float, float] = (1.2, 3.0)
    lateral: tuple[float, float] | None = None  # |y| range; x then comes from ``distance``


# The target of each task (the task names are those of :data:`hvla_jax.vision.tasks.TASKS`).
# Targets to walk up to are far enough for a walk of >= ~0.7 m at a natural pace (the last
# stance is 0.4-1.0 m short of the object's centre, by task).
LAYOUTS: Mapping[str, Layout] = {
    "turn_to": Layout(KINDS, 45.0, (1.2, 3.0)),
    "hold": Layout(("box",), 45.0, (1.2, 2.5)),
    "wave": Layout(("person",), 45.0, (1.5, 3.0)),
    "avoid": Layout(("obstacle",), 0.0, (1.3, 2.3), lateral=(0.15, 0.5)),
    "jump_over": Layout(("hurdle",), 40.0, (1.3, 2.5)),
    "dance": Layout(("person",), 45.0, (1.3, 2.8)),
    "punch": Layout(("obstacle",), 45.0, (1.7, 2.8)),
    "kick": Layout(("ball",), 45.0, (1.3, 2.3)),
}

# Size and height ranges per kind (metres).
SIZE_RANGE: Mapping[str, tuple[float, float]] = {
    "ball": (0.10, 0.14),
    "box": (0.12, 0.17),
    "obstacle": (0.15, 0.25),
    "person": (0.15, 0.19),
    "marker": (0.20, 0.30),
    "hurdle": (0.35, 0.50),
}
HEIGHT_RANGE: Mapping[str, tuple[float, float] | None] = {
    "ball": None,  # 2 * radius
    "box": (1.05, 1.30),
    "obstacle": (1.70, 2.00),
    "person": (1.55, 1.85),
    "marker": (0.50, 0.80),
    "hurdle": (0.10, 0.18),
}
MAX_DISTRACTORS = 2
DISTRACTOR_BEARING_DEG = 55.0
DISTRACTOR_DISTANCE = (1.0, 3.5)
CORRIDOR = 1.0  # distractors stay this far (plus their footprint) from the robot's path
GAP = 0.4  # and this far apart from other objects' footprints
_SALT = 0x71510
_DIGITS = 4


def _task_key(task: str) -> int:
    return zlib.crc32(task.encode())


def _make_object(rng: np.random.Generator, kind: str, xy: Sequence[float]) -> SceneObject:
    size = round(float(rng.uniform(*SIZE_RANGE[kind])), _DIGITS)
    hr = HEIGHT_RANGE[kind]
    height = round(2.0 * size if hr is None else float(rng.uniform(*hr)), _DIGITS)
    x, y = (round(float(v), _DIGITS) for v in xy)
    # Boxes and hurdles face the robot; the rest get a random turn (it shows only on boxes).
    yaw = math.atan2(y, x) if kind in ("box", "hurdle") else float(rng.uniform(-math.pi, math.pi))
    return SceneObject(kind, (x, y), size, height, round(yaw, _DIGITS))


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    u = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + u * ab)))


def sample_scene(task: str, seed: int) -> Scene:
    """The scene ``seed`` of ``task`` (a function of (task, seed) only).

    The target's bearing and distance are uniform over the task's :data:`LAYOUTS` range; 0-2
    distractors of other kinds are placed off the robot's path and apart from each other.
    """
    if task not in LAYOUTS:
        raise ValueError(f"task: unknown task {task!r}; expected one of {tuple(LAYOUTS)}")
    if int(seed) < 0:
        raise ValueError(f"seed: expected >= 0, got {seed}")
    lay = LAYOUTS[task]
    rng = np.random.default_rng([_SALT, _task_key(task), int(seed)])
    kind = lay.kinds[int(rng.integers(len(lay.kinds)))]
    if lay.lateral is not None:
        x = rng.uniform(*lay.distance)
        y = rng.uniform(*lay.lateral) * (1.0 if rng.random() < 0.5 else -1.0)
    else:
        b = math.radians(rng.uniform(-lay.bearing_deg, lay.bearing_deg))
        r = rng.uniform(*lay.distance)
        x, y = r * math.cos(b), r * math.sin(b)
    target = _make_object(rng, kind, (x, y))
    objects = [target]
    tx = np.array(target.xy)
    path_end = tx + tx / max(np.linalg.norm(tx), 1e-9)  # 1 m past the target
    others = [k for k in KINDS if k != kind]
    count = int(rng.integers(MAX_DISTRACTORS + 1))
    for k in rng.permutation(len(others))[:count]:
        dk = others[int(k)]
        for _ in range(50):
            b = math.radians(rng.uniform(-DISTRACTOR_BEARING_DEG, DISTRACTOR_BEARING_DEG))
            r = rng.uniform(*DISTRACTOR_DISTANCE)
            cand = _make_object(rng, dk, (r * math.cos(b), r * math.sin(b)))
            p = np.array(cand.xy)
            if _segment_distance(p, np.zeros(2), path_end) < CORRIDOR + cand.footprint:
                continue
            if any(
                np.linalg.norm(p - np.array(o.xy)) < o.footprint + cand.footprint + GAP
                for o in objects
            ):
                continue
            objects.append(cand)
            break
    return Scene(task, int(seed), tuple(objects))


# --------------------------------------------------------------------------------------------
# Object geometry (pure: shared by model building and per-scene updates)

_SPHERE, _CAPSULE, _CYLINDER, _BOX = "sphere", "capsule", "cylinder", "box"
# Number of geoms each kind is drawn with (fixed: the model holds that many per kind).
_GEOM_COUNT = {"ball": 1, "box": 2, "obstacle": 1, "person": 3, "marker": 3, "hurdle": 1}


def object_geoms(obj: SceneObject) -> list[tuple[str, tuple, tuple, tuple]]:
    """The primitives an object is drawn with, in its body frame (origin on the floor at its
    centre): [(type, size [3], pos [3], rgba [4])]; sizes are MuJoCo's (half extents)."""
    s, h, c = obj.size, obj.height, obj.rgba
    if obj.kind == "ball":
        return [(_SPHERE, (s, 0, 0), (0, 0, s), c)]
    if obj.kind == "box":
        stand = max(h - 2 * s, 0.01)
        return [
            (_BOX, (s, s, s), (0, 0, h - s), c),
            (_CYLINDER, (STAND_RADIUS, stand / 2, 0), (0, 0, stand / 2), _GREY),
        ]
    if obj.kind == "obstacle":
        return [(_CYLINDER, (s, h / 2, 0), (0, 0, h / 2), c)]
    if obj.kind == "person":
        head = 0.065 * h / 1.7
        legs_top = 0.5 * h
        torso_top = h - 2.2 * head
        lr = 0.8 * s
        return [
            (_CAPSULE, (lr, max(legs_top / 2 - lr, 0.01), 0), (0, 0, legs_top / 2), _TROUSERS),
            (
                _CAPSULE,
                (s, max((torso_top - legs_top) / 2 - s / 2, 0.01), 0),
                (0, 0, (torso_top + legs_top) / 2),
                c,
            ),
            (_SPHERE, (head, 0, 0), (0, 0, h - head), _SKIN),
        ]
    if obj.kind == "marker":
        knob = 0.05
        pole = max(h - 2 * knob, 0.01)
        return [
            (_CYLINDER, (s, 0.004, 0), (0, 0, 0.004), c),
            (_CYLINDER, (0.02, pole / 2, 0), (0, 0, pole / 2), c),
            (_SPHERE, (knob, 0, 0), (0, 0, h - knob), _KNOB),
        ]
    # hurdle
    return [(_BOX, (HURDLE_HALF_DEPTH, s, h / 2), (0, 0, h / 2), c)]


def _rbound(kind: str, size: Sequence[float]) -> float:
    if kind == _SPHERE:
        return float(size[0])
    if kind == _CAPSULE:
        return float(size[0] + size[1])
    if kind == _CYLINDER:
        return float(math.hypot(size[0], size[1]))
    return float(np.linalg.norm(size))


def _default_object(kind: str) -> SceneObject:
    lo = SIZE_RANGE[kind][0]
    hr = HEIGHT_RANGE[kind]
    return SceneObject(kind, (0.0, 0.0), lo, 2 * lo if hr is None else hr[0])


# --------------------------------------------------------------------------------------------
# The model and the renderer


def ensure_gl() -> None:
    """Headless OpenGL (EGL) for the renderer: :func:`hvla_jax.robot.g1.ensure_gl`."""
    from hvla_jax.robot import g1

    g1.ensure_gl()


def camera_quat(pitch_deg: float = CAMERA_PITCH_DEG) -> np.ndarray:
    """Orientation (w, x, y, z) of a camera looking along +x, pitched down, image up ~ +z.

    MuJoCo cameras look along their -z axis with +y up the image; columns of the frame here:
    x = -y (image right is the robot's right), y = (sin p, 0, cos p), z = (-cos p, 0, sin p).
    """
    p = math.radians(pitch_deg)
    mat = np.array(
        [[0.0, math.sin(p), -math.cos(p)], [-1.0, 0.0, 0.0], [0.0, math.cos(p), math.sin(p)]]
    )
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, mat.reshape(-1))
    return q


def scene_spec():
    """The G1 (mesh-free) with the head camera, a light and one mocap body per object kind
    (named ``obj_<kind>``, geoms ``obj_<kind>_<i>``). Returns an ``mujoco.MjSpec``."""
    import mujoco

    from hvla_jax.robot import g1

    spec = g1.load_spec(meshes=False, keypoint_sites=False)
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0  # no multisampling: 2.6x faster on llvmpipe, ~same look
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.55, 0.55, 0.55]
    spec.visual.headlight.specular = [0.1, 0.1, 0.1]
    # A grey floor and a pale sky give the horizon and distances some contrast.
    for tex in spec.textures:
        if tex.name == "groundplane":
            tex.rgb1 = [0.62, 0.62, 0.60]
            tex.rgb2 = [0.54, 0.54, 0.52]
            tex.mark = mujoco.mjtMark.mjMARK_EDGE
            tex.markrgb = [0.45, 0.45, 0.45]
            tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_CHECKER
        elif tex.type == mujoco.mjtTexture.mjTEXTURE_SKYBOX:
            tex.rgb1 = [0.80, 0.88, 0.97]
            tex.rgb2 = [0.95, 0.97, 1.0]
    for mat in spec.materials:
        if mat.name == "groundplane":
            mat.texrepeat = [2, 2]
            mat.reflectance = 0.0
    spec.worldbody.add_light(
        name="sun",
        pos=[0.0, 0.0, 4.0],
        dir=[0.3, 0.2, -1.0],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        castshadow=False,
        diffuse=[0.6, 0.6, 0.6],
        ambient=[0.1, 0.1, 0.1],
        specular=[0.1, 0.1, 0.1],
    )
    spec.body(CAMERA_BODY).add_camera(
        name=CAMERA_NAME, pos=list(CAMERA_POS), quat=list(camera_quat()), fovy=CAMERA_FOVY_DEG
    )
    types = {
        _SPHERE: mujoco.mjtGeom.mjGEOM_SPHERE,
        _CAPSULE: mujoco.mjtGeom.mjGEOM_CAPSULE,
        _CYLINDER: mujoco.mjtGeom.mjGEOM_CYLINDER,
        _BOX: mujoco.mjtGeom.mjGEOM_BOX,
    }
    for kind in KINDS:
        body = spec.worldbody.add_body(name=f"obj_{kind}", mocap=True, pos=list(_HIDDEN_POS))
        geoms = object_geoms(_default_object(kind))
        assert len(geoms) == _GEOM_COUNT[kind]
        for i, (gtype, size, pos, rgba) in enumerate(geoms):
            body.add_geom(
                name=f"obj_{kind}_{i}",
                type=types[gtype],
                size=list(size),
                pos=list(pos),
                rgba=list(rgba),
                contype=0,
                conaffinity=0,
                group=0,
            )
    return spec


class Renderer:
    """Head-camera RGB images of scenes: ``Renderer(96, 96).render(scene) -> uint8 [H, W, 3]``.

    One compiled model and one ``mujoco.Renderer`` serve every scene. Not thread-safe (one
    OpenGL context); use one per process. Close it (or use ``with``) to free the context.
    """

    def __init__(self, height: int = 96, width: int = 96):
        if int(height) < 8 or int(width) < 8:
            raise ValueError(f"height, width: expected >= 8 pixels, got {height}, {width}")
        ensure_gl()
        import mujoco

        self._mj = mujoco
        self.height, self.width = int(height), int(width)
        spec = scene_spec()
        spec.visual.global_.offwidth = max(self.width, 64)
        spec.visual.global_.offheight = max(self.height, 64)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:] = self.model.key(ROBOT_KEYFRAME).qpos
        mujoco.mj_forward(self.model, self.data)
        self._mocap = {k: int(self.model.body(f"obj_{k}").mocapid[0]) for k in KINDS}
        self._geoms = {
            k: [self.model.geom(f"obj_{k}_{i}").id for i in range(_GEOM_COUNT[k])] for k in KINDS
        }
        self.camera_id = self.model.camera(CAMERA_NAME).id
        self._renderer = mujoco.Renderer(self.model, height=self.height, width=self.width)

    def _place(self, scene: Scene) -> None:
        present = {o.kind: o for o in scene.objects}
        for kind in KINDS:
            m = self._mocap[kind]
            obj = present.get(kind)
            if obj is None:
                self.data.mocap_pos[m] = _HIDDEN_POS
                continue
            self.data.mocap_pos[m] = (obj.xy[0], obj.xy[1], 0.0)
            half = 0.5 * obj.yaw
            self.data.mocap_quat[m] = (math.cos(half), 0.0, 0.0, math.sin(half))
            for gid, (gtype, size, pos, rgba) in zip(
                self._geoms[kind], object_geoms(obj), strict=True
            ):
                self.model.geom_size[gid] = size
                self.model.geom_pos[gid] = pos
                self.model.geom_rgba[gid] = rgba
                self.model.geom_rbound[gid] = _rbound(gtype, size) + float(np.linalg.norm(pos))
        self._mj.mj_kinematics(self.model, self.data)

    def render(self, scene: Scene) -> np.ndarray:
        """The head camera's view of ``scene``: uint8 [height, width, 3]."""
        if not isinstance(scene, Scene):
            raise ValueError(f"scene: expected a Scene, got {type(scene).__name__}")
        self._place(scene)
        self._renderer.update_scene(self.data, camera=self.camera_id)
        return self._renderer.render().copy()

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position [3], rotation [3, 3] with columns the camera's x, y, z axes) in the world."""
        return (
            np.array(self.data.cam_xpos[self.camera_id]),
            np.array(self.data.cam_xmat[self.camera_id]).reshape(3, 3),
        )

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates of world points: points [N, 3] -> (cols, rows) [N, 2] float and a
        mask [N] of those in front of the camera (pinhole model of the rendered view)."""
        pos, rot = self.camera_pose()
        cam = (np.asarray(points, np.float64) - pos) @ rot  # camera-frame coordinates
        depth = -cam[:, 2]
        f = 0.5 * self.height / math.tan(math.radians(self.model.cam_fovy[self.camera_id]) / 2)
        d = np.maximum(depth, 1e-9)
        col = 0.5 * self.width + f * cam[:, 0] / d
        row = 0.5 * self.height - f * cam[:, 1] / d
        return np.stack([col, row], -1), depth > 0

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: the GL context may already be gone
            pass
