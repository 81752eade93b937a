"""``controller_effort.py`` on references retargeted with planted feet held firmer.

    CONTROLLER_CONFIG=experiments/controller_effort_firm_feet.py bash experiments/gpu_stages.sh train 540

The 188M-step ``controller_effort.py`` policy loses track of every locomotion clip and of the
deep static poses (squat, lunge) of its held-out set, whose references slide planted ankles
at 6-7 cm/s (controller_failures_by_family.py's measure; retarget.summarize's gives 4.6-6.5;
RESULTS.md, 2026-12-25). ``motions.retarget_foot_slide=0.03`` (default 1e-3) takes the held-out
clips' planted-ankle slide (retarget.summarize) from 2.6 to 0.8 cm/s for 3.3 mm more keypoint
error (10.2 -> 13.4 mm; squat clips 15.9 -> 27.2 mm: the G1 cannot reach their keypoints with
its feet planted), experiments/retarget_foot_slide_sweep.py on the 2-core CPU. The weight is a middle of that
sweep, not tuned against tracking. The references differ, so this is a new run (the motion
settings must match to resume), not a continuation of the shipped controller's.
"""

import dataclasses

from experiments import controller_effort


def get_config():
    cfg = controller_effort.get_config()
    return dataclasses.replace(
        cfg, motions=dataclasses.replace(cfg.motions, retarget_foot_slide=0.03)
    )
