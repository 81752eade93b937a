"""The vision adapter: an image encoder and gated cross-attention over a frozen language model.

The pre-aligned language-motion transformer (:mod:`hvla_jax.lm.model`) is copied unchanged and
frozen; before every ``cross_every``-th of its layers a gated cross-attention layer lets the
sequence (text and motion tokens, as queries) read the visual tokens (keys and values) of a
small ViT, then a gated feed-forward follows (Flamingo's gated xattn-dense). Each gate is
``tanh(alpha)`` with alpha initialised to ``VisionConfig.gate_init`` (0 by default), so the
adapted model starts as the language model (bit for bit in float32; in bfloat16 XLA's excess
precision may round the two programs differently, by ~1e-3 in the logits) and learns how much
to look.

Parameter tree (two subtrees: ``lm`` is frozen, ``vision`` trains)::

    lm        the language model's tree, as hvla_jax.lm.model documents it
    vision/encoder/patch/{kernel,bias}     [p, p, 3, Dv], [Dv]      patch embedding
    vision/encoder/pos                     [N, Dv]                  learned positions
    vision/encoder/block_i/...             ViT blocks (LayerNorm, attention, GELU MLP)
    vision/encoder/out_norm/...
    vision/position/{kernel,bias}          [Dv, 3], [3]   the position head (position_head)
    vision/where/...                       its prediction -> position tokens (position_tokens)
    vision/xattn/...                       [G, ...] one cross-attention layer per group of
                                           ``cross_every`` language-model layers (G = L / k)

Visual tokens are computed once per image (:func:`encode_images`), and for decoding so are
every cross-attention layer's keys and values (:func:`cross_keys_values`), passed to
:func:`hvla_jax.lm.decode.generate` as ``context`` with ``apply_fn=make_apply_fn(vcfg)``: a
decode step runs neither the encoder nor the visual projections. Free of I/O.
"""

from __future__ import annotations

import functools
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from hvla_jax.config import LMConfig, VisionConfig
from hvla_jax.lm import model as lm_model

_INIT = nn.initializers.normal(stddev=0.02)


def preprocess(images: jax.Array) -> jax.Array:
    """uint8 RGB [B, H, W, 3] (or floats in [0, 1]) -> float32 in [-1, 1]."""
    x = images.astype(jnp.float32)
    if images.dtype == jnp.uint8:
        x = x / 255.0
    return x * 2.0 - 1.0


class EncoderBlock(nn.Module):
    """Pre-norm bidirectional transformer block. [B, N, D] -> [B, N, D]."""

    vcfg: VisionConfig

    @nn.compact
    def __call__(self, x):
        v = self.vcfg
        dt = jnp.dtype(v.dtype)
        h = nn.LayerNorm(dtype=dt, name="attn_norm")(x)
        h = nn.MultiHeadDotProductAttention(
            num_heads=v.n_heads, dtype=dt, kernel_init=_INIT, name="attn"
        )(h, h)
        x = x + h
        h = nn.LayerNorm(dtype=dt, name="mlp_norm")(x)
        h = nn.Dense(v.d_ff, dtype=dt, kernel_init=_INIT, name="mlp_in")(h)
        h = nn.Dense(v.d_model, dtype=dt, kernel_init=_INIT, name="mlp_out")(nn.gelu(h))
        return x + h


class ImageEncoder(nn.Module):
    """A small ViT: images [B, H, W, 3] -> visual tokens [B, N, Dv] (N = (H / patch)^2)."""

    vcfg: VisionConfig

    @nn.compact
    def __call__(self, images):
        v = self.vcfg
        dt = jnp.dtype(v.dtype)
        if images.shape[1:] != (v.image_size, v.image_size, 3):
            raise ValueError(
                f"images: expected [B, {v.image_size}, {v.image_size}, 3] (vision.image_size), "
                f"got {list(images.shape)}"
            )
        x = preprocess(images).astype(dt)
        p = v.patch_size
        x = nn.Conv(v.d_model, (p, p), strides=(p, p), padding="VALID", dtype=dt, name="patch")(x)
        x = x.reshape(x.shape[0], -1, v.d_model)
        pos = self.param("pos", _INIT, (x.shape[1], v.d_model))
        x = x + pos.astype(dt)
        for i in range(v.n_layers):
            x = EncoderBlock(v, name=f"block_{i}")(x)
        return nn.LayerNorm(dtype=dt, name="out_norm")(x)


