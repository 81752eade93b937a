"""The GPU controller with BeyondMimic's torque authority, no pushes and a longer horizon.

    CONTROLLER_CONFIG=experiments/controller_effort.py bash experiments/gpu_stages.sh train 540
    hvla controller eval --workdir runs/controller_effort --out experiments/results/controller_effort.json

``controller_default.py`` trained 69.6M env steps on one H200 (2026-12-24) to 69 mm and 3%
no-fall on its held-out clips; its Brax evaluations ended 73-85% of episodes on lost track,
after 38-45 control steps (0.9 s): shorter than the zero action's 53 steps without pushes
(experiments/controller_zero_action_terminations.py). The G1
held by PD at a reference pose leans forward and falls within about a second (RESULTS.md):
the policy must learn active balance first. Three changes from that run, all from
BeyondMimic's G1 tracking recipe, and one setting for the learning curve:

* ``env.action_scale_mode="effort"``: a unit action asks every joint for a quarter of its
  torque limit (ankle pitch 12.5 N·m instead of 5 N·m of the 11 N·m that holding a typical
  lean takes).
* ``env.push=False``: the held-out metric has no pushes, and the default's kicks (up to
  1 m/s, twice BeyondMimic's largest, each episode's first within its first 1-3 s) hit
  episodes that do not yet last one second. Friction and mass randomisation stay.
* ``ppo.discounting=0.99`` (BeyondMimic; Playground's joystick task uses 0.97, a horizon of
  0.66 s, shorter than a fall).
* ``ppo.training_metrics_steps=8_000_000``: with ``--set ppo.log_training_metrics=true``, the
  training rollouts' episode length and terminations every ~8M env steps (``gpu_stages.sh``
  turns the in-training evaluations off). Off by default: on one H100 its host callback cut
  the throughput from 1.72-1.73e5 to 1.13-1.28e5 env steps/s (BENCHMARKS.md, 2026-12-24/25).
  The first 65.5M steps of the shipped run logged it; the rest did not.

Everything else is ``controller_default.py``'s.
"""

import dataclasses

from experiments import controller_default


def get_config():
    cfg = controller_default.get_config()
    return dataclasses.replace(
        cfg,
        env=dataclasses.replace(cfg.env, action_scale_mode="effort", push=False),
        ppo=dataclasses.replace(cfg.ppo, discounting=0.99, training_metrics_steps=8_000_000),
    )
