"""The G1 tracking environment: the MjxEnv contract, Brax wrapping, reference validation.

Compiling an MJX step takes ~30 s on a 2-core CPU, so one module-scoped fixture compiles the
Brax-wrapped environment (batch 2, domain randomisation on) once and the tests share its states;
the single-environment contract is checked on traced shapes (``jax.eval_shape``), which costs a
trace, not a compile.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hvla_jax.control import envs, ppo
from hvla_jax.control import references as refs
from hvla_jax.control import tracking_env as te
from hvla_jax.robot import g1


def walking_qpos(num_frames: int = 40, fps: float = 20.0) -> np.ndarray:
    """A G1 trajectory [T, 36]: the default pose sliding forward with swinging hips."""
    q = np.repeat(g1.default_qpos()[None], num_frames, 0).astype(np.float64)
    t = np.arange(num_frames) / fps
    q[:, 0] = 0.4 * t
    swing = 0.25 * np.sin(2 * np.pi * t)
    q[:, 7 + g1.JOINT_INDEX["left_hip_pitch_joint"]] += swing
    q[:, 7 + g1.JOINT_INDEX["right_hip_pitch_joint"]] -= swing
    return q


@pytest.fixture(scope="module")
def reference_set():
    return refs.make_reference_set([walking_qpos(40), walking_qpos(30)], fps=20.0, dt=0.02)


@pytest.fixture(scope="module")
def env(reference_set):
    return envs.get("G1Tracking", references=reference_set)


@pytest.fixture(scope="module")
def wrapped_step(env):
    """Brax-wrapped, batch 2, domain-randomised: (first state, jitted step), compiled once."""
    # Raw uint32 keys, as Brax's PPO passes (its wrappers read the batch size off key.shape[:-1]).
    keys = jax.random.split(jax.random.PRNGKey(1), 2)
    randomizer = functools.partial(te.domain_randomize, rng=keys)
    wrapped = ppo.wrap_for_training(env, episode_length=100, randomization_fn=randomizer)
    reset, step = jax.jit(wrapped.reset), jax.jit(wrapped.step)
    return reset(jax.random.split(jax.random.PRNGKey(0), 2)), step


@pytest.fixture(scope="module")
def rollout(wrapped_step):
    """The first state and 3 steps of small random actions."""
    state, step = wrapped_step
    states = [state]
    rng = np.random.default_rng(0)
    for _ in range(3):
        action = jnp.asarray(rng.uniform(-0.3, 0.3, (2, g1.NU)), jnp.float32)
        states.append(step(states[-1], action))
    return states


def test_reference_set_shapes_and_rate(reference_set):
    r = reference_set
    # 40 frames at 20 fps span 1.95 s -> 98 frames at 50 Hz; padded to the longest.
    assert r.lengths.tolist() == [98, 73]
    assert r.qpos.shape == (2, 98, g1.NQ) and r.qvel.shape == (2, 98, g1.NV)
    assert r.keypoints.shape == (2, 98, 15, 3)
    # Finite-difference root velocity matches the motion: 0.4 m/s forward.
    np.testing.assert_allclose(np.asarray(r.qvel[0, 5:90, 0]), 0.4, atol=1e-3)
    np.testing.assert_allclose(np.asarray(r.qvel[0, 5:90, 3:6]), 0.0, atol=1e-4)
    # Padding repeats the last frame.
    np.testing.assert_array_equal(
        np.asarray(r.qpos[1, 73:]), np.asarray(r.qpos[1, 72:73]).repeat(25, 0)
    )


def test_single_env_contract_on_traced_shapes(env):
    """reset/step of one env: observation sizes, and info/metrics keys fixed from reset."""
    s0 = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    s1 = jax.eval_shape(env.step, s0, jax.ShapeDtypeStruct((g1.NU,), jnp.float32))
    sizes = te.observation_sizes(env._config)
    assert {k: v.shape for k, v in s0.obs.items()} == {k: (n,) for k, n in sizes.items()}
    assert env.observation_size == {k: (n,) for k, n in sizes.items()}
    assert env.action_size == 29
    assert jax.tree.structure(s0) == jax.tree.structure(s1)
    assert set(s0.metrics) == set(s1.metrics) and set(s0.info) == set(s1.info)
    assert {f"reward/{k}" for k in env._config.reward_config.scales} <= set(s0.metrics)
    leaves0 = [(x.shape, x.dtype) for x in jax.tree.leaves(s0)]
    leaves1 = [(x.shape, x.dtype) for x in jax.tree.leaves(s1)]
    assert leaves0 == leaves1


def test_wrapped_rollout_has_fixed_keys_shapes_and_no_nans(rollout, env):
    first = rollout[0]
    assert first.obs["state"].shape == (2, te.observation_sizes()["state"])
    assert first.reward.shape == (2,) and first.done.shape == (2,)
    for s in rollout:
        assert set(s.metrics) == set(first.metrics)
        assert set(s.info) == set(first.info)
        assert jax.tree.structure(s) == jax.tree.structure(first)
        for leaf in jax.tree.leaves((s.obs, s.reward, s.metrics, s.data.qpos, s.data.qvel)):
            assert np.isfinite(np.asarray(leaf)).all()
    last = rollout[-1]
    # Three control steps of small actions from a reference state: still standing, on track.
    assert (np.asarray(last.data.qpos[:, 2]) > 0.5).all()
    assert (np.asarray(last.metrics["keypoint_error_per_step"]) < 0.1).all()
    assert (np.asarray(last.info["step"]) == 3).all()
    rewards = np.asarray(last.reward)
    assert (rewards > 0).all() and (rewards < 1.0).all()


def test_effort_scale_gives_each_joint_a_share_of_its_torque_limit(env):
    model = env.mj_model
    effort = te.TrackingEnv(config_overrides={"action_scale_mode": "effort"})
    scales = te.action_scales(model, effort._config)
    i = g1.JOINT_INDEX["left_ankle_pitch_joint"]
    # kp 20, 50 N·m: a full action asks for action_scale of the torque limit, not 0.5 of 50 N·m
    assert model.actuator_gainprm[i, 0] == 20.0
    assert scales[i] * 20.0 == pytest.approx(effort._config.action_scale * 50.0)
    legacy = te.default_config()
    legacy.action_scale_mode = "uniform"
    np.testing.assert_allclose(te.action_scales(model, legacy), legacy.action_scale)
    info = {"clip": jnp.int32(0), "start": jnp.int32(0), "step": jnp.int32(0)}
    base = effort.motor_targets(jnp.zeros(g1.NU), info)
    lo, hi = g1.joint_limits(model)
    want = np.clip(np.asarray(base) + scales, lo, hi)
    np.testing.assert_allclose(effort.motor_targets(jnp.ones(g1.NU), info), want, atol=1e-6)
    bad = te.default_config()
    bad.action_scale_mode = "torque"
    with pytest.raises(ValueError, match="config.action_scale_mode"):
        te.TrackingEnv(bad)


def test_policy_observes_its_pelvis_velocity_only_when_asked(rollout, env):
    sizes = {on: te.observation_sizes(ppo.env_config(ppo.EnvConfig(linvel_obs=on)))
             for on in (True, False)}  # fmt: skip
    assert sizes[True]["state"] == sizes[False]["state"] + 3
    assert sizes[True]["privileged_state"] == sizes[False]["privileged_state"] + 3
    # noiseless, the policy's copy is the critic's (privileged_state lists it after state)
    state = rollout[-1]
    n = te.observation_sizes(env._config)["state"]
    seg = 2 * g1.NU + 6
    held = np.asarray(state.obs["privileged_state"][:, n : n + 3])
    seen = np.asarray(state.obs["state"][:, seg : seg + 3])
    assert np.abs(seen - held).max() <= env._config.noise_config.scales.linvel + 1e-6
    assert np.abs(held).max() > 0  # it moves


def test_critic_sees_clean_proprioception_beside_the_noisy_copy(rollout, env):
    sizes = {on: te.observation_sizes(ppo.env_config(ppo.EnvConfig(critic_clean_proprio=on)))
             for on in (True, False)}  # fmt: skip
    assert sizes[True]["privileged_state"] == sizes[False]["privileged_state"] + 2 * g1.NU + 6
    assert sizes[True]["state"] == sizes[False]["state"]
    state = rollout[-1]
    priv = np.asarray(state.obs["privileged_state"])
    assert priv.shape[-1] == te.observation_sizes(env._config)["privileged_state"]
    clean_pos = priv[:, -(2 * g1.NU + 6) : -(g1.NU + 6)]
    clean_vel = priv[:, -(g1.NU + 6) : -6]
    qpos, qvel = np.asarray(state.data.qpos), np.asarray(state.data.qvel)
    np.testing.assert_allclose(clean_pos, qpos[:, 7:] - np.asarray(env._default_pose), atol=1e-6)
    np.testing.assert_allclose(clean_vel, qvel[:, 6:], atol=1e-5)
    np.testing.assert_allclose(priv[:, -3:], qvel[:, 3:6], atol=1e-5)  # gyro
    noisy_vel = np.asarray(state.obs["state"])[:, g1.NU : 2 * g1.NU]
    scale = env._config.noise_config.scales.joint_vel
    assert 0 < np.abs(noisy_vel - clean_vel).max() <= scale + 1e-5


def test_pushes_come_within_episodes_shorter_than_one_interval(env, wrapped_step):
    # the push counter started at 0 on every reset, so a push needed one whole interval (5-10
    # s then) of one episode: episodes of these clips (2-4 s) were never pushed
    lo, hi = env._config.push_config.interval_range
    assert (lo, hi) == (1.0, 3.0)
    info = wrapped_step[0].info
    n = np.asarray(info["push_interval_steps"])
    assert ((n >= round(lo / env.dt)) & (n <= round(hi / env.dt))).all()
    first = jax.jit(jax.vmap(lambda k: env.reset(k).info))(jax.random.split(jax.random.key(2), 64))
    n, k = np.asarray(first["push_interval_steps"]), np.asarray(first["push_step"])
    assert ((0 <= k) & (k < n)).all()
    wait = n - k  # the step of the first push: push_step + wait is a multiple of n
    assert wait.min() <= 10 and (wait < 98).mean() > 0.5  # within the 98-step clip, mostly


def test_reference_state_initialisation(rollout, reference_set):
    """reset puts the robot on its sampled clip's frame (joint noise aside)."""
    s = rollout[0]
    clip, start = np.asarray(s.info["clip"]), np.asarray(s.info["start"])
    ref = np.asarray(reference_set.qpos)[clip, start]
    np.testing.assert_allclose(np.asarray(s.data.qpos)[:, :7], ref[:, :7], atol=1e-5)
    np.testing.assert_allclose(np.asarray(s.data.qpos)[:, 7:], ref[:, 7:], atol=0.1)
    assert (start < np.asarray(reference_set.lengths)[clip] - 1).all()


