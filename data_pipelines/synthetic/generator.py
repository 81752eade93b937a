"""Sampling clips: a subject, a sequence of 1-3 family segments, captions and split labels.

Clip ``index`` of dataset ``seed`` depends only on (seed, index): its random stream is
``numpy.random.default_rng([seed, index, ...])`` and its subject comes from the seed's subject
pool, so clips can be generated in any order, in any number of processes, bit for bit the same.

A clip's ``meta`` (``clip.meta_dict`` gives it as plain dicts and lists):

- ``family``: the segment families joined by "+", e.g. "walk+turn".
- ``segments``: per segment {family, params, start_frame (inclusive), end_frame (exclusive),
  held_out}; ``params`` rebuild the segment exactly for the clip's subject.
- ``subject``: {id, height, scale, bone_lengths (by child joint), ankle_height,
  stance_half_width}.
- ``split_random`` ("train"/"val"/"test", 80/10/10), ``split_param`` ("test" when any segment
  is in its family's held-out range, see ``families.HELD_OUT_RULES``), ``split_phrasing``
  ("test" for 10%: captions from reserved templates only, see ``captions.RESERVED_TEMPLATES``).
- ``caption_templates``: per caption, the template id used for each segment.
- ``start_pose`` {x, y, yaw} of the first stance in the world, ``seed``, ``index``,
  ``generator`` (version string).
"""

from __future__ import annotations

import math
import multiprocessing
import os
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from data_pipelines.synthetic import captions, splits
from data_pipelines.synthetic.body import NUM_SUBJECTS, Body, subject_body
from data_pipelines.synthetic.families import FAMILIES, Segment, get_family
from data_pipelines.synthetic.kinematics import Channels, solve
from hvla_jax.clip import Clip, make_clip

GENERATOR_VERSION = "hvla_jax.synthetic/1"
MIN_SECONDS, MAX_SECONDS = 2.0, 10.0
MIN_FRAMES = 40
SEGMENT_COUNT_P = (0.5, 0.3, 0.2)  # clips of 1, 2, 3 segments
START_RADIUS = 1.5  # clips start anywhere within this many metres of the origin, any heading
_SALT = 0x5F17C


# Everyday sequences are more likely than arbitrary ones: after travelling people often turn
# (or stop), and after a turn they often set off again. Other pairs keep weight 1.
FOLLOW_WEIGHTS: dict[str, dict[str, float]] = {
    "walk": {"turn": 5.0, "stand_idle": 2.0, "run": 2.0, "wave": 2.0},
    "run": {"turn": 4.0, "walk": 3.0, "stand_idle": 2.0},
    "walk_backward": {"turn": 3.0, "walk": 3.0},
    "crouch_walk": {"turn": 3.0, "walk": 2.0},
    "turn": {"walk": 6.0, "run": 3.0, "walk_backward": 2.0, "crouch_walk": 2.0},
    "stand_idle": {"walk": 3.0, "wave": 2.0},
}


def max_clip_frames(fps: float) -> int:
    """Most frames a clip may have: MAX_SECONDS of frames (200 at 20 fps)."""
    return int(math.floor(MAX_SECONDS * fps + 1e-6))


def min_clip_frames(fps: float) -> int:
    """Fewest frames a clip may have: MIN_SECONDS (41 at 20 fps), and never under MIN_FRAMES."""
    return max(MIN_FRAMES, int(math.ceil(MIN_SECONDS * fps - 1e-6)) + 1)


def _pick_family(rng: np.random.Generator, allowed: Sequence[str], previous: str | None) -> str:
    """A family for the next segment (never the previous one again, unless it is all there is)."""
    options = [f for f in allowed if f != previous] or list(allowed)
    boost = FOLLOW_WEIGHTS.get(previous or "", {})
    w = np.array([boost.get(f, 1.0) for f in options])
    if w.sum() <= 0:
        w = np.ones(len(options))
    return options[int(rng.choice(len(options), p=w / w.sum()))]


def _breathing(rng: np.random.Generator, ch: Channels, fps: float) -> None:
    """A slow, small chest and head motion over the whole clip (people are never still)."""
    t = np.arange(ch.n) / fps
    period = rng.uniform(3.0, 4.5)
    phase = rng.uniform(0, 2 * np.pi)
    b = np.sin(2 * np.pi * t / period + phase)
    ch.spine[:, 0] += 0.012 * b
    ch.head[:, 0] -= 0.008 * b
    ch.head[:, 1] += 0.02 * np.sin(2 * np.pi * t / (2.7 * period) + 2 * phase)


def _sample_segments(
    rng: np.random.Generator, body: Body, fps: float, allowed: Sequence[str]
) -> list[tuple[str, dict[str, Any], Segment]]:
    """1-3 segments whose chained length fits in MAX_SECONDS."""
    max_frames = max_clip_frames(fps)
    count = 1 if len(allowed) == 1 else int(rng.choice(3, p=SEGMENT_COUNT_P)) + 1
    chosen: list[tuple[str, dict[str, Any], Segment]] = []
    frames = 1
    previous = None
    for k in range(count):
        name = _pick_family(rng, allowed, previous)
        fam = get_family(name)
        # The first segment always fits (every family is shorter than MAX_SECONDS); later ones
        # get a few tries and are dropped if the clip would grow too long.
        tries = 64 if k == 0 else 8
        for _ in range(tries):
            params = fam.sample(rng, body)
            seg = fam.build(params, body, fps)
            if frames + seg.channels.n - 1 <= max_frames:
                chosen.append((name, params, seg))
                frames += seg.channels.n - 1
                previous = name
                break
        else:
            if k == 0:
                raise RuntimeError(f"family {name!r} made no segment under {MAX_SECONDS} s")
            break
    return chosen


