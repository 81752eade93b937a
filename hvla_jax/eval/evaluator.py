"""The text-motion evaluator: two encoders into one embedding space, trained contrastively.

This plays the role of the HumanML3D evaluator (Guo et al. 2022) for our 15-joint skeleton:
FID, Diversity, R-precision, MM-Dist and MultiModality (:mod:`hvla_jax.eval.t2m`) are computed
on its embeddings. Pure model code (no I/O); the training loop and loading are in
:mod:`hvla_jax.eval.evaluator_runner`.

Motion encoder (:class:`MotionEncoder`): normalised 93-dim features [B, T, 93] with a frame mask
-> input projection -> ``down`` stride-2 temporal convolutions, each followed by a residual
convolution -> a small pre-LayerNorm transformer over the downsampled frames (learned positions,
padding masked out of the keys) -> attention pooling with a learned query -> [B, D]. Padding is
zeroed after every layer and the convolutions pad explicitly, so a clip's embedding does not
depend on how far it was padded (the bucketed embedding equals the unpadded one).

Text encoder: ``"minilm"`` — the frozen all-MiniLM-L6-v2 mean-pooled sentence embedding [B, 384]
(:mod:`third_party_models.minilm`, computed outside the gradient path and cached) through a
trainable MLP head (:class:`TextHead`); or ``"small"`` — a small transformer over hashed word
ids trained from scratch (:class:`SmallTextEncoder`), used when MiniLM is not installed.

Both embeddings are L2-normalised: distances lie in [0, 2] and Euclidean ranking equals cosine
ranking. Loss (:func:`contrastive_loss`): symmetric InfoNCE with a learnable temperature; a pair
whose caption text is the same as the anchor's (a duplicate caption in the batch) is masked out
of the negatives rather than pushed away.
"""

from __future__ import annotations

import dataclasses
import re
import zlib
from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from hvla_jax import features as F

TEXT_ENCODERS = ("auto", "minilm", "small")
MINILM_DIM = 384


@dataclasses.dataclass(frozen=True)
class EvaluatorConfig:
    """The evaluator's model, data and optimisation (one frozen, hashable section).

    embed_dim: D of the shared embedding space.
    max_frames: clips are padded to (or, longer, cropped to) this many frames; a multiple of
      2 ** down. 200 keeps every 2-10 s clip at 20 fps whole (HumanML3D's 196 at 20 fps).
    length_buckets: padded lengths used when embedding (max_frames is added if missing).
    width, down, conv_kernel: motion encoder channels, stride-2 downsamplings, kernel size.
    layers, heads, mlp_ratio: the motion transformer (and the small text encoder's).
    text_encoder: "minilm" (frozen all-MiniLM-L6-v2 + trainable head; preferred), "small"
      (trained from scratch over hashed words) or "auto" (minilm if its package is installed,
      else small, with a message). A run records the resolved choice in its config.json.
    text_width: hidden width of the text head / small text encoder.
    text_vocab, max_words: the small encoder's hashed vocabulary size and longest caption.
    split, split_key: the clips trained on (never any other split).
    steps, batch_size, learning_rate, warmup_steps, weight_decay, grad_clip: AdamW with linear
      warm-up then cosine decay to 1% of the peak.
    init_temperature, max_logit_scale: CLIP's learnable temperature (0.07) and its cap (100).
    """

    embed_dim: int = 512
    max_frames: int = 200
    length_buckets: tuple[int, ...] = (64, 128, 200)
    width: int = 256
    down: int = 2
    conv_kernel: int = 3
    layers: int = 2
    heads: int = 4
    mlp_ratio: int = 2
    text_encoder: str = "auto"
    text_width: int = 512
    text_vocab: int = 8192
    max_words: int = 48
    split: str = "train"
    split_key: str = "split_random"
    steps: int = 6000
    batch_size: int = 128
    learning_rate: float = 5e-4
    warmup_steps: int = 300
    weight_decay: float = 1e-2
    grad_clip: float = 1.0
    init_temperature: float = 0.07
    max_logit_scale: float = 100.0
    seed: int = 0
    log_every: int = 100
    eval_every: int = 1000
    checkpoint_every: int = 500
    keep_checkpoints: int = 3

    @property
    def stride(self) -> int:
        return 2**self.down

    @property
    def buckets(self) -> tuple[int, ...]:
        return tuple(sorted({b for b in self.length_buckets if b < self.max_frames}
                            | {self.max_frames}))  # fmt: skip

    def validate(self) -> None:
        if self.text_encoder not in TEXT_ENCODERS:
            raise ValueError(
                f"evaluator.text_encoder: expected one of {TEXT_ENCODERS}, got {self.text_encoder!r}"
            )
        for name in ("embed_dim", "width", "layers", "heads", "batch_size", "steps", "text_width"):
            if getattr(self, name) < 1:
                raise ValueError(f"evaluator.{name}: expected a positive integer")
        if self.batch_size < 2:
            raise ValueError("evaluator.batch_size: contrastive training needs at least 2")
        for b in self.buckets:
            if b % self.stride:
                raise ValueError(
                    f"evaluator: length bucket {b} is not a multiple of 2**down = {self.stride}"
                )
        if self.width % self.heads:
            raise ValueError(f"evaluator.width ({self.width}) must be a multiple of heads")


