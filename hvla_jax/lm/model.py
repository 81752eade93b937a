"""The decoder-only language-motion transformer: the Llama architecture in Flax linen.

Pre-norm blocks of RMSNorm -> grouped-query attention with rotary positions -> residual,
RMSNorm -> SwiGLU feed-forward -> residual; a final RMSNorm and an output projection (the
transposed token embedding when ``LMConfig.tie_embeddings``). The layout follows Hugging Face's
``LlamaForCausalLM`` closely enough that Llama-family checkpoints load by reshaping alone
(``third_party_models/llama_import.py``); rotary embeddings use its rotate-half convention.

The layers are one ``nn.scan`` over a block, so parameters are stacked ``[L, ...]`` (one
compilation of the block however deep the model is). Every parameter carries logical axis names
(:data:`hvla_jax.lm.sharding.RULES` maps them onto the device mesh).

Parameter tree (``cfg`` = :class:`~hvla_jax.config.LMConfig`; D = d_model, N = n_heads,
K = n_kv_heads, H = dim_per_head, F = d_ff, V = vocab_size, L = n_layers)::

    embedding              [V, D]        ('vocab', 'embed')
    layers/attn_norm/scale [L, D]        ('layers', 'embed')
    layers/attn/q          [L, D, N, H]  ('layers', 'embed', 'heads', 'head_dim')
    layers/attn/k, v       [L, D, K, H]  ('layers', 'embed', 'kv_heads', 'head_dim')
    layers/attn/o          [L, N, H, D]  ('layers', 'heads', 'head_dim', 'embed')
    layers/mlp_norm/scale  [L, D]
    layers/mlp/gate, up    [L, D, F]     ('layers', 'embed', 'mlp')
    layers/mlp/down        [L, F, D]     ('layers', 'mlp', 'embed')
    final_norm/scale       [D]
    lm_head                [D, V]        ('embed', 'vocab')   only when not tie_embeddings

Attention modes (the KV cache is an explicit pytree, see :mod:`hvla_jax.lm.decode`):

* no cache: causal self-attention over the T tokens, restricted to equal ``segment_ids`` for
  packed sequences, through ``jax.nn.dot_product_attention(implementation=cfg.attention_impl)``;
* ``prefill=True`` with a cache: the same attention, and the keys/values are written into the
  cache at each row's ``end_index`` (an empty cache: the prompt attends only to itself);
* ``prefill=False`` with a cache: the T new tokens attend to every cache slot up to their own
  position (slot j holds position j of its row). This always runs the XLA implementation: it
  is the bandwidth-bound decode step with a boolean mask over a mostly empty cache, not the
  long-query case cuDNN's flash attention is for.
"""

from __future__ import annotations

import functools
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from hvla_jax.config import LMConfig

Cache = dict[str, jax.Array]  # {'k': [L,B,S,K,H], 'v': [L,B,S,K,H], 'end_index': [L,B] int32}

# Hugging Face's LlamaConfig.initializer_range: checkpoints we extend were trained from it.
_INIT = nn.initializers.normal(stddev=0.02)


def _dtype(name: str) -> Any:
    return jnp.dtype(name)


def segment_positions(segment_ids: jax.Array) -> jax.Array:
    """Positions that restart at 0 at every change of segment id. [B, T] int -> [B, T] int32."""
    t = segment_ids.shape[-1]
    idx = jnp.broadcast_to(jnp.arange(t, dtype=jnp.int32), segment_ids.shape)
    starts = jnp.concatenate(
        [
            jnp.ones_like(segment_ids[..., :1], dtype=bool),
            segment_ids[..., 1:] != segment_ids[..., :-1],
        ],
        axis=-1,
    )
    start_idx = jax.lax.cummax(jnp.where(starts, idx, 0), axis=segment_ids.ndim - 1)
    return idx - start_idx