class GatedCrossAttention(nn.Module):
    """x [B, T, D] (queries) reads visual tokens [B, N, Dv]; two tanh gates. -> [B, T, D]."""

    cfg: LMConfig
    vcfg: VisionConfig

    @nn.compact
    def __call__(self, x, visual=None, kv=None):
        """visual [B, N, Dv], or kv: this layer's keys and values from :meth:`keys_values`
        (computed once per image for decoding)."""
        c, v = self.cfg, self.vcfg
        dt = jnp.dtype(c.dtype)
        heads = v.cross_heads
        hd = c.d_model // heads
        gate_init = nn.initializers.constant(v.gate_init)
        h = lm_model.RMSNorm(c.norm_eps, dt, jnp.float32, name="attn_norm")(x)
        q = nn.DenseGeneral((heads, hd), dtype=dt, kernel_init=_INIT, name="q")(h)
        if kv is None:
            k = nn.DenseGeneral((heads, hd), dtype=dt, kernel_init=_INIT, name="k")(
                visual.astype(dt)
            )
            val = nn.DenseGeneral((heads, hd), dtype=dt, kernel_init=_INIT, name="v")(
                visual.astype(dt)
            )
        else:
            k, val = kv
        a = jax.nn.dot_product_attention(q, k, val, implementation="xla")
        a = nn.DenseGeneral(c.d_model, axis=(-2, -1), dtype=dt, kernel_init=_INIT, name="o")(a)
        x = x + jnp.tanh(self.param("attn_gate", gate_init, ())).astype(dt) * a
        h = lm_model.RMSNorm(c.norm_eps, dt, jnp.float32, name="mlp_norm")(x)
        f = v.cross_d_ff or c.d_ff
        g = nn.Dense(f, use_bias=False, dtype=dt, kernel_init=_INIT, name="gate")(h)
        u = nn.Dense(f, use_bias=False, dtype=dt, kernel_init=_INIT, name="up")(h)
        m = nn.Dense(c.d_model, use_bias=False, dtype=dt, kernel_init=_INIT, name="down")(
            nn.silu(g) * u
        )
        return x + jnp.tanh(self.param("mlp_gate", gate_init, ())).astype(dt) * m


def cross_keys_values(params: dict, cfg: LMConfig, visual: jax.Array) -> dict:
    """Every cross-attention layer's keys and values of the visual tokens, computed once per
    image for decoding: {'k', 'v': [G, B, N, heads, head_dim]} (``params``: the full tree).
    The same products as :class:`GatedCrossAttention`'s "k" and "v" DenseGeneral layers."""
    dt = jnp.dtype(cfg.dtype)
    x = visual.astype(dt)

    def proj(p):
        return jnp.einsum("bnd,dhk->bnhk", x, p["kernel"].astype(dt)) + p["bias"].astype(dt)

    xattn = params["vision"]["xattn"]
    return {"k": jax.vmap(proj)(xattn["k"]), "v": jax.vmap(proj)(xattn["v"])}


def num_groups(cfg: LMConfig, vcfg: VisionConfig) -> int:
    return cfg.n_layers // vcfg.cross_every


@functools.lru_cache(maxsize=16)
def _init_fn(cfg: LMConfig, vcfg: VisionConfig):
    def init(rng):
        r_enc, r_x = jax.random.split(rng)
        s = vcfg.image_size
        enc = ImageEncoder(vcfg).init(r_enc, jnp.zeros((1, s, s, 3), jnp.uint8))["params"]
        x = jnp.zeros((1, 1, cfg.d_model), jnp.dtype(cfg.dtype))
        vis = jnp.zeros((1, vcfg.num_visual_tokens, vcfg.d_model), jnp.dtype(vcfg.dtype))
        keys = jax.random.split(r_x, num_groups(cfg, vcfg))
        xattn = jax.vmap(lambda k: GatedCrossAttention(cfg, vcfg).init(k, x, vis)["params"])(keys)
        tree = {"encoder": enc, "xattn": xattn}
        if vcfg.position_head:
            r_p = jax.random.fold_in(rng, 7)
            if vcfg.position_pool == "mean":
                pooled = jnp.zeros((1, vcfg.d_model), jnp.float32)
                tree["position"] = nn.Dense(3).init(r_p, pooled)["params"]
            else:
                patches = jnp.zeros((1, vcfg.num_patches, vcfg.d_model), jnp.float32)
                tree["position"] = SoftArgmaxHead().init(r_p, patches)["params"]
        if vcfg.position_tokens:
            pred = jnp.zeros((1, 3), jnp.float32)
            tree["where"] = PositionTokens(vcfg).init(jax.random.fold_in(rng, 8), pred)["params"]
        return nn.meta.unbox(tree)

    return jax.jit(init)


def init_vision_params(cfg: LMConfig, vcfg: VisionConfig, rng: jax.Array) -> dict:
    """The trainable subtree ``{'encoder', 'xattn'}`` for a language model of config ``cfg``."""
    cfg.validate()
    vcfg.validate(cfg)
    return _init_fn(cfg, vcfg)(rng)