# --------------------------------------------------------------------------------------------
# Motion encoder


def downsample_mask(mask, stride: int = 2):
    """A frame mask [B, T] -> [B, ceil(T / stride)]: valid where any covered frame is valid."""
    b, t = mask.shape
    pad = (-t) % stride
    m = jnp.pad(mask, ((0, 0), (0, pad)))
    return m.reshape(b, -1, stride).max(-1)


class _Block(nn.Module):
    """Pre-LN transformer block over [B, L, W] with key padding masked out."""

    width: int
    heads: int
    mlp_ratio: int

    @nn.compact
    def __call__(self, x, mask):
        attn_mask = (mask[:, None, None, :] > 0) & (mask[:, None, :, None] > 0)
        # a fully padded row would attend to nothing (NaN); let it attend to itself instead
        attn_mask = attn_mask | jnp.eye(x.shape[1], dtype=bool)[None, None]
        h = nn.LayerNorm()(x)
        h = nn.MultiHeadDotProductAttention(num_heads=self.heads, qkv_features=self.width)(
            h, h, mask=attn_mask
        )
        x = x + h
        h = nn.LayerNorm()(x)
        h = nn.Dense(self.width * self.mlp_ratio)(h)
        h = nn.Dense(self.width)(nn.gelu(h))
        return (x + h) * mask[..., None]


class AttentionPool(nn.Module):
    """A learned query attends over the valid frames: [B, L, W], mask [B, L] -> [B, W]."""

    width: int
    heads: int

    @nn.compact
    def __call__(self, x, mask):
        q = self.param("query", nn.initializers.normal(0.02), (1, 1, self.width))
        q = jnp.broadcast_to(q, (x.shape[0], 1, self.width))
        m = (mask[:, None, None, :] > 0) | (mask.sum(-1) == 0)[:, None, None, None]
        out = nn.MultiHeadDotProductAttention(num_heads=self.heads, qkv_features=self.width)(
            q, nn.LayerNorm()(x), mask=m
        )
        return out[:, 0]