def test_training_wrapper_starts_each_new_episode_on_a_new_clip_frame(wrapped_step, reference_set):
    """After an episode ends, the next is a fresh reset: its step count starts at 0 and its
    reference frame stays inside the clip (Playground's default auto-reset kept the old info,
    so every step after the first clip end was scored against the clip's last frame)."""
    state, step = wrapped_step
    lengths = np.asarray(reference_set.lengths)
    zero = jnp.zeros((2, g1.NU))  # PD at the reference: the robot falls within ~1.2 s
    ends, starts = np.zeros(2, int), set()
    for _ in range(400):
        prev = state
        state = step(state, zero)
        done = np.asarray(state.done) > 0
        steps, start = np.asarray(state.info["step"]), np.asarray(state.info["start"])
        clip = np.asarray(state.info["clip"])
        assert (start + steps <= lengths[clip] - 1).all()  # the scored frame exists
        np.testing.assert_array_equal(steps[done], 0)
        np.testing.assert_array_equal(steps[~done], np.asarray(prev.info["step"])[~done] + 1)
        ends += done
        starts.update(start[done].tolist())
        if (ends >= 3).all():
            break
    assert (ends >= 3).all()  # each env ran several episodes
    assert len(starts) > 1  # new episodes start at newly drawn frames


def test_domain_randomisation_is_pure_and_batched(env):
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    model_a, axes = te.domain_randomize(env.mjx_model, keys)
    model_b, _ = te.domain_randomize(env.mjx_model, keys)
    assert model_a.body_mass.shape == (4, env.mj_model.nbody)
    np.testing.assert_array_equal(np.asarray(model_a.body_mass), np.asarray(model_b.body_mass))
    assert axes.body_mass == 0 and axes.pair_friction == 0 and axes.dof_damping is None
    friction = np.asarray(model_a.pair_friction)[:, g1.pair_ids(g1.FOOT_FLOOR_PAIRS), 0]
    assert ((friction >= 0.4) & (friction <= 1.0)).all()
    assert len(np.unique(friction[:, 0])) == 4
    # The unrandomised model is untouched.
    np.testing.assert_allclose(
        np.asarray(env.mjx_model.body_mass), env.mj_model.body_mass, rtol=1e-6
    )