class PositionTokens(nn.Module):
    """The position head's prediction [B, 3] -> ``n`` visual tokens [B, n, Dv]: Fourier
    features of the predicted direction and distance, a GELU MLP, LayerNorm (the scale of the
    encoder's own output tokens), so where the object is becomes a token that differs a lot
    between scenes rather than a small shift of every patch token."""

    vcfg: VisionConfig

    @nn.compact
    def __call__(self, pos):
        v = self.vcfg
        dt = jnp.dtype(v.dtype)
        ang = pos.astype(jnp.float32)[..., None] * (jnp.pi * 2.0 ** jnp.arange(4.0))
        b = pos.shape[0]
        f = jnp.concatenate([pos, jnp.sin(ang).reshape(b, -1), jnp.cos(ang).reshape(b, -1)], -1)
        h = nn.gelu(nn.Dense(v.d_ff, kernel_init=_INIT, name="mlp_in")(f))
        h = nn.Dense(v.position_tokens * v.d_model, kernel_init=_INIT, name="mlp_out")(h)
        h = h.reshape(b, v.position_tokens, v.d_model)
        return nn.LayerNorm(dtype=dt, name="norm")(h).astype(dt)


def encode(params: dict, vcfg: VisionConfig, images: jax.Array, teacher=None):
    """images [B, H, W, 3] -> (visual tokens [B, N, Dv], position prediction [B, 3] or None).

    N = ``vcfg.num_visual_tokens``: the encoder's patch tokens (unless ``patch_tokens`` is
    off), then (``position_tokens``) the tokens made from the position head's prediction.
    ``params``: the full tree. teacher: optional (positions [B, 3], use [B] bool): rows where
    ``use`` is set make their position tokens from the given positions instead of the
    prediction (training's teacher forcing)."""
    vis = params["vision"]
    patches = ImageEncoder(vcfg).apply({"params": vis["encoder"]}, images)
    pred = predict_position(params, vcfg, patches) if vcfg.position_head else None
    if vcfg.position_tokens:
        src = pred
        if teacher is not None:
            src = jnp.where(teacher[1][:, None], teacher[0].astype(pred.dtype), pred)
        where = PositionTokens(vcfg).apply({"params": vis["where"]}, src)
        if not vcfg.patch_tokens:
            return where.astype(patches.dtype), pred
        return jnp.concatenate([patches, where.astype(patches.dtype)], axis=1), pred
    return patches, pred


def encode_images(params: dict, vcfg: VisionConfig, images: jax.Array) -> jax.Array:
    """Visual tokens [B, N, Dv] of images [B, H, W, 3] (``params``: the full tree;
    N = ``vcfg.num_visual_tokens``)."""
    return encode(params, vcfg, images)[0]


class SoftArgmaxHead(nn.Module):
    """``position_pool="attention"``: patches [B, N, Dv] -> [B, 3]. A score per patch, softmax
    over patches; each patch proposes a position from its token plus a learned offset for its
    place in the image; the prediction is the weighted proposal."""

    @nn.compact
    def __call__(self, patches):
        x = patches.astype(jnp.float32)
        w = jax.nn.softmax(nn.Dense(1, name="score")(x)[..., 0], axis=-1)  # [B, N]
        place = self.param("place", nn.initializers.zeros, (x.shape[1], 3))
        proposal = nn.Dense(3, name="propose")(x) + place  # [B, N, 3]
        return jnp.einsum("bn,bnk->bk", w, proposal)


def predict_position(params: dict, vcfg: VisionConfig, patches: jax.Array) -> jax.Array:
    """The position head (``VisionConfig.position_head``) on the encoder's patch tokens:
    patches [B, N, Dv] -> [B, 3], the prediction of :func:`position_target`."""
    p = {"params": params["vision"]["position"]}
    if vcfg.position_pool == "mean":
        return nn.Dense(3).apply(p, jnp.mean(patches.astype(jnp.float32), axis=1))
    return SoftArgmaxHead().apply(p, patches)


def position_target(xy) -> np.ndarray:
    """What the position head learns for a target object at ``xy`` (metres, robot frame: x
    ahead, y left): its unit direction (x, y) / d and its distance d / 3 m. [..., 2] -> [..., 3]."""
    xy = np.asarray(xy, np.float32)
    d = np.linalg.norm(xy, axis=-1, keepdims=True)
    return np.concatenate([xy / np.maximum(d, 1e-6), d / 3.0], axis=-1)


def _grouped(tree, g: int, k: int):
    return jax.tree.map(lambda a: a.reshape(g, k, *a.shape[1:]), tree)