def default_positions(tokens, positions, segment_ids, cache) -> jax.Array:
    """The positions :class:`Transformer` uses: the given ones, else ``cache end_index +
    arange(T)`` with a cache, else restarting per segment, else ``arange(T)``. [B, T] int32."""
    if positions is None:
        if cache is not None:
            positions = cache["end_index"][0][:, None] + jnp.arange(tokens.shape[1])
        elif segment_ids is not None:
            positions = segment_positions(segment_ids)
        else:
            positions = jnp.broadcast_to(jnp.arange(tokens.shape[1]), tokens.shape)
    return positions.astype(jnp.int32)


def rope_cos_sin(positions: jax.Array, head_dim: int, theta: float) -> tuple[jax.Array, jax.Array]:
    """Rotary tables in Hugging Face's layout. positions [B, T] -> cos, sin [B, T, H] float32.

    Frequency i (of H/2) is ``theta ** (-2i / H)``; both halves of the head repeat the same
    frequencies because rotate-half pairs dimension i with i + H/2 (not 2i with 2i+1, the
    interleaved convention of the original RoFormer / Meta's release).
    """
    inv_freq = 1.0 / (theta ** (jnp.arange(0, head_dim, 2, dtype=jnp.float32) / head_dim))
    freqs = positions.astype(jnp.float32)[..., None] * inv_freq  # [B, T, H/2]
    emb = jnp.concatenate([freqs, freqs], axis=-1)
    return jnp.cos(emb), jnp.sin(emb)


def apply_rope(x: jax.Array, cos: jax.Array, sin: jax.Array) -> jax.Array:
    """x [B, T, heads, H] rotated by position; cos/sin [B, T, H]. Computed in float32."""
    h = x.shape[-1] // 2
    xf = x.astype(jnp.float32)
    rotated = jnp.concatenate([-xf[..., h:], xf[..., :h]], axis=-1)
    out = xf * cos[:, :, None, :] + rotated * sin[:, :, None, :]
    return out.astype(x.dtype)


class RMSNorm(nn.Module):
    """x / rms(x) * scale, statistics in float32 (as HF's LlamaRMSNorm). [..., D] -> [..., D]."""

    eps: float
    dtype: Any
    param_dtype: Any

    @nn.compact
    def __call__(self, x):
        scale = self.param(
            "scale",
            nn.with_logical_partitioning(nn.initializers.ones, ("embed",)),
            (x.shape[-1],),
            self.param_dtype,
        )
        xf = x.astype(jnp.float32)
        y = xf * jax.lax.rsqrt(jnp.mean(xf * xf, axis=-1, keepdims=True) + self.eps)
        return (y * scale.astype(jnp.float32)).astype(self.dtype)


def _param(module: nn.Module, name: str, shape, axes, param_dtype):
    return module.param(name, nn.with_logical_partitioning(_INIT, axes), shape, param_dtype)


def attention_mask(
    q_positions: jax.Array, segment_ids: jax.Array | None, num_keys: int, cached: bool
) -> jax.Array | None:
    """Boolean mask [B, 1, T, S] (True = attend), or None where ``is_causal`` alone suffices.

    cached: keys are cache slots 0..S-1 (slot j = position j); a query at position p sees
      slots <= p. Otherwise keys are the T new tokens themselves: causality comes from
      ``is_causal``, and this only adds the same-segment restriction.
    """
    if cached:
        slots = jnp.arange(num_keys, dtype=jnp.int32)
        return (slots[None, None, None, :] <= q_positions[:, None, :, None]).astype(bool)
    if segment_ids is None:
        return None
    return segment_ids[:, None, :, None] == segment_ids[:, None, None, :]


