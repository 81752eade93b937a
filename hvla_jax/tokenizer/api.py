"""Clips to tokens and back, and token-level editing.

A :class:`MotionTokenizer` bundles what encoding needs — the config, the encoder/decoder
parameters, the codebooks and the feature statistics — as one pytree, so it can be passed to
jitted functions and saved whole.

Tokens of a clip are ``[T', P]`` int32: T' = ceil(T / frames_per_token) token steps, one column
per stream (P = 5 body parts in token order for the compositional tokenizer, 1 for the
whole-body baseline). Editing works on the columns: take one part's column from another clip,
or mask it (``MASK``), then decode.
"""

from __future__ import annotations

import functools

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from hvla_jax import clip as clip_lib
from hvla_jax import features as F
from hvla_jax import skeleton
from hvla_jax.config import TokenizerConfig
from hvla_jax.errors import MotionDataError
from hvla_jax.tokenizer import quantizer as vq
from hvla_jax.tokenizer.training import from_streams, make_model, to_streams

MASK = -1  # a masked token: decoded from a zero latent


@flax.struct.dataclass
class MotionTokenizer:
    params: dict
    codebook: jnp.ndarray  # [P, K, D]
    mean: jnp.ndarray  # [93]
    std: jnp.ndarray  # [93]
    cfg: TokenizerConfig = flax.struct.field(pytree_node=False)
    fps: float = flax.struct.field(pytree_node=False, default=20.0)

    @property
    def frames_per_token(self) -> int:
        return self.cfg.frames_per_token


@jax.jit
def encode_features(tok: MotionTokenizer, x):
    """Normalised features [B, T, 93] (T a multiple of frames_per_token) -> tokens [B, T', P]."""
    model = make_model(tok.cfg)
    z = model.apply({"params": tok.params}, to_streams(x, tok.cfg), method="encode")
    p, b, t, d = z.shape
    idx = vq.nearest_codes(z.reshape(p, b * t, d), tok.codebook)
    return jnp.moveaxis(idx.reshape(p, b, t), 0, -1).astype(jnp.int32)


@jax.jit
def decode_tokens(tok: MotionTokenizer, tokens):
    """Tokens [B, T', P] (``MASK`` allowed) -> normalised features [B, T' * frames_per_token, 93]."""
    idx = jnp.moveaxis(tokens, -1, 0)  # [P, B, T']
    zq = vq.lookup(tok.codebook, jnp.maximum(idx, 0))
    zq = jnp.where((idx == MASK)[..., None], 0.0, zq)
    model = make_model(tok.cfg)
    out = model.apply({"params": tok.params}, zq, method="decode")
    return from_streams(out, tok.cfg)


def _check_features(x):
    if x.ndim != 3 or x.shape[-1] != F.FEATURE_DIM:
        raise MotionDataError(
            f"expected [B, T, {F.FEATURE_DIM}] features, got {list(x.shape)}", field="features"
        )
    _check_finite(x, None, "features")


def _check_finite(x, path: str | None, field: str) -> None:
    """MotionDataError for NaN/Inf: the nearest-code search would map them to code 0 silently."""
    bad = ~np.isfinite(x)
    if bad.any():
        where = np.argwhere(bad)[0]
        raise MotionDataError(
            f"{int(bad.sum())} non-finite values (NaN or Inf), the first at index {where.tolist()}",
            path,
            field,
        )


def pad_to_tokens(x, frames_per_token: int):
    """Edge-pad time (axis -2) up to a multiple of frames_per_token. [..., T, C] -> [..., T', C]."""
    t = x.shape[-2]
    extra = (-t) % frames_per_token
    if extra == 0:
        return x
    pad = [(0, 0)] * (x.ndim - 2) + [(0, extra), (0, 0)]
    return np.pad(np.asarray(x), pad, mode="edge")


def normalize(tok: MotionTokenizer, feats):
    return (feats - np.asarray(tok.mean)) / np.asarray(tok.std)


def _at_tokenizer_rate(tok: MotionTokenizer, joints, fps: float | None, path: str | None):
    """joints [T, 15, 3] (or a :class:`~hvla_jax.clip.Clip`, whose own fps is used) resampled
    from ``fps`` (default: the tokenizer's) to the tokenizer's rate: its velocity features
    assume ``tok.fps``, so joints at another rate would encode as faster or slower motion."""
    if fps is not None:
        fps = clip_lib.validate_fps(fps, path=path)
    if isinstance(joints, clip_lib.Clip):
        if fps is not None and abs(fps - joints.fps) > 1e-6:
            raise MotionDataError(
                f"fps {fps:g} given for a clip at {joints.fps:g} fps", path, "fps"
            )
        fps, joints = joints.fps, joints.joints
    joints = np.asarray(joints, np.float32)
    if fps is None or abs(fps - tok.fps) <= 1e-6:
        return joints
    return np.asarray(clip_lib.resample(joints, float(fps), float(tok.fps)), np.float32)