def apply(
    params: dict,
    cfg: LMConfig,
    vcfg: VisionConfig,
    tokens: jax.Array,
    visual: jax.Array,
    positions: jax.Array | None = None,
    segment_ids: jax.Array | None = None,
    cache: lm_model.Cache | None = None,
    prefill: bool = False,
    remat: bool = False,
) -> tuple[jax.Array, lm_model.Cache | None]:
    """Next-token logits of the adapted model: the language model's :class:`Transformer`
    computation with a gated cross-attention layer before each group of ``cross_every`` layers.

    tokens [B, T], visual [B, N, Dv] (:func:`encode_images`) or the per-layer keys and values
    of :func:`cross_keys_values` (what decoding passes); positions, segment_ids, cache and
    prefill as :class:`hvla_jax.lm.model.Transformer`. The ``lm`` subtree is wrapped in
    ``stop_gradient``: no gradient reaches it. Returns (logits [B, T, V] float32, cache).
    """
    c = cfg
    dt, pdt = jnp.dtype(c.dtype), jnp.dtype(c.param_dtype)
    lm = jax.lax.stop_gradient(params["lm"])
    xattn = params["vision"]["xattn"]
    positions = lm_model.default_positions(tokens, positions, segment_ids, cache)
    x = jnp.take(lm["embedding"], tokens, axis=0).astype(dt)
    k = vcfg.cross_every
    g = num_groups(c, vcfg)
    layers = _grouped(lm["layers"], g, k)
    cache_g = None if cache is None else _grouped(cache, g, k)
    block = lm_model.Block(c, prefill)
    cross = GatedCrossAttention(c, vcfg)

    def group(x, xs):
        lp, xp, cg, kv = xs
        if kv is None:
            x = cross.apply({"params": xp}, x, visual)
        else:
            x = cross.apply({"params": xp}, x, kv=(kv["k"], kv["v"]))
        new = []
        for j in range(k):
            cj = None if cg is None else jax.tree.map(lambda a, j=j: a[j], cg)
            x, cj = block.apply(
                {"params": jax.tree.map(lambda a, j=j: a[j], lp)}, x, positions, segment_ids, cj
            )
            new.append(cj)
        out = None if cg is None else jax.tree.map(lambda *a: jnp.stack(a), *new)
        return x, out

    if remat:
        group = jax.checkpoint(group, prevent_cse=False)
    kv = visual if isinstance(visual, dict) else None  # precomputed (cross_keys_values)
    x, new_cache = jax.lax.scan(group, x, (layers, xattn, cache_g, kv))
    if new_cache is not None:
        new_cache = jax.tree.map(lambda a: a.reshape(c.n_layers, *a.shape[2:]), new_cache)
    x = lm_model.RMSNorm(c.norm_eps, dt, pdt).apply({"params": lm["final_norm"]}, x)
    if c.tie_embeddings:
        logits = jnp.einsum("btd,vd->btv", x, lm["embedding"].astype(dt))
    else:
        logits = jnp.einsum("btd,dv->btv", x, lm["lm_head"].astype(dt))
    return logits.astype(jnp.float32), new_cache


@functools.lru_cache(maxsize=16)
def make_apply_fn(vcfg: VisionConfig):
    """:func:`hvla_jax.lm.decode.generate`'s ``apply_fn`` for this adapter (context: visual
    tokens [B, N, Dv] or, cheaper per step, :func:`cross_keys_values` of them). One function
    object per config, so decoding compiles once."""

    def apply_fn(params, cfg, tokens, cache, prefill, context):
        return apply(params, cfg, vcfg, tokens, context, cache=cache, prefill=prefill)

    return apply_fn


@functools.partial(jax.jit, static_argnames=("cfg", "vcfg", "remat"))
def forward(
    params: dict,
    cfg: LMConfig,
    vcfg: VisionConfig,
    tokens: jax.Array,
    images: jax.Array,
    positions: jax.Array | None = None,
    segment_ids: jax.Array | None = None,
    remat: bool = False,
) -> jax.Array:
    """Full-sequence logits from token ids and images. [B, T], [B, H, W, 3] -> [B, T, V]."""
    visual = encode_images(params, vcfg, images)
    logits, _ = apply(params, cfg, vcfg, tokens, visual, positions, segment_ids, remat=remat)
    return logits


def param_labels(params: dict) -> dict:
    """'frozen' for every leaf of the ``lm`` subtree, 'train' for ``vision``'s (for optax)."""
    return {
        "lm": jax.tree.map(lambda _: "frozen", params["lm"]),
        "vision": jax.tree.map(lambda _: "train", params["vision"]),
    }


def count_params(tree: Any) -> int:
    return int(sum(x.size for x in jax.tree.leaves(tree)))