def test_training_randomises_physics_from_the_config_seed_not_brax_keys(env):
    """Brax hands the randomiser keys from a seed that moves on with each resumed call; the
    training randomiser draws its own from ppo.seed, so every call of a run trains on the same
    physics (and compiles the same epoch)."""
    brax_keys = [jax.random.split(jax.random.PRNGKey(s), 4) for s in (0, 1024)]
    a, b = (ppo._fixed_randomization(env.mjx_model, k, seed=7)[0] for k in brax_keys)
    np.testing.assert_array_equal(np.asarray(a.body_mass), np.asarray(b.body_mass))
    c, _ = ppo._fixed_randomization(env.mjx_model, brax_keys[0], seed=8)
    assert a.body_mass.shape == (4, env.mj_model.nbody)
    assert not np.array_equal(np.asarray(a.body_mass), np.asarray(c.body_mass))
    assert len(np.unique(np.asarray(a.body_mass)[:, 1])) == 4  # the 4 slots still differ


def test_registry():
    assert "G1Tracking" in envs.names
    assert envs.default_config("G1Tracking").sim_dt == 0.004
    assert envs.domain_randomizer("G1Tracking") is te.domain_randomize
    with pytest.raises(ValueError, match="G1Tracking"):
        envs.get("Nope")


def test_default_references_stand_still():
    env = envs.get("G1Tracking")
    assert env.references.num_clips == 1
    np.testing.assert_allclose(np.asarray(env.references.qvel), 0.0, atol=1e-6)


