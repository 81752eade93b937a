"""Motion tracking on the G1 in MuJoCo Playground's ``MjxEnv`` shape (MJX physics, ``impl="jax"``).

The task: follow reference clips (retargeted G1 trajectories, :mod:`hvla_jax.control.references`)
with PD position targets, DeepMimic style.

* ``reset(rng)``: a clip and a start frame are sampled; the robot starts in the reference state
  there (reference state initialisation: qpos and qvel of that frame).
* ``step(state, action)``: PD targets ``base + scale * action`` (clipped to the joint
  ranges) for ``ctrl_dt / sim_dt`` physics steps, where ``base`` is, by ``config.action_mode``,
  the reference's joint angles at the frame the step should reach (``"reference"``: a residual
  policy; zero action already PD-tracks the clip, so PPO learns the balance corrections) or the
  G1's default standing pose (``"default"``, as Playground's G1 tasks). ``scale`` is, by
  ``config.action_scale_mode``, ``action_scale`` for every joint (``"uniform"``) or
  ``action_scale * tau_max / kp`` per joint (``"effort"``, BeyondMimic's rule): an action of 1
  then asks every joint for the same share of its torque limit. With ``"uniform"`` 0.25 rad, an
  ankle-pitch servo (kp 20) adds at most 5 N·m of its 50 (holding ``knees_bent``'s lean takes
  about 11 N·m at the ankles, unless the hips and knees move the centre of mass back), and an
  ankle-roll or wrist servo (kp 2) 0.5 N·m; ``experiments/controller_balance_probe.py``.
  Control at 50 Hz (``ctrl_dt`` 0.02);
  physics ``sim_dt`` 0.004, 5 substeps: Playground's G1 joystick task steps at 0.002, but the
  G1's PD gains (kp <= 75, armature >= 0.0036, damping >= 0.2) and the contact time constant
  (0.02 s) are stable at 0.004, and it halves the physics cost.
* Observations (a dict, as Playground's G1): ``state`` for the policy, ``privileged_state``
  (``state`` plus what a real robot would not sense) for the critic:

  state: joint angles - default (29), joint velocities (29), gravity in the pelvis frame (3),
    pelvis angular velocity (3), with ``config.linvel_obs`` the pelvis linear velocity in the
    pelvis frame (3: what a real robot estimates by odometry, as Playground's G1 policies
    observe it), previous action (29), then for each lookahead k in
    ``config.lookahead`` (control steps ahead): the reference keypoints (45), root position (3)
    and root orientation (6: two columns of the rotation matrix) in the robot's heading frame
    (origin at the robot's pelvis, x along its facing), and the reference joint angles (29).
  privileged_state: state, pelvis linear velocity in the pelvis frame (3), pelvis height (1),
    the current keypoint errors in the heading frame (45), and with
    ``config.privileged_clean_proprio`` the noiseless joint angles - default (29), joint
    velocities (29), gravity (3) and pelvis angular velocity (3).

  The reference terms of ``state`` are relative to the robot's world pelvis position (height
  included), as in DeepMimic/PHC-style trackers: the policy needs a global root estimate
  (motion capture or odometry on a real robot), and its ``state`` tells it implicitly what
  ``privileged_state`` lists explicitly (how high its pelvis is relative to the reference's).

* Rewards: ``sum_i scale_i * r_i`` with ``r_i = exp(-k_i * err_i)`` for joint positions,
  joint velocities, keypoint positions (mean squared distance), root position, root orientation
  (squared angle) and root velocities, plus an action-rate penalty and a termination penalty
  (scales and k's in ``config.reward_config``). Not multiplied by dt.
* Termination: pelvis below ``termination.min_pelvis_height`` (a fall), mean keypoint error
  above ``termination.max_keypoint_error`` (lost track), NaN, or the end of the clip (no more
  reference; no penalty). The end of a clip is a ``done``, not a truncation, as in DeepMimic/PHC.
* Pushes: every ``push_config.interval_range`` seconds (drawn per episode; 1-3 s, as
  BeyondMimic's tracking pushes: an episode lasts no longer than its clip) a random horizontal
  velocity kick. The first one falls at a random point of the first interval, so that episodes
  shorter than one interval are pushed too.
* Domain randomisation: :func:`domain_randomize` ``(model, rng) -> (model, in_axes)``, foot-floor
  friction and link masses (pass it, with the batch of keys bound, to
  ``mujoco_playground.wrapper.wrap_for_brax_training`` or Brax PPO's ``randomization_fn``).

Every ``info`` and ``metrics`` key exists from ``reset`` on, so the state pytree never changes.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from ml_collections import config_dict
from mujoco import mjx
from mujoco_playground._src import mjx_env

from hvla_jax import skeleton
from hvla_jax.control import references as refs
from hvla_jax.robot import g1
from hvla_jax.robot import kinematics as kin

ACTION_MODES = ("reference", "default")
ACTION_SCALE_MODES = ("uniform", "effort")

REWARD_TERMS = (
    "joint_pos",
    "joint_vel",
    "keypoint_pos",
    "root_pos",
    "root_rot",
    "root_vel",
    "action_rate",
    "termination",
)


def default_config() -> config_dict.ConfigDict:
    """The environment's configuration (Playground style; override with ``config_overrides``)."""
    return config_dict.create(
        ctrl_dt=0.02,
        sim_dt=0.004,
        episode_length=1000,
        action_repeat=1,
        action_scale=0.5,
        # PD targets = base + action_scale * action; base: "reference" (the reference joint
        # angles of the frame the step should reach) or "default" (the standing pose).
        action_mode="reference",
        # "uniform": action_scale rad for every joint; "effort": action_scale * tau_max / kp.
        action_scale_mode="uniform",
        # the pelvis linear velocity in the policy's observation
        linvel_obs=True,
        # the critic's privileged_state also holds noiseless joint angles and velocities,
        # gravity and gyro (as Playground's G1 tasks give their critic)
        privileged_clean_proprio=True,
        # Control steps ahead of the current one whose reference frames the policy sees.
        lookahead=(1, 2, 5, 10),
        impl="jax",
        init_noise=config_dict.create(joint_pos=0.02, joint_vel=0.1),
        noise_config=config_dict.create(
            level=1.0,  # 0 disables observation noise
            scales=config_dict.create(
                joint_pos=0.01, joint_vel=0.5, gravity=0.03, gyro=0.1, linvel=0.1
            ),
        ),
        reward_config=config_dict.create(
            # Weights (DeepMimic: pose 0.65, velocity 0.1, end effectors 0.15, root/COM 0.1).
            scales=config_dict.create(
                joint_pos=0.4,
                joint_vel=0.1,
                keypoint_pos=0.2,
                root_pos=0.1,
                root_rot=0.1,
                root_vel=0.1,
                action_rate=-0.01,
                termination=-1.0,
            ),
            # k in exp(-k * err): err is a sum of squares over joints (rad^2, (rad/s)^2), the mean
            # squared keypoint distance (m^2), squared root distance (m^2), squared root angle
            # (rad^2), squared root linear + 0.1 x angular velocity error.
            sigmas=config_dict.create(
                joint_pos=2.0,
                joint_vel=0.1,
                keypoint_pos=100.0,
                root_pos=20.0,
                root_rot=5.0,
                root_vel=1.0,
            ),
        ),
        termination=config_dict.create(min_pelvis_height=0.3, max_keypoint_error=0.3),
        push_config=config_dict.create(
            enable=True, interval_range=[1.0, 3.0], magnitude_range=[0.1, 1.0]
        ),
    )


