"""A tiny controller run for CPU tests and smoke runs (tiny networks, 8 envs, ~2k env steps).

    hvla controller train --config experiments/controller_ci_tiny.py --workdir runs/ctl_tiny
    hvla controller eval --workdir runs/ctl_tiny --out experiments/results/controller_tiny.json

The reference motions are 24 synthetic clips cropped to 3 s and retargeted with a light solver
(cached under <workdir>/references after the first run).
"""

from hvla_jax.control.ppo import ControllerConfig, EnvConfig, MotionConfig, PPOConfig


def get_config() -> ControllerConfig:
    return ControllerConfig(
        env=EnvConfig(lookahead=(1, 5)),
        ppo=PPOConfig(
            num_timesteps=2048, num_evals=2, episode_length=100, num_envs=8, batch_size=8,
            num_minibatches=4, unroll_length=8, num_updates_per_batch=1, learning_rate=3e-4,
            num_resets_per_eval=0, num_eval_envs=4, run_evals=False,
            policy_hidden_layer_sizes=(32, 32), value_hidden_layer_sizes=(32, 32),
        ),
        motions=MotionConfig(
            num_clips=64, max_frames=60, min_frames=30, max_train_clips=8, max_eval_clips=2,
            retarget_batch=8, retarget_first_frame_steps=100, retarget_frame_steps=15,
            retarget_clip_steps=50,
        ),
    )  # fmt: skip
