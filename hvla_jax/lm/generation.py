"""Answers from prompts with the answer grammar enforced: motion tokens, tracks, times, captions.

    lm = load_lm("runs/lm")
    tokens = generate_motion(lm, "a person waves with the right hand", rng)  # [T', 5]
    joints = tokenizer.api.decode(motion_tokenizer, tokens)

A prompt is a list of segments (text and spans, as :mod:`hvla_jax.tasks` builds them) or a
plain caption, which is wrapped in the first caption-to-motion phrasing.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from hvla_jax import tasks
from hvla_jax.lm import decode, grammar


def caption_prompt(caption: str) -> tuple:
    """The segments of a text-to-motion request for ``caption``."""
    return (*tasks.get_subtask("caption_to_motion/plain").templates[0].split("<Caption>")[:1],
            tasks.caption_span(caption))  # fmt: skip


def prompt_ids(lm, segments) -> np.ndarray:
    v = lm.vocab
    return np.asarray(
        [v.bos_id, *tasks.render_segments(segments, v, lm.text), v.answer_id], np.int32
    )


def _bucket(n: int, size: int = 32) -> int:
    return -(-n // size) * size


def _check_context(lm, context) -> None:
    needs = getattr(lm, "apply_fn", None) is not None
    if needs != (context is not None):
        raise ValueError(
            "context: a vision-adapted model needs its visual tokens (an image)"
            if needs
            else "context: this language model takes no image; use a vision adapter"
        )


def _with_twins(lm, prompts, guidance, uncond_prompts, context, uncond_context):
    """Prompt ids (and context rows) for ``guidance``: the prompts alone at w = 1, else the
    prompts then their unconditional twins (``uncond_prompts``, default the prompts with their
    captions emptied; ``uncond_context``, default the same context)."""
    ids = [prompt_ids(lm, p) for p in prompts]
    if guidance == 1.0:
        return ids, context
    if guidance < 0:
        raise ValueError(f"guidance {guidance}: expected a weight of at least 0 (1 = off)")
    twins = (
        [tasks.without_caption(p) for p in prompts] if uncond_prompts is None else uncond_prompts
    )
    if len(twins) != len(prompts):
        raise ValueError(f"uncond_prompts: {len(twins)} prompts for {len(prompts)}")
    ids += [prompt_ids(lm, p) for p in twins]
    if context is not None:
        other = context if uncond_context is None else uncond_context
        axis = getattr(lm, "context_batch_axis", 0)  # where the context's rows are
        context = jax.tree.map(lambda a, b: jnp.concatenate([a, b], axis), context, other)
    return ids, context


def _check_steps(kind: str, min_steps, max_steps) -> None:
    """ValueError unless a motion or track answer's bounds are integers with 1 <= min_steps
    <= max_steps: the grammar forced a close at max_steps whatever min_steps
    asked, min_steps 0 let an answer close empty and max_steps < 0 failed inside XLA."""
    if kind not in grammar.KINDS:
        raise ValueError(f"answer kind {kind!r}: expected one of {', '.join(grammar.KINDS)}")
    if kind not in ("motion", "track"):
        return
    ok = all(isinstance(n, (int, np.integer)) and not isinstance(n, bool)
             for n in (min_steps, max_steps))  # fmt: skip
    if not ok or not 1 <= min_steps <= max_steps:
        raise ValueError(
            f"min_steps {min_steps!r}, max_steps {max_steps!r}: expected integers with "
            f"1 <= min_steps <= max_steps"
        )


def _check_length(lm, lengths: np.ndarray, max_new: int) -> None:
    """The longest prompt and the answer must fit the model's positions (the bucketed batch
    width only sizes the cache: a prompt that fits is not refused for its padding)."""
    n = int(np.max(lengths))
    if n + max_new > lm.cfg.max_len:
        raise ValueError(
            f"prompt ({n}) + answer ({max_new}) tokens exceed lm.max_len {lm.cfg.max_len}"
        )


def _advance_to(lm, state, until: int, plain: dict, guided: dict, drop_at: int | None):
    """``decode.advance`` to ``until`` tokens with the ``guided`` options; when the way passes
    ``drop_at`` (None: never), the twins are dropped there and the rest runs with ``plain``
    (unguided, half the rows). -> (state, the options now in use, drop_at still ahead)."""
    if drop_at is not None and until >= drop_at:
        state = decode.advance(lm.params, lm.cfg, state, jnp.int32(drop_at), **guided)
        state = decode.drop_twins(state, getattr(lm, "context_batch_axis", 0))
        guided, drop_at = plain, None
    return decode.advance(lm.params, lm.cfg, state, jnp.int32(until), **guided), guided, drop_at


def _padded(lm, ids: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Prompts right-padded to a bucketed common length: (batch [B, T], lengths [B])."""
    t = _bucket(max(len(x) for x in ids))
    batch = np.full((len(ids), t), lm.vocab.pad_id, np.int32)
    for i, x in enumerate(ids):
        batch[i, : len(x)] = x
    return batch, np.asarray([len(x) for x in ids], np.int32)


