"""Self-supervised instruction data: any motion clip, captioned or not, becomes Q/A pairs.

The seed's augmentation turns raw motion into instruction/answer pairs with ``<Track>``,
``<Time>``, ``<Occlusion>``, ``<State>`` and ``<Caption>`` conditions. Its appendix names the
template families but not the subtasks one by one; :data:`SUBTASKS` is our enumeration of its
59 subtasks (:func:`count_subtasks`), each with at least 10 phrasings of our own:

=========================================  =====================================  ==
family                                     subtasks                               n
=========================================  =====================================  ==
occlusion -> motion                        5 parts + both legs, both arms,         9
                                           left side, right side
track -> motion                            root, left hand, right hand             3
motion -> track                            root, left hand, right hand             3
time -> motion                             frames, seconds                         2
motion -> time                             frames, seconds                         2
state -> motion                            first, last, first+last, state at n     4
caption -> motion                                                                  1
motion -> caption                                                                  1
motion -> state                            the state before, the state after       2
state + time -> motion                     first / last state x frames / seconds   4
occlusion + caption -> motion              the 9 occlusions                        9
track + caption -> motion                  root, left hand, right hand             3
state + track + caption -> motion          first state x root / hands              3
motion + time + caption -> motion          prefix + total duration (2 units)       2
motion -> motion                           continuation of a prefix                1
motion + time -> motion                    prefix + total duration (2 units)       2
state + state + time -> motion             in-betweening (2 units)                 2
caption + time -> motion                   frames, seconds                         2
caption + state -> motion                  first, last, first+last, state at n     4
=========================================  =====================================  ==

The last five rows give the controllable-generation tiers of the seed's table (D+T, D+A, D+S_n,
D+S_1+S_N) and the continuation / in-betweening that its partial-motion task implies.

Examples are built from a :class:`TaskClip` — motion tokens ``[T', 5]``, trajectories at the
token rate, the true frame count and fps, captions (possibly none) — and a NumPy
``Generator``, so a (seed, clip, epoch) triple always gives the same example. Occlusion works
on the part tokens (a hidden part's codes become ``<Masked>``); trajectories become track-bin
tokens; durations are given in frames or in seconds (tenths).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from hvla_jax import skeleton
from hvla_jax.clip import facing_angle, rotate_z
from hvla_jax.vocab import HAND_TRACK, ROOT_TRACK, Vocabulary

# ----------------------------------------------------------------------------- clip view


@dataclasses.dataclass(frozen=True)
class TaskClip:
    """What the tasks read of a clip.

    tokens: [T', P] int motion codes. tracks: [3, T', 3] float metres at the token rate —
    root relative to its first-frame ground position (z absolute height), left and right wrist
    relative to the pelvis, in the axes of the clip's first frame (its canonical frame).
    num_frames: true length in frames (<= T' * frames_per_token). headings: [T'] float, the
    body's facing angle at the same frames in the same axes (:func:`compute_headings`), which
    :func:`crop` needs to turn a crop's tracks into the crop's own first-frame axes (the
    tokens are heading-invariant: a crop's motion decodes facing +x); None when unknown.
    """

    tokens: np.ndarray
    tracks: np.ndarray
    num_frames: int
    fps: float
    captions: tuple[str, ...] = ()
    frames_per_token: int = 4
    headings: np.ndarray | None = None

    @property
    def steps(self) -> int:
        return int(self.tokens.shape[0])


TRACK_JOINTS = ("root", "left hand", "right hand")
_TRACK_INDEX = (skeleton.ROOT, skeleton.LEFT_HAND, skeleton.RIGHT_HAND)
_TRACK_QUANT = (ROOT_TRACK, HAND_TRACK, HAND_TRACK)


def _token_frames(num_frames: int, frames_per_token: int) -> np.ndarray:
    """The frames sampled at the token rate: 0, fpt, 2 fpt, ... (the last clamped), [T']."""
    steps = -(-num_frames // frames_per_token)
    return np.minimum(np.arange(steps) * frames_per_token, num_frames - 1)


def compute_tracks(joints: np.ndarray, frames_per_token: int) -> np.ndarray:
    """joints [T, 15, 3] -> tracks [3, T', 3], sampled at frames 0, fpt, 2 fpt, ..."""
    joints = np.asarray(joints, np.float64)
    j = joints[_token_frames(joints.shape[0], frames_per_token)]
    root = j[:, skeleton.ROOT]
    origin = np.array([joints[0, skeleton.ROOT, 0], joints[0, skeleton.ROOT, 1], 0.0])
    return np.stack(
        [root - origin, j[:, skeleton.LEFT_HAND] - root, j[:, skeleton.RIGHT_HAND] - root]
    ).astype(np.float32)


def compute_headings(joints: np.ndarray, frames_per_token: int) -> np.ndarray:
    """joints [T, 15, 3] -> facing angles [T'] (radians about +z) at the frames of
    :func:`compute_tracks`."""
    joints = np.asarray(joints, np.float64)
    return np.asarray(facing_angle(joints[_token_frames(joints.shape[0], frames_per_token)]),
                      np.float32)  # fmt: skip


def make_task_clip(tokens, joints, fps, captions=(), frames_per_token=4) -> TaskClip:
    tokens = np.asarray(tokens, np.int32)
    tracks = compute_tracks(joints, frames_per_token)
    if tracks.shape[1] != tokens.shape[0]:
        raise ValueError(
            f"tokens: {tokens.shape[0]} token steps, but {len(joints)} frames make "
            f"{tracks.shape[1]} steps of {frames_per_token} frames"
        )
    return TaskClip(
        tokens, tracks, int(len(joints)), float(fps), tuple(captions), frames_per_token,
        compute_headings(joints, frames_per_token),
    )  # fmt: skip


def crop(clip: TaskClip, start: int, steps: int) -> TaskClip:
    """Token steps [start, start + steps) of a clip, its tracks as :func:`compute_tracks` gives
    them for the crop's canonical frame: re-anchored at the new start and, when the clip has
    headings, turned so that the body faces +x there, as the crop's tokens decode (without
    headings they keep the clip's axes)."""
    end = min(start + steps, clip.steps)
    tracks = clip.tracks[:, start:end].copy()
    tracks[0, :, :2] -= tracks[0, :1, :2]
    headings = None
    if clip.headings is not None:
        yaw = float(clip.headings[start])
        tracks = np.asarray(rotate_z(tracks, -yaw), np.float32)
        h = np.asarray(clip.headings[start:end], np.float64) - yaw
        headings = np.angle(np.exp(1j * h)).astype(np.float32)
    frames = min(
        clip.num_frames - start * clip.frames_per_token, (end - start) * clip.frames_per_token
    )
    return dataclasses.replace(
        clip, tokens=clip.tokens[start:end], tracks=tracks, num_frames=frames, headings=headings
    )


# ----------------------------------------------------------------------------- spans

# A prompt/answer is a list of segments: text (str) or a span (tuple of kind and payload).
Segment = str | tuple


def motion_span(tokens) -> tuple:
    return ("motion", np.asarray(tokens))


def occlusion_span(tokens, parts: Sequence[int]) -> tuple:
    t = np.array(tokens, copy=True)
    t[:, list(parts)] = -1
    return ("occlusion", t)


def state_span(pose) -> tuple:
    return ("state", np.asarray(pose).reshape(1, -1))


def track_span(track: np.ndarray, which: int) -> tuple:
    return ("track", _TRACK_QUANT[which].quantize(track))


def time_span(value: int, unit: str) -> tuple:
    return ("time", (int(value), unit))


def caption_span(text: str) -> tuple:
    return ("caption", text)


def without_caption(segments: Sequence[Segment]) -> tuple:
    """The segments with every caption span emptied: the unconditional twin of a prompt for
    caption guidance (the instruction's wording and its other conditions stay)."""
    return tuple(
        caption_span("") if not isinstance(s, str) and s[0] == "caption" else s for s in segments
    )


def render_segments(segments: Sequence[Segment], vocab: Vocabulary, text) -> list[int]:
    """Segments -> token ids (text through the text tokenizer, spans as vocab.py lays out)."""
    ids: list[int] = []
    for s in segments:
        if isinstance(s, str):
            ids.extend(text.encode(s, add_bos=False))  # a fragment: the row has its own bos
            continue
        kind, payload = s
        if kind in ("motion", "occlusion", "state"):
            tag = {"motion": "Motion", "occlusion": "Occlusion", "state": "State"}[kind]
            ids += [vocab.open(tag), *vocab.motion_ids(payload).tolist(), vocab.close(tag)]
        elif kind == "track":
            ids += [vocab.open("Track"), *(vocab.track_offset + payload.reshape(-1)).tolist()]
            ids.append(vocab.close("Track"))
        elif kind == "time":
            value, unit = payload
            tid = vocab.frames_id(value) if unit == "frames" else vocab.deciseconds_id(value)
            ids += [vocab.open("Time"), tid, vocab.close("Time")]
        elif kind == "caption":
            caption = text.encode(payload, add_bos=False)
            ids += [vocab.open("Caption"), *caption, vocab.close("Caption")]
        else:
            raise ValueError(f"unknown span kind {kind!r}")
    return ids


def segments_to_string(segments: Sequence[Segment]) -> str:
    """A readable rendering for logs and debugging."""
    out = []
    for s in segments:
        if isinstance(s, str):
            out.append(s)
            continue
        kind, p = s
        if kind == "time":
            out.append(f"<Time>{p[0] if p[1] == 'frames' else p[0] / 10:g}</Time>")
        elif kind == "caption":
            out.append(f"<Caption>{p}</Caption>")
        else:
            tag = {"motion": "Motion", "occlusion": "Occlusion", "state": "State", "track": "Track"}
            out.append(f"<{tag[kind]}>[{p.shape[0]} steps]</{tag[kind]}>")
    return "".join(out)


# ----------------------------------------------------------------------------- templates

_PLACEHOLDER = re.compile(
    r"(<Motion>|<Occlusion>|<Track>|<Time>|<State1>|<StateN>|<State>|<Caption>)"
)

OCCLUSIONS: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("left leg", (0,)),
    ("right leg", (1,)),
    ("torso", (2,)),
    ("left arm", (3,)),
    ("right arm", (4,)),
    ("legs", (0, 1)),
    ("arms", (3, 4)),
    ("left arm and left leg", (0, 3)),
    ("right arm and right leg", (1, 4)),
)
UNITS = ("frames", "seconds")

T_OCCLUSION = (
    "The {part} data is missing from this motion: <Occlusion>. Fill it in.",
    "Complete the motion by restoring the {part}: <Occlusion>",
    "<Occlusion> The {part} data was not captured. Reconstruct the full motion.",
    "Here is a motion with the {part} hidden: <Occlusion>. Predict the whole body.",
    "Recover the {part} movement that is absent in <Occlusion>.",
    "Some data is lost, the {part} in <Occlusion>. Give me the complete motion.",
    "Infer how the {part} moves in <Occlusion> and output the full motion.",
    "The sensors on the {part} failed during <Occlusion>. What did the whole body do?",
    "Fill the gap left by the occluded {part} in <Occlusion>.",
    "Given <Occlusion>, where the {part} is unknown, produce the complete motion.",
    "Please restore the hidden {part} of this sequence: <Occlusion>",
    "<Occlusion> is missing its {part}. Complete it so the motion is whole.",
)
T_TRACK_TO_MOTION = (
    "Move so that your {joint} follows <Track>.",
    "Generate a motion whose {joint} traces the path <Track>.",
    "Keep your {joint} on the trajectory <Track>.",
    "Follow this {joint} trajectory: <Track>.",
    "<Track> is the path of the {joint}. Produce a matching motion.",
    "Perform a motion in which the {joint} moves along <Track>.",
    "Make your {joint} travel along <Track>.",
    "Here is a trajectory for the {joint}: <Track>. Move accordingly.",
    "Create whole-body motion that guides the {joint} along <Track>.",
    "Track the path <Track> with your {joint}.",
    "Let your {joint} follow the route <Track> while you move naturally.",
)
T_MOTION_TO_TRACK = (
    "What path does the {joint} take in <Motion>?",
    "Describe the trajectory of the {joint} during <Motion>.",
    "Extract the {joint} trajectory from <Motion>.",
    "<Motion> Trace the {joint} through this motion.",
    "Give me the path of the {joint} in this motion: <Motion>.",
    "Track the {joint} over the course of <Motion>.",
    "How does the {joint} move through space in <Motion>?",
    "Report the {joint} positions over time for <Motion>.",
    "Follow the {joint} in <Motion> and write down its trajectory.",
    "Analyse <Motion> and output where the {joint} goes.",
    "From <Motion>, recover the trajectory of the {joint}.",
)
T_TIME_TO_MOTION = (
    "Generate a motion lasting <Time> {unit}.",
    "Make a movement that takes <Time> {unit}.",
    "Perform any action for <Time> {unit}.",
    "Show me a motion of <Time> {unit}.",
    "Create a motion sequence <Time> {unit} long.",
    "Move freely for <Time> {unit}.",
    "I need a motion with a duration of <Time> {unit}.",
    "Produce an action that runs for <Time> {unit}.",
    "Give me <Time> {unit} of motion.",
    "Act out something that lasts <Time> {unit}.",
    "Generate a random motion spanning <Time> {unit}.",
)
T_MOTION_TO_TIME = (
    "How many {unit} does <Motion> last?",
    "What is the duration of <Motion> in {unit}?",
    "Count the {unit} of <Motion>.",
    "<Motion> How long is this motion, in {unit}?",
    "Tell me the length of <Motion> in {unit}.",
    "Measure how many {unit} <Motion> takes.",
    "Give the duration, in {unit}, of this motion: <Motion>.",
    "For how many {unit} does the motion <Motion> run?",
    "Compute the number of {unit} spanned by <Motion>.",
    "Estimate the length in {unit} of <Motion>.",
)
T_STATE_FIRST = (
    "Start from the pose <State1> and move freely.",
    "Generate a motion beginning in <State1>.",
    "Begin at <State1> and perform any action.",
    "<State1> is your starting pose. Generate what follows.",
    "Create a motion whose first pose is <State1>.",
    "From the initial pose <State1>, make a random motion.",
    "Starting in the posture <State1>, continue with a motion.",
    "Produce a movement that opens with <State1>.",
    "Take <State1> as the first frame and generate a motion.",
    "Move, starting from <State1>.",
)
T_STATE_LAST = (
    "End your motion in the pose <StateN>.",
    "Generate a motion that finishes at <StateN>.",
    "Perform any action that ends in <StateN>.",
    "<StateN> is the final pose. Generate a motion leading to it.",
    "Create a motion whose last pose is <StateN>.",
    "Make a movement that arrives at <StateN>.",
    "Produce an action concluding with the posture <StateN>.",
    "Finish in <StateN>, choosing any motion before it.",
    "Take <StateN> as the final frame and generate a motion.",
    "Move so that you come to rest in <StateN>.",
)
T_STATE_BOTH = (
    "Move from <State1> to <StateN>.",
    "Start in <State1> and end in <StateN>.",
    "Generate a motion from the pose <State1> to the pose <StateN>.",
    "Transition from <State1> into <StateN>.",
    "Begin at <State1>, finish at <StateN>.",
    "Connect the poses <State1> and <StateN> with a motion.",
    "Create a motion whose first pose is <State1> and whose last pose is <StateN>.",
    "Go from the posture <State1> to the posture <StateN>.",
    "Produce a movement that opens with <State1> and closes with <StateN>.",
    "<State1> is the start and <StateN> the end. Fill in the motion.",
)
T_STATE_AT = (
    "Pass through the pose <State> at frame <Time>.",
    "Generate a motion that reaches <State> at frame <Time>.",
    "Be in the pose <State> when frame <Time> comes.",
    "Make a motion in which frame <Time> shows the posture <State>.",
    "At frame <Time> your pose must be <State>; move freely otherwise.",
    "Create a movement that hits <State> at frame <Time>.",
    "Generate any motion with the pose <State> at frame <Time>.",
    "<State> should happen at frame <Time>. Produce the motion.",
    "Include the posture <State> at frame <Time> of your motion.",
    "Move so that at frame <Time> you are in <State>.",
)
T_CAPTION_TO_MOTION = (
    "Generate a motion: <Caption>",
    "Perform the following: <Caption>",
    "Show me this motion: <Caption>",
    "Create a motion matching the description <Caption>.",
    "<Caption> Generate it.",
    "Act out <Caption>.",
    "Produce whole-body motion for: <Caption>",
    "Turn this description into motion: <Caption>",
    "Please do this: <Caption>",
    "Animate the description <Caption>.",
    "What motion fits <Caption>? Generate it.",
)
T_MOTION_TO_CAPTION = (
    "Describe <Motion>.",
    "What is happening in <Motion>?",
    "Caption this motion: <Motion>",
    "<Motion> Describe the action in words.",
    "Explain what the person does in <Motion>.",
    "Give a short description of <Motion>.",
    "Summarise the movement <Motion> in a sentence.",
    "What action is shown in <Motion>?",
    "Write a caption for the motion <Motion>.",
    "Tell me in words what <Motion> shows.",
)
T_STATE_BEFORE = (
    "What pose comes right before <Motion>?",
    "Give the state preceding <Motion>.",
    "Explain the pose the body is in just before <Motion>.",
    "<Motion> What was the posture before this?",
    "Predict the pose immediately preceding the motion <Motion>.",
    "Which state leads into <Motion>?",
    "Tell me the starting condition before <Motion> begins.",
    "Infer the pose held just before <Motion>.",
    "What posture precedes <Motion>?",
    "Recover the state right before <Motion> started.",
)
T_STATE_AFTER = (
    "What pose comes right after <Motion>?",
    "Give the state following <Motion>.",
    "Explain the final condition after <Motion>.",
    "<Motion> What posture follows this?",
    "Predict the pose immediately after the motion <Motion>.",
    "Which state does <Motion> lead into?",
    "Tell me the condition the body ends up in after <Motion>.",
    "Infer the pose reached just after <Motion>.",
    "What posture follows <Motion>?",
    "Where does the body end up right after <Motion>?",
)
T_LAST_TIME = (
    "End in <StateN> after <Time> {unit}.",
    "Design a motion of <Time> {unit} that ends in <StateN>.",
    "Over <Time> {unit}, move into the pose <StateN>.",
    "Take <Time> {unit} to arrive at <StateN>.",
    "Plan <Time> {unit} of motion ending with <StateN>.",
    "Finish in the posture <StateN> after moving for <Time> {unit}.",
    "Make a motion lasting <Time> {unit} whose last pose is <StateN>.",
    "Arrive at <StateN> once <Time> {unit} have passed.",
    "Generate a motion that concludes in <StateN> and lasts <Time> {unit}.",
    "Spend <Time> {unit} moving, then stop in <StateN>.",
)
T_FIRST_TIME = (
    "Start in <State1> and move for <Time> {unit}.",
    "Design a motion of <Time> {unit} that begins in <State1>.",
    "From <State1>, generate <Time> {unit} of motion.",
    "Begin at the pose <State1> and keep moving for <Time> {unit}.",
    "Plan <Time> {unit} of motion starting from <State1>.",
    "Starting with the posture <State1>, act for <Time> {unit}.",
    "Make a motion lasting <Time> {unit} whose first pose is <State1>.",
    "Open with <State1> and continue for <Time> {unit}.",
    "Generate a motion that starts in <State1> and lasts <Time> {unit}.",
    "Take <State1> as the first pose and move for <Time> {unit}.",
)
T_OCCLUSION_CAPTION = (
    "To perform <Caption>, the {part} data is missing: <Occlusion>. Complete it.",
    "The motion <Occlusion> shows <Caption> but lacks the {part}. Fill it in.",
    "Complete the {part} of <Occlusion> so that it shows <Caption>.",
    "<Caption> Here it is with the {part} hidden: <Occlusion>. Restore the full motion.",
    "Recover the {part} in <Occlusion>; the action is <Caption>.",
    "The action is described as <Caption>. The {part} data is unknown in <Occlusion>. Complete the motion.",
    "Fill in the missing {part} of <Occlusion> for the action <Caption>.",
    "Knowing the motion is <Caption>, reconstruct the occluded {part} of <Occlusion>.",
    "Help finish <Caption>: the {part} is absent from <Occlusion>.",
    "Given the caption <Caption> and the partial motion <Occlusion> without the {part}, output the whole motion.",
)
T_TRACK_CAPTION = (
    "Perform <Caption> while your {joint} follows <Track>.",
    "Keep your {joint} on <Track> and do this: <Caption>",
    "Generate <Caption> with the {joint} moving along <Track>.",
    "<Caption> Make sure the {joint} traces <Track>.",
    "Do the action <Caption>, guiding your {joint} along the path <Track>.",
    "While the {joint} travels along <Track>, perform <Caption>.",
    "Create a motion for <Caption> in which the {joint} follows the trajectory <Track>.",
    "Follow <Track> with your {joint} as you perform <Caption>.",
    "Act out <Caption>; your {joint} must stay on <Track>.",
    "Produce the motion <Caption> so that the {joint} path matches <Track>.",
)
T_STATE_TRACK_CAPTION = (
    "Starting from <State1>, perform <Caption> with your {joint} following <Track>.",
    "Begin in <State1>, keep your {joint} on <Track>, and do this: <Caption>",
    "From the pose <State1>, act out <Caption> while the {joint} traces <Track>.",
    "<Caption> Start at <State1> and let the {joint} move along <Track>.",
    "Open with <State1>, then perform <Caption> guiding your {joint} along <Track>.",
    "With <State1> as your first pose, do <Caption>; the {joint} follows <Track>.",
    "Generate <Caption> starting in the posture <State1>, the {joint} moving along <Track>.",
    "Take <State1> as the start and <Track> as the {joint} path, and perform <Caption>.",
    "Perform <Caption> from <State1> with the {joint} on the trajectory <Track>.",
    "Starting at <State1>, follow <Track> with your {joint} while doing <Caption>.",
)
T_MOTION_TIME_CAPTION = (
    "Continue <Motion> into <Caption>, lasting <Time> {unit} in total.",
    "Here is the beginning of <Caption>: <Motion>. Complete it to <Time> {unit}.",
    "Extend the partial motion <Motion> to a full <Caption> of <Time> {unit}.",
    "<Caption> It starts like <Motion> and lasts <Time> {unit}. Generate the whole motion.",
    "Produce <Caption> over <Time> {unit}, beginning with <Motion>.",
    "Finish the motion <Motion> so that it shows <Caption> and spans <Time> {unit}.",
    "Using <Motion> as the opening, generate <Caption> for <Time> {unit}.",
    "Complete <Caption> from its first part <Motion>; the total length is <Time> {unit}.",
    "The motion <Motion> is the start of <Caption>. Continue it for a total of <Time> {unit}.",
    "Generate <Time> {unit} of <Caption> that begins with <Motion>.",
)
T_CONTINUE = (
    "Continue the motion <Motion>.",
    "What happens next after <Motion>? Generate the full motion.",
    "<Motion> Keep going.",
    "Extend <Motion> naturally.",
    "Complete the motion that begins with <Motion>.",
    "Here is the start of a motion: <Motion>. Finish it.",
    "Predict how <Motion> continues.",
    "Carry on from <Motion>.",
    "Generate the rest of the motion after <Motion>.",
    "Finish the movement that starts as <Motion>.",
)
T_MOTION_TIME = (
    "Continue <Motion> until it lasts <Time> {unit}.",
    "Extend <Motion> to <Time> {unit} in total.",
    "The motion <Motion> should go on for <Time> {unit} altogether. Complete it.",
    "<Motion> Finish this motion with a total length of <Time> {unit}.",
    "Complete the motion starting with <Motion>, <Time> {unit} long.",
    "Carry on from <Motion> so that the whole motion spans <Time> {unit}.",
    "Generate the rest of <Motion>; the full motion takes <Time> {unit}.",
    "Lengthen <Motion> to <Time> {unit}.",
    "Make the motion that opens with <Motion> last <Time> {unit}.",
    "Predict the continuation of <Motion> up to <Time> {unit}.",
)
T_INBETWEEN = (
    "Move from <State1> to <StateN> in <Time> {unit}.",
    "Take <Time> {unit} to go from <State1> to <StateN>.",
    "In <Time> {unit}, transition from <State1> into <StateN>.",
    "Start at <State1>, end at <StateN>, and take <Time> {unit}.",
    "Generate <Time> {unit} of motion from <State1> to <StateN>.",
    "Connect <State1> and <StateN> with a motion lasting <Time> {unit}.",
    "Interpolate between the poses <State1> and <StateN> over <Time> {unit}.",
    "Fill in <Time> {unit} of motion between <State1> and <StateN>.",
    "Begin in <State1> and reach <StateN> after <Time> {unit}.",
    "Over <Time> {unit}, go from the posture <State1> to the posture <StateN>.",
)
T_CAPTION_TIME = (
    "Perform <Caption> for <Time> {unit}.",
    "Generate <Caption>, lasting <Time> {unit}.",
    "Do this for <Time> {unit}: <Caption>",
    "<Caption> Make it <Time> {unit} long.",
    "Create a motion of <Time> {unit} showing <Caption>.",
    "Act out <Caption> over <Time> {unit}.",
    "Show <Caption> in a motion that takes <Time> {unit}.",
    "Produce <Time> {unit} of motion for the description <Caption>.",
    "Spend <Time> {unit} performing <Caption>.",
    "Generate a motion matching <Caption> with a duration of <Time> {unit}.",
)
T_CAPTION_FIRST = (
    "Starting from <State1>, perform <Caption>.",
    "Begin in the pose <State1> and do this: <Caption>",
    "<Caption> Start from <State1>.",
    "Perform <Caption>, opening with the posture <State1>.",
    "From <State1>, act out <Caption>.",
    "Generate <Caption> whose first pose is <State1>.",
    "Take <State1> as your starting pose and perform <Caption>.",
    "Do <Caption>, beginning at <State1>.",
    "With <State1> as the first frame, show <Caption>.",
    "Start in <State1>, then perform <Caption>.",
)
T_CAPTION_LAST = (
    "Perform <Caption> and end in <StateN>.",
    "Do this and finish in the pose <StateN>: <Caption>",
    "<Caption> End at <StateN>.",
    "Perform <Caption>, closing with the posture <StateN>.",
    "Act out <Caption> so that you arrive at <StateN>.",
    "Generate <Caption> whose last pose is <StateN>.",
    "Take <StateN> as your final pose and perform <Caption>.",
    "Do <Caption>, ending at <StateN>.",
    "With <StateN> as the last frame, show <Caption>.",
    "Perform <Caption>, coming to rest in <StateN>.",
)
T_CAPTION_BOTH = (
    "Perform <Caption>, starting in <State1> and ending in <StateN>.",
    "From <State1> to <StateN>, act out <Caption>.",
    "<Caption> Begin at <State1>, finish at <StateN>.",
    "Do <Caption>; the first pose is <State1> and the last is <StateN>.",
    "Start in <State1>, perform <Caption>, and end in <StateN>.",
    "Generate <Caption> that opens with <State1> and closes with <StateN>.",
    "Show <Caption> going from the posture <State1> to the posture <StateN>.",
    "Act out <Caption> between the poses <State1> and <StateN>.",
    "Take <State1> as the start and <StateN> as the end of <Caption>.",
    "Perform <Caption>, beginning at <State1> and arriving at <StateN>.",
)
T_CAPTION_AT = (
    "Perform <Caption>, passing through <State> at frame <Time>.",
    "Do <Caption> and be in the pose <State> at frame <Time>.",
    "<Caption> At frame <Time> the pose is <State>.",
    "Act out <Caption> so that frame <Time> shows <State>.",
    "Generate <Caption> with the posture <State> at frame <Time>.",
    "While performing <Caption>, reach <State> at frame <Time>.",
    "Show <Caption>; at frame <Time> you must be in <State>.",
    "Perform <Caption>, hitting the pose <State> at frame <Time>.",
    "Create <Caption> including the pose <State> at frame <Time>.",
    "Do <Caption> and match <State> when frame <Time> comes.",
)


# ----------------------------------------------------------------------------- subtasks


@dataclasses.dataclass(frozen=True)
class Example:
    """One instruction/answer pair before tokenisation."""

    subtask: str
    prompt: tuple
    answer: tuple


@dataclasses.dataclass(frozen=True)
class Subtask:
    """name: ``family/variant``. templates: the phrasings, slots filled. min_steps: token steps
    the clip needs. build(clip, rng) -> {placeholder: span} and the answer segments."""

    name: str
    family: str
    templates: tuple[str, ...]
    needs_caption: bool
    min_steps: int
    build: Callable[[TaskClip, np.random.Generator], tuple[dict, tuple]]

    @property
    def needs_parts(self) -> bool:
        """Whether the subtask hides body parts (a clip of one token stream has none)."""
        return "occlusion" in self.family

    def _lacks_parts(self, clip: TaskClip) -> bool:
        return self.needs_parts and clip.tokens.shape[1] == 1

    def supports(self, clip: TaskClip) -> bool:
        """Whether :meth:`make` can build an example of ``clip`` (captions, length, parts)."""
        return (
            clip.steps >= self.min_steps
            and (bool(clip.captions) or not self.needs_caption)
            and not self._lacks_parts(clip)
        )

    def make(self, clip: TaskClip, rng: np.random.Generator) -> Example:
        if self.needs_caption and not clip.captions:
            raise ValueError(f"subtask {self.name} needs a captioned clip")
        if clip.steps < self.min_steps:
            raise ValueError(
                f"subtask {self.name} needs at least {self.min_steps} token steps, got {clip.steps}"
            )
        if self._lacks_parts(clip):
            raise ValueError(
                f"subtask {self.name} hides body parts; this clip has one token stream "
                "(a whole-body tokenizer's), not one per part"
            )
        spans, answer = self.build(clip, rng)
        template = self.templates[int(rng.integers(len(self.templates)))]
        prompt = fill_template(template, spans)
        return Example(self.name, tuple(prompt), tuple(answer))


def fill_template(template: str, spans: Mapping[str, tuple]) -> list:
    """A phrasing with its placeholders (``<Motion>``, ``<State1>`` ...) replaced by spans."""
    out = []
    for piece in _PLACEHOLDER.split(template):
        if not piece:
            continue
        if _PLACEHOLDER.fullmatch(piece):
            if piece not in spans:
                raise ValueError(f"template {template!r} needs a {piece} span")
            out.append(spans[piece])
        else:
            out.append(piece)
    return out


def _caption(clip, rng):
    return caption_span(clip.captions[int(rng.integers(len(clip.captions)))])


def _duration(clip: TaskClip, unit: str) -> tuple:
    if unit == "frames":
        return time_span(clip.num_frames, "frames")
    return time_span(int(round(clip.num_frames / clip.fps * 10)), "seconds")


def _prefix(clip, rng) -> tuple:
    """The first 25-75% of the token steps (at least one step, never all)."""
    n = int(np.clip(round(clip.steps * rng.uniform(0.25, 0.75)), 1, clip.steps - 1))
    return motion_span(clip.tokens[:n])


def _motion(clip):
    return (motion_span(clip.tokens),)


def _state_at(clip, rng) -> dict:
    n = int(rng.integers(clip.steps))
    return {
        "<State>": state_span(clip.tokens[n]),
        "<Time>": time_span(n * clip.frames_per_token, "frames"),
    }


def _first(clip):
    return state_span(clip.tokens[0])


def _last(clip):
    return state_span(clip.tokens[-1])


def _fill(templates, **slots) -> tuple[str, ...]:
    return tuple(t.format(**slots) for t in templates)


def _build_registry() -> tuple[Subtask, ...]:
    S = []

    def add(name, templates, build, needs_caption=False, min_steps=1):
        S.append(Subtask(name, name.split("/")[0], templates, needs_caption, min_steps, build))

    for part, idx in OCCLUSIONS:
        key = part.replace(" ", "_")
        add(
            f"occlusion_to_motion/{key}",
            _fill(T_OCCLUSION, part=part),
            lambda c, r, idx=idx: ({"<Occlusion>": occlusion_span(c.tokens, idx)}, _motion(c)),
        )
    for j, joint in enumerate(TRACK_JOINTS):
        key = joint.replace(" ", "_")
        add(
            f"track_to_motion/{key}",
            _fill(T_TRACK_TO_MOTION, joint=joint),
            lambda c, r, j=j: ({"<Track>": track_span(c.tracks[j], j)}, _motion(c)),
        )
    for j, joint in enumerate(TRACK_JOINTS):
        key = joint.replace(" ", "_")
        add(
            f"motion_to_track/{key}",
            _fill(T_MOTION_TO_TRACK, joint=joint),
            lambda c, r, j=j: ({"<Motion>": motion_span(c.tokens)}, (track_span(c.tracks[j], j),)),
        )
    for unit in UNITS:
        add(
            f"time_to_motion/{unit}",
            _fill(T_TIME_TO_MOTION, unit=unit),
            lambda c, r, u=unit: ({"<Time>": _duration(c, u)}, _motion(c)),
        )
    for unit in UNITS:
        add(
            f"motion_to_time/{unit}",
            _fill(T_MOTION_TO_TIME, unit=unit),
            lambda c, r, u=unit: ({"<Motion>": motion_span(c.tokens)}, (_duration(c, u),)),
        )
    add("state_to_motion/first", T_STATE_FIRST, lambda c, r: ({"<State1>": _first(c)}, _motion(c)))
    add("state_to_motion/last", T_STATE_LAST, lambda c, r: ({"<StateN>": _last(c)}, _motion(c)))
    add(
        "state_to_motion/first_last",
        T_STATE_BOTH,
        lambda c, r: ({"<State1>": _first(c), "<StateN>": _last(c)}, _motion(c)),
    )
    add("state_to_motion/at_n", T_STATE_AT, lambda c, r: (_state_at(c, r), _motion(c)))
    add(
        "caption_to_motion/plain",
        T_CAPTION_TO_MOTION,
        lambda c, r: ({"<Caption>": _caption(c, r)}, _motion(c)),
        needs_caption=True,
    )
    add(
        "motion_to_caption/plain",
        T_MOTION_TO_CAPTION,
        lambda c, r: ({"<Motion>": motion_span(c.tokens)}, (_caption(c, r),)),
        needs_caption=True,
    )

    def before(c, r):
        a = int(r.integers(1, c.steps))
        b = int(r.integers(a + 1, c.steps + 1))
        return {"<Motion>": motion_span(c.tokens[a:b])}, (state_span(c.tokens[a - 1]),)

    def after(c, r):
        a = int(r.integers(0, c.steps - 1))
        b = int(r.integers(a + 1, c.steps))
        return {"<Motion>": motion_span(c.tokens[a:b])}, (state_span(c.tokens[b]),)

    add("motion_to_state/before", T_STATE_BEFORE, before, min_steps=2)
    add("motion_to_state/after", T_STATE_AFTER, after, min_steps=2)
    for which, templates, state in (
        ("first", T_FIRST_TIME, "<State1>"),
        ("last", T_LAST_TIME, "<StateN>"),
    ):
        for unit in UNITS:
            add(
                f"state_time_to_motion/{which}_{unit}",
                _fill(templates, unit=unit),
                lambda c, r, u=unit, s=state: (
                    {s: _first(c) if s == "<State1>" else _last(c), "<Time>": _duration(c, u)},
                    _motion(c),
                ),
            )
    for part, idx in OCCLUSIONS:
        key = part.replace(" ", "_")
        add(
            f"occlusion_caption_to_motion/{key}",
            _fill(T_OCCLUSION_CAPTION, part=part),
            lambda c, r, idx=idx: (
                {"<Occlusion>": occlusion_span(c.tokens, idx), "<Caption>": _caption(c, r)},
                _motion(c),
            ),
            needs_caption=True,
        )
    for j, joint in enumerate(TRACK_JOINTS):
        key = joint.replace(" ", "_")
        add(
            f"track_caption_to_motion/{key}",
            _fill(T_TRACK_CAPTION, joint=joint),
            lambda c, r, j=j: (
                {"<Track>": track_span(c.tracks[j], j), "<Caption>": _caption(c, r)},
                _motion(c),
            ),
            needs_caption=True,
        )
    for j, joint in enumerate(TRACK_JOINTS):
        key = joint.replace(" ", "_")
        add(
            f"state_track_caption_to_motion/{key}",
            _fill(T_STATE_TRACK_CAPTION, joint=joint),
            lambda c, r, j=j: (
                {
                    "<State1>": _first(c),
                    "<Track>": track_span(c.tracks[j], j),
                    "<Caption>": _caption(c, r),
                },
                _motion(c),
            ),
            needs_caption=True,
        )
    for unit in UNITS:
        add(
            f"motion_time_caption_to_motion/{unit}",
            _fill(T_MOTION_TIME_CAPTION, unit=unit),
            lambda c, r, u=unit: (
                {"<Motion>": _prefix(c, r), "<Time>": _duration(c, u), "<Caption>": _caption(c, r)},
                _motion(c),
            ),
            needs_caption=True,
            min_steps=2,
        )
    add(
        "motion_to_motion/continue",
        T_CONTINUE,
        lambda c, r: ({"<Motion>": _prefix(c, r)}, _motion(c)),
        min_steps=2,
    )
    for unit in UNITS:
        add(
            f"motion_time_to_motion/{unit}",
            _fill(T_MOTION_TIME, unit=unit),
            lambda c, r, u=unit: (
                {"<Motion>": _prefix(c, r), "<Time>": _duration(c, u)},
                _motion(c),
            ),
            min_steps=2,
        )
    for unit in UNITS:
        add(
            f"inbetween_to_motion/{unit}",
            _fill(T_INBETWEEN, unit=unit),
            lambda c, r, u=unit: (
                {"<State1>": _first(c), "<StateN>": _last(c), "<Time>": _duration(c, u)},
                _motion(c),
            ),
            min_steps=2,
        )
    for unit in UNITS:
        add(
            f"caption_time_to_motion/{unit}",
            _fill(T_CAPTION_TIME, unit=unit),
            lambda c, r, u=unit: (
                {"<Caption>": _caption(c, r), "<Time>": _duration(c, u)},
                _motion(c),
            ),
            needs_caption=True,
        )
    add(
        "caption_state_to_motion/first",
        T_CAPTION_FIRST,
        lambda c, r: ({"<Caption>": _caption(c, r), "<State1>": _first(c)}, _motion(c)),
        needs_caption=True,
    )
    add(
        "caption_state_to_motion/last",
        T_CAPTION_LAST,
        lambda c, r: ({"<Caption>": _caption(c, r), "<StateN>": _last(c)}, _motion(c)),
        needs_caption=True,
    )
    add(
        "caption_state_to_motion/first_last",
        T_CAPTION_BOTH,
        lambda c, r: (
            {"<Caption>": _caption(c, r), "<State1>": _first(c), "<StateN>": _last(c)},
            _motion(c),
        ),
        needs_caption=True,
    )
    add(
        "caption_state_to_motion/at_n",
        T_CAPTION_AT,
        lambda c, r: ({"<Caption>": _caption(c, r), **_state_at(c, r)}, _motion(c)),
        needs_caption=True,
    )
    return tuple(S)


SUBTASKS: tuple[Subtask, ...] = _build_registry()
SUBTASK_INDEX: Mapping[str, Subtask] = {s.name: s for s in SUBTASKS}
FAMILIES: tuple[str, ...] = tuple(dict.fromkeys(s.family for s in SUBTASKS))


def count_subtasks() -> int:
    return len(SUBTASKS)


def get_subtask(name: str) -> Subtask:
    if name not in SUBTASK_INDEX:
        raise ValueError(
            f"unknown subtask {name!r}; see hvla_jax.tasks.SUBTASKS ({len(SUBTASKS)} of them)"
        )
    return SUBTASK_INDEX[name]


# ----------------------------------------------------------------------------- mixture

# Family weights of the default mixture: text-to-motion and its controllable variants weigh
# more, since they are what a user asks for; every family keeps a share.
DEFAULT_MIXTURE: tuple[tuple[str, float], ...] = tuple(
    (f, {"caption_to_motion": 4.0, "motion_to_caption": 2.0}.get(f, 1.0)) for f in FAMILIES
)


def mixture_weights(mixture: Sequence[tuple[str, float]]) -> dict[str, float]:
    """Validate a family mixture ((family, weight) pairs); unknown families are an error."""
    out = {}
    for fam, w in mixture:
        if fam not in FAMILIES:
            raise ValueError(
                f"mixture: unknown task family {fam!r}; expected one of {', '.join(FAMILIES)}"
            )
        if not w >= 0:
            raise ValueError(f"mixture: weight of {fam!r} must be >= 0, got {w}")
        out[fam] = float(w)
    if not any(out.values()):
        raise ValueError("mixture: every weight is zero")
    return out


def sample_example(
    clip: TaskClip, rng: np.random.Generator, mixture: Sequence[tuple[str, float]] = DEFAULT_MIXTURE
) -> Example:
    """A subtask drawn by family weight (then uniformly within the family) among those the clip
    supports (captions, length, body parts), and its example.

    A clip of one token stream (the whole-body baseline tokenizer) has no parts to occlude, so
    the occlusion families are left out for it."""
    weights = mixture_weights(mixture)
    ok = [s for s in SUBTASKS if weights.get(s.family, 0.0) > 0 and s.supports(clip)]
    if not ok:
        raise ValueError(f"no subtask of the mixture applies to a clip of {clip.steps} steps")
    per_family = {}
    for s in ok:
        per_family[s.family] = per_family.get(s.family, 0) + 1
    p = np.array([weights[s.family] / per_family[s.family] for s in ok])
    s = ok[int(rng.choice(len(ok), p=p / p.sum()))]
    return s.make(clip, rng)


def tokenize_example(example: Example, vocab: Vocabulary, text) -> tuple[np.ndarray, np.ndarray]:
    """-> (prompt ids ``<bos> prompt <Answer>``, answer ids ``answer <eos>``), int32."""
    prompt = [vocab.bos_id, *render_segments(example.prompt, vocab, text), vocab.answer_id]
    answer = [*render_segments(example.answer, vocab, text), vocab.eos_id]
    return np.asarray(prompt, np.int32), np.asarray(answer, np.int32)


def target_weights(
    prompt: np.ndarray, answer: np.ndarray, vocab: Vocabulary, start_weight: float, start_steps: int
) -> np.ndarray:
    """Loss weights [len(prompt) + len(answer) - 1] float32 of the targets of ``prompt + answer``
    (the ids of :func:`tokenize_example`; input i predicts id i + 1): 0 on the prompt, 1 on the
    answer, and ``start_weight`` on its first ``start_steps`` token steps when it opens with
    motion (the ``<Motion>`` tag and the next ``start_steps`` x P codes), where the model
    decides what motion it makes (``lm_train.start_weight``)."""
    w = np.zeros(len(prompt) + len(answer) - 1, np.float32)
    a = len(prompt) - 1  # the target at a is answer[0]
    w[a:] = 1.0
    if len(answer) and answer[0] == vocab.open("Motion"):
        w[a : a + 1 + start_steps * vocab.num_parts] = start_weight
    return w


def corpus_texts(captions: Sequence[str] = ()) -> list[str]:
    """Every text a text tokenizer must cover well: all phrasings, with and without captions."""
    texts = []
    for s in SUBTASKS:
        texts.extend(_PLACEHOLDER.sub(" ", t) for t in s.templates)
    texts.extend(captions)
    return texts
