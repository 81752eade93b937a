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
def _token_nll(params, cfg, tokens, targets, segment_ids):
    logits = lm_model.forward(params, cfg, tokens, None, segment_ids)
    return optax.softmax_cross_entropy_with_integer_labels(logits, targets)


def answer_token_nll(
    params,
    cfg,
    pairs: Sequence[tuple[np.ndarray, np.ndarray]],
    *,
    seq_len: int,
    batch_size: int = 32,
) -> list[np.ndarray]:
    """Loss of each answer token (nats), one array [len(answer)] per (prompt ids, answer ids)
    pair, one example per row (the layout of
    :class:`data_pipelines.instructions.PackedBatches`); one compiled shape."""
    out = []
    for lo in range(0, len(pairs), batch_size):
        chunk = pairs[lo : lo + batch_size]
        arrs = {k: np.zeros((batch_size, seq_len), np.int32) for k in ("t", "g", "s")}
        for r, (p, a) in enumerate(chunk):
            seq = np.concatenate([p, a])
            n = len(seq) - 1
            if n > seq_len:
                raise ValueError(f"an example of {n + 1} tokens exceeds seq_len {seq_len}")
            arrs["t"][r, :n], arrs["g"][r, :n], arrs["s"][r, :n] = seq[:-1], seq[1:], 1
        ce = np.asarray(_token_nll(params, cfg, arrs["t"], arrs["g"], arrs["s"]))
        for r, (p, a) in enumerate(chunk):
            out.append(ce[r, len(p) - 1 : len(p) - 1 + len(a)].astype(np.float64))
    return out


def answer_nll(
    params,
    cfg,
    pairs: Sequence[tuple[np.ndarray, np.ndarray]],
    *,
    seq_len: int,
    batch_size: int = 32,
) -> np.ndarray:
    """Mean answer-token loss of each (prompt ids, answer ids) pair (see
    :func:`answer_token_nll`)."""
    per_token = answer_token_nll(params, cfg, pairs, seq_len=seq_len, batch_size=batch_size)
    return np.asarray([t.mean() if len(t) else 0.0 for t in per_token])


# token-step bins of the answer's motion for ``gain_by_step``: [0, 1), [1, 2), [2, 4), ...
STEP_BINS = (0, 1, 2, 4, 8, 16)


def _by_part(vocab, answers, true_tok, swapped_tok) -> dict[str, list]:
    """Loss and gain of the answers' motion codes per part (position in the token step), and
    the gain per bin of token steps from the answer's start (:data:`STEP_BINS`)."""
    num_bins = len(STEP_BINS)
    loss = [[] for _ in range(vocab.num_parts)]
    gain = [[] for _ in range(vocab.num_parts)]
    by_step = [[] for _ in range(num_bins)]
    for a, t, w in zip(answers, true_tok, swapped_tok, strict=True):
        rel = np.asarray(a, np.int64) - vocab.motion_offset
        is_code = (rel >= 0) & (rel < vocab.num_parts * vocab.num_codes)
        part = np.where(is_code, rel // vocab.num_codes, -1)
        for k in range(vocab.num_parts):
            sel = part == k
            loss[k].append(t[sel])
            gain[k].append(w[sel] - t[sel])
        step = np.cumsum(is_code)[is_code] - 1  # codes in order -> their token step
        step //= vocab.num_parts
        b = np.searchsorted(np.asarray(STEP_BINS), step, side="right") - 1
        d = (w - t)[is_code]
        for i in range(num_bins):
            by_step[i].append(d[b == i])

    def mean(xs):
        x = np.concatenate(xs)
        return float(x.mean()) if len(x) else None

    return {"loss_by_part": [mean(x) for x in loss], "gain_by_part": [mean(x) for x in gain],
            "gain_by_step": [mean(x) for x in by_step], "step_bins": list(STEP_BINS)}  # fmt: skip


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
    nats / answer token), ``gain_lo`` / ``gain_hi`` (a 95% normal interval over the rows),
    ``examples``, ``gain_per_answer`` (the gain summed over each answer's tokens, mean over
    the rows: nats per example, what to compare between tokenizers whose answers differ in
    length) and ``answer_tokens`` (their mean length). A subtask no clip supports (too short,
    no captions, no body parts) is left out.

    Where the answers hold motion codes, also ``loss_by_part`` and ``gain_by_part``: the same
    over the codes of each position k of a token step (part k; None where there are none), i.e.
    whether the prompt is read on the step's first code, which only earlier steps predict, or
    on all of them; and ``gain_by_step``, the gain over the codes of each bin of token steps
    from the answer's start (bins start at ``step_bins``), i.e. whether the prompt matters
    only until the motion is under way.

    Clips longer than fits ``seq_len`` (an occluded motion in, the motion out) are cropped to
    their first steps, as ``hvla eval t2m`` crops them (training crops them at a random step,
    or captioned examples at the first with ``lm_train.caption_crop="start"``)."""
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
        true_tok = answer_token_nll(lm.params, lm.cfg, rows, seq_len=seq_len,
                                    batch_size=batch_size)  # fmt: skip
        swapped_tok = answer_token_nll(
            lm.params, lm.cfg, [(rows[j][0], rows[i][1]) for i, j in enumerate(perm)],
            seq_len=seq_len, batch_size=batch_size,
        )  # fmt: skip
        true = np.asarray([t.mean() for t in true_tok])
        swapped = np.asarray([t.mean() for t in swapped_tok])
        d = swapped - true
        per_answer = np.asarray([(w - t).sum() for t, w in zip(true_tok, swapped_tok, strict=True)])
        half = 1.96 * float(d.std(ddof=1)) / np.sqrt(len(d))
        out[name] = {
            "loss": float(true.mean()),
            "loss_swapped": float(swapped.mean()),
            "gain": float(d.mean()),
            "gain_lo": float(d.mean() - half),
            "gain_hi": float(d.mean() + half),
            "examples": len(rows),
            # nats per answer: comparable across tokenizers of different answer lengths
            "gain_per_answer": float(per_answer.mean()),
            "answer_tokens": float(np.mean([len(t) for t in true_tok])),
        }
        parts = _by_part(lm.vocab, [r[1] for r in rows], true_tok, swapped_tok)
        if any(v is not None for v in parts["loss_by_part"]):
            out[name].update(parts)
    return out
