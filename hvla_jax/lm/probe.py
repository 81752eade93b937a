"""How much a model reads each condition of its prompt: prompt-swap gains.

For one subtask, every held-out clip gives an example (prompt, answer); the answer's loss is
scored once after its own prompt and once after the prompt of another clip's example of the
same subtask (a derangement: no row keeps its own prompt). The gain, in nats per answer
token, is the swapped loss minus the true one: 0 when the model ignores the condition (it
answers as an unconditional motion model would), large when the answer follows from it.

    gains = prompt_gains(lm, clips, ["caption_to_motion/plain", "occlusion_to_motion/arms"])
    gains["caption_to_motion/plain"]["gain"]   # nats / answer token, with a 95% interval

Two clips of one motion family share most of a caption's meaning, so a caption's gain is a
lower bound on how much the model uses the text. Pure computation: the clips come in as
:class:`hvla_jax.tasks.TaskClip`; reading them is the caller's.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import jax
import numpy as np
import optax

from hvla_jax import tasks
from hvla_jax.lm import model as lm_model

# Conditions of each kind the seed's tasks use, probed by `hvla lm eval` unless told others.
DEFAULT_SUBTASKS = (
    "caption_to_motion/plain",
    "occlusion_to_motion/arms",
    "track_to_motion/root",
    "time_to_motion/frames",
    "state_to_motion/first",
    "motion_to_caption/plain",
)


def derangement(n: int, rng: np.random.Generator) -> np.ndarray:
    """A random permutation of range(n) with no fixed point (n >= 2)."""
    if n < 2:
        raise ValueError(f"a prompt swap needs at least 2 examples, got {n}")
    while True:
        p = rng.permutation(n)
        if not (p == np.arange(n)).any():
            return p


@functools.partial(jax.jit, static_argnums=(1,))
def _row_nll(params, cfg, tokens, targets, mask, segment_ids):
    logits = lm_model.forward(params, cfg, tokens, None, segment_ids)
    ce = optax.softmax_cross_entropy_with_integer_labels(logits, targets)
    return (ce * mask).sum(-1), mask.sum(-1)


def answer_nll(
    params,
    cfg,
    pairs: Sequence[tuple[np.ndarray, np.ndarray]],
    *,
    seq_len: int,
    batch_size: int = 32,
) -> np.ndarray:
    """Mean answer-token loss of each (prompt ids, answer ids) pair, one example per row (the
    layout of :class:`data_pipelines.instructions.PackedBatches`); one compiled shape."""
    out = []
    for lo in range(0, len(pairs), batch_size):
        chunk = pairs[lo : lo + batch_size]
        arrs = {k: np.zeros((batch_size, seq_len), np.int32) for k in ("t", "g", "s")}
        mask = np.zeros((batch_size, seq_len), np.float32)
        for r, (p, a) in enumerate(chunk):
            seq = np.concatenate([p, a])
            n = len(seq) - 1
            if n > seq_len:
                raise ValueError(f"an example of {n + 1} tokens exceeds seq_len {seq_len}")
            arrs["t"][r, :n], arrs["g"][r, :n], arrs["s"][r, :n] = seq[:-1], seq[1:], 1
            mask[r, len(p) - 1 : n] = 1
        s, c = _row_nll(params, cfg, arrs["t"], arrs["g"], mask, arrs["s"])
        out.append(np.asarray(s)[: len(chunk)] / np.maximum(np.asarray(c)[: len(chunk)], 1))
    return np.concatenate(out) if out else np.zeros(0)


def prompt_gains(
    lm,
    clips: Sequence[tasks.TaskClip],
    subtasks: Sequence[str] = DEFAULT_SUBTASKS,
    *,
    seed: int = 0,
    seq_len: int = 384,
    batch_size: int = 32,
) -> dict[str, dict[str, float]]:
    """Per subtask: ``loss`` (true prompts), ``loss_swapped``, ``gain`` (their difference,
    nats / answer token), ``gain_lo`` / ``gain_hi`` (a 95% normal interval over the rows) and
    ``examples``. A subtask no clip supports (too short, no captions, no body parts) is left out.

    Clips longer than fits ``seq_len`` (an occluded motion in, the motion out) are cropped to
    their first steps, as training crops them."""
    num_parts = lm.vocab.num_parts
    max_steps = max(1, (seq_len - 96) // (2 * num_parts + 3))
    clips = [tasks.crop(c, 0, max_steps) if c.steps > max_steps else c for c in clips]
    out = {}
    for name in subtasks:
        sub = tasks.get_subtask(name)
        rng = np.random.default_rng([seed, len(out)])
        rows = [
            tasks.tokenize_example(sub.make(c, rng), lm.vocab, lm.text)
            for c in clips
            if sub.supports(c)
        ]
        rows = [r for r in rows if len(r[0]) + len(r[1]) <= seq_len + 1]
        if len(rows) < 2:
            continue
        perm = derangement(len(rows), rng)
        true = answer_nll(lm.params, lm.cfg, rows, seq_len=seq_len, batch_size=batch_size)
        swapped = answer_nll(
            lm.params, lm.cfg, [(rows[j][0], rows[i][1]) for i, j in enumerate(perm)],
            seq_len=seq_len, batch_size=batch_size,
        )  # fmt: skip
        d = swapped - true
        half = 1.96 * float(d.std(ddof=1)) / np.sqrt(len(d))
        out[name] = {
            "loss": float(true.mean()),
            "loss_swapped": float(swapped.mean()),
            "gain": float(d.mean()),
            "gain_lo": float(d.mean() - half),
            "gain_hi": float(d.mean() + half),
            "examples": len(rows),
        }
    return out
