"""The G1 tracking controller at GPU scale: Playground's G1 joystick PPO settings.

    hvla controller train --config experiments/controller_default.py --workdir runs/controller
    hvla controller eval --workdir runs/controller --out experiments/results/controller_default.json
    hvla controller rollout --workdir runs/controller --out runs/controller/clip0.mp4

Brax PPO as ``mujoco_playground/config/locomotion_params.py`` trains G1JoystickFlatTerrain:
8192 envs, unroll 20, batch 256 x 32 minibatches, 4 updates per batch, discount 0.97,
lr 3e-4, entropy 0.005, clip 0.2, observation normalisation, (512, 256, 128) policy on
``state`` and critic on ``privileged_state``, 200M env steps in 20 evaluations (an orbax
checkpoint after each). Reference motions: 500 synthetic clips (train split ~400, held-out
test split ~50), cropped to 10 s, retargeted once and cached under WORKDIR/references.
Episodes last up to 1000 control steps (20 s) but end with their clip.

Unlike the joystick task, actions are residuals around the reference joint angles
(``EnvConfig.action_mode="reference"``, scale 0.25) and the policy starts near the zero action
(mean layer initialised at 0.01 of the usual scale, exploration std 0.5): the first policy
already PD-tracks the clip, and PPO learns the balance on top.
"""

from hvla_jax.control.ppo import ControllerConfig, EnvConfig, MotionConfig, PPOConfig


def get_config() -> ControllerConfig:
    return ControllerConfig(
        env=EnvConfig(),
        ppo=PPOConfig(
            num_timesteps=200_000_000, num_evals=20, episode_length=1000, num_envs=8192,
            batch_size=256, num_minibatches=32, unroll_length=20, num_updates_per_batch=4,
            learning_rate=3e-4, entropy_cost=0.005, discounting=0.97, clipping_epsilon=0.2,
            max_grad_norm=1.0, num_resets_per_eval=1, num_eval_envs=128,
            policy_hidden_layer_sizes=(512, 256, 128), value_hidden_layer_sizes=(512, 256, 128),
            init_noise_std=0.5, policy_mean_init_scale=0.01,
        ),
        motions=MotionConfig(num_clips=500, max_frames=200, max_eval_clips=32),
    )  # fmt: skip
