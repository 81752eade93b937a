"""User conditions (text, duration, start pose, trajectory, occluded part) -> a prompt.

The prompt is written in the phrasing of the subtask the conditions make up (the model was
trained on those), with the conditions as spans. Combinations the tasks do not cover are a
clear error naming the ones that are.

    c = Conditions(caption="a person waves", seconds=4.0)
    subtask, segments = build_prompt(c, frames_per_token=4, fps=20)
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from hvla_jax import tasks
from hvla_jax.vocab import TAG_NAMES

TAG_RE = re.compile(r"</?([A-Za-z][A-Za-z0-9_]*)>")
KNOWN_TAGS = ("Motion", "Track", "Time", "Occlusion", "State", "State1", "StateN", "Caption")


@dataclasses.dataclass(frozen=True)
class Conditions:
    """caption: what to do (text). seconds / frames: the duration (one of them).
    start_pose: part tokens [P] of the first pose. track: (joint in tasks.TRACK_JOINTS, metres
    [T', 3] at the token rate, as :func:`hvla_jax.tasks.compute_tracks` lays it out).
    occlude: (part name as in tasks.OCCLUSIONS, tokens [T', P] of the motion to complete)."""

    caption: str | None = None
    seconds: float | None = None
    frames: int | None = None
    start_pose: np.ndarray | None = None
    track: tuple[str, np.ndarray] | None = None
    occlude: tuple[str, np.ndarray] | None = None


def check_text(text: str, what: str = "prompt") -> None:
    """Raise on a tag the vocabulary does not have (a typo would otherwise become plain text)."""
    for m in TAG_RE.finditer(text):
        if m.group(1) not in KNOWN_TAGS:
            raise ValueError(
                f"{what}: unknown tag <{m.group(1)}>; the tags are "
                + ", ".join(f"<{t}>" for t in TAG_NAMES)
            )
        raise ValueError(
            f"{what}: tag <{m.group(1)}> in plain text; give conditions as options "
            "(--time, --state-from, --track, --occlude), not as tags"
        )


# which subtask a set of present conditions selects (keys: sorted condition names)
_SELECT = {
    ("caption",): "caption_to_motion/plain",
    ("caption", "time"): "caption_time_to_motion/{unit}",
    ("caption", "start"): "caption_state_to_motion/first",
    ("caption", "track"): "track_caption_to_motion/{joint}",
    ("caption", "start", "track"): "state_track_caption_to_motion/{joint}",
    ("caption", "occlude"): "occlusion_caption_to_motion/{part}",
    ("time",): "time_to_motion/{unit}",
    ("start",): "state_to_motion/first",
    ("start", "time"): "state_time_to_motion/first_{unit}",
    ("track",): "track_to_motion/{joint}",
    ("occlude",): "occlusion_to_motion/{part}",
}


def build_prompt(c: Conditions, *, frames_per_token: int = 4, fps: float = 20.0, template: int = 0):
    """-> (subtask name, prompt segments). template: which phrasing (0 = the first)."""
    present = []
    if c.caption is not None:
        check_text(c.caption, "the text")
        present.append("caption")
    if c.seconds is not None and c.frames is not None:
        raise ValueError("give the duration once: in seconds or in frames")
    if c.seconds is not None or c.frames is not None:
        present.append("time")
    if c.start_pose is not None:
        present.append("start")
    if c.track is not None:
        present.append("track")
    if c.occlude is not None:
        present.append("occlude")
    key = tuple(sorted(present))
    if key not in _SELECT:
        combos = sorted(" + ".join(k) for k in _SELECT)
        raise ValueError(
            f"conditions {' + '.join(key) or '(none)'} are not a trained task; supported: "
            + "; ".join(combos)
        )
    unit = "seconds" if c.seconds is not None else "frames"
    joint = part = ""
    if c.track is not None:
        joint, track = c.track
        if joint not in tasks.TRACK_JOINTS:
            raise ValueError(
                f"track joint {joint!r}: expected one of {', '.join(tasks.TRACK_JOINTS)}"
            )
    if c.occlude is not None:
        part, occl_tokens = c.occlude
        names = [n for n, _ in tasks.OCCLUSIONS]
        if part not in names:
            raise ValueError(f"occluded part {part!r}: expected one of {', '.join(names)}")
    name = _SELECT[key].format(
        unit=unit, joint=joint.replace(" ", "_"), part=part.replace(" ", "_")
    )
    spans = {}
    if c.caption is not None:
        spans["<Caption>"] = tasks.caption_span(c.caption)
    if c.seconds is not None:
        if not c.seconds > 0:
            raise ValueError(f"duration {c.seconds} s: expected a positive number of seconds")
        spans["<Time>"] = tasks.time_span(int(round(c.seconds * 10)), "seconds")
    if c.frames is not None:
        if c.frames < 1:
            raise ValueError(f"duration {c.frames} frames: expected at least one frame")
        spans["<Time>"] = tasks.time_span(int(c.frames), "frames")
    if c.start_pose is not None:
        spans["<State1>"] = tasks.state_span(np.asarray(c.start_pose))
    if c.track is not None:
        j = tasks.TRACK_JOINTS.index(joint)
        tr = np.asarray(c.track[1], np.float64)
        if tr.ndim != 2 or tr.shape[1] != 3 or len(tr) < 1:
            raise ValueError(f"track: expected [T', 3] positions, got {list(tr.shape)}")
        spans["<Track>"] = tasks.track_span(tr, j)
    if c.occlude is not None:
        idx = dict(tasks.OCCLUSIONS)[part]
        spans["<Occlusion>"] = tasks.occlusion_span(np.asarray(occl_tokens), idx)
    templates = tasks.get_subtask(name).templates
    return name, tuple(tasks.fill_template(templates[template % len(templates)], spans))


def parse_duration(text: str) -> tuple[float | None, int | None]:
    """'4s', '4.5 s', '80f', '80 frames' -> (seconds, frames)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*(s|sec|secs|seconds|f|frames)?\s*", text or "")
    if not m:
        raise ValueError(f"--time {text!r}: expected a duration like 4s or 80f")
    value, unit = float(m.group(1)), (m.group(2) or "s")
    if unit.startswith("f"):
        if value != int(value):
            raise ValueError(f"--time {text!r}: frames must be a whole number")
        return None, int(value)
    return value, None