def generate_answers(
    lm,
    prompts: Sequence[Sequence],
    rng: jax.Array,
    *,
    kind: str = "motion",
    unit: str = "frames",
    max_steps: int = 50,
    min_steps: int = 1,
    temperature: float = 1.0,
    top_k: int = 0,
    top_p: float = 1.0,
    row_min_steps: Sequence[int] | None = None,
    row_max_steps: Sequence[int] | None = None,
    context=None,
    guidance: float = 1.0,
    uncond_prompts: Sequence[Sequence] | None = None,
    uncond_context=None,
    guidance_steps: int = 0,
) -> list[np.ndarray]:
    """Answer ids (span tags included, eos excluded) for each prompt; one jitted program
    (prompts padded to a bucketed common length).

    row_min_steps / row_max_steps: per-prompt motion length bounds in token steps (each at
    most ``max_steps``, which sizes the program); one compilation serves any mix of them.

    A model with an extra input (the vision adapter's :class:`~hvla_jax.vision.runner.VisionLM`)
    carries its ``apply_fn``; ``context`` is that input, one row per prompt (its
    ``visual_tokens(images)``).

    guidance: classifier-free guidance weight w (:mod:`hvla_jax.lm.decode`; 1 = off). Each
    prompt gets an unconditional twin, ``uncond_prompts`` (default: the prompt with its captions
    emptied, i.e. guidance on the caption) with ``uncond_context`` (default: the same context;
    a blank image's visual tokens guide on the image), and tokens are sampled from
    ``log p_u + w (log p_c - log p_u)``: twice the decoding work. guidance_steps: guide only
    the answer's first this many token steps (its open tag and their codes), then sample at
    w = 1; 0 guides it all (the prompt is read mostly in the first steps: RESULTS.md, "Where in
    the answer the prompt is read")."""
    decode.check_sampling(temperature, top_k, top_p)
    _check_steps(kind, min_steps, max_steps)
    _check_context(lm, context)
    ids, context = _with_twins(lm, prompts, guidance, uncond_prompts, context, uncond_context)
    batch, lengths = _padded(lm, ids)
    P = lm.vocab.num_parts
    body = {"motion": P * max_steps + 1, "state": P + 1, "track": 3 * max_steps + 1, "time": 2,
            "caption": 47}[kind]  # fmt: skip
    max_new = body + 2  # open tag, body + close, eos
    aux = None
    if row_min_steps is not None or row_max_steps is not None:
        lo = np.asarray(
            row_min_steps if row_min_steps is not None else [min_steps] * len(prompts), np.int32
        )
        hi = np.asarray(
            row_max_steps if row_max_steps is not None else [max_steps] * len(prompts), np.int32
        )
        if (
            lo.shape != (len(prompts),)
            or hi.shape != (len(prompts),)
            or (hi > max_steps).any()
            or (lo > hi).any()
            or (lo < 1).any()
        ):
            raise ValueError(
                "row_min_steps/row_max_steps: one bound per prompt, 1 <= min <= max <= max_steps"
            )
        aux = {"min_steps": jnp.asarray(lo), "max_steps": jnp.asarray(hi)}
    fn = grammar.make_logits_fn(
        lm.vocab, kind, unit=unit, min_steps=min_steps, max_steps=max_steps, max_text=46,
        vocab_rows=lm.cfg.vocab_size, exclude_ids=grammar.text_special_ids(lm.text),
    )  # fmt: skip
    _check_length(lm, lengths, max_new)
    opts = dict(max_new_tokens=max_new, eos_ids=(lm.vocab.eos_id,), temperature=float(temperature),
                top_k=int(top_k), top_p=float(top_p), logits_fn=fn, pad_id=lm.vocab.pad_id,
                apply_fn=getattr(lm, "apply_fn", None))  # fmt: skip
    gt = guidance_tokens(lm, kind, guidance_steps)
    batch, lengths = jnp.asarray(batch), jnp.asarray(lengths)
    if guidance != 1.0 and 0 < gt < max_new:
        # guided for the first gt tokens; then the twins are dropped and the rest costs what
        # unguided decoding does (the same tokens as decode.generate with guidance_tokens=gt)
        guided = dict(opts, guidance=float(guidance))
        state = decode.start(lm.params, lm.cfg, batch, lengths, rng, logits_aux=aux,
                             context=context, **guided)  # fmt: skip
        state, _, _ = _advance_to(lm, state, max_new, opts, guided, gt)
        out = decode.finish(state, opts["eos_ids"])
        out = out.replace(num_tokens=jnp.where(out.done, out.num_tokens, max_new))
    else:
        out = decode.generate(lm.params, lm.cfg, batch, lengths, rng, logits_aux=aux,
                              context=context, guidance=float(guidance), **opts)  # fmt: skip
    toks, num = np.asarray(out.tokens), np.asarray(out.num_tokens)
    res = []
    for row in range(len(prompts)):
        a = toks[row, : num[row]]
        res.append(a[:-1] if len(a) and a[-1] == lm.vocab.eos_id else a)
    return res


