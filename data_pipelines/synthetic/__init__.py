"""Procedural synthetic human motion: the project's embedded default data (no download).

Clips of 2-10 s (15-joint skeleton of :mod:`hvla_jax.skeleton`, metres, z up) made of 1-3
segments of named motion families (walk, run, turn, jump, wave, ...) with continuous parameters,
on subjects of varied size, each with 1-3 captions whose sides and numbers match the motion::

    from data_pipelines.synthetic import generate_clips, FAMILIES
    for clip in generate_clips(1000, seed=0):
        clip.joints, clip.captions, clip.meta_dict["family"]

Modules: ``body`` (subjects), ``kinematics`` (channels -> joints by FK and two-bone IK),
``locomotion`` (footsteps), ``families`` (the motions), ``captions`` (phrasings), ``splits``
(train/val/test labels), ``generator`` (sequences and clips).
"""

from __future__ import annotations

from data_pipelines.synthetic.captions import RESERVED_TEMPLATES
from data_pipelines.synthetic.families import FAMILIES, HELD_OUT_RULES
from data_pipelines.synthetic.generator import clip_segments, generate_clip, generate_clips

__all__ = [
    "FAMILIES",
    "HELD_OUT_RULES",
    "RESERVED_TEMPLATES",
    "clip_segments",
    "generate_clip",
    "generate_clips",
]