def _heading_rotation(xmat: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(cos, sin) of the yaw of a body whose rotation matrix is xmat [3, 3]."""
    yaw = jnp.arctan2(xmat[1, 0], xmat[0, 0])
    return jnp.cos(yaw), jnp.sin(yaw)


def _to_heading(v: jax.Array, c: jax.Array, s: jax.Array) -> jax.Array:
    """World vectors [..., 3] into a yaw-only frame with heading (c, s)."""
    x, y = v[..., 0], v[..., 1]
    return jnp.stack([c * x + s * y, -s * x + c * y, v[..., 2]], -1)


def _quat_angle(q1: jax.Array, q2: jax.Array) -> jax.Array:
    """Angle (rad) of the rotation between unit quaternions [4] and [4]."""
    dot = jnp.abs(jnp.sum(q1 * q2, -1))
    return 2 * jnp.arccos(jnp.clip(dot, 0.0, 1.0))


def domain_randomize(
    model: mjx.Model,
    rng: jax.Array,
    *,
    friction_range: tuple[float, float] = (0.4, 1.0),
    mass_scale_range: tuple[float, float] = (0.9, 1.1),
    torso_mass_range: tuple[float, float] = (-1.0, 1.0),
) -> tuple[mjx.Model, mjx.Model]:
    """One randomised model per key (pure; Playground/Brax's ``randomization_fn`` shape).

    rng: [B] keys. Foot-floor friction ~ U(friction_range); every link mass scaled by
    U(mass_scale_range); the torso gets U(torso_mass_range) kg more. Returns the batched model
    and its in_axes (0 on the randomised fields, None elsewhere).
    """
    pairs = g1.pair_ids(g1.FOOT_FLOOR_PAIRS)
    torso = int(g1.body_ids(["torso_link"])[0])

    @jax.vmap
    def rand(key):
        k1, k2, k3 = jax.random.split(key, 3)
        friction = jax.random.uniform(k1, minval=friction_range[0], maxval=friction_range[1])
        pair_friction = model.pair_friction.at[pairs, 0:2].set(friction)
        scale = jax.random.uniform(
            k2, (model.nbody,), minval=mass_scale_range[0], maxval=mass_scale_range[1]
        )
        mass = model.body_mass * scale
        mass = mass.at[torso].add(
            jax.random.uniform(k3, minval=torso_mass_range[0], maxval=torso_mass_range[1])
        )
        return pair_friction, mass

    pair_friction, body_mass = rand(rng)
    in_axes = jax.tree_util.tree_map(lambda x: None, model)
    in_axes = in_axes.tree_replace({"pair_friction": 0, "body_mass": 0})
    model = model.tree_replace({"pair_friction": pair_friction, "body_mass": body_mass})
    return model, in_axes


class TrackingEnv(mjx_env.MjxEnv):
    """Track reference clips with the G1 (see the module docstring)."""

    def __init__(
        self,
        config: config_dict.ConfigDict | None = None,
        config_overrides: dict[str, Any] | None = None,
        references: refs.ReferenceSet | None = None,
        clip_weights: np.ndarray | None = None,
    ):
        """config: :func:`default_config` by default. references: the clips to track, at one
        frame per control step (``references.dt == ctrl_dt``); default
        :func:`references.standing_reference` (stand still), so a registry can build the
        environment without data. clip_weights: [num_clips] non-negative, not all zero: how
        often :meth:`reset` draws each clip (default: uniformly; ``ppo.adaptive_clip_mix``
        weights the clips a policy fails on). Raises ValueError for clips shorter than the
        lookahead + 2 frames or at another rate, and for bad weights."""
        config = default_config() if config is None else config
        super().__init__(config, config_overrides)
        cfg = self._config
        if cfg.impl != "jax":
            raise ValueError(f"config.impl: only 'jax' is supported here, got {cfg.impl!r}")
        lookahead = tuple(int(k) for k in cfg.lookahead)
        if not lookahead or min(lookahead) < 1:
            raise ValueError(f"config.lookahead: expected positive step counts, got {lookahead}")
        self._lookahead = np.array(lookahead, np.int32)
        if cfg.action_mode not in ACTION_MODES:
            raise ValueError(
                f"config.action_mode: expected one of {ACTION_MODES}, got {cfg.action_mode!r}"
            )
        if cfg.action_scale_mode not in ACTION_SCALE_MODES:
            raise ValueError(
                f"config.action_scale_mode: expected one of {ACTION_SCALE_MODES}, "
                f"got {cfg.action_scale_mode!r}"
            )
        if abs(self.n_substeps * self.sim_dt - self.dt) > 1e-9:
            raise ValueError(
                f"config.ctrl_dt ({self.dt}) must be a multiple of config.sim_dt ({self.sim_dt})"
            )
        self._mj_model = g1.load_model(timestep=self.sim_dt)
        self._mjx_model = mjx.put_model(self._mj_model, impl=cfg.impl)
        self._xml_path = str(g1.playground_xml_path())

        references = refs.standing_reference(dt=self.dt) if references is None else references
        min_frames = int(self._lookahead.max()) + 2
        lengths = np.asarray(references.lengths)
        if abs(references.dt - self.dt) > 1e-9:
            raise ValueError(
                f"references: built for dt={references.dt}, expected the control step "
                f"{self.dt} (make_reference_set(..., dt=config.ctrl_dt))"
            )
        if (lengths < min_frames).any():
            i = int(np.argmin(lengths))
            raise ValueError(
                f"references: clip {i} has {lengths[i]} frames; expected at least {min_frames} "
                f"(the largest lookahead {int(self._lookahead.max())} + 2)"
            )
        self._ref = references
        self._clip_logits = None
        if clip_weights is not None:
            w = np.asarray(clip_weights, np.float64)
            if w.shape != lengths.shape or not np.isfinite(w).all() or (w < 0).any() or not w.sum():
                raise ValueError(
                    f"clip_weights: expected {len(lengths)} finite weights >= 0, not all 0 "
                    f"(one per reference clip), got shape {list(w.shape)}"
                )
            with np.errstate(divide="ignore"):
                self._clip_logits = jnp.asarray(np.log(w / w.sum()), jnp.float32)
        self._default_pose = jnp.asarray(g1.default_pose())
        lo, hi = g1.joint_limits(self._mj_model)
        self._lower, self._upper = jnp.asarray(lo), jnp.asarray(hi)
        self._action_scale = jnp.asarray(action_scales(self._mj_model, cfg))
        self._pelvis = int(g1.body_ids([g1.ROOT_BODY], self._mj_model)[0])
        self._tree = kin.tree_from_model(self._mj_model)

    # ----------------------------------------------------------------------------------------
    # MjxEnv interface

    @property
    def xml_path(self) -> str:
        return self._xml_path

    @property
    def action_size(self) -> int:
        return g1.NU

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self._mj_model

    @property
    def mjx_model(self) -> mjx.Model:
        return self._mjx_model

    @property
    def references(self) -> refs.ReferenceSet:
        return self._ref

    def reset(self, rng: jax.Array) -> mjx_env.State:
        rng, k_clip, k_start = jax.random.split(rng, 3)
        if self._clip_logits is None:
            clip = jax.random.randint(k_clip, (), 0, self._ref.num_clips)
        else:
            clip = jax.random.categorical(k_clip, self._clip_logits).astype(jnp.int32)
        length = self._ref.lengths[clip]
        # Any frame that still has a next frame to track.
        start = jax.random.randint(k_start, (), 0, jnp.maximum(length - 1, 1))
        return self.reset_at(rng, clip, start)

    def reset_at(self, rng: jax.Array, clip: jax.Array, start: jax.Array) -> mjx_env.State:
        """Reset onto frame ``start`` of clip ``clip`` (int scalars; evaluation starts at 0)."""
        cfg = self._config
        clip = jnp.asarray(clip, jnp.int32)
        start = jnp.asarray(start, jnp.int32)
        rng, k_q, k_v, k_push = jax.random.split(rng, 4)
        qpos = self._ref.qpos[clip, start]
        qvel = self._ref.qvel[clip, start]
        qpos = qpos.at[g1.ROOT_QPOS :].add(
            cfg.init_noise.joint_pos * jax.random.normal(k_q, (g1.NU,))
        )
        qpos = qpos.at[g1.ROOT_QPOS :].set(jnp.clip(qpos[g1.ROOT_QPOS :], self._lower, self._upper))
        qvel = qvel.at[g1.ROOT_QVEL :].add(
            cfg.init_noise.joint_vel * jax.random.normal(k_v, (g1.NU,))
        )
        data = mjx_env.make_data(
            self._mj_model, qpos=qpos, qvel=qvel, ctrl=qpos[g1.ROOT_QPOS :], impl=cfg.impl
        )
        # Kinematics only (body frames for the observation), not mjx.forward: mjx.step recomputes
        # everything from qpos/qvel, and forward's contact/constraint pipeline would double the
        # compile time of reset (~25 s on a 2-core CPU) for values nothing reads.
        data = mjx.kinematics(self.mjx_model, data)
        k_push, k_phase = jax.random.split(k_push)
        push_interval = jax.random.uniform(
            k_push,
            minval=cfg.push_config.interval_range[0],
            maxval=cfg.push_config.interval_range[1],
        )
        push_steps = jnp.maximum(jnp.round(push_interval / self.dt).astype(jnp.int32), 1)
        info = {
            "rng": rng,
            "clip": clip,
            "start": start,
            "step": jnp.zeros((), jnp.int32),
            "last_act": jnp.zeros(g1.NU),
            "motor_targets": qpos[g1.ROOT_QPOS :],
            "push": jnp.zeros(2),
            # the first push comes after 1..push_steps steps (uniformly), then every push_steps
            "push_step": jax.random.randint(k_phase, (), 0, push_steps),
            "push_interval_steps": push_steps,
        }
        metrics = {f"reward/{k}": jnp.zeros(()) for k in REWARD_TERMS}
        metrics.update(
            {
                # per step: Brax's evaluator divides "*per_step" sums by the episode length
                "keypoint_error_per_step": jnp.zeros(()),
                "fall": jnp.zeros(()),
                "tracking_lost": jnp.zeros(()),
                "clip_end": jnp.zeros(()),
            }
        )
        obs = self._get_obs(data, info)
        return mjx_env.State(data, obs, jnp.zeros(()), jnp.zeros(()), metrics, info)

    def step(self, state: mjx_env.State, action: jax.Array) -> mjx_env.State:
        cfg = self._config
        info = dict(state.info)
        info["rng"], k_theta, k_mag = jax.random.split(info["rng"], 3)
        # A horizontal velocity kick every push interval.
        theta = jax.random.uniform(k_theta, maxval=2 * jnp.pi)
        magnitude = jax.random.uniform(
            k_mag,
            minval=cfg.push_config.magnitude_range[0],
            maxval=cfg.push_config.magnitude_range[1],
        )
        push = jnp.array([jnp.cos(theta), jnp.sin(theta)]) * magnitude
        due = jnp.mod(info["push_step"] + 1, info["push_interval_steps"]) == 0
        push = push * due * float(cfg.push_config.enable)
        data = state.data.replace(qvel=state.data.qvel.at[:2].add(push))

        targets = self.motor_targets(action, info)
        data = mjx_env.step(self.mjx_model, data, targets, self.n_substeps)

        info["step"] = info["step"] + 1
        info["push_step"] = info["push_step"] + 1
        info["push"] = push
        info["motor_targets"] = targets
        frame = self._frame(info)
        terms, kp_err = self._reward_terms(data, action, info, frame)
        pelvis_z = data.xpos[self._pelvis, 2]
        fall = pelvis_z < cfg.termination.min_pelvis_height
        lost = kp_err > cfg.termination.max_keypoint_error
        nan = jnp.isnan(data.qpos).any() | jnp.isnan(data.qvel).any()
        clip_end = frame >= self._ref.lengths[info["clip"]] - 1
        failed = fall | lost | nan
        done = failed | clip_end
        terms["termination"] = failed.astype(jnp.float32)
        scales = cfg.reward_config.scales
        rewards = {k: v * scales[k] for k, v in terms.items()}
        reward = sum(rewards.values())
        info["last_act"] = action
        obs = self._get_obs(data, info)

        metrics = dict(state.metrics)
        for k, v in rewards.items():
            metrics[f"reward/{k}"] = v
        metrics["keypoint_error_per_step"] = kp_err
        metrics["fall"] = fall.astype(jnp.float32)
        metrics["tracking_lost"] = lost.astype(jnp.float32)
        metrics["clip_end"] = clip_end.astype(jnp.float32)
        # A NaN state would poison the batch; the auto-reset replaces it on done.
        reward = jnp.where(nan, 0.0, reward)
        return state.replace(
            data=data,
            obs=obs,
            reward=reward,
            done=done.astype(jnp.float32),
            metrics=metrics,
            info=info,
        )

    def motor_targets(self, action: jax.Array, info: dict[str, Any]) -> jax.Array:
        """PD targets [29] for ``action`` taken at ``info``'s step (before it is advanced)."""
        cfg = self._config
        if cfg.action_mode == "reference":  # the frame the state after this step should match
            frame = self._frame({**info, "step": info["step"] + 1})
            base = self._ref.qpos[info["clip"], frame, g1.ROOT_QPOS :]
        else:
            base = self._default_pose
        return jnp.clip(base + self._action_scale * action, self._lower, self._upper)

    # ----------------------------------------------------------------------------------------
    # Pieces

    def _frame(self, info: dict[str, Any]) -> jax.Array:
        """Index of the reference frame the current state should match."""
        last = self._ref.lengths[info["clip"]] - 1
        return jnp.minimum(info["start"] + info["step"], last)

    def _robot_keypoints(self, data: mjx.Data) -> jax.Array:
        """[15, 3] from the body frames MJX already computed."""
        return kin.keypoints_from_frames(self._tree, data.xpos, data.xmat)

    def _reward_terms(self, data, action, info, frame) -> tuple[dict[str, jax.Array], jax.Array]:
        sig = self._config.reward_config.sigmas
        clip = info["clip"]
        ref_q = self._ref.qpos[clip, frame]
        ref_v = self._ref.qvel[clip, frame]
        ref_kp = self._ref.keypoints[clip, frame]
        q, v = data.qpos, data.qvel
        kp = self._robot_keypoints(data)
        kp_dist = jnp.linalg.norm(kp - ref_kp, axis=-1)
        err_joint = jnp.sum((q[g1.ROOT_QPOS :] - ref_q[g1.ROOT_QPOS :]) ** 2)
        err_jvel = jnp.sum((v[g1.ROOT_QVEL :] - ref_v[g1.ROOT_QVEL :]) ** 2)
        err_kp = jnp.mean(kp_dist**2)
        err_root = jnp.sum((q[:3] - ref_q[:3]) ** 2)
        quat = q[3:7] / jnp.linalg.norm(q[3:7])
        err_rot = _quat_angle(quat, ref_q[3:7]) ** 2
        err_rvel = jnp.sum((v[:3] - ref_v[:3]) ** 2) + 0.1 * jnp.sum((v[3:6] - ref_v[3:6]) ** 2)
        terms = {
            "joint_pos": jnp.exp(-sig.joint_pos * err_joint),
            "joint_vel": jnp.exp(-sig.joint_vel * err_jvel),
            "keypoint_pos": jnp.exp(-sig.keypoint_pos * err_kp),
            "root_pos": jnp.exp(-sig.root_pos * err_root),
            "root_rot": jnp.exp(-sig.root_rot * err_rot),
            "root_vel": jnp.exp(-sig.root_vel * err_rvel),
            "action_rate": jnp.sum((action - info["last_act"]) ** 2),
        }
        return terms, jnp.mean(kp_dist)

    def _noisy(self, x: jax.Array, key: jax.Array, scale: float) -> jax.Array:
        level = self._config.noise_config.level
        return x + (2 * jax.random.uniform(key, x.shape) - 1) * level * scale

    def _get_obs(self, data: mjx.Data, info: dict[str, Any]) -> dict[str, jax.Array]:
        scales = self._config.noise_config.scales
        linvel_obs = bool(self._config.linvel_obs)
        # (five keys without the linear velocity: the same noise as before it existed)
        info["rng"], k1, k2, k3, k4, *k5 = jax.random.split(info["rng"], 6 if linvel_obs else 5)
        rot = data.xmat[self._pelvis].reshape(3, 3)
        root = data.xpos[self._pelvis]
        gravity = rot.T @ jnp.array([0.0, 0.0, -1.0])
        gyro = data.qvel[3:6]  # the free joint's angular velocity is in the pelvis frame
        joint_pos = data.qpos[g1.ROOT_QPOS :] - self._default_pose
        joint_vel = data.qvel[g1.ROOT_QVEL :]
        proprio = [
            self._noisy(joint_pos, k1, scales.joint_pos),
            self._noisy(joint_vel, k2, scales.joint_vel),
            self._noisy(gravity, k3, scales.gravity),
            self._noisy(gyro, k4, scales.gyro),
        ]
        linvel = rot.T @ data.qvel[:3]  # the free joint's linear velocity is in the world frame
        if linvel_obs:
            proprio.append(self._noisy(linvel, k5[0], scales.linvel))
        proprio.append(info["last_act"])
        c, s = _heading_rotation(rot)
        clip = info["clip"]
        last = self._ref.lengths[clip] - 1
        frames = jnp.minimum(info["start"] + info["step"] + jnp.asarray(self._lookahead), last)
        ref_q = self._ref.qpos[clip, frames]  # [K, 36]
        ref_kp = self._ref.keypoints[clip, frames]  # [K, 15, 3]
        ref_rot = kin.quat_to_mat(ref_q[:, 3:7])  # [K, 3, 3]
        heading = jnp.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        rel_rot = jnp.einsum("ij,kjl->kil", heading, ref_rot)[..., :2].reshape(len(frames), 6)
        future = jnp.concatenate(
            [
                _to_heading(ref_kp - root, c, s).reshape(len(frames), -1),
                _to_heading(ref_q[:, :3] - root, c, s),
                rel_rot,
                ref_q[:, g1.ROOT_QPOS :],
            ],
            axis=-1,
        )
        state = jnp.concatenate(proprio + [future.reshape(-1)])
        now = self._ref.keypoints[clip, self._frame(info)]
        kp_err = _to_heading(self._robot_keypoints(data) - now, c, s).reshape(-1)
        privileged = [state, linvel, root[2:3], kp_err]
        if self._config.privileged_clean_proprio:
            privileged += [joint_pos, joint_vel, gravity, gyro]
        privileged = jnp.concatenate(privileged)
        return {"state": state, "privileged_state": privileged}


def action_scales(model: mujoco.MjModel, config: config_dict.ConfigDict) -> np.ndarray:
    """[29] radians per unit action: ``config.action_scale`` for every actuator ("uniform"), or
    that times each actuated joint's torque limit over its position gain ("effort")."""
    scale = float(config.action_scale)
    if config.action_scale_mode == "uniform":
        return np.full(model.nu, scale)
    joints = model.actuator_trnid[:, 0]
    tau = np.abs(model.jnt_actfrcrange[joints]).max(axis=1)
    kp = model.actuator_gainprm[:, 0]
    if (tau <= 0).any() or (kp <= 0).any():
        raise ValueError("config.action_scale_mode 'effort' needs every actuated joint's torque "
                         "limit (actuatorfrcrange) and a positive kp")  # fmt: skip
    return scale * tau / kp


def observation_sizes(config: config_dict.ConfigDict | None = None) -> dict[str, int]:
    """Sizes of ``state`` and ``privileged_state`` for a config (without building an env)."""
    config = default_config() if config is None else config
    k = len(config.lookahead)
    linvel = 3 if config.linvel_obs else 0
    state = 2 * g1.NU + 3 + 3 + linvel + g1.NU + k * (3 * skeleton.NUM_JOINTS + 3 + 6 + g1.NU)
    privileged = state + 3 + 1 + 3 * skeleton.NUM_JOINTS
    if config.privileged_clean_proprio:
        privileged += 2 * g1.NU + 3 + 3
    return {"state": state, "privileged_state": privileged}