def guidance_tokens(lm, kind: str, guidance_steps: int) -> int:
    """How many answer tokens the first ``guidance_steps`` token steps of a ``kind`` answer
    take, its open tag included; 0 stays 0 (every token guided)."""
    steps = int(guidance_steps)
    if steps < 0:
        raise ValueError(f"guidance_steps {guidance_steps}: expected >= 0 (0 = every step)")
    if steps == 0:
        return 0
    per_step = {"motion": lm.vocab.num_parts, "track": 3}.get(kind)
    if per_step is None:
        raise ValueError(f"guidance_steps: only motion and track answers have token steps, "
                         f"not {kind!r}")  # fmt: skip
    return 1 + per_step * steps


def answer_to_motion(lm, answer: np.ndarray) -> np.ndarray:
    """``<Motion> codes </Motion>`` ids -> tokens [T', P] (an unclosed span keeps whole steps)."""
    v = lm.vocab
    a = np.asarray(answer)
    if not len(a) or a[0] not in (v.open("Motion"), v.open("State")):
        raise ValueError("answer does not start with a motion span")
    body = a[1:]
    if len(body) and body[-1] in (v.close("Motion"), v.close("State")):
        body = body[:-1]
    return v.ids_to_motion(body)


def generate_motion(
    lm,
    prompt: str | Sequence,
    rng: jax.Array,
    *,
    num: int = 1,
    max_steps: int = 50,
    min_steps: int = 1,
    temperature: float = 1.0,
    top_k: int = 0,
    top_p: float = 1.0,
    context=None,
    guidance: float = 1.0,
    guidance_steps: int = 0,
) -> np.ndarray | list[np.ndarray]:
    """Motion tokens [T', P] for a caption or prompt segments (a list of ``num`` when num > 1).
    context: the model's extra input for the ``num`` rows (e.g. a vision model's
    ``visual_tokens`` of ``num`` images). guidance / guidance_steps: caption guidance
    (:func:`generate_answers`)."""
    segments = caption_prompt(prompt) if isinstance(prompt, str) else tuple(prompt)
    answers = generate_answers(
        lm, [segments] * num, rng, kind="motion", max_steps=max_steps, min_steps=min_steps,
        temperature=temperature, top_k=top_k, top_p=top_p, context=context, guidance=guidance,
        guidance_steps=guidance_steps,
    )  # fmt: skip
    motions = [answer_to_motion(lm, a) for a in answers]
    return motions[0] if num == 1 else motions


def answer_to_text(lm, answer: np.ndarray) -> str:
    """A caption span's text."""
    v = lm.vocab
    a = [int(i) for i in answer if i < v.text_size]
    return lm.text.decode(a)


