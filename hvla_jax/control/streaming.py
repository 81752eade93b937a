"""Tracking a motion that arrives in chunks: the controller steps as soon as the reference
frames it looks at exist (CPU MuJoCo physics, as :func:`hvla_jax.control.evaluate.rollout_mujoco`).

    tracker = StreamingTracker(env, policy, max_frames=200, fps=20.0)
    for qpos_chunk in retargeted_chunks:      # [n, 36] G1 frames at the motion's fps
        tracker.extend(qpos_chunk)            # runs every control step the frames allow
    rollout = tracker.finish()                # the rest, then rollout_mujoco's dict

The reference set is rebuilt from all frames received so far (padded to ``max_frames`` so the
jitted policy step compiles once) each time a chunk arrives. Control step ``t`` (the action
taken at the t-th state) runs once the reference has ``t + max(lookahead) + 1`` control frames
(``+ margin``): the policy looks at frames up to ``t + max(lookahead)``. Frames that exist never
change as later ones arrive, so the rollout is the one of the whole motion: linear resampling
reads only existing frames, a retargeted frame is final once computed, and the motion frames
of :func:`hvla_jax.lm.generation.stream_joints` are final too: it hands out only frames the
tokenizer decoder's look-ahead has passed (:func:`hvla_jax.lm.generation.decoder_lookahead_frames`,
33 frames or 8.25 token steps for the shipped tokenizer), which equal the decode of the whole
answer. The price is latency: the first motion frames wait until the tokens reach past that
look-ahead (token step 9 for the shipped tokenizer), and the first control step until
``max(lookahead) + 1`` control frames of them exist.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from hvla_jax.control import references as R
from hvla_jax.control.evaluate import MujocoStepper
from hvla_jax.control.tracking_env import TrackingEnv
from hvla_jax.robot import g1
from hvla_jax.robot import kinematics as kin


class StreamingTracker:
    """CPU MuJoCo rollout of ``policy`` on ``env``'s dynamics over a reference that grows.

    env: a TrackingEnv (evaluation config: no noise or pushes), used for its model, its
      observation and its PD targets; its own references are replaced by the streamed ones.
    max_frames: the most motion frames (at ``fps``) the stream will bring.
    margin: extra control frames held back from the end of a prefix (0 needs none).
    """

    def __init__(self, env: TrackingEnv, policy, *, max_frames: int, fps: float,
                 seed: int = 0, margin: int = 0):  # fmt: skip
        self.env, self.policy, self.fps = env, policy, float(fps)
        self.dt = float(env.dt)
        self.max_frames = int(max_frames)
        self.margin = int(margin)
        self.lookahead = int(np.max(env._config.lookahead))
        self.capacity = len(R.resample_qpos(np.zeros((self.max_frames, g1.NQ)) + _unit_quat(),
                                            self.fps, self.dt))  # fmt: skip
        self.stepper = MujocoStepper(env, policy)
        self.tree = env._tree
        self.restart(seed)

    # ----------------------------------------------------------------------------------------

    def restart(self, seed: int = 0) -> None:
        """Forget the stream (the compiled policy step is kept): ready for a new motion."""
        self.key = jax.random.PRNGKey(seed)
        self.frames = np.zeros((0, g1.NQ))
        self.ref = None
        self._ctrl_len = 0
        self.t = 0  # control steps done
        self.qs, self.fall, self.lost, self.nan = [], [], [], []
        self.times: dict[str, float] = {}
        self._t0 = time.perf_counter()
        self.first_step_at: float | None = None  # time.perf_counter() as control step 1 ended

    def extend(self, qpos_chunk: np.ndarray) -> int:
        """Add retargeted frames [n, 36] (at ``fps``); run the control steps they allow.
        Returns the number of control steps run so far."""
        q = np.asarray(qpos_chunk, np.float64)
        if q.ndim != 2 or q.shape[1] != g1.NQ:
            raise ValueError(f"qpos_chunk: expected [n, {g1.NQ}], got {list(q.shape)}")
        if len(self.frames) + len(q) > self.max_frames:
            raise ValueError(
                f"qpos_chunk: {len(self.frames) + len(q)} frames in all, more than max_frames "
                f"{self.max_frames}"
            )
        # Checked before it joins the stream: a rejected chunk leaves the tracker as it was.
        n0 = len(self.frames)
        R._check_qpos(q, 0, name=f"qpos_chunk (motion frames {n0}..{n0 + len(q) - 1})")
        self.frames = np.concatenate([self.frames, q])
        if len(self.frames) >= 2:
            self._rebuild()
            self._run(until=self._ctrl_len - self.lookahead - self.margin)
        return self.t

    def finish(self) -> dict:
        """Track to the end of what arrived; the rollout dict of ``rollout_mujoco`` (one clip)."""
        if len(self.frames) < 2:
            raise ValueError("the stream brought fewer than 2 motion frames")
        self._rebuild()
        if self._ctrl_len < 2:
            raise ValueError(
                f"the stream brought {len(self.frames)} motion frames at {self.fps:g} fps, "
                f"{self._ctrl_len} control frame at {1 / self.dt:g} Hz; expected at least 2 "
                f"(one control step)"
            )
        self._run(until=self._ctrl_len - 1)
        self.times.setdefault("first_step_s", float("nan"))
        self.times["total_s"] = time.perf_counter() - self._t0
        n = self._ctrl_len
        qpos = np.stack(self.qs).astype(np.float32)
        return {
            "qpos": qpos[None],
            "keypoints": np.asarray(kin.keypoints(self.tree, jnp.asarray(qpos)))[None],
            "fall": np.asarray(self.fall)[None],
            "lost": np.asarray(self.lost)[None],
            "nan": np.asarray(self.nan)[None],
            "lengths": np.array([n]),
            "clips": np.array([0]),
        }

    @property
    def references(self) -> R.ReferenceSet:
        """The streamed reference (trimmed to what arrived), for metrics and videos."""
        if self.ref is None:
            raise ValueError("no reference yet: the stream has brought fewer than 2 frames")
        n = self._ctrl_len
        return R.ReferenceSet(
            qpos=self.ref.qpos[:, :n], qvel=self.ref.qvel[:, :n],
            keypoints=self.ref.keypoints[:, :n], lengths=jnp.array([n], jnp.int32), dt=self.dt,
        )  # fmt: skip

    # ----------------------------------------------------------------------------------------

    def _rebuild(self) -> None:
        """The reference of every frame so far, padded (last frame repeated) to capacity."""
        q = R.resample_qpos(self.frames, self.fps, self.dt)
        self._ctrl_len = len(q)
        pad = np.concatenate([q, np.repeat(q[-1:], self.capacity - len(q), 0)])
        ref = R.make_reference_set([pad], 1.0 / self.dt, dt=self.dt)
        self.ref = ref.replace(lengths=jnp.array([self._ctrl_len], jnp.int32))

    def _run(self, until: int) -> None:
        """Control steps while fewer than ``until`` have run."""
        if self.t == 0 and not self.qs and until > 0:
            # once the first step can run: frames 0 and 1 are final by then
            self.key, k = jax.random.split(self.key)
            q0 = self.stepper.reset(np.asarray(self.ref.qpos[0, 0]),
                                    np.asarray(self.ref.qvel[0, 0]), 0, k)  # fmt: skip
            self.qs, self.fall, self.lost, self.nan = [q0], [False], [False], [False]
        ref_kp = np.asarray(self.ref.keypoints[0])
        while self.t < until:
            self.key, k = jax.random.split(self.key)
            q, fall, lost, nan = self.stepper.step(
                self.ref, k, ref_kp[min(self.t + 1, self._ctrl_len - 1)]
            )
            self.t += 1
            if self.t == 1:
                self.first_step_at = time.perf_counter()
                self.times["first_step_s"] = self.first_step_at - self._t0
            self.qs.append(q), self.fall.append(fall), self.lost.append(lost), self.nan.append(nan)


def _unit_quat() -> np.ndarray:
    q = np.zeros(g1.NQ)
    q[3] = 1.0
    return q


def track_stream(frame_chunks, tracker: StreamingTracker, config=None) -> dict:
    """Retarget each chunk of human frames [n, 15, 3] as it arrives
    (:func:`hvla_jax.robot.retarget.stream_retarget`) and hand it to ``tracker``.

    Returns {joints [T, 15, 3], qpos [T, 36], error_mm [T], scale, rollout, times}: times in
    seconds from this call (so from the first ``next(frame_chunks)``, which starts a lazy
    generator's work; anything done before the call, such as loading models, is not counted):
    ``first_frame_s`` as the first human frames arrived, ``first_step_s`` as the first control
    step ended (:attr:`StreamingTracker.first_step_at`; not after the other steps its chunk
    allows), ``total_s`` as the rollout finished.
    """
    from hvla_jax.robot import retarget as rt

    config = config or rt.RetargetConfig()
    fps = tracker.fps
    t0 = time.perf_counter()
    times: dict[str, float] = {}
    joints, qpos, errors = [], [], []
    state, pending = None, np.zeros((0, 15, 3), np.float32)
    for frames in frame_chunks:
        times.setdefault("first_frame_s", time.perf_counter() - t0)
        joints.append(np.asarray(frames, np.float32))
        pending = np.concatenate([pending, joints[-1]])
        if state is None:
            if len(pending) < 2:
                continue
            state = rt.stream_start(pending, fps, config)
        state, q, err = rt.stream_retarget(state, pending, fps, config)
        pending = pending[:0]
        qpos.append(q), errors.append(err)
        if tracker.extend(q) > 0:
            times.setdefault("first_step_s", tracker.first_step_at - t0)
    if state is None:
        raise ValueError("the stream brought fewer than 2 motion frames")
    rollout = tracker.finish()
    if tracker.first_step_at is not None:  # (finish runs the steps the last frames allow)
        times.setdefault("first_step_s", tracker.first_step_at - t0)
    times["total_s"] = time.perf_counter() - t0
    return {
        "joints": np.concatenate(joints), "qpos": np.concatenate(qpos),
        "error_mm": np.concatenate(errors), "scale": float(np.asarray(state.scale)),
        "rollout": rollout, "times": times,
    }  # fmt: skip