def encode(
    tok: MotionTokenizer, joints, *, fps: float | None = None, path: str | None = None
) -> np.ndarray:
    """A clip's joints [T, 15, 3] -> tokens [ceil(T' / frames_per_token), P]. joints are at
    ``fps`` (default ``tok.fps``) or a :class:`~hvla_jax.clip.Clip` at its own rate; either is
    resampled (linearly) to ``tok.fps`` first, T' frames."""
    joints = _at_tokenizer_rate(tok, joints, fps, path)
    fpt = tok.frames_per_token
    if joints.ndim != 3 or joints.shape[1:] != (skeleton.NUM_JOINTS, 3):
        raise MotionDataError(f"expected [T, 15, 3], got {list(joints.shape)}", path, "joints")
    if joints.shape[0] < max(fpt, 2):
        raise MotionDataError(
            f"clip has {joints.shape[0]} frames; the tokenizer needs at least {max(fpt, 2)} "
            f"(one token covers {fpt} frames)",
            path,
            "joints",
        )
    _check_finite(joints, path, "joints")
    x = normalize(tok, F.extract_features(joints, tok.fps))
    return np.array(encode_features(tok, jnp.asarray(pad_to_tokens(x[None], fpt))))[0]  # writable


def encode_normalized_features(tok: MotionTokenizer, x) -> np.ndarray:
    """Normalised features [B, T, 93] -> tokens [B, ceil(T / fpt), P] (edge-padded in time)."""
    x = np.asarray(x, np.float32)
    _check_features(x)
    if x.shape[1] < tok.frames_per_token:
        raise MotionDataError(
            f"{x.shape[1]} frames is shorter than one token ({tok.frames_per_token} frames)",
            field="features",
        )
    return np.asarray(encode_features(tok, jnp.asarray(pad_to_tokens(x, tok.frames_per_token))))


def _check_tokens(tokens, tok: MotionTokenizer) -> np.ndarray:
    tokens = np.asarray(tokens)
    p, k = tok.codebook.shape[0], tok.codebook.shape[1]
    if tokens.ndim != 2 or tokens.shape[1] != p:
        raise MotionDataError(
            f"expected [T', {p}] tokens, got {list(tokens.shape)}", field="tokens"
        )
    if tokens.shape[0] < 1:
        raise MotionDataError("expected at least one token step, got none", field="tokens")
    if not np.issubdtype(tokens.dtype, np.integer):
        raise MotionDataError(f"expected integer tokens, got {tokens.dtype}", field="tokens")
    bad = (tokens != MASK) & ((tokens < 0) | (tokens >= k))
    if bad.any():
        raise MotionDataError(
            f"token ids must be in [0, {k}) or MASK ({MASK}); got {tokens[bad][:5].tolist()}",
            field="tokens",
        )
    return tokens.astype(np.int32)


@functools.partial(jax.jit, static_argnames=("fps",))
def _tokens_to_joints(tok: MotionTokenizer, tokens, fps: float):
    """One compiled program per token count: decode, unnormalise, integrate the root (run op
    by op instead, every new length compiled a few hundred small programs)."""
    x = decode_tokens(tok, tokens)
    return F.recover_joints(x * tok.std + tok.mean, fps)


def decode(tok: MotionTokenizer, tokens, *, num_frames: int | None = None) -> np.ndarray:
    """Tokens [T', P] -> joints [T' * frames_per_token, 15, 3] (or the first ``num_frames``),
    in the canonical frame (root at the origin facing +x at frame 0)."""
    tokens = _check_tokens(tokens, tok)
    available = tokens.shape[0] * tok.frames_per_token
    if num_frames is not None and not 1 <= num_frames <= available:
        raise MotionDataError(
            f"num_frames {num_frames}: {tokens.shape[0]} token steps decode to {available} "
            f"frames; expected 1 to {available}",
            field="num_frames",
        )
    joints = np.asarray(_tokens_to_joints(tok, jnp.asarray(tokens[None]), fps=tok.fps))[0]
    return joints[:num_frames] if num_frames is not None else joints