class MotionEncoder(nn.Module):
    """Normalised features x [B, T, 93] (T a multiple of 2**down), mask [B, T] -> [B, D]."""

    cfg: EvaluatorConfig

    @nn.compact
    def __call__(self, x, mask):
        c = self.cfg
        mask = mask.astype(x.dtype)
        k = c.conv_kernel
        same = ((k - 1) // 2, k // 2)  # explicit padding: outputs never depend on the length
        h = nn.Dense(c.width)(x) * mask[..., None]
        for _ in range(c.down):
            # stride 2, kernel 4, pad (1, 1): output frame i covers input frames 2i-1 .. 2i+2
            h = nn.Conv(c.width, (4,), strides=(2,), padding=[(1, 1)])(h)
            mask = downsample_mask(mask)
            h = nn.gelu(h) * mask[..., None]
            # LayerNorm maps zero padding to its bias: re-zero it before the convolution reads it
            r = nn.Conv(c.width, (k,), padding=[same])(nn.LayerNorm()(h) * mask[..., None])
            h = (h + nn.gelu(r)) * mask[..., None]
        pos = self.param(
            "positions", nn.initializers.normal(0.02), (c.max_frames // c.stride, c.width)
        )
        h = (h + pos[None, : h.shape[1]]) * mask[..., None]
        for _ in range(c.layers):
            h = _Block(c.width, c.heads, c.mlp_ratio)(h, mask)
        pooled = AttentionPool(c.width, c.heads)(h, mask)
        pooled = nn.LayerNorm()(pooled)
        return nn.Dense(c.embed_dim)(nn.gelu(nn.Dense(c.width)(pooled)))


# --------------------------------------------------------------------------------------------
# Text encoders


class TextHead(nn.Module):
    """Frozen MiniLM sentence embeddings [B, 384] -> [B, D] (a trainable residual MLP)."""

    cfg: EvaluatorConfig

    @nn.compact
    def __call__(self, e):
        c = self.cfg
        h = nn.Dense(c.text_width)(nn.LayerNorm()(e))
        h = h + nn.Dense(c.text_width)(nn.gelu(nn.Dense(c.text_width)(nn.gelu(h))))
        return nn.Dense(c.embed_dim)(nn.gelu(h))


_WORD_RE = re.compile(r"[a-z]+|\d+|[^\sa-z\d]")


def normalize_caption(text: str) -> str:
    """The caption identity used to find duplicates: lower case, single spaces, no final dot."""
    return " ".join(text.lower().split()).rstrip(" .")


def hash_words(texts: Sequence[str], vocab: int, max_words: int) -> tuple[np.ndarray, np.ndarray]:
    """Word ids for the small text encoder: lower-cased words, numbers and punctuation, each
    hashed (CRC-32, stable across runs and machines) into ids 1..vocab-1 (0 is padding).

    Returns (ids [N, max_words] int32, mask [N, max_words] int32); longer captions are cut."""
    ids = np.zeros((len(texts), max_words), np.int32)
    mask = np.zeros((len(texts), max_words), np.int32)
    for i, t in enumerate(texts):
        words = _WORD_RE.findall(t.lower())[:max_words] or ["."]
        for j, w in enumerate(words):
            ids[i, j] = 1 + zlib.crc32(w.encode()) % (vocab - 1)
            mask[i, j] = 1
    return ids, mask


class SmallTextEncoder(nn.Module):
    """Hashed word ids [B, L] with mask [B, L] -> [B, D]: embedding + positions, a small
    transformer, masked mean pooling. The fallback when MiniLM is not installed."""

    cfg: EvaluatorConfig

    @nn.compact
    def __call__(self, ids, mask):
        c = self.cfg
        mask = mask.astype(jnp.float32)
        h = nn.Embed(c.text_vocab, c.text_width)(ids)
        pos = self.param("positions", nn.initializers.normal(0.02), (c.max_words, c.text_width))
        h = (h + pos[None, : ids.shape[1]]) * mask[..., None]
        for _ in range(c.layers):
            h = _Block(c.text_width, c.heads, c.mlp_ratio)(h, mask)
        pooled = (h * mask[..., None]).sum(1) / jnp.maximum(mask.sum(1, keepdims=True), 1.0)
        return nn.Dense(c.embed_dim)(nn.gelu(nn.Dense(c.text_width)(nn.LayerNorm()(pooled))))


def l2_normalize(x):
    """Rows [..., D] scaled to unit length (a zero row stays near zero, never NaN)."""
    return x / jnp.maximum(jnp.linalg.norm(x, axis=-1, keepdims=True), 1e-6)


class Evaluator(nn.Module):
    """Both towers and the temperature. text_encoder must be resolved ("minilm" or "small")."""

    cfg: EvaluatorConfig

    def setup(self):
        c = self.cfg
        if c.text_encoder not in ("minilm", "small"):
            raise ValueError(f"Evaluator: unresolved text_encoder {c.text_encoder!r}")
        self.motion = MotionEncoder(c)
        self.text = TextHead(c) if c.text_encoder == "minilm" else SmallTextEncoder(c)
        self.logit_scale = self.param(
            "logit_scale", lambda _: jnp.asarray(np.log(1.0 / c.init_temperature), jnp.float32)
        )

    def embed_motion(self, x, mask):
        """x [B, T, 93] normalised features, mask [B, T] -> unit vectors [B, D]."""
        return l2_normalize(self.motion(x, mask))

    def embed_text(self, text: dict):
        """text: {"minilm": [B, 384]} or {"ids": [B, L], "mask": [B, L]} -> unit vectors [B, D]."""
        if self.cfg.text_encoder == "minilm":
            return l2_normalize(self.text(text["minilm"]))
        return l2_normalize(self.text(text["ids"], text["mask"]))

    def __call__(self, x, mask, text: dict):
        return self.embed_motion(x, mask), self.embed_text(text), self.logit_scale


# --------------------------------------------------------------------------------------------
# Loss, state, step


def contrastive_loss(motion_emb, text_emb, caption_ids, logit_scale):
    """Symmetric InfoNCE over a batch, duplicate captions masked out of the negatives.

    motion_emb, text_emb: [B, D] unit vectors (row i of each is a matching pair).
    caption_ids: [B] int, equal for equal caption text (after :func:`normalize_caption`);
      the off-diagonal pairs (i, j) with caption_ids[i] == caption_ids[j] are neither positives
      nor negatives (their logits are removed), since the text of j also describes motion i.
    logit_scale: scalar log of the inverse temperature.
    Returns (loss, metrics) with the motion->text batch accuracy.
    """
    scale = jnp.exp(logit_scale)
    logits = scale * motion_emb @ text_emb.T  # [B, B]: motion i vs text j
    b = logits.shape[0]
    same = caption_ids[:, None] == caption_ids[None, :]
    drop = same & ~jnp.eye(b, dtype=bool)
    logits = jnp.where(drop, -1e9, logits)
    labels = jnp.arange(b)
    l_m2t = optax.softmax_cross_entropy_with_integer_labels(logits, labels).mean()
    l_t2m = optax.softmax_cross_entropy_with_integer_labels(logits.T, labels).mean()
    loss = 0.5 * (l_m2t + l_t2m)
    acc = (logits.argmax(1) == labels).mean()
    return loss, {
        "loss": loss,
        "accuracy_m2t": acc,
        "temperature": 1.0 / scale,
        "duplicate_pairs": drop.sum() / 2,
    }


@flax.struct.dataclass
class TrainState:
    step: jnp.ndarray
    params: Any
    opt_state: Any


def make_optimizer(cfg: EvaluatorConfig) -> optax.GradientTransformation:
    schedule = optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=cfg.learning_rate,
        warmup_steps=max(1, cfg.warmup_steps),
        decay_steps=max(cfg.steps, cfg.warmup_steps + 1),
        end_value=cfg.learning_rate * 0.01,
    )
    # no weight decay on the temperature (CLIP), the norms or the biases
    decay = lambda p: jax.tree_util.tree_map_with_path(
        lambda path, x: x.ndim > 1 and "logit_scale" not in jax.tree_util.keystr(path), p
    )
    return optax.chain(
        optax.clip_by_global_norm(cfg.grad_clip),
        optax.adamw(schedule, weight_decay=cfg.weight_decay, mask=decay),
    )


def dummy_text(cfg: EvaluatorConfig, batch: int) -> dict:
    if cfg.text_encoder == "minilm":
        return {"minilm": jnp.zeros((batch, MINILM_DIM), jnp.float32)}
    z = jnp.zeros((batch, cfg.max_words), jnp.int32)
    return {"ids": z, "mask": z.at[:, 0].set(1)}


def init_state(cfg: EvaluatorConfig, rng) -> TrainState:
    model = Evaluator(cfg)
    x = jnp.zeros((2, cfg.max_frames, F.FEATURE_DIM), jnp.float32)
    mask = jnp.ones((2, cfg.max_frames), jnp.float32)
    params = model.init(rng, x, mask, dummy_text(cfg, 2))["params"]
    return TrainState(jnp.zeros((), jnp.int32), params, make_optimizer(cfg).init(params))


def make_train_step(cfg: EvaluatorConfig):
    """jit(train_step)(state, batch) -> (state, metrics); the state is donated.

    batch: {"x": [B, T, 93], "mask": [B, T], "caption_ids": [B], "text": {...}}.
    """
    model = Evaluator(cfg)
    opt = make_optimizer(cfg)
    max_log = float(np.log(cfg.max_logit_scale))

    def loss_fn(params, batch):
        m, t, s = model.apply({"params": params}, batch["x"], batch["mask"], batch["text"])
        return contrastive_loss(m, t, batch["caption_ids"], s)

    def step(state: TrainState, batch):
        (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, batch)
        updates, opt_state = opt.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        # CLIP clips the temperature so the logits cannot grow without bound
        params = {**params, "logit_scale": jnp.clip(params["logit_scale"], 0.0, max_log)}
        metrics["grad_norm"] = optax.global_norm(grads)
        return TrainState(state.step + 1, params, opt_state), metrics

    return jax.jit(step, donate_argnums=0)


def make_embed_fns(cfg: EvaluatorConfig):
    """(embed_motion(params, x, mask), embed_text(params, text)), jitted, -> [B, D] unit vectors."""
    model = Evaluator(cfg)
    motion = jax.jit(
        lambda p, x, m: model.apply({"params": p}, x, m, method=Evaluator.embed_motion)
    )
    text = jax.jit(lambda p, t: model.apply({"params": p}, t, method=Evaluator.embed_text))
    return motion, text
