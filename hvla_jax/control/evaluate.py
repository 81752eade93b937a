"""Evaluate a tracking controller on held-out motions: in MJX and in CPU MuJoCo (sim-to-sim).

Every clip is tracked from its first frame (reference state initialisation, no observation
noise, no pushes, no domain randomisation: :func:`hvla_jax.control.ppo.eval_env_config`) until
its end or the env's termination (a fall: pelvis below ``termination.min_pelvis_height``; lost
track: mean keypoint error above ``termination.max_keypoint_error``; NaN).

Metrics (hvla_jax.metrics, millimetres) between the robot's 15 keypoints (FK of the simulated
qpos) and the reference keypoints, over the frames tracked before a termination:
``mpjpe_mm`` (global), ``pa_mpjpe_mm``, ``vel_error_mm_s``, ``accel_error_mm_s2`` (and the
same two per control frame, ``vel_error_mm_frame`` / ``accel_error_mm_frame2``, the units of
PHC's and the seed's tables); the same four over the clips that succeed only (``success``:
PHC's convention, None when none does; the pooled figures include the easier frames before a
failed clip's termination); and ``success_rate`` (no termination before the clip ends),
``fall_rate`` / ``lost_rate`` (clips in which a fall / lost track happens at any frame, lost
track counted on frames without a fall: the rollout runs on past the first termination, so
one clip can count in both), ``ended_fall_rate`` / ``ended_lost_rate`` (clips whose first
termination is a fall / lost track without a fall at that frame: what ended the episode),
``tracked_fraction`` (frames tracked / frames).

* :func:`rollout_mjx`: every clip in parallel, ``vmap`` over clips, ``lax.scan`` over steps of
  the env's own ``reset_at``/``step``.
* :func:`rollout_mujoco`: plain ``mujoco.mj_step`` on the env's ``mj_model`` (the same
  ``sim_dt``, ``ctrl_dt / sim_dt`` substeps, the same PD targets, ``env.motor_targets``); the observation is the env's
  own ``_get_obs`` on the CPU state (qpos and qvel, and body frames from ``mjx.kinematics`` of
  the qpos before the last substep, where ``mjx.step`` leaves them), so only the physics engine
  differs. Contacts are not copied: CPU MuJoCo can report more contacts for a geom pair than
  MJX's fixed contact arrays hold.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import time
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from hvla_jax import checkpoint as ck
from hvla_jax import metrics as mx
from hvla_jax.control.tracking_env import TrackingEnv
from hvla_jax.robot import g1
from hvla_jax.robot import kinematics as kin

Policy = Callable[[Mapping[str, jax.Array], jax.Array], tuple[jax.Array, Any]]

METRIC_KEYS = (
    "mpjpe_mm",
    "pa_mpjpe_mm",
    "vel_error_mm_s",
    "accel_error_mm_s2",
    "vel_error_mm_frame",
    "accel_error_mm_frame2",
    "success_rate",
    "fall_rate",
    "lost_rate",
    "ended_fall_rate",
    "ended_lost_rate",
    "tracked_fraction",
)


def _clip_indices(ref, clips) -> np.ndarray:
    """``clips`` (default: every clip of ``ref``) as int indices, or ValueError naming them.

    Checked up front: MJX would clamp an index past the end silently (tracking the last clip
    under another clip's number) and only the host-side lookups after the rollout would fail."""
    n = ref.num_clips
    if clips is None:
        return np.arange(n)
    c = np.asarray(clips)
    if (
        c.ndim != 1
        or not c.size
        or not np.issubdtype(c.dtype, np.integer)
        or ((c < 0) | (c >= n)).any()
    ):
        raise ValueError(
            f"clips: expected a non-empty list of clip indices in 0..{n - 1}, got {c.tolist()}"
        )
    return c.astype(np.int64)


def rollout_mjx(env: TrackingEnv, policy: Policy, clips=None, *, seed: int = 0) -> dict:
    """Track ``clips`` (default all of ``env.references``) from frame 0 in MJX.

    Returns host arrays: qpos [N, L, 36], keypoints [N, L, 15, 3] (robot, FK of qpos),
    fall / lost / nan [N, L] (termination flags raised at that frame), lengths [N], clips [N].
    """
    ref = env.references
    clips = _clip_indices(ref, clips)
    L = ref.max_length
    tree = env._tree

    def one(key, clip):
        k0, key = jax.random.split(key)
        state = env.reset_at(k0, clip, 0)

        def body(carry, _):
            state, key = carry
            key, k = jax.random.split(key)
            action, _ = policy(state.obs, k)
            state = env.step(state, action)
            nan = jnp.isnan(state.data.qpos).any() | jnp.isnan(state.data.qvel).any()
            out = (state.data.qpos, state.metrics["fall"], state.metrics["tracking_lost"], nan)
            return (state, key), out

        _, (qpos, fall, lost, nan) = jax.lax.scan(body, (state, key), None, length=L - 1)
        qpos = jnp.concatenate([state.data.qpos[None], qpos])
        pad = jnp.zeros((1,))
        return (
            qpos,
            jnp.concatenate([pad, fall]),
            jnp.concatenate([pad, lost]),
            jnp.concatenate([pad, nan.astype(jnp.float32)]),
        )

    @jax.jit
    def run(keys, clips):
        qpos, fall, lost, nan = jax.vmap(one)(keys, clips)
        return qpos, kin.keypoints(tree, qpos), fall, lost, nan

    keys = jax.random.split(jax.random.PRNGKey(seed), len(clips))
    qpos, kp, fall, lost, nan = jax.device_get(run(keys, jnp.asarray(clips, jnp.int32)))
    return {
        "qpos": np.asarray(qpos),
        "keypoints": np.asarray(kp),
        "fall": np.asarray(fall) > 0,
        "lost": np.asarray(lost) > 0,
        "nan": np.asarray(nan) > 0,
        "lengths": np.asarray(ref.lengths)[clips],
        "clips": clips,
    }


class MujocoStepper:
    """The controller on CPU MuJoCo, one control step at a time: the env's observation
    (:meth:`TrackingEnv._get_obs` on qpos, qvel and the body frames ``mjx.kinematics`` gives
    for the qpos before the last substep, where ``mjx.step`` leaves them), the policy and the
    env's PD targets, jitted once with the reference set as an argument; the PD targets held
    for the env's substeps of ``mujoco.mj_step``; the env's termination tests on the frames it
    reads. Used by :func:`rollout_mujoco` and :class:`hvla_jax.control.streaming.StreamingTracker`.

    Divergence: MuJoCo's automatic reset is off on the stepper's own copy of the model
    (``mjDSBL_AUTORESET``; by default ``mj_step`` silently puts a NaN/Inf/huge state back at
    ``qpos0``, finite), and a bad-qpos/qvel/qacc warning or a non-finite state raises the
    ``nan`` flag, which stays raised, with no further stepping, until the next :meth:`reset`
    (MJX carries the NaN on, so both simulators flag every frame after it)."""

    _BAD_STATE = (
        mujoco.mjtWarning.mjWARN_BADQPOS,
        mujoco.mjtWarning.mjWARN_BADQVEL,
        mujoco.mjtWarning.mjWARN_BADQACC,
    )

    def __init__(self, env: TrackingEnv, policy: Policy):
        self.env = env
        self.model = copy.copy(env.mj_model)  # its own copy: the env's model is not changed
        self.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        self.data = mujoco.MjData(self.model)
        self.diverged = False
        self.pelvis = int(g1.body_ids([g1.ROOT_BODY], self.model)[0])
        self.tree = env._tree
        template = mjx.make_data(env.mjx_model)

        @jax.jit
        def act(ref, qpos, qvel, frames_q, info, key):
            e = copy.copy(env)
            e._ref = ref
            info = dict(info)
            dx = mjx.kinematics(e.mjx_model, template.replace(qpos=frames_q))
            obs = e._get_obs(dx.replace(qpos=qpos, qvel=qvel), info)
            action, _ = policy(obs, key)
            return action, e.motor_targets(action, info)

        self._act = act

    def reset(self, qpos: np.ndarray, qvel: np.ndarray, clip: int, key: jax.Array) -> np.ndarray:
        """Start in the reference state (qpos [36], qvel [35]) of clip ``clip``, its joint
        angles clipped to the env's limits as :meth:`TrackingEnv.reset_at` clips them; its qpos."""
        d = self.data
        mujoco.mj_resetData(self.model, d)
        qpos = np.array(qpos, np.float64)
        qpos[g1.ROOT_QPOS :] = np.clip(
            qpos[g1.ROOT_QPOS :], np.asarray(self.env._lower), np.asarray(self.env._upper)
        )
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        d.ctrl[:] = d.qpos[g1.ROOT_QPOS :]
        mujoco.mj_forward(self.model, d)
        self.diverged = self._bad_state()
        self._frames_q = d.qpos.copy()  # the qpos the body frames were computed from
        self.info = {"rng": key, "clip": jnp.int32(clip), "start": jnp.int32(0),
                     "step": jnp.int32(0), "last_act": jnp.zeros(g1.NU)}  # fmt: skip
        return d.qpos.copy()

    def step(self, ref, key: jax.Array, ref_keypoints: np.ndarray):
        """One control step on reference set ``ref``; ``ref_keypoints`` [15, 3]: the frame
        the new state should match. Returns (qpos [36], fall, lost, nan); once the state has
        diverged (``nan``), the state is left as it is and every later step returns nan."""
        cfg = self.env._config
        d = self.data
        if self.diverged:
            self.info["step"] = self.info["step"] + 1
            return d.qpos.copy(), False, False, True
        action, targets = self._act(ref, d.qpos, d.qvel, self._frames_q, self.info, key)
        d.ctrl[:] = np.asarray(targets, np.float64)
        self.info["step"] = self.info["step"] + 1
        self.info["last_act"] = jnp.asarray(action, jnp.float32)
        for _ in range(self.env.n_substeps):
            self._frames_q = d.qpos.copy()  # mj_step computes the frames before integrating
            mujoco.mj_step(self.model, d)
            if self._bad_state():
                self.diverged = True
                return d.qpos.copy(), False, False, True
        err = np.linalg.norm(_frames_keypoints(self.tree, d) - ref_keypoints, axis=-1).mean()
        return (
            d.qpos.copy(),
            bool(d.xpos[self.pelvis, 2] < cfg.termination.min_pelvis_height),
            bool(err > cfg.termination.max_keypoint_error),
            False,
        )

    def _bad_state(self) -> bool:
        """MuJoCo warned of a NaN/Inf/huge qpos, qvel or qacc (since the last reset), or the
        state is not finite."""
        d = self.data
        warned = any(d.warning[int(w)].number > 0 for w in self._BAD_STATE)
        return bool(warned or not np.isfinite(d.qpos).all() or not np.isfinite(d.qvel).all())


def rollout_mujoco(env: TrackingEnv, policy: Policy, clips=None, *, seed: int = 0) -> dict:
    """The same as :func:`rollout_mjx` with CPU MuJoCo physics (``mujoco.mj_step``), one clip
    after another (:class:`MujocoStepper`)."""
    ref = env.references
    clips = _clip_indices(ref, clips)
    ref_q = np.asarray(ref.qpos)
    ref_v = np.asarray(ref.qvel)
    ref_kp = np.asarray(ref.keypoints)
    lengths = np.asarray(ref.lengths)
    L = ref.max_length
    stepper = MujocoStepper(env, policy)

    key = jax.random.PRNGKey(seed)
    out = {k: [] for k in ("qpos", "fall", "lost", "nan")}
    for clip in clips:
        key, k_info = jax.random.split(key)
        rows = [(stepper.reset(ref_q[clip, 0], ref_v[clip, 0], clip, k_info), False, False, False)]
        for t in range(1, L):
            key, k = jax.random.split(key)
            rows.append(stepper.step(ref, k, ref_kp[clip, min(t, lengths[clip] - 1)]))
        for name, column in zip(
            ("qpos", "fall", "lost", "nan"), zip(*rows, strict=True), strict=True
        ):
            out[name].append(np.asarray(column))
    qpos = np.stack(out["qpos"]).astype(np.float32)
    return {
        "qpos": qpos,
        "keypoints": np.asarray(kin.keypoints(env._tree, jnp.asarray(qpos))),
        "fall": np.stack(out["fall"]),
        "lost": np.stack(out["lost"]),
        "nan": np.stack(out["nan"]),
        "lengths": lengths[clips],
        "clips": clips,
    }


def _frames_keypoints(tree, data: mujoco.MjData) -> np.ndarray:
    return np.asarray(
        kin.keypoints_from_frames(tree, jnp.asarray(data.xpos), jnp.asarray(data.xmat))
    )


def terminations(rollout: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(in_clip, failed), both [N, L]: the frames inside each clip of a rollout, and those
    inside it at which a termination flag (fall, lost track, NaN) is raised."""
    lengths = np.asarray(rollout["lengths"])
    in_clip = np.arange(np.shape(rollout["fall"])[1])[None] < lengths[:, None]
    failed = (rollout["fall"] | rollout["lost"] | rollout["nan"]) & in_clip
    return in_clip, failed


def tracked_frames(rollout: Mapping[str, np.ndarray]) -> np.ndarray:
    """[N] the frames each clip of a rollout tracks before its first termination (its length
    when it has none)."""
    _, failed = terminations(rollout)
    return np.where(failed.any(1), failed.argmax(1), np.asarray(rollout["lengths"]))


def tracking_metrics(rollout: Mapping[str, np.ndarray], references, fps: float) -> dict:
    """The metric set (module docstring) of a rollout against ``references`` (a ReferenceSet).

    Frames count until the first termination (the terminating frame excluded) or the clip's
    end; a clip succeeds when it reaches its end with no termination.
    """
    kp = np.asarray(rollout["keypoints"])
    clips = np.asarray(rollout["clips"])
    N, L = kp.shape[:2]
    target = np.asarray(references.keypoints)[clips, :L]
    in_clip, failed = terminations(rollout)
    ever = np.cumsum(failed, axis=1) > 0
    valid = in_clip & ~ever
    kp = np.where(np.isfinite(kp), kp, 0.0)  # a NaN state is masked out, keep the mean finite
    success = ~failed.any(1)
    fall = (rollout["fall"] & in_clip).any(1)
    lost = (rollout["lost"] & in_clip & ~rollout["fall"]).any(1)
    first = failed & (np.cumsum(failed, axis=1) == 1)  # each clip's first termination
    ended_fall = (first & rollout["fall"]).any(1)
    ended_lost = (first & rollout["lost"] & ~rollout["fall"]).any(1)

    def errors(rows):
        k, tg, m = kp[rows], target[rows], valid[rows]
        vel = float(mx.velocity_error(k, tg, fps, mask=m))
        acc = float(mx.acceleration_error(k, tg, fps, mask=m))
        return {
            "mpjpe_mm": float(mx.mpjpe(k, tg, mask=m)),
            "pa_mpjpe_mm": float(mx.pa_mpjpe(k, tg, mask=m)),
            "vel_error_mm_s": vel,
            "accel_error_mm_s2": acc,
            "vel_error_mm_frame": vel / fps,
            "accel_error_mm_frame2": acc / fps**2,
        }

    return {
        **errors(slice(None)),
        "success": errors(success) if success.any() else None,
        "success_rate": float(success.mean()),
        "fall_rate": float(fall.mean()),
        "lost_rate": float(lost.mean()),
        "ended_fall_rate": float(ended_fall.mean()),
        "ended_lost_rate": float(ended_lost.mean()),
        "tracked_fraction": float(valid.sum() / in_clip.sum()),
        "num_clips": int(N),
        "frames": int(in_clip.sum()),
    }


def evaluate(
    env: TrackingEnv, policy: Policy, *, clips=None, seed: int = 0, cpu_mujoco: bool = True
) -> dict[str, Any]:
    """{"mjx": metrics, "mujoco_cpu": metrics (if cpu_mujoco), "seconds": {...}}."""
    fps = 1.0 / env.dt
    out: dict[str, Any] = {"seconds": {}}
    t = time.time()
    r = rollout_mjx(env, policy, clips, seed=seed)
    out["seconds"]["mjx"] = round(time.time() - t, 1)
    out["mjx"] = tracking_metrics(r, env.references, fps)
    out["rollouts"] = {"mjx": r}
    if cpu_mujoco:
        t = time.time()
        r = rollout_mujoco(env, policy, clips, seed=seed)
        out["seconds"]["mujoco_cpu"] = round(time.time() - t, 1)
        out["mujoco_cpu"] = tracking_metrics(r, env.references, fps)
        out["rollouts"]["mujoco_cpu"] = r
    return out


def reference_metrics(env: TrackingEnv, clips=None) -> dict[str, Any]:
    """The metrics of replaying the reference qpos itself: a check of the pipeline.

    The robot keypoints are the FK of ``ref.qpos`` the rollouts use (``kin.keypoints`` on the
    env's kinematic tree), scored against ``ref.keypoints``; ~0 mm when the reference set's
    keypoints are the FK of its qpos (as :func:`hvla_jax.control.references.make_reference_set`
    makes them), more when they disagree."""
    ref = env.references
    clips = _clip_indices(ref, clips)
    L = ref.max_length
    kp = np.asarray(kin.keypoints(env._tree, jnp.asarray(ref.qpos)[jnp.asarray(clips)]))
    z = np.zeros((len(clips), L), bool)
    r = {"keypoints": kp, "fall": z, "lost": z, "nan": z, "clips": clips,
         "lengths": np.asarray(ref.lengths)[clips]}  # fmt: skip
    return tracking_metrics(r, ref, 1.0 / env.dt)


def markdown_table(results: Mapping[str, Mapping[str, float]]) -> str:
    """Side-by-side table: one column per simulator."""
    names = list(results)
    lines = ["| metric | " + " | ".join(names) + " |", "| --- |" + " --- |" * len(names)]
    for k in METRIC_KEYS:
        lines.append(f"| {k} | " + " | ".join(f"{results[n][k]:.4g}" for n in names) + " |")
    for k in ("mpjpe_mm", "pa_mpjpe_mm", "vel_error_mm_frame", "accel_error_mm_frame2"):
        cells = [results[n].get("success") for n in names]
        cells = ["-" if c is None else f"{c[k]:.4g}" for c in cells]
        lines.append(f"| {k}, clips that succeed | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def user_cache_dir(name: str) -> str:
    """``$XDG_CACHE_HOME/hvla_jax/NAME`` (``~/.cache/hvla_jax/NAME`` by default)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "hvla_jax", name)


def load_for_eval(workdir: str, cfg=None, *, max_clips: int = 0, references=None):
    """(env, policy, info) to evaluate the controller trained in ``workdir``.

    cfg: a ControllerConfig whose env drives the policy (default: the one it was trained with);
      a policy of another observation layout is refused (CheckpointError naming the file).
    references: the clips to track (default: the held-out split of ``cfg.motions`` — the run's
      own motions unless ``cfg`` changes them — from its reference cache, retargeted there
      when the cache has no such clips). max_clips: keep the first that many (0: all).
    """
    from hvla_jax.control import ppo

    saved = ppo.read_config(workdir)
    cfg = saved if cfg is None else ppo.as_config(cfg)
    layout = ppo.observation_layout(cfg)
    train_cfg, params, saved_layout, step = ppo.load_policy(workdir, expected_layout=layout)
    if references is None:
        motions = cfg.motions
        if not motions.cache_dir and ck.read_export(workdir) is not None:
            # an exported model (a shipped one, maybe in a read-only install) keeps its folder
            # as it is: the retargeted clips are cached in the user's cache instead
            motions = dataclasses.replace(motions, cache_dir=user_cache_dir("references"))
        references = ppo.load_references(
            motions,
            workdir=workdir,
            dt=cfg.env.ctrl_dt,
            min_frames=int(max(cfg.env.lookahead)) + 2,
        )["eval"]
    if max_clips > 0 and references.num_clips > max_clips:
        references = jax.tree_util.tree_map(lambda x: x[:max_clips], references)
    env = ppo.make_env(cfg.env, references, evaluation=True)
    policy = ppo.make_policy_fn(train_cfg.ppo, saved_layout, params, deterministic=True)
    return env, policy, {"step": step, "layout": saved_layout, "config": ppo.to_dict(cfg)}
