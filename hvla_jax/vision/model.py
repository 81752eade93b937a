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
    vision/position/...                    the position head (position_head): dense/ on the
                                           mean patch, or soft_argmax/; present/ per kind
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
import optax

from hvla_jax.config import NUM_OBJECT_KINDS, LMConfig, VisionConfig
from hvla_jax.lm import model as lm_model

_INIT = nn.initializers.normal(stddev=0.02)


def preprocess(images: jax.Array) -> jax.Array:
    """RGB [B, H, W, 3] of integers 0..255 (uint8, or any integer dtype) or floats in [0, 1]
    -> float32 in [-1, 1]. ValueError naming ``images`` for another dtype, and (where the
    array is concrete, not traced under jit) for values outside those ranges."""
    dt = jnp.dtype(images.dtype)
    integer = jnp.issubdtype(dt, jnp.integer)
    if not integer and not jnp.issubdtype(dt, jnp.floating):
        raise ValueError(
            f"images: expected integers 0..255 (uint8) or floats in [0, 1], got dtype {dt}"
        )
    if dt != jnp.uint8 and not isinstance(images, jax.core.Tracer):
        _check_range(np.asarray(images), 255 if integer else 1)
    x = images.astype(jnp.float32)
    if integer:
        x = x / 255.0
    return x * 2.0 - 1.0


def _check_range(values: np.ndarray, top: int) -> None:
    if values.size == 0:
        return
    lo, hi = values.min(), values.max()
    if not (np.isfinite(lo) and np.isfinite(hi) and lo >= 0 and hi <= top):
        want = "integers 0..255" if top == 255 else "floats in [0, 1]"
        raise ValueError(f"images: expected {want} ({values.dtype}), got values {lo}..{hi}")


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
        if not v.cross_mlp:  # the cross-attention alone: no feed-forward that reads only the text
            return x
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
            patches = jnp.zeros((1, vcfg.num_patches, vcfg.d_model), jnp.float32)
            tree["position"] = PositionHead(vcfg).init(r_p, patches)["params"]
        if vcfg.position_tokens:
            pred = jnp.zeros((1, *_prediction_shape(vcfg)), jnp.float32)
            tree["where"] = PositionTokens(vcfg).init(jax.random.fold_in(rng, 8), pred)["params"]
        return nn.meta.unbox(tree)

    return jax.jit(init)


def init_vision_params(cfg: LMConfig, vcfg: VisionConfig, rng: jax.Array) -> dict:
    """The trainable subtree ``{'encoder', 'xattn'}`` for a language model of config ``cfg``."""
    cfg.validate()
    vcfg.validate(cfg)
    return _init_fn(cfg, vcfg)(rng)


class PositionTokens(nn.Module):
    """The position head's prediction -> visual tokens: Fourier features of the predicted
    direction and distance, a GELU MLP, LayerNorm (the scale of the encoder's own output
    tokens), so where the object is becomes a token that differs a lot between scenes rather
    than a small shift of every patch token.

    [B, 3] (the target) -> [B, position_tokens, Dv]; with ``position_objects``, [B, K, 4]
    (each kind's position and presence logit) -> [B, K * position_tokens, Dv], the kind's
    learned embedding added to its tokens' features so the cross-attention can tell them apart.
    """

    vcfg: VisionConfig

    @nn.compact
    def __call__(self, pred):
        v = self.vcfg
        dt = jnp.dtype(v.dtype)
        pred = pred.astype(jnp.float32)
        b = pred.shape[0]
        pos = pred[..., :3]
        if v.position_objects:
            # a kind's position counts as much as it is there: recorded positions are zeros for
            # an absent kind (teacher forcing), but the head's prediction for one is arbitrary
            # (its loss covers present objects only), so without this the tokens the
            # cross-attention reads at generation differ from those it was trained on
            pos = pos * jax.nn.sigmoid(pred[..., 3:4])
        ang = pos[..., None] * (jnp.pi * 2.0 ** jnp.arange(4.0))
        lead = pos.shape[:-1]
        f = jnp.concatenate(
            [pos, jnp.sin(ang).reshape(*lead, -1), jnp.cos(ang).reshape(*lead, -1)], -1
        )
        if v.position_objects:  # [B, K, F]: with the presence probability and the kind
            f = jnp.concatenate([f, jax.nn.sigmoid(pred[..., 3:4])], -1)
        h = nn.Dense(v.d_ff, kernel_init=_INIT, name="mlp_in")(f)
        if v.position_objects:
            h = h + self.param("kind", _INIT, (NUM_OBJECT_KINDS, v.d_ff))
        h = nn.gelu(h)
        h = nn.Dense(v.position_tokens * v.d_model, kernel_init=_INIT, name="mlp_out")(h)
        h = h.reshape(b, v.num_position_tokens, v.d_model)
        return nn.LayerNorm(dtype=dt, name="norm")(h).astype(dt)


