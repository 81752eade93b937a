"""The tracking controller at CPU scale (2-core machine, ~20 min per 100k env steps).

    hvla controller train --config experiments/controller_cpu_small.py --workdir runs/ctl_cpu
    hvla controller eval --workdir runs/ctl_cpu --out experiments/results/controller_cpu_small.json

64 envs, (128, 128) networks, 8 training and 2 held-out synthetic clips cropped to 3 s, a light
retargeting solver; residual PD targets around the reference (``action_mode="reference"``),
the pelvis linear velocity observed (``linvel_obs``, the default since 2026-12-21); the first
policy is the zero action (PD
tracking of the reference) with exploration std 0.3, which RESULTS.md found better than Brax's
own initialisation at this scale. The shipped ``controller/`` was this file with the overrides
its README lists, before ``linvel_obs`` existed (its config.json reads as no linear
velocity).
"""

from hvla_jax.control.ppo import ControllerConfig, EnvConfig, MotionConfig, PPOConfig


def get_config() -> ControllerConfig:
    return ControllerConfig(
        env=EnvConfig(lookahead=(1, 5)),
        ppo=PPOConfig(
            num_timesteps=102_400, num_evals=6, episode_length=150, num_envs=64, batch_size=64,
            num_minibatches=8, unroll_length=10, num_updates_per_batch=2, learning_rate=3e-4,
            num_resets_per_eval=0, num_eval_envs=16, policy_mean_init_scale=0.0, init_noise_std=0.3,
            policy_hidden_layer_sizes=(128, 128), value_hidden_layer_sizes=(128, 128),
        ),
        motions=MotionConfig(
            num_clips=64, max_frames=60, min_frames=30, max_train_clips=8, max_eval_clips=2,
            retarget_batch=8, retarget_first_frame_steps=100, retarget_frame_steps=15,
            retarget_clip_steps=50,
        ),
    )  # fmt: skip
