"""The unified vocabulary: text tokens, then tags, motion codes, trajectory and time tokens.

Layout of ids (``text`` is the text tokenizer, its ids come first and are unchanged, so a
pretrained model's embedding rows stay where they were)::

    [0, text.vocab_size)                text
    tags                                <Motion> </Motion> <Track> </Track> <Time> </Time>
                                        <Occlusion> </Occlusion> <State> </State>
                                        <Caption> </Caption> <Masked> <Answer>
    motion codes  P x K                 part p's code k at motion_offset + p * K + k
    track bins    B                     a trajectory coordinate quantised into B bins
    frame counts  0..max_frames         a duration or time in frames
    deciseconds   0..max_deciseconds    a duration or time in tenths of a second

Spans (what :mod:`hvla_jax.tasks` builds and the decoder's grammar enforces):

- motion     ``<Motion> c(0,0) c(0,1) .. c(0,P-1) c(1,0) .. </Motion>``: frame-major, position k
  of each token step is part k's code;
- occlusion  the same inside ``<Occlusion>``, a hidden part's codes replaced by ``<Masked>``;
- state      ``<State> c0 .. c(P-1) </State>``: one token step (a pose);
- track      ``<Track> x y z x y z .. </Track>``: one (x, y, z) bin triple per token step;
- time       ``<Time> n </Time>``: one frame-count or decisecond token;
- caption    ``<Caption> text </Caption>``.

A training sequence is ``<bos> prompt <Answer> answer <eos>``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

TAG_NAMES = ("Motion", "Track", "Time", "Occlusion", "State", "Caption")


@dataclasses.dataclass(frozen=True)
class TrackQuantizer:
    """Uniform bins over [-extent, extent] metres for one kind of trajectory.

    Root trajectories are positions relative to the first frame (extent 6.4 m, 5 cm bins at
    256 bins); hand trajectories are relative to the pelvis (extent 1.28 m, 1 cm bins).
    """

    extent: float
    bins: int = 256

    def quantize(self, x: np.ndarray) -> np.ndarray:
        step = 2 * self.extent / self.bins
        return np.clip(np.floor((np.asarray(x) + self.extent) / step), 0, self.bins - 1).astype(
            np.int64
        )

    def dequantize(self, q: np.ndarray) -> np.ndarray:
        step = 2 * self.extent / self.bins
        return (np.asarray(q, np.float64) + 0.5) * step - self.extent


ROOT_TRACK = TrackQuantizer(extent=6.4)
HAND_TRACK = TrackQuantizer(extent=1.28)


@dataclasses.dataclass(frozen=True)
class Vocabulary:
    """Id arithmetic of the unified vocabulary (the text tokenizer is kept beside it)."""

    text_size: int
    num_parts: int = 5
    num_codes: int = 1024
    track_bins: int = 256
    max_frames: int = 600
    max_deciseconds: int = 300
    bos_id: int = 1
    eos_id: int = 2
    pad_id: int = 0

    # ---- tags
    @property
    def tag_offset(self) -> int:
        return self.text_size

    def open(self, tag: str) -> int:
        return self.tag_offset + 2 * _tag_index(tag)

    def close(self, tag: str) -> int:
        return self.tag_offset + 2 * _tag_index(tag) + 1

    @property
    def masked_id(self) -> int:
        return self.tag_offset + 2 * len(TAG_NAMES)

    @property
    def answer_id(self) -> int:
        return self.masked_id + 1

    # ---- motion codes
    @property
    def motion_offset(self) -> int:
        return self.answer_id + 1

    def code_id(self, part, code):
        """Id of part ``part``'s code ``code`` (arrays broadcast)."""
        return self.motion_offset + np.asarray(part) * self.num_codes + np.asarray(code)

    def motion_ids(self, tokens: np.ndarray) -> np.ndarray:
        """Tokens [T', P] (part codes; -1 = masked) -> ids [T' * P], frame-major."""
        tokens = np.asarray(tokens)
        if tokens.ndim != 2 or tokens.shape[1] != self.num_parts:
            raise ValueError(
                f"motion tokens: expected shape [T', {self.num_parts}], got {tokens.shape}"
            )
        if tokens.size and (tokens.max() >= self.num_codes or tokens.min() < -1):
            raise ValueError(
                f"motion tokens: codes must lie in [0, {self.num_codes}) or be -1 (masked)"
            )
        ids = self.code_id(np.arange(self.num_parts)[None, :], np.maximum(tokens, 0))
        return np.where(tokens < 0, self.masked_id, ids).reshape(-1)

    def ids_to_motion(self, ids) -> np.ndarray:
        """Inverse of :meth:`motion_ids` over whole token steps: ids [T' * P] -> tokens [T', P].

        A trailing incomplete step is dropped; ``<Masked>`` becomes -1. Raises ValueError if an
        id is not the right part's code for its position.
        """
        ids = np.asarray(ids, np.int64)
        n = len(ids) // self.num_parts * self.num_parts
        ids = ids[:n].reshape(-1, self.num_parts)
        rel = ids - self.motion_offset
        part = rel // self.num_codes
        ok = (part == np.arange(self.num_parts)[None, :]) & (rel >= 0) | (ids == self.masked_id)
        if not ok.all():
            t, p = np.argwhere(~ok)[0]
            raise ValueError(
                f"motion span: step {t} position {p} holds id {ids[t, p]}, not a code of part {p}"
            )
        return np.where(ids == self.masked_id, -1, rel % self.num_codes).astype(np.int32)

    # ---- trajectories
    @property
    def track_offset(self) -> int:
        return self.motion_offset + self.num_parts * self.num_codes

    # ---- time
    @property
    def frames_offset(self) -> int:
        return self.track_offset + self.track_bins

    @property
    def deciseconds_offset(self) -> int:
        return self.frames_offset + self.max_frames + 1

    def frames_id(self, n: int) -> int:
        if not 0 <= n <= self.max_frames:
            raise ValueError(f"time: {n} frames is outside [0, {self.max_frames}]")
        return self.frames_offset + int(n)

    def deciseconds_id(self, n: int) -> int:
        if not 0 <= n <= self.max_deciseconds:
            raise ValueError(f"time: {n / 10:.1f} s is outside [0, {self.max_deciseconds / 10} s]")
        return self.deciseconds_offset + int(n)

    @property
    def size(self) -> int:
        return self.deciseconds_offset + self.max_deciseconds + 1

    @property
    def num_new_tokens(self) -> int:
        """Rows a pretrained text model's embedding must grow by."""
        return self.size - self.text_size

    # ---- names, for printing and debugging
    def token_name(self, i: int) -> str | None:
        """A readable name of a non-text id (None for text ids)."""
        i = int(i)
        if i < self.text_size:
            return None
        if i < self.masked_id:
            k = i - self.tag_offset
            return f"<{'/' if k % 2 else ''}{TAG_NAMES[k // 2]}>"
        if i == self.masked_id:
            return "<Masked>"
        if i == self.answer_id:
            return "<Answer>"
        if i < self.track_offset:
            p, k = divmod(i - self.motion_offset, self.num_codes)
            return f"<m{p}_{k}>"
        if i < self.frames_offset:
            return f"<trk_{i - self.track_offset}>"
        if i < self.deciseconds_offset:
            return f"<frames_{i - self.frames_offset}>"
        if i < self.size:
            return f"<ds_{i - self.deciseconds_offset}>"
        raise ValueError(f"token id {i} is outside the vocabulary of {self.size}")


def _tag_index(tag: str) -> int:
    if tag not in TAG_NAMES:
        raise ValueError(f"unknown tag {tag!r}; expected one of {', '.join(TAG_NAMES)}")
    return TAG_NAMES.index(tag)


def for_text_tokenizer(text, num_codes: int, num_parts: int = 5, **kw) -> Vocabulary:
    """A vocabulary over a text tokenizer exposing vocab_size / bos_id / eos_id / pad_id."""
    return Vocabulary(
        text_size=text.vocab_size,
        num_parts=num_parts,
        num_codes=num_codes,
        bos_id=text.bos_id,
        eos_id=text.eos_id,
        pad_id=getattr(text, "pad_id", None)
        if getattr(text, "pad_id", None) is not None
        else text.eos_id,
        **kw,
    )