def encode(params: dict, vcfg: VisionConfig, images: jax.Array, teacher=None):
    """images [B, H, W, 3] -> (visual tokens [B, N, Dv], position prediction [B, 3] or None).

    N = ``vcfg.num_visual_tokens``: the encoder's patch tokens (unless ``patch_tokens`` is
    off), then (``position_tokens``) the tokens made from the position head's prediction.
    ``params``: the full tree. teacher: optional (positions [B, 3], use [B] bool): rows where
    ``use`` is set make their position tokens from the given positions instead of the
    prediction (training's teacher forcing). With ``position_objects`` the prediction is
    [B, K, 4] and the given positions are :func:`object_targets`' (positions [B, K, 3],
    present [B, K]), presence as a logit of +-8."""
    vis = params["vision"]
    patches = ImageEncoder(vcfg).apply({"params": vis["encoder"]}, images)
    pred = predict_position(params, vcfg, patches) if vcfg.position_head else None
    if vcfg.position_tokens:
        src = pred
        if teacher is not None:
            true = teacher_prediction(vcfg, teacher[0]).astype(pred.dtype)
            use = teacher[1].reshape(-1, *([1] * (pred.ndim - 1)))
            src = jnp.where(use, true, pred)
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
    """``position_pool="attention"``: patches [B, N, Dv] -> [B, heads, 3]. Per head, a score per
    patch, softmax over patches; each patch proposes a position from its token plus a learned
    offset for its place in the image; the prediction is the weighted proposal."""

    heads: int = 1

    @nn.compact
    def __call__(self, patches):
        x = patches.astype(jnp.float32)
        h = self.heads
        w = jax.nn.softmax(nn.Dense(h, name="score")(x), axis=1)  # [B, N, h]
        place = self.param("place", nn.initializers.zeros, (x.shape[1], h * 3))
        proposal = nn.Dense(h * 3, name="propose")(x) + place  # [B, N, h * 3]
        proposal = proposal.reshape(*proposal.shape[:2], h, 3)
        return jnp.einsum("bnh,bnhk->bhk", w, proposal)


class PositionHead(nn.Module):
    """patches [B, N, Dv] -> the prediction: [B, 3] (the target), or with ``position_objects``
    [B, K, 4] (each kind's direction and distance, then its presence logit)."""

    vcfg: VisionConfig

    @nn.compact
    def __call__(self, patches):
        v = self.vcfg
        x = patches.astype(jnp.float32)
        k = NUM_OBJECT_KINDS if v.position_objects else 1
        if v.position_pool == "mean":
            pos = nn.Dense(k * 3, name="dense")(jnp.mean(x, axis=1)).reshape(-1, k, 3)
        else:
            pos = SoftArgmaxHead(k, name="soft_argmax")(x)
        if not v.position_objects:
            return pos[:, 0]
        present = nn.Dense(k, name="present")(jnp.max(x, axis=1))  # [B, K] logits
        return jnp.concatenate([pos, present[..., None]], axis=-1)


def _prediction_shape(vcfg: VisionConfig) -> tuple[int, ...]:
    return (NUM_OBJECT_KINDS, 4) if vcfg.position_objects else (3,)


def predict_position(params: dict, vcfg: VisionConfig, patches: jax.Array) -> jax.Array:
    """The position head (``VisionConfig.position_head``) on the encoder's patch tokens:
    patches [B, N, Dv] -> [B, 3], the prediction of :func:`position_target`; with
    ``position_objects`` [B, K, 4], of :func:`object_targets` (presence as a logit)."""
    return PositionHead(vcfg).apply({"params": params["vision"]["position"]}, patches)


def position_target(xy) -> np.ndarray:
    """What the position head learns for a target object at ``xy`` (metres, robot frame: x
    ahead, y left): its unit direction (x, y) / d and its distance d / 3 m. [..., 2] -> [..., 3]."""
    xy = np.asarray(xy, np.float32)
    d = np.linalg.norm(xy, axis=-1, keepdims=True)
    return np.concatenate([xy / np.maximum(d, 1e-6), d / 3.0], axis=-1)