def _assemble(
    body: Body, chosen: list[tuple[str, dict[str, Any], Segment]], fps: float, start: tuple
) -> tuple[Channels, list[dict[str, Any]]]:
    """Chain segments in the world (each starts where the previous ended) and pad to 2 s."""
    x, y, yaw = start
    parts, records = [], []
    frame = 0
    for k, (name, params, seg) in enumerate(chosen):
        ch = seg.channels.transformed(x, y, yaw)
        if k > 0:  # the first frame repeats the previous segment's last (the shared rest pose)
            ch = ch.take(slice(1, None))
        records.append({"family": name, "params": params, "start_frame": frame})
        frame += ch.n
        parts.append(ch)
        dx, dy, dyaw = seg.end
        c, s = math.cos(yaw), math.sin(yaw)
        x, y, yaw = x + c * dx - s * dy, y + s * dx + c * dy, yaw + dyaw
    for k, r in enumerate(records):
        r["end_frame"] = records[k + 1]["start_frame"] if k + 1 < len(records) else frame
    full = Channels.concat(parts)
    need = min_clip_frames(fps)
    if full.n < need:  # hold the final rest pose
        full = full.take(np.concatenate([np.arange(full.n), np.full(need - full.n, full.n - 1)]))
    return full, records


def generate_clip(
    index: int, seed: int = 0, fps: float = 20.0, *, families: Sequence[str] | None = None
) -> Clip:
    """Clip ``index`` of the synthetic dataset ``seed`` (a function of (seed, index, fps,
    families) only)."""
    if index < 0 or seed < 0:
        raise ValueError(f"seed and index must be >= 0, got seed={seed}, index={index}")
    allowed = tuple(FAMILIES if families is None else families)
    for f in allowed:
        get_family(f)  # names the valid families on a typo
    rng = np.random.default_rng([int(seed), int(index), _SALT])
    body = subject_body(seed, int(rng.integers(NUM_SUBJECTS)))
    chosen = _sample_segments(rng, body, fps, allowed)
    ang = rng.uniform(-math.pi, math.pi)
    rad = START_RADIUS * math.sqrt(rng.random())
    start = (rad * math.cos(ang), rad * math.sin(ang), float(rng.uniform(-math.pi, math.pi)))
    ch, records = _assemble(body, chosen, fps, start)
    _breathing(rng, ch, fps)
    joints = solve(body, ch, fps)
    low = joints[..., 2].min()
    if low < 0.0:  # a safety net only: the families keep every joint above the ground
        joints[..., 2] -= low

    held = [get_family(name).held_out(params) for name, params, _ in chosen]
    for r, h in zip(records, held, strict=True):
        r["held_out"] = bool(h)
    phrasing = splits.split_phrasing(seed, index)
    caps, ids = captions.make_captions(
        rng,
        [(name, params, seg.end) for name, params, seg in chosen],
        count=int(rng.integers(1, 4)),
        reserved=phrasing == "test",
    )
    meta = {
        "family": "+".join(r["family"] for r in records),
        "segments": records,
        "subject": body.to_meta(),
        "split_random": splits.split_random(seed, index),
        "split_param": "test" if any(held) else "train",
        "split_phrasing": phrasing,
        "caption_templates": ids,
        "start_pose": {"x": round(start[0], 4), "y": round(start[1], 4), "yaw": round(start[2], 4)},
        "seed": int(seed),
        "index": int(index),
        "generator": GENERATOR_VERSION,
    }
    return make_clip(
        joints.astype(np.float32),
        fps,
        captions=caps,
        source_id=f"synthetic/{seed}/{index:06d}",
        quality="synthetic",
        meta=meta,
    )


def clip_segments(clip: Clip) -> list[dict[str, Any]]:
    """The ``segments`` meta of a synthetic clip as plain dicts ({family, params, start_frame,
    end_frame, held_out})."""
    return clip.meta_dict["segments"]


def _generate_range(args: tuple[int, int, int, float, tuple[str, ...] | None]) -> list[Clip]:
    lo, hi, seed, fps, families = args
    return [generate_clip(i, seed, fps, families=families) for i in range(lo, hi)]


def generate_clips(
    num_clips: int,
    seed: int = 0,
    fps: float = 20.0,
    *,
    families: Sequence[str] | None = None,
    num_workers: int = 1,
    start_index: int = 0,
    chunk_size: int = 64,
) -> Iterator[Clip]:
    """Clips start_index .. start_index + num_clips - 1 of dataset ``seed``, in index order.

    families: restrict the families sampled (default all of ``FAMILIES``).
    num_workers: processes to generate in (1: in this process; 0 or -1: one per CPU). The clips
    are identical whatever the number of workers. Workers are spawned, so a script that uses
    them needs the usual ``if __name__ == "__main__":`` guard.
    """
    fams = None if families is None else tuple(families)
    if num_workers in (0, -1):
        num_workers = os.cpu_count() or 1
    if num_workers <= 1 or num_clips <= chunk_size:
        for i in range(start_index, start_index + num_clips):
            yield generate_clip(i, seed, fps, families=fams)
        return
    jobs = [
        (lo, min(lo + chunk_size, start_index + num_clips), seed, fps, fams)
        for lo in range(start_index, start_index + num_clips, chunk_size)
    ]
    # spawn, not fork: the parent may hold JAX's threads, which fork does not copy safely.
    with multiprocessing.get_context("spawn").Pool(num_workers) as pool:
        for chunk in pool.imap(_generate_range, jobs):
            yield from chunk