# --------------------------------------------------------------------------------------------
# Bad input (item 8): clear ValueErrors naming the argument and what was expected


def test_reference_with_nan_is_rejected():
    q = walking_qpos()
    q[7, 12] = np.nan
    with pytest.raises(ValueError, match=r"qpos\[1\].*non-finite.*frame 7"):
        refs.make_reference_set([walking_qpos(), q], fps=20.0)


def test_reference_outside_joint_limits_is_rejected():
    q = walking_qpos()
    q[3, 7 + g1.JOINT_INDEX["left_knee_joint"]] = 3.5
    with pytest.raises(ValueError, match=r"qpos\[0\].*left_knee_joint.*frame 3.*within"):
        refs.make_reference_set([q], fps=20.0)


def test_reference_too_short_for_the_lookahead_is_rejected(reference_set):
    with pytest.raises(ValueError, match=r"qpos\[0\].*frames.*expected at least 12"):
        refs.make_reference_set([walking_qpos(4)], fps=20.0, min_frames=12)
    short = refs.make_reference_set([walking_qpos(4)], fps=20.0)  # 8 frames at 50 Hz
    with pytest.raises(ValueError, match="references: clip 0 has 8 frames; expected at least 12"):
        te.TrackingEnv(references=short)


def test_reference_shape_rate_and_config_errors(reference_set):
    with pytest.raises(ValueError, match=r"qpos\[0\]: expected a G1 trajectory \[T, 36\]"):
        refs.make_reference_set([np.zeros((10, 29))], fps=20.0)
    with pytest.raises(ValueError, match="fps"):
        refs.make_reference_set([walking_qpos()], fps=-1.0)
    with pytest.raises(ValueError, match="references: built for dt=0.02"):
        te.TrackingEnv(config_overrides={"ctrl_dt": 0.04}, references=reference_set)
    with pytest.raises(ValueError, match="config.impl"):
        te.TrackingEnv(config_overrides={"impl": "warp"})


def test_motor_targets_follow_the_reference_or_the_standing_pose(env, reference_set):
    """action_mode "reference": zero action PD-tracks the next reference frame (a residual
    policy); "default": the standing pose, as Playground's G1 tasks. Bad modes are named."""
    info = {"clip": jnp.int32(1), "start": jnp.int32(5), "step": jnp.int32(2)}
    q = np.asarray(reference_set.qpos)
    np.testing.assert_allclose(env.motor_targets(jnp.zeros(g1.NU), info), q[1, 8, 7:], atol=1e-6)
    a = 0.2 * jnp.ones(g1.NU)
    lo, hi = g1.joint_limits(env.mj_model)
    want = np.clip(q[1, 8, 7:] + te.action_scales(env.mj_model, env._config) * 0.2, lo, hi)
    np.testing.assert_allclose(env.motor_targets(a, info), want, atol=1e-6)
    last = {"clip": jnp.int32(1), "start": jnp.int32(70), "step": jnp.int32(9)}  # past the end
    n = int(reference_set.lengths[1])
    np.testing.assert_allclose(
        env.motor_targets(jnp.zeros(g1.NU), last), q[1, n - 1, 7:], atol=1e-6
    )
    default = te.TrackingEnv(config_overrides={"action_mode": "default"})
    np.testing.assert_allclose(
        default.motor_targets(jnp.zeros(g1.NU), info), np.clip(g1.default_pose(), lo, hi), atol=1e-6
    )
    with pytest.raises(ValueError, match="config.action_mode.*'reference', 'default'.*'absolute'"):
        te.TrackingEnv(config_overrides={"action_mode": "absolute"})
