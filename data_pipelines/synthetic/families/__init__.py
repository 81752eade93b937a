"""The motion families of the synthetic generator (see :mod:`.base` for what a family is)."""

from __future__ import annotations

from data_pipelines.synthetic.families import arms, in_place, jumps, locomotion  # noqa: F401
from data_pipelines.synthetic.families.base import REGISTRY, Family, Params, Segment

# Fixed order: it is part of the dataset definition (family choice indexes into it).
FAMILIES: tuple[str, ...] = (
    "walk",
    "run",
    "walk_backward",
    "side_step",
    "turn",
    "spin",
    "crouch_walk",
    "jump_in_place",
    "jump_forward",
    "jumping_jacks",
    "squat",
    "kick",
    "punch",
    "wave",
    "raise_arms",
    "clap",
    "bow",
    "reach_forward",
    "lunge",
    "side_bend",
    "march_in_place",
    "dance_step",
    "stand_idle",
)
if set(FAMILIES) != set(REGISTRY):  # a family module added or renamed without updating FAMILIES
    raise RuntimeError(f"FAMILIES and the registry differ: {sorted(set(FAMILIES) ^ set(REGISTRY))}")

# The parameter ranges held out for the "split_param" test split, per family, in words.
HELD_OUT_RULES: dict[str, str] = {name: REGISTRY[name].held_out_rule for name in FAMILIES}


def get_family(name: str) -> Family:
    if name not in REGISTRY:
        raise ValueError(f"unknown motion family {name!r}; expected one of {', '.join(FAMILIES)}")
    return REGISTRY[name]


__all__ = ["FAMILIES", "HELD_OUT_RULES", "Family", "Params", "Segment", "get_family"]