class Attention(nn.Module):
    """Grouped-query self-attention with rotary positions and an optional KV cache.

    x [B, T, D], positions [B, T], segment_ids [B, T] | None,
    cache {'k','v': [B, S, K, H], 'end_index': [B]} | None -> ([B, T, D], new cache | None).
    """

    cfg: LMConfig
    prefill: bool = False

    @nn.compact
    def __call__(self, x, positions, segment_ids, cache):
        c = self.cfg
        d, n, k, h = c.d_model, c.n_heads, c.n_kv_heads, c.dim_per_head
        dt, pdt = _dtype(c.dtype), _dtype(c.param_dtype)
        wq = _param(self, "q", (d, n, h), ("embed", "heads", "head_dim"), pdt)
        wk = _param(self, "k", (d, k, h), ("embed", "kv_heads", "head_dim"), pdt)
        wv = _param(self, "v", (d, k, h), ("embed", "kv_heads", "head_dim"), pdt)
        wo = _param(self, "o", (n, h, d), ("heads", "head_dim", "embed"), pdt)

        q = jnp.einsum("btd,dnh->btnh", x, wq.astype(dt))
        key = jnp.einsum("btd,dkh->btkh", x, wk.astype(dt))
        val = jnp.einsum("btd,dkh->btkh", x, wv.astype(dt))
        cos, sin = rope_cos_sin(positions, h, c.rope_theta)
        q, key = apply_rope(q, cos, sin), apply_rope(key, cos, sin)

        new_cache = None
        if cache is not None:
            start = cache["end_index"]  # [B]: each row writes where it ended

            def write(buf, new, s):  # buf [S, K, H], new [T, K, H]
                return jax.lax.dynamic_update_slice(buf, new.astype(buf.dtype), (s, 0, 0))

            ck = jax.vmap(write)(cache["k"], key, start)
            cv = jax.vmap(write)(cache["v"], val, start)
            new_cache = {"k": ck, "v": cv, "end_index": start + x.shape[1]}

        if cache is None or self.prefill:
            mask = attention_mask(positions, segment_ids, x.shape[1], cached=False)
            out = jax.nn.dot_product_attention(
                q, key, val, mask=mask, is_causal=True, implementation=c.attention_impl
            )
        else:
            q_pos = cache["end_index"][:, None] + jnp.arange(x.shape[1], dtype=jnp.int32)
            mask = attention_mask(q_pos, None, ck.shape[1], cached=True)
            out = jax.nn.dot_product_attention(
                q, ck.astype(dt), cv.astype(dt), mask=mask, implementation="xla"
            )
        out = nn.with_logical_constraint(out, ("act_batch", "act_length", "act_heads", None))
        return jnp.einsum("btnh,nhd->btd", out, wo.astype(dt)), new_cache


class MLP(nn.Module):
    """SwiGLU: down(silu(gate x) * up x). [B, T, D] -> [B, T, D]."""

    cfg: LMConfig

    @nn.compact
    def __call__(self, x):
        c = self.cfg
        dt, pdt = _dtype(c.dtype), _dtype(c.param_dtype)
        gate = _param(self, "gate", (c.d_model, c.d_ff), ("embed", "mlp"), pdt)
        up = _param(self, "up", (c.d_model, c.d_ff), ("embed", "mlp"), pdt)
        down = _param(self, "down", (c.d_ff, c.d_model), ("mlp", "embed"), pdt)
        g = jnp.einsum("btd,df->btf", x, gate.astype(dt))
        u = jnp.einsum("btd,df->btf", x, up.astype(dt))
        hid = nn.with_logical_constraint(nn.silu(g) * u, ("act_batch", "act_length", "act_mlp"))
        return jnp.einsum("btf,fd->btd", hid, down.astype(dt))


class Block(nn.Module):
    """One pre-norm decoder layer, in ``nn.scan`` form: (x, *broadcast, cache_l) -> (x, cache_l)."""

    cfg: LMConfig
    prefill: bool = False

    @nn.compact
    def __call__(self, x, positions, segment_ids, cache):
        c = self.cfg
        dt, pdt = _dtype(c.dtype), _dtype(c.param_dtype)
        h = RMSNorm(c.norm_eps, dt, pdt, name="attn_norm")(x)
        a, cache = Attention(c, self.prefill, name="attn")(h, positions, segment_ids, cache)
        x = x + a
        h = RMSNorm(c.norm_eps, dt, pdt, name="mlp_norm")(x)
        x = x + MLP(c, name="mlp")(h)
        x = nn.with_logical_constraint(x, ("act_batch", "act_length", "act_embed"))
        return x, cache