def stream_motion(
    lm,
    prompt: str | Sequence,
    rng: jax.Array,
    *,
    chunk_steps: int = 5,
    max_steps: int = 50,
    min_steps: int = 1,
    temperature: float = 1.0,
    top_k: int = 0,
    top_p: float = 1.0,
    context=None,
    guidance: float = 1.0,
    uncond_prompt: Sequence | None = None,
    uncond_context=None,
    guidance_steps: int = 0,
):
    """Motion tokens as they are generated: yields [n, P] arrays of newly completed token
    steps, ``chunk_steps`` at a time (the last chunk may be shorter), for one prompt.

    The same tokens as :func:`generate_motion` with the same key (one KV cache carried from
    chunk to chunk, :func:`hvla_jax.lm.decode.start` / ``advance``); each chunk is one call of
    a program compiled once (twice with ``guidance_steps``: the twin is dropped once its
    guided steps are done, as :func:`generate_answers` drops it). guidance / uncond_prompt /
    uncond_context / guidance_steps: as :func:`generate_answers` (one twin).
    """
    decode.check_sampling(temperature, top_k, top_p)
    _check_steps("motion", min_steps, max_steps)
    if isinstance(chunk_steps, bool) or not isinstance(chunk_steps, (int, np.integer)) \
            or chunk_steps < 1:  # fmt: skip
        # 0 or less never moved the decoding on: the stream looped forever
        raise ValueError(f"chunk_steps {chunk_steps!r}: expected an integer >= 1")
    segments = caption_prompt(prompt) if isinstance(prompt, str) else tuple(prompt)
    _check_context(lm, context)
    twins = None if uncond_prompt is None else [tuple(uncond_prompt)]
    ids, context = _with_twins(lm, [segments], guidance, twins, context, uncond_context)
    batch, lengths = _padded(lm, ids)
    P = lm.vocab.num_parts
    max_new = P * max_steps + 3
    _check_length(lm, lengths, max_new)
    fn = grammar.make_logits_fn(
        lm.vocab, "motion", unit="frames", min_steps=min_steps, max_steps=max_steps, max_text=46,
        vocab_rows=lm.cfg.vocab_size,
    )  # fmt: skip
    opts = dict(max_new_tokens=max_new, eos_ids=(lm.vocab.eos_id,), temperature=float(temperature),
                top_k=int(top_k), top_p=float(top_p), logits_fn=fn, pad_id=lm.vocab.pad_id,
                apply_fn=getattr(lm, "apply_fn", None))  # fmt: skip
    gt = guidance_tokens(lm, "motion", guidance_steps)
    # guided for the first gt tokens, then without the twin (half the work per token), as
    # generate_motion: the same tokens
    drop_at = gt if float(guidance) != 1.0 and 0 < gt < max_new else None
    now = dict(opts, guidance=float(guidance), guidance_tokens=gt)
    state = decode.start(lm.params, lm.cfg, jnp.asarray(batch), jnp.asarray(lengths), rng,
                         context=context, **now)  # fmt: skip
    sent = 0
    until = 1 + P * chunk_steps  # the open tag, then whole token steps
    while True:
        state, now, drop_at = _advance_to(lm, state, until, opts, now, drop_at)
        step, done = int(state.step), bool(state.done[0])
        toks = np.asarray(state.tokens[0, :step])
        body = toks[1:]
        if done or step >= max_new:  # close tag and eos, or the budget
            body = body[np.isin(body, [lm.vocab.close("Motion"), lm.vocab.eos_id], invert=True)]
        full = len(body) // P
        if full > sent:
            yield lm.vocab.ids_to_motion(body[: full * P])[sent:full]
            sent = full
        if done or step >= max_new:
            return
        until = step + P * chunk_steps


def _same_right(kernel: int, dilation: int = 1) -> int:
    """Frames a stride-1 "SAME" convolution reads to the right of its output frame (the pad
    split of :class:`hvla_jax.tokenizer.model.StreamConv` and of lax: left span // 2)."""
    span = dilation * (kernel - 1)
    return span - span // 2


