"""Evaluate a tracking controller on held-out motions: in MJX and in CPU MuJoCo (sim-to-sim).

Every clip is tracked from its first frame (reference state initialisation, no observation
noise, no pushes, no domain randomisation: :func:`hvla_jax.control.ppo.eval_env_config`) until
its end or the env's termination (a fall: pelvis below ``termination.min_pelvis_height``; lost
track: mean keypoint error above ``termination.max_keypoint_error``; NaN).

Metrics (hvla_jax.metrics, millimetres) between the robot's 15 keypoints (FK of the simulated
qpos) and the reference keypoints, over the frames tracked before a termination:
``mpjpe_mm`` (global), ``pa_mpjpe_mm``, ``vel_error_mm_s``, ``accel_error_mm_s2``; and
``success_rate`` (no termination before the clip ends), ``fall_rate`` / ``lost_rate`` (clips
in which a fall / lost track happens at any frame: the rollout runs on past the first
termination, so one clip can count in both), ``tracked_fraction`` (frames tracked / frames).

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

import time
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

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
    "success_rate",
    "fall_rate",
    "lost_rate",
    "tracked_fraction",
)


def rollout_mjx(env: TrackingEnv, policy: Policy, clips=None, *, seed: int = 0) -> dict:
    """Track ``clips`` (default all of ``env.references``) from frame 0 in MJX.

    Returns host arrays: qpos [N, L, 36], keypoints [N, L, 15, 3] (robot, FK of qpos),
    fall / lost / nan [N, L] (termination flags raised at that frame), lengths [N], clips [N].
    """
    ref = env.references
    clips = np.arange(ref.num_clips) if clips is None else np.asarray(clips)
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


def rollout_mujoco(env: TrackingEnv, policy: Policy, clips=None, *, seed: int = 0) -> dict:
    """The same as :func:`rollout_mjx` with CPU MuJoCo physics (``mujoco.mj_step``), one clip
    after another; the policy and the observation function run jitted on the host."""
    cfg = env._config
    ref = env.references
    clips = np.arange(ref.num_clips) if clips is None else np.asarray(clips)
    model = env.mj_model
    data = mujoco.MjData(model)
    pelvis = int(g1.body_ids([g1.ROOT_BODY], model)[0])
    ref_q = np.asarray(ref.qpos)
    ref_v = np.asarray(ref.qvel)
    ref_kp = np.asarray(ref.keypoints)
    lengths = np.asarray(ref.lengths)
    L = ref.max_length
    tree = env._tree

    template = mjx.make_data(env.mjx_model)

    @jax.jit
    def act(qpos, qvel, qpos_frames, info, key):
        info = dict(info)
        dx = mjx.kinematics(env.mjx_model, template.replace(qpos=qpos_frames))
        obs = env._get_obs(dx.replace(qpos=qpos, qvel=qvel), info)
        action, _ = policy(obs, key)
        return action, env.motor_targets(action, info)

    key = jax.random.PRNGKey(seed)
    out = {k: [] for k in ("qpos", "fall", "lost", "nan")}
    for clip in clips:
        mujoco.mj_resetData(model, data)
        data.qpos[:] = ref_q[clip, 0]
        data.qvel[:] = ref_v[clip, 0]
        data.ctrl[:] = ref_q[clip, 0, g1.ROOT_QPOS :]
        mujoco.mj_forward(model, data)
        frames_q = data.qpos.copy()  # the qpos the body frames were computed from
        key, k_info = jax.random.split(key)
        info = {
            "rng": k_info,
            "clip": jnp.int32(clip),
            "start": jnp.int32(0),
            "step": jnp.int32(0),
            "last_act": jnp.zeros(g1.NU),
        }
        qs, falls, losts, nans = [data.qpos.copy()], [False], [False], [False]
        for t in range(1, L):
            key, k = jax.random.split(key)
            action, targets = act(data.qpos, data.qvel, frames_q, info, k)
            action = np.asarray(action, np.float64)
            data.ctrl[:] = np.asarray(targets, np.float64)
            for _ in range(env.n_substeps):
                frames_q = data.qpos.copy()  # mj_step computes the frames before integrating
                mujoco.mj_step(model, data)
            info["step"] = jnp.int32(t)
            info["last_act"] = jnp.asarray(action, jnp.float32)
            # the env's termination tests, on the same (one-substep-old) body frames it reads
            frame = min(t, lengths[clip] - 1)
            kp = _frames_keypoints(tree, data)
            err = np.linalg.norm(kp - ref_kp[clip, frame], axis=-1).mean()
            qs.append(data.qpos.copy())
            falls.append(bool(data.xpos[pelvis, 2] < cfg.termination.min_pelvis_height))
            losts.append(bool(err > cfg.termination.max_keypoint_error))
            nans.append(bool(~np.isfinite(data.qpos).all() or ~np.isfinite(data.qvel).all()))
        for k, v in zip(("qpos", "fall", "lost", "nan"), (qs, falls, losts, nans), strict=True):
            out[k].append(np.asarray(v))
    qpos = np.stack(out["qpos"]).astype(np.float32)
    return {
        "qpos": qpos,
        "keypoints": np.asarray(kin.keypoints(tree, jnp.asarray(qpos))),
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


def tracking_metrics(rollout: Mapping[str, np.ndarray], references, fps: float) -> dict:
    """The metric set (module docstring) of a rollout against ``references`` (a ReferenceSet).

    Frames count until the first termination (the terminating frame excluded) or the clip's
    end; a clip succeeds when it reaches its end with no termination.
    """
    kp = np.asarray(rollout["keypoints"])
    clips = np.asarray(rollout["clips"])
    N, L = kp.shape[:2]
    target = np.asarray(references.keypoints)[clips, :L]
    lengths = np.asarray(rollout["lengths"])
    t = np.arange(L)[None]
    in_clip = t < lengths[:, None]
    failed = (rollout["fall"] | rollout["lost"] | rollout["nan"]) & in_clip
    ever = np.cumsum(failed, axis=1) > 0
    valid = in_clip & ~ever
    kp = np.where(np.isfinite(kp), kp, 0.0)  # a NaN state is masked out, keep the mean finite
    success = ~failed.any(1)
    fall = (rollout["fall"] & in_clip).any(1)
    lost = (rollout["lost"] & in_clip & ~rollout["fall"]).any(1)
    return {
        "mpjpe_mm": float(mx.mpjpe(kp, target, mask=valid)),
        "pa_mpjpe_mm": float(mx.pa_mpjpe(kp, target, mask=valid)),
        "vel_error_mm_s": float(mx.velocity_error(kp, target, fps, mask=valid)),
        "accel_error_mm_s2": float(mx.acceleration_error(kp, target, fps, mask=valid)),
        "success_rate": float(success.mean()),
        "fall_rate": float(fall.mean()),
        "lost_rate": float(lost.mean()),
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
    """The metrics of replaying the reference qpos itself (0 mm): a check of the pipeline."""
    ref = env.references
    clips = np.arange(ref.num_clips) if clips is None else np.asarray(clips)
    L = ref.max_length
    kp = np.asarray(ref.keypoints)[clips]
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
    return "\n".join(lines)


def load_for_eval(workdir: str, cfg=None, *, max_clips: int = 0, references=None):
    """(env, policy, info) to evaluate the controller trained in ``workdir``.

    cfg: a ControllerConfig whose env drives the policy (default: the one it was trained with);
      a policy of another observation layout is refused (CheckpointError naming the file).
    references: the clips to track (default: the held-out split of the run's motions, from its
      reference cache). max_clips: keep the first that many (0: all).
    """
    from hvla_jax.control import ppo

    saved = ppo.read_config(workdir)
    cfg = saved if cfg is None else ppo.as_config(cfg)
    layout = ppo.observation_layout(cfg)
    train_cfg, params, saved_layout, step = ppo.load_policy(workdir, expected_layout=layout)
    if references is None:
        references = ppo.load_references(
            train_cfg.motions,
            workdir=workdir,
            dt=cfg.env.ctrl_dt,
            min_frames=int(max(cfg.env.lookahead)) + 2,
        )["eval"]
    if max_clips > 0 and references.num_clips > max_clips:
        references = jax.tree_util.tree_map(lambda x: x[:max_clips], references)
    env = ppo.make_env(cfg.env, references, evaluation=True)
    policy = ppo.make_policy_fn(train_cfg.ppo, saved_layout, params, deterministic=True)
    return env, policy, {"step": step, "layout": saved_layout, "config": ppo.to_dict(cfg)}
