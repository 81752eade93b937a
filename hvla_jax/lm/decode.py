"""Autoregressive decoding with an explicit fixed-length KV cache (MaxText / Flax Gemma shape).

The cache is a plain pytree, one entry per layer stacked on a leading L axis (the layers are
scanned)::

    {'k': [L, B, S, K, H], 'v': [L, B, S, K, H], 'end_index': [L, B] int32}

Slot j of row b holds position j of that row's sequence; ``end_index[:, b]`` is the first free
slot. Rows may have prompts of different lengths: prompts are right-padded, :func:`prefill`
writes all T slots and then sets ``end_index`` to each row's true length, so the first decoded
token overwrites the first pad slot, and the cached-attention mask (slot <= position) never
lets a query see a pad.

:func:`generate` is one jitted program: a prefill, then a ``lax.while_loop`` of single-token
steps that stops when every row has emitted an EOS id or ``max_new_tokens`` were produced.
``logits_fn(logits, StepState) -> logits`` runs before every sampling step: the hook for
constrained decoding (e.g. letting position k of a motion frame emit only part k's codes).

**Guidance** (``guidance`` w != 1, classifier-free guidance as Sanchez et al. 2023 apply it to
language models): the batch holds 2B rows, rows [0, B) the prompts and rows [B, 2B) the same
prompts without their condition (e.g. the caption emptied). Each step samples from
``log p_u + w (log p_c - log p_u)`` for the B rows and feeds the same token to both halves, so
w = 1 is plain sampling and w > 1 makes the answer depend more on what the two prompts differ
in. ``logits_fn``, ``logits_aux`` and the outputs are the B conditional rows'.

``apply_fn(params, cfg, tokens, cache, prefill, context) -> (logits, cache)`` is the model
(default :func:`lm_apply`, the language model alone); a model conditioned on something else
(the vision adapter, :mod:`hvla_jax.vision.model`) passes its own and that condition as
``context``, a pytree of arrays computed once before decoding (e.g. the visual tokens).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hvla_jax.config import LMConfig
from hvla_jax.lm.model import Cache, Transformer


def init_cache(cfg: LMConfig, batch: int, max_len: int | None = None, dtype: Any = None) -> Cache:
    """An empty cache of ``max_len`` (default ``cfg.max_len``) slots per row, in cfg.dtype."""
    s = max_len or cfg.max_len
    shape = (cfg.n_layers, batch, s, cfg.n_kv_heads, cfg.dim_per_head)
    dt = jnp.dtype(dtype or cfg.dtype)
    return {
        "k": jnp.zeros(shape, dt),
        "v": jnp.zeros(shape, dt),
        "end_index": jnp.zeros((cfg.n_layers, batch), jnp.int32),
    }


def lm_apply(
    params: Any, cfg: LMConfig, tokens: jax.Array, cache: Cache, prefill: bool, context: Any
) -> tuple[jax.Array, Cache]:
    """The language model alone (``context`` unused): the default ``apply_fn``."""
    del context
    return Transformer(cfg).apply({"params": params}, tokens, cache=cache, prefill=prefill)


ApplyFn = Callable[[Any, LMConfig, jax.Array, Cache, bool, Any], tuple[jax.Array, Cache]]


def check_lengths(lengths, prompt_shape) -> None:
    """Raise ValueError unless ``lengths`` is [B] with each length in [1, T] for right-padded
    prompts of ``prompt_shape`` (B, T): a length of 0 or past T would read another position's
    logits (a gather index wraps or is clamped under jit) and decode from the wrong token.
    Traced lengths (inside a caller's jit) cannot be checked here and pass."""
    try:
        lengths = np.asarray(lengths)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return  # traced (no `jax.core.Tracer` test: that name is not public in every jax)
    b, t = (int(n) for n in prompt_shape)
    if lengths.shape != (b,):
        raise ValueError(
            f"lengths: expected shape ({b},) (one per prompt row), got {lengths.shape}"
        )
    if b and (lengths.min() < 1 or lengths.max() > t):
        bad = int(np.flatnonzero((lengths < 1) | (lengths > t))[0])
        raise ValueError(
            f"lengths[{bad}] = {int(lengths[bad])}: expected a prompt length in [1, {t}] "
            f"(the padded prompts' width)"
        )


def prefill(
    params: Any,
    cfg: LMConfig,
    tokens: jax.Array,
    lengths: jax.Array,
    cache: Cache,
    apply_fn: ApplyFn = lm_apply,
    context: Any = None,
) -> tuple[jax.Array, Cache]:
    """Run the prompts into an empty cache.

    tokens [B, T] right-padded prompts; lengths [B] int32 (1 <= length <= T).
    Returns (logits of each row's last prompt token [B, V] float32, cache with end_index = lengths).
    """
    check_lengths(lengths, tokens.shape)
    logits, cache = apply_fn(params, cfg, tokens, cache, True, context)
    lengths = lengths.astype(jnp.int32)
    last = jnp.take_along_axis(logits, (lengths - 1)[:, None, None], axis=1)[:, 0]
    cache = dict(cache, end_index=jnp.broadcast_to(lengths, cache["end_index"].shape))
    return last, cache


def decode_step(
    params: Any,
    cfg: LMConfig,
    tokens: jax.Array,
    cache: Cache,
    apply_fn: ApplyFn = lm_apply,
    context: Any = None,
) -> tuple[jax.Array, Cache]:
    """One token per row at position ``end_index``. tokens [B] -> (logits [B, V], cache)."""
    logits, cache = apply_fn(params, cfg, tokens[:, None], cache, False, context)
    return logits[:, 0], cache


@struct.dataclass
class StepState:
    """What ``logits_fn`` sees before sampling the token of generation step ``step``.

    step: [] int32, index of the token about to be sampled (0 = first new token).
    positions: [B] int32, the sequence position that token will take.
    last_token: [B] int32, the previous token (the last prompt token at step 0).
    tokens: [B, max_new_tokens] int32, tokens generated so far (pad_id beyond ``step``).
    done: [B] bool, rows that already emitted an EOS id.
    aux: whatever ``generate`` was given as ``logits_aux`` (traced arrays, e.g. per-row length
      bounds), so a constraint can vary by row without a recompilation.
    """

    step: jax.Array
    positions: jax.Array
    last_token: jax.Array
    tokens: jax.Array
    done: jax.Array
    aux: Any = None


@struct.dataclass
class GenerateOutput:
    """tokens [B, max_new_tokens] (pad_id after a row's EOS); num_tokens [B] (EOS included);
    done [B] (row emitted an EOS id)."""

    tokens: jax.Array
    num_tokens: jax.Array
    done: jax.Array


MASKED_LOGIT = -1e8
"""A logit at or below this is a masked token for :func:`sample_logits` (the grammar writes
-1e9): it is never sampled, whatever the temperature."""


def check_sampling(temperature: float, top_k: int, top_p: float) -> None:
    """Raise ValueError naming the sampling argument that is out of range: temperature a
    finite number >= 0 (0 = greedy), top_k an integer >= 0 (0 = all), 0 < top_p <= 1."""
    import math
    import numbers

    if not (isinstance(temperature, numbers.Real) and math.isfinite(temperature)
            and temperature >= 0):  # fmt: skip
        raise ValueError(f"temperature {temperature!r}: expected a finite number >= 0 (0 = greedy)")
    if isinstance(top_k, bool) or not isinstance(top_k, numbers.Integral) or top_k < 0:
        raise ValueError(f"top_k {top_k!r}: expected an integer >= 0 (0 = all tokens)")
    if not (isinstance(top_p, numbers.Real) and 0 < top_p <= 1):
        raise ValueError(f"top_p {top_p!r}: expected a probability in (0, 1] (1 = all tokens)")


def sample_logits(
    logits: jax.Array, rng: jax.Array, temperature: float = 0.0, top_k: int = 0, top_p: float = 1.0
) -> jax.Array:
    """Greedy (temperature 0) or temperature sampling among the top_k (0 = all; more than V
    is all) and within the smallest set of tokens whose probability reaches top_p (nucleus;
    1.0 = all; the most likely token always stays). [B, V] -> [B]. Arguments out of range:
    ValueError (:func:`check_sampling`)."""
    check_sampling(temperature, top_k, top_p)
    # float32 whatever the model computes in: bf16 logits hold 8 bits of mantissa, so dividing
    # by a temperature and the softmax inside the sampling would round the probabilities
    logits = logits.astype(jnp.float32)
    if temperature == 0.0:
        return jnp.argmax(logits, axis=-1).astype(jnp.int32)
    # a masked logit (the grammar writes -1e9) stays out at any temperature: divided by a
    # large one it would come back within reach of the allowed tokens
    logits = jnp.where(logits <= MASKED_LOGIT, -jnp.inf, logits / temperature)
    if 0 < top_k < logits.shape[-1]:
        kth = jax.lax.top_k(logits, int(top_k))[0][..., -1:]
        logits = jnp.where(logits < kth, -jnp.inf, logits)
    if top_p < 1.0:
        order = jnp.argsort(-logits, axis=-1)
        sorted_logits = jnp.take_along_axis(logits, order, axis=-1)
        probs = jax.nn.softmax(sorted_logits, axis=-1)
        # keep a token if the mass before it is below top_p; the most likely one always stays
        # (rounding in the cumulative sum cannot drop it)
        keep_sorted = jnp.cumsum(probs, axis=-1) - probs < top_p
        keep_sorted = keep_sorted.at[..., 0].set(True)
        keep = (
            jnp.zeros_like(keep_sorted)
            .at[jnp.arange(logits.shape[0])[:, None], order]
            .set(keep_sorted)
        )
        logits = jnp.where(keep, logits, -jnp.inf)
    return jax.random.categorical(rng, logits, axis=-1).astype(jnp.int32)


LogitsFn = Callable[[jax.Array, StepState], jax.Array]


_STATIC = ("cfg", "max_new_tokens", "eos_ids", "temperature", "top_k", "top_p", "logits_fn",
           "cache_len", "pad_id", "apply_fn", "guidance", "guidance_tokens")  # fmt: skip


def guided_logits(logits: jax.Array, guidance: float | jax.Array) -> jax.Array:
    """[2B, V] logits (conditional rows, then unconditional) -> [B, V] guided log-probabilities
    ``log p_u + w (log p_c - log p_u)`` (w = guidance; w = 1 gives the conditional rows')."""
    lp = jax.nn.log_softmax(logits.astype(jnp.float32), axis=-1)
    b = lp.shape[0] // 2
    cond, uncond = lp[:b], lp[b:]
    return uncond + guidance * (cond - uncond)


def _check_guided_batch(rows: int, guidance: float) -> None:
    if guidance != 1.0 and rows % 2:
        raise ValueError(
            f"guidance {guidance}: the batch needs 2B rows (prompts, then the same prompts "
            f"without their condition); got {rows}"
        )


@struct.dataclass
class DecodeState:
    """Where a generation stands between calls of :func:`advance` (a pytree of arrays).

    step: tokens sampled so far; logits [B, V]: the next token's; cache: the KV cache;
    last [B]: the last token; tokens [B, max_new_tokens]; done [B]; rng; aux: logits_aux;
    context: the model's extra input.
    """

    step: jax.Array
    logits: jax.Array
    cache: Any
    last: jax.Array
    tokens: jax.Array
    done: jax.Array
    rng: jax.Array
    aux: Any = None
    context: Any = None


@functools.partial(jax.jit, static_argnames=_STATIC)
def start(
    params: Any,
    cfg: LMConfig,
    prompt: jax.Array,
    lengths: jax.Array,
    rng: jax.Array,
    *,
    max_new_tokens: int,
    eos_ids: Sequence[int] = (),
    temperature: float = 0.0,
    top_k: int = 0,
    top_p: float = 1.0,
    logits_fn: LogitsFn | None = None,
    cache_len: int | None = None,
    pad_id: int = 0,
    logits_aux: Any = None,
    apply_fn: ApplyFn | None = None,
    context: Any = None,
    guidance: float = 1.0,
    guidance_tokens: int = 0,
) -> DecodeState:
    """Prefill the prompts: the state :func:`advance` continues from (arguments as
    :func:`generate`; the sampling ones only fix the signature :func:`advance` must repeat)."""
    check_sampling(temperature, top_k, top_p)
    del eos_ids, temperature, top_k, top_p, logits_fn, guidance_tokens
    apply_fn = apply_fn or lm_apply
    b, t = prompt.shape
    _check_guided_batch(b, guidance)
    s = cache_len or t + max_new_tokens
    if s < t + max_new_tokens:
        raise ValueError(f"cache_len {s} < prompt length {t} + max_new_tokens {max_new_tokens}")
    lengths = lengths.astype(jnp.int32)
    logits, cache = prefill(params, cfg, prompt, lengths, init_cache(cfg, b, s), apply_fn, context)
    last = jnp.take_along_axis(prompt, (lengths - 1)[:, None], axis=1)[:, 0].astype(jnp.int32)
    return DecodeState(
        step=jnp.int32(0), logits=logits, cache=cache, last=last,
        tokens=jnp.full((b, max_new_tokens), pad_id, jnp.int32), done=jnp.zeros((b,), bool),
        rng=rng, aux=logits_aux, context=context,
    )  # fmt: skip


_start_jit = start


@functools.wraps(_start_jit)
def start(params, cfg, prompt, lengths, rng, **kwargs) -> DecodeState:
    check_lengths(lengths, jnp.shape(prompt))
    return _start_jit(params, cfg, prompt, lengths, rng, **kwargs)


@functools.partial(jax.jit, static_argnames=_STATIC)
def advance(
    params: Any,
    cfg: LMConfig,
    state: DecodeState,
    until: jax.Array,
    *,
    max_new_tokens: int,
    eos_ids: Sequence[int] = (),
    temperature: float = 0.0,
    top_k: int = 0,
    top_p: float = 1.0,
    logits_fn: LogitsFn | None = None,
    cache_len: int | None = None,
    pad_id: int = 0,
    apply_fn: ApplyFn | None = None,
    guidance: float = 1.0,
    guidance_tokens: int = 0,
) -> DecodeState:
    """Sample until ``state.step`` reaches ``until`` (a traced int: one compilation serves
    every chunk size), ``max_new_tokens`` or every row's EOS. Chunks of :func:`advance` from
    :func:`start` give exactly the tokens of one :func:`generate` call."""
    if guidance_tokens < 0:
        raise ValueError(f"guidance_tokens {guidance_tokens}: expected >= 0 (0 = every token)")
    check_sampling(temperature, top_k, top_p)
    del cache_len
    apply_fn = apply_fn or lm_apply
    guided = guidance != 1.0
    _check_guided_batch(state.last.shape[0], guidance)
    b = state.last.shape[0] // 2 if guided else state.last.shape[0]
    eos = jnp.asarray(tuple(eos_ids) or (-1,), jnp.int32)
    stop = jnp.minimum(jnp.asarray(until, jnp.int32), max_new_tokens)

    def cond(st):
        return (st.step < stop) & ~jnp.all(st.done)

    def body(st):
        rng, key = jax.random.split(st.rng)
        w = guidance
        if guided and guidance_tokens:  # guided for the first tokens only, then w = 1
            w = jnp.where(st.step < guidance_tokens, guidance, 1.0)
        logits = guided_logits(st.logits, w) if guided else st.logits
        if logits_fn is not None:
            view = StepState(st.step, st.cache["end_index"][0, :b], st.last[:b], st.tokens[:b],
                             st.done[:b], st.aux)  # fmt: skip
            logits = logits_fn(logits, view)
        tok = jnp.where(st.done[:b], pad_id, sample_logits(logits, key, temperature, top_k, top_p))
        if guided:  # the unconditional rows continue with the conditional rows' tokens
            tok = jnp.concatenate([tok, tok])
        tokens = st.tokens.at[:, st.step].set(tok)
        done = st.done | jnp.any(tok[:, None] == eos[None, :], axis=-1)
        # One step past the last sampled token is wasted work, but keeps the loop body uniform.
        logits, cache = decode_step(params, cfg, tok, st.cache, apply_fn, st.context)
        return st.replace(step=st.step + 1, logits=logits, cache=cache, last=tok, tokens=tokens,
                          done=done, rng=rng)  # fmt: skip

    return jax.lax.while_loop(cond, body, state)


def drop_twins(state: DecodeState, context_batch_axis: int = 0) -> DecodeState:
    """A guided generation's state without its unconditional twins (rows [B, 2B)): decoding
    continues from it unguided (``guidance`` 1) on the B conditional rows, at half the work per
    token. The conditional rows' tokens are what :func:`advance` with ``guidance_tokens`` set to
    the steps taken so far would give. ``context_batch_axis``: the rows' axis in the context's
    arrays (e.g. :class:`hvla_jax.vision.runner.VisionLM`'s ``context_batch_axis``)."""
    rows = state.last.shape[0]
    if rows % 2:
        raise ValueError(f"drop_twins: a guided state has 2B rows, got {rows}")
    b = rows // 2
    context = state.context
    if context is not None:
        context = jax.tree.map(
            lambda a: jax.lax.slice_in_dim(a, 0, b, axis=context_batch_axis), context
        )
    return state.replace(
        logits=state.logits[:b], cache=jax.tree.map(lambda a: a[:, :b], state.cache),
        last=state.last[:b], tokens=state.tokens[:b], done=state.done[:b], context=context,
    )  # fmt: skip


def finish(
    state: DecodeState, eos_ids: Sequence[int] = (), guidance: float = 1.0
) -> GenerateOutput:
    """The output of a (finished or partial) generation (the conditional rows when guided)."""
    eos = jnp.asarray(tuple(eos_ids) or (-1,), jnp.int32)
    tokens, done = state.tokens, state.done
    if guidance != 1.0:
        tokens, done = tokens[: tokens.shape[0] // 2], done[: done.shape[0] // 2]
    is_eos = jnp.any(tokens[..., None] == eos, axis=-1)
    first_eos = jnp.argmax(is_eos, axis=-1)
    num = jnp.where(done, first_eos + 1, jnp.minimum(state.step, tokens.shape[1])).astype(jnp.int32)
    return GenerateOutput(tokens=tokens, num_tokens=num, done=done)


@functools.partial(jax.jit, static_argnames=_STATIC)
def generate(
    params: Any,
    cfg: LMConfig,
    prompt: jax.Array,
    lengths: jax.Array,
    rng: jax.Array,
    *,
    max_new_tokens: int,
    eos_ids: Sequence[int] = (),
    temperature: float = 0.0,
    top_k: int = 0,
    top_p: float = 1.0,
    logits_fn: LogitsFn | None = None,
    cache_len: int | None = None,
    pad_id: int = 0,
    logits_aux: Any = None,
    apply_fn: ApplyFn | None = None,
    context: Any = None,
    guidance: float = 1.0,
    guidance_tokens: int = 0,
) -> GenerateOutput:
    """Continue each prompt by up to ``max_new_tokens`` tokens.

    prompt [B, T] int32 right-padded; lengths [B] int32; rng: a PRNG key (unused when greedy).
    eos_ids: a tuple of ids that end a row (hashable: a jit static argument).
    cache_len: KV slots per row (default T + max_new_tokens).
    logits_fn: optional ``(logits [B, V], StepState) -> logits [B, V]``, e.g. adding -inf to
      disallowed tokens; a static argument, so pass the same function object to reuse the
      compilation.
    apply_fn / context: the model and its extra input (module docstring; default: the
      language model alone). apply_fn is static: pass the same function object.
    guidance: classifier-free guidance weight (module docstring); with w != 1 the batch is the
      B prompts then their B unconditional twins, and the output has B rows.
    guidance_tokens: guide only the first this many new tokens, then sample the conditional
      rows' own distribution (w = 1); 0 guides every token. The twins still run throughout
      (their cache must follow the tokens).
    For output as it is produced, call :func:`start`, then :func:`advance` chunk by chunk.
    """
    opts = dict(max_new_tokens=max_new_tokens, eos_ids=eos_ids, temperature=temperature,
                top_k=top_k, top_p=top_p, logits_fn=logits_fn, cache_len=cache_len,
                pad_id=pad_id, apply_fn=apply_fn, guidance=guidance,
                guidance_tokens=guidance_tokens)  # fmt: skip
    state = start(params, cfg, prompt, lengths, rng, logits_aux=logits_aux, context=context,
                  **opts)  # fmt: skip
    state = advance(params, cfg, state, jnp.int32(max_new_tokens), **opts)
    out = finish(state, eos_ids, guidance)
    # a row that never emitted an EOS ran the whole budget
    return out.replace(num_tokens=jnp.where(out.done, out.num_tokens, max_new_tokens))


_generate_jit = generate


@functools.wraps(_generate_jit)
def generate(params, cfg, prompt, lengths, rng, **kwargs) -> GenerateOutput:
    check_lengths(lengths, jnp.shape(prompt))
    return _generate_jit(params, cfg, prompt, lengths, rng, **kwargs)
