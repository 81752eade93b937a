"""Grammar-constrained decoding of answers (a ``logits_fn`` for :func:`hvla_jax.lm.decode.generate`).

Every answer is one span and then ``<eos>``. The grammar follows the vocabulary's layout
(:mod:`hvla_jax.vocab`):

- ``motion``: ``<Motion>``, then token steps of P codes where position k may only be one of
  part k's codes; ``</Motion>`` only at a step boundary after at least ``min_steps`` steps (and
  forced after ``max_steps``);
- ``state``: ``<State>``, exactly P codes (part k at position k), ``</State>``;
- ``track``: ``<Track>``, (x, y, z) bin triples, ``</Track>`` at a triple boundary after at
  least ``min_steps`` triples (forced after ``max_steps``; per-row bounds as for motion);
- ``time``: ``<Time>``, one frame-count (unit "frames") or decisecond token, ``</Time>``;
- ``caption``: ``<Caption>``, 1 to ``max_text`` text tokens, ``</Caption>``: never bos, eos or
  pad, nor the ids of ``exclude_ids`` (:func:`text_special_ids`: unk and the tokenizer's
  special / control tokens).

The position inside the answer is the generation step (the grammar forces the first token),
so the state machine needs no memory beyond ``step`` and the previous token.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp

from hvla_jax.lm.decode import StepState
from hvla_jax.vocab import Vocabulary

KINDS = ("motion", "state", "track", "time", "caption")
_TAG = {
    "motion": "Motion",
    "state": "State",
    "track": "Track",
    "time": "Time",
    "caption": "Caption",
}
NEG = -1e9


def _range_mask(size: int, lo, hi):
    """[B, V] bool: lo <= id < hi (lo/hi [B] or scalars)."""
    ids = jnp.arange(size)[None, :]
    return (ids >= jnp.reshape(lo, (-1, 1))) & (ids < jnp.reshape(hi, (-1, 1)))


def _one(size: int, i):
    return jnp.arange(size)[None, :] == jnp.reshape(i, (-1, 1))


@functools.lru_cache(maxsize=64)
def make_logits_fn(
    vocab: Vocabulary,
    kind: str,
    *,
    unit: str = "frames",
    min_steps: int = 1,
    max_steps: int = 64,
    max_text: int = 46,
    vocab_rows: int | None = None,
    exclude_ids: tuple[int, ...] = (),
):
    """A ``logits_fn(logits [B, V], StepState) -> logits`` enforcing the answer grammar.

    Cached on its arguments, so the same function object comes back and ``generate`` (which
    takes it as a static argument) compiles once. vocab_rows: the model's logits width if it
    is larger than the vocabulary (padding rows are never allowed). exclude_ids: text ids a
    caption may not contain besides bos, eos and pad (a tuple: hashable; e.g.
    :func:`text_special_ids` of the model's text tokenizer).
    """
    if kind not in KINDS:
        raise ValueError(f"answer kind {kind!r}: expected one of {', '.join(KINDS)}")
    V = vocab_rows or vocab.size
    P, K = vocab.num_parts, vocab.num_codes
    open_id, close_id = vocab.open(_TAG[kind]), vocab.close(_TAG[kind])
    eos = vocab.eos_id
    banned_ids = sorted(
        {int(i) for i in (eos, vocab.bos_id, vocab.pad_id, *exclude_ids) if i is not None}
    )
    banned = jnp.isin(jnp.arange(V), jnp.asarray(banned_ids, jnp.int32))[None, :]

    def body_mask(step, batch, aux):
        pos = step - 1  # index inside the span body
        lo_steps, hi_steps = min_steps, max_steps
        if aux is not None and "min_steps" in aux:
            # per-row bounds [B] (traced): one compilation serves prompts of any length asked
            lo_steps = aux["min_steps"][:, None]
            hi_steps = aux["max_steps"][:, None]
        if kind in ("motion", "state"):
            k = jnp.mod(pos, P)
            lo = vocab.motion_offset + k * K
            allowed = _range_mask(V, lo, lo + K)
            if kind == "motion":
                at_boundary = (k == 0) & (pos >= lo_steps * P)
                allowed = allowed & (pos < hi_steps * P) | (_one(V, close_id) & at_boundary)
                allowed = allowed | (_one(V, close_id) & (pos >= hi_steps * P))
            else:
                allowed = jnp.where(pos < P, allowed, _one(V, close_id))
        elif kind == "track":
            allowed = _range_mask(V, vocab.track_offset, vocab.track_offset + vocab.track_bins)
            # whole (x, y, z) triples, between min and max steps of them (per row when given)
            at_boundary = (jnp.mod(pos, 3) == 0) & (pos >= 3 * jnp.maximum(lo_steps, 1))
            allowed = allowed & (pos < 3 * hi_steps) | (_one(V, close_id) & at_boundary)
            allowed = allowed | (_one(V, close_id) & (pos >= 3 * hi_steps))
        elif kind == "time":
            lo = vocab.frames_offset if unit == "frames" else vocab.deciseconds_offset
            hi = lo + (vocab.max_frames + 1 if unit == "frames" else vocab.max_deciseconds + 1)
            allowed = jnp.where(pos == 0, _range_mask(V, lo, hi), _one(V, close_id))
        else:  # caption
            allowed = _range_mask(V, 0, vocab.text_size) & ~banned
            allowed = allowed & (pos < max_text) | (_one(V, close_id) & (pos >= 1))
        return jnp.broadcast_to(allowed, (batch, V))

    def logits_fn(logits, state: StepState):
        b = logits.shape[0]
        step = state.step
        first = jnp.broadcast_to(_one(V, open_id), (b, V))
        closed = state.last_token[:, None] == close_id
        allowed = jnp.where(step == 0, first, body_mask(step, b, state.aux))
        allowed = jnp.where(closed & (step > 0), jnp.broadcast_to(_one(V, eos), (b, V)), allowed)
        return jnp.where(allowed, logits, NEG)

    return logits_fn


def text_special_ids(text) -> tuple[int, ...]:
    """Ids of a text tokenizer that are never caption text: pad, bos, eos, unk and the
    tokens it marks special (control tokens such as ``<|im_start|>``), those it exposes."""
    ids = {getattr(text, k, None) for k in ("pad_id", "bos_id", "eos_id", "unk_id")}
    ids.update(getattr(text, "special_ids", ()))
    return tuple(sorted(int(i) for i in ids if i is not None))


def answer_kind(subtask_name: str) -> tuple[str, str]:
    """The grammar (kind, unit) of a subtask's answer."""
    family, variant = subtask_name.split("/")
    if family == "motion_to_track":
        return "track", "frames"
    if family == "motion_to_time":
        return "time", variant
    if family == "motion_to_caption":
        return "caption", "frames"
    if family == "motion_to_state":
        return "state", "frames"
    return "motion", "frames"