def object_targets(scenes_objects) -> tuple[np.ndarray, np.ndarray]:
    """What the ``position_objects`` head learns: for each scene a mapping {kind index: xy}
    of the objects in it -> (positions [N, K, 3] (:func:`position_target`, zeros where a kind
    is absent), present [N, K] float32 0/1)."""
    n = len(scenes_objects)
    pos = np.zeros((n, NUM_OBJECT_KINDS, 3), np.float32)
    present = np.zeros((n, NUM_OBJECT_KINDS), np.float32)
    for i, objs in enumerate(scenes_objects):
        for k, xy in objs.items():
            if not 0 <= int(k) < NUM_OBJECT_KINDS:
                raise ValueError(f"object kind index {k}: expected 0..{NUM_OBJECT_KINDS - 1}")
            pos[i, int(k)] = position_target(xy)
            present[i, int(k)] = 1.0
    return pos, present


def teacher_prediction(vcfg: VisionConfig, true) -> jax.Array:
    """Recorded positions in the shape of the head's prediction (teacher forcing, and the
    oracle evaluation): the target [B, 3] as it is; with ``position_objects`` (positions
    [B, K, 3], present [B, K]) -> [B, K, 4], presence as a logit of +-8."""
    if not vcfg.position_objects:
        return jnp.asarray(true, jnp.float32)
    pos, present = true
    logit = (jnp.asarray(present, jnp.float32) * 2.0 - 1.0) * 8.0
    return jnp.concatenate([jnp.asarray(pos, jnp.float32), logit[..., None]], -1)


def position_loss(vcfg: VisionConfig, pred: jax.Array, batch: dict) -> jax.Array:
    """The position head's loss: the mean squared error of the target's prediction; with
    ``position_objects``, the presence cross-entropy plus the squared error of the present
    kinds' positions (summed over the 3 components, averaged over present objects / 3).

    batch may hold ``position_mask`` [B] (1: the row counts, 0: it does not, e.g. a blank
    image's row); the loss is then over the rows that count alone (0 when none does)."""
    mask = batch.get("position_mask")
    if not vcfg.position_objects:
        if mask is None:
            return jnp.mean(jnp.square(pred - batch["target_position"]))
        se = jnp.mean(jnp.square(pred - batch["target_position"]), -1)
        return jnp.sum(se * mask) / jnp.maximum(jnp.sum(mask), 1.0)
    present = batch["object_present"]
    bce = optax.sigmoid_binary_cross_entropy(pred[..., 3], present)
    se = jnp.sum(jnp.square(pred[..., :3] - batch["object_positions"]), -1)
    if mask is None:
        return jnp.mean(bce) + jnp.sum(se * present) / (3.0 * jnp.maximum(jnp.sum(present), 1.0))
    m = jnp.asarray(mask, jnp.float32)[:, None]
    rows = jnp.maximum(jnp.sum(m), 1.0) * bce.shape[-1]
    present = present * m
    return jnp.sum(bce * m) / rows + jnp.sum(se * present) / (
        3.0 * jnp.maximum(jnp.sum(present), 1.0)
    )


def position_metrics(vcfg: VisionConfig, pred: np.ndarray, rows: dict) -> dict[str, float]:
    """How well the head sees, on held-out rows: the median bearing error (degrees) and the
    bearings' correlation, of the target or (``position_objects``) of every present object,
    the distance's median error (m), and (``position_objects``) presence accuracy."""
    pred = np.asarray(pred, np.float64)
    if vcfg.position_objects:
        present = np.asarray(rows["object_present"]) > 0.5
        true = np.asarray(rows["object_positions"])[present]
        out = {"presence_accuracy": float(np.mean((pred[..., 3] > 0) == present))}
        pred = pred[..., :3][present]
    else:
        true, out = np.asarray(rows["target_position"]), {}
    b_pred = np.degrees(np.arctan2(pred[:, 1], pred[:, 0]))
    b_true = np.degrees(np.arctan2(true[:, 1], true[:, 0]))
    err = np.abs((b_pred - b_true + 180.0) % 360.0 - 180.0)
    out["bearing_error_median_deg"] = float(np.median(err))
    out["bearing_spread_deg"] = float(np.std(b_true))
    out["bearing_correlation"] = float(np.corrcoef(b_pred, b_true)[0, 1]) if len(err) > 1 else 0.0
    out["distance_error_median_m"] = float(np.median(np.abs(pred[:, 2] - true[:, 2]) * 3.0))
    return out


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