def _decoder_reach(cfg, frame: int) -> int:
    """The last token step that output ``frame`` of :class:`~hvla_jax.tokenizer.model.StreamDecoder`
    reads (frames and steps counted from 0; shift-invariant: frame + fpt reaches one step
    more). Walks the decoder backwards: conv_out, conv_mid (k 3), then per level up_i (k 3),
    the nearest-neighbour repeat (frame j reads j // 2), the residual stack (k 3 at each
    dilation, then k 1); conv_in (k 3) and the cross-part context (k 1)."""
    res = sum(_same_right(3, cfg.dilation_growth**i) + _same_right(1) for i in range(cfg.depth))
    pos = frame + _same_right(3) + _same_right(3)  # conv_out, conv_mid
    for _ in range(cfg.down_t):
        pos += _same_right(3)  # up_i
        pos //= 2  # jnp.repeat(h, 2): output j is input j // 2
        pos += res  # res_i
    return pos + _same_right(3) + _same_right(1)  # conv_in, context


def decoder_lookahead_frames(cfg) -> int:
    """How many frames at the end of a decode of n token steps later tokens can still change
    (for n at least the look-ahead; fewer steps leave at least as many final frames as this
    counts): frames ``[0, n * fpt - lookahead)`` of a prefix decode equal the decode of any
    longer sequence. cfg: a :class:`~hvla_jax.config.TokenizerConfig`.

    Exact for the decoder of :mod:`hvla_jax.tokenizer.model` (tests/test_streaming_margin.py
    checks it against prefix decodes): the shipped tokenizer (down_t 2, depth 2, dilation
    growth 3) looks 33 frames, 8.25 token steps, ahead."""
    return sum(_decoder_reach(cfg, r) for r in range(cfg.frames_per_token))


def stream_joints(tokenizer, chunks, *, margin_steps: int | None = None, bucket_steps: int = 16):
    """15-joint frames from streamed motion tokens: yields [n, 15, 3] arrays of frames that
    later tokens will not change. Each chunk re-decodes every token so far and hands out the
    frames older than the decoder's look-ahead (:func:`decoder_lookahead_frames` of the
    tokenizer's config: the frames whose receptive field lies within the tokens so far); the
    rest follows at the end. Concatenated, the frames equal ``api.decode`` of the whole answer
    (up to float rounding), whatever the chunk sizes.

    Time to the first frame: nothing comes out until the tokens so far reach past the
    look-ahead: for the shipped tokenizer (33 frames, 8.25 token steps) the first frames
    come with the chunk that completes token step 9 (chunks of 1 step: the first 3 frames
    after 9 steps; chunks of 5: the first 7 after 10 steps, where a 2-step margin gave 12
    after 5); a motion shorter than that comes whole at the end of the stream.

    margin_steps: an override: hold back this many whole token steps instead (None: the
      decoder's exact look-ahead). Fewer than ``decoder_lookahead_frames / fpt`` hands frames
      out sooner but they differ from the full decode near each chunk's edge.
    bucket_steps: the tokens so far are decoded padded (their last step repeated) to a
      multiple of this many steps, so a 50-step stream compiles the decoder for 4 lengths,
      not one per chunk (what made a first streamed run take minutes); 1: exact lengths. The
      padding lies past the frames handed out, beyond their receptive field. The last
      decode, at the end of the stream, is never padded."""
    from hvla_jax.tokenizer import api

    if bucket_steps < 1:
        raise ValueError(f"bucket_steps {bucket_steps}: expected at least 1")
    fpt = tokenizer.frames_per_token
    if margin_steps is None:
        held = decoder_lookahead_frames(tokenizer.cfg)
    elif margin_steps < 0:
        raise ValueError(f"margin_steps {margin_steps}: expected at least 0 (or None)")
    else:
        held = int(margin_steps) * fpt
    tokens = np.zeros((0, tokenizer.codebook.shape[0]), np.int32)
    sent = 0
    for chunk in chunks:
        tokens = np.concatenate([tokens, np.asarray(chunk, np.int32)])
        final = max(0, len(tokens) * fpt - held)
        if final > sent:
            padded = np.pad(tokens, [(0, (-len(tokens)) % bucket_steps), (0, 0)], mode="edge")
            frames = api.decode(tokenizer, padded)
            yield frames[sent:final]
            sent = final
    if len(tokens):
        frames = api.decode(tokenizer, tokens)
        if len(frames) > sent:
            yield frames[sent:]