def reconstruct(tok: MotionTokenizer, joints, *, fps: float | None = None) -> np.ndarray:
    """encode then decode, cropped to the input length at ``tok.fps``. [T, 15, 3] (at ``fps``,
    default ``tok.fps``, or a Clip at its own rate, as :func:`encode`) -> [T', 15, 3]."""
    joints = _at_tokenizer_rate(tok, joints, fps, None)
    return decode(tok, encode(tok, joints), num_frames=joints.shape[0])


def _part(tok: MotionTokenizer, part: str | int) -> int:
    if tok.cfg.layout != "parts":
        raise ValueError(
            f"part editing needs the compositional tokenizer (layout 'parts'); this one is "
            f"{tok.cfg.layout!r}"
        )
    if isinstance(part, str):
        return skeleton.part_index(part)
    index = int(part)
    if not 0 <= index < skeleton.NUM_PARTS:  # -1 would silently edit the last part
        raise ValueError(
            f"part index {part!r} out of range; expected 0 to {skeleton.NUM_PARTS - 1} or one "
            f"of {', '.join(skeleton.PART_NAMES)}"
        )
    return index


def replace_part(tok: MotionTokenizer, tokens, donor, part: str | int) -> np.ndarray:
    """``tokens`` with one part's column taken from ``donor`` (both [T', 5]).

    The result has the length of ``tokens``; a shorter donor is repeated cyclically, so the
    legs of a long walk can carry the arms of a short wave.
    """
    p = _part(tok, part)
    tokens = _check_tokens(tokens, tok).copy()
    donor = _check_tokens(donor, tok)
    reps = -(-tokens.shape[0] // donor.shape[0])
    tokens[:, p] = np.tile(donor[:, p], reps)[: tokens.shape[0]]
    return tokens


def mask_part(tok: MotionTokenizer, tokens, part: str | int) -> np.ndarray:
    """``tokens`` with one part's column set to ``MASK``."""
    p = _part(tok, part)
    tokens = _check_tokens(tokens, tok).copy()
    tokens[:, p] = MASK
    return tokens


def encode_many(
    tok: MotionTokenizer, clips, *, bucket: int = 32, batch: int = 64
) -> list[np.ndarray]:
    """Encode many clips (joints [T_i, 15, 3] at ``tok.fps``, or :class:`~hvla_jax.clip.Clip`
    objects at any rate, resampled to it; canonical frame) in length buckets: -> tokens
    [ceil(T_i' / fpt), P] each (T_i' frames at ``tok.fps``).

    The same tokens as :func:`encode` clip by clip, up to the edge padding (inside a bucket a
    clip is edge-padded past its end; the convolutions' receptive field makes the last token
    see the padding either way).

    A bucket's clips go through in batches of ``batch`` rows, the last one (or a smaller
    bucket) padded with empty rows to a power of two, so that the jitted encoder compiles once
    per (bucket length, batch shape) whatever the number of clips, and calls made chunk by
    chunk (``hvla lm data``) reuse its programs. (Each bucket at its own row count compiled
    anew in nearly every call: 5.8-6.4 s a 256-clip chunk on a 2-core CPU, against 1 s now.)
    """
    if batch < 1:
        raise ValueError(f"batch: expected a row count >= 1, got {batch}")
    fpt = tok.frames_per_token
    bucket = max(fpt, -(-bucket // fpt) * fpt)
    feats = []
    for i, j in enumerate(clips):
        j = _at_tokenizer_rate(tok, j, None, f"clips[{i}]")
        if j.ndim != 3 or j.shape[1:] != (skeleton.NUM_JOINTS, 3) or j.shape[0] < max(fpt, 2):
            raise MotionDataError(
                f"clip {i}: expected [T >= {max(fpt, 2)}, 15, 3] joints, got {list(j.shape)}",
                field="joints",
            )
        _check_finite(j, None, f"clips[{i}]")
        feats.append(np.asarray(normalize(tok, F.extract_features(j, tok.fps)), np.float32))
    groups: dict[int, list[int]] = {}
    for i, f in enumerate(feats):
        groups.setdefault(-(-f.shape[0] // bucket) * bucket, []).append(i)
    out: list[np.ndarray | None] = [None] * len(feats)
    for length, members in groups.items():
        for s in range(0, len(members), batch):
            rows = members[s : s + batch]
            shape = min(batch, 1 << (len(rows) - 1).bit_length())
            x = np.zeros((shape, length, F.FEATURE_DIM), np.float32)
            for r, i in enumerate(rows):
                x[r] = np.pad(feats[i], [(0, length - len(feats[i])), (0, 0)], mode="edge")
            idx = np.asarray(encode_features(tok, jnp.asarray(x)))
            for r, i in enumerate(rows):
                out[i] = idx[r, : -(-len(feats[i]) // fpt)].copy()
    return out