class Transformer(nn.Module):
    """Token ids to next-token logits.

    tokens [B, T] int32; positions [B, T] (default: restart per segment when segment_ids are
    given, else ``cache end_index + arange(T)`` with a cache, else ``arange(T)``);
    segment_ids [B, T] (tokens attend only within equal ids; ignored in cached decoding);
    cache: a stacked cache from :func:`hvla_jax.lm.decode.init_cache`, or None.
    Returns (logits [B, T, V] float32, new cache or None).

    remat: recompute each block in the backward pass (activation memory O(L) -> O(1) blocks).
    """

    cfg: LMConfig
    remat: bool = False

    @nn.compact
    def __call__(
        self,
        tokens: jax.Array,
        positions: jax.Array | None = None,
        segment_ids: jax.Array | None = None,
        cache: Cache | None = None,
        prefill: bool = False,
    ) -> tuple[jax.Array, Cache | None]:
        c = self.cfg
        dt, pdt = _dtype(c.dtype), _dtype(c.param_dtype)
        positions = default_positions(tokens, positions, segment_ids, cache)

        embedding = self.param(
            "embedding",
            nn.with_logical_partitioning(_INIT, ("vocab", "embed")),
            (c.vocab_size, c.d_model),
            pdt,
        )
        x = jnp.take(embedding, tokens, axis=0).astype(dt)
        x = nn.with_logical_constraint(x, ("act_batch", "act_length", "act_embed"))

        block = nn.remat(Block, prevent_cse=False) if self.remat else Block
        layers = nn.scan(
            block,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=(nn.broadcast, nn.broadcast, 0),
            length=c.n_layers,
            metadata_params={nn.PARTITION_NAME: "layers"},
        )(c, prefill, name="layers")
        x, cache = layers(x, positions, segment_ids, cache)

        x = RMSNorm(c.norm_eps, dt, pdt, name="final_norm")(x)
        if c.tie_embeddings:
            logits = jnp.einsum("btd,vd->btv", x, embedding.astype(dt))
        else:
            kernel = _param(self, "lm_head", (c.d_model, c.vocab_size), ("embed", "vocab"), pdt)
            logits = jnp.einsum("btd,dv->btv", x, kernel.astype(dt))
        logits = nn.with_logical_constraint(logits, ("act_batch", "act_length", "act_vocab"))
        return logits.astype(jnp.float32), cache


@functools.lru_cache(maxsize=16)
def _init_fn(cfg: LMConfig):
    # jitted and kept per config: op by op, the scanned init of a deep model takes many
    # seconds, and compiling its random-number generation takes a few more
    return jax.jit(lambda rng: Transformer(cfg).init(rng, jnp.zeros((1, 1), jnp.int32))["params"])


def init_params(cfg: LMConfig, rng: jax.Array, boxed: bool = False) -> Any:
    """Random parameters (the tree in the module docstring). boxed: keep the
    ``nn.LogicallyPartitioned`` wrappers (for :mod:`hvla_jax.lm.sharding`)."""
    cfg.validate()
    params = _init_fn(cfg)(rng)
    return params if boxed else nn.meta.unbox(params)


@functools.partial(jax.jit, static_argnames=("cfg", "remat"))
def forward(
    params: Any,
    cfg: LMConfig,
    tokens: jax.Array,
    positions: jax.Array | None = None,
    segment_ids: jax.Array | None = None,
    remat: bool = False,
) -> jax.Array:
    """Full-sequence logits. tokens [B, T] -> [B, T, V] float32 (no cache). Jitted, cfg static."""
    logits, _ = Transformer(cfg, remat=remat).apply(
        {"params": params}, tokens, positions, segment_ids
    )
    return logits
