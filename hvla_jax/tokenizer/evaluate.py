"""Reconstruction quality of a tokenizer on whole clips (no I/O).

Each clip is canonicalised, turned into normalised features, edge-padded to a length bucket
(so a few compiled shapes serve every length), encoded, decoded, cropped back and recovered
to joints; errors are measured against the canonical ground-truth joints — so the global
MPJPE includes any drift of the integrated root trajectory.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable

import jax
import jax.numpy as jnp
import numpy as np

from hvla_jax import features as F
from hvla_jax import metrics
from hvla_jax.clip import canonicalize
from hvla_jax.errors import MotionDataError
from hvla_jax.tokenizer import api
from hvla_jax.tokenizer import quantizer as vq
from hvla_jax.tokenizer.training import stream_names


def _bucket(t: int, size: int) -> int:
    return -(-t // size) * size


def reconstruct_batch(
    tok: api.MotionTokenizer, clips: list[np.ndarray], *, bucket: int = 32, edit=None
):
    """Reconstruct joint arrays [T_i, 15, 3]; returns (reconstructions, targets, tokens) lists.

    edit: optional ``f(features, reconstruction) -> reconstruction`` on each batch of normalised
      features [B, L, 93] (edge-padded after the clip) before the joints are recovered, e.g. the
      true values of some channels put back (experiments/tokenizer_drift_sources.py).
    """
    bucket = _bucket(bucket, tok.frames_per_token)
    need = max(tok.frames_per_token, 2)
    for i, j in enumerate(clips):
        if np.shape(j)[0] < need:
            raise MotionDataError(
                f"{np.shape(j)[0]} frames, fewer than one token window ({need})",
                field=f"clips[{i}]",
            )
    targets = [canonicalize(np.asarray(j, np.float32)) for j in clips]
    feats = [np.asarray(api.normalize(tok, F.extract_features(j, tok.fps))) for j in targets]
    groups: dict[int, list[int]] = {}
    for i, f in enumerate(feats):
        groups.setdefault(_bucket(f.shape[0], bucket), []).append(i)
    recon: list[np.ndarray | None] = [None] * len(clips)
    tokens: list[np.ndarray | None] = [None] * len(clips)
    for length, members in groups.items():
        x = np.stack(
            [
                np.pad(feats[i], [(0, length - feats[i].shape[0]), (0, 0)], mode="edge")
                for i in members
            ]
        )
        idx = api.encode_features(tok, jnp.asarray(x))
        out = api.decode_tokens(tok, idx)
        if edit is not None:
            out = edit(jnp.asarray(x), out)
        joints = np.asarray(F.recover_joints(out * tok.std + tok.mean, tok.fps))
        for row, i in enumerate(members):
            t = feats[i].shape[0]
            recon[i] = joints[row, :t]
            tokens[i] = np.asarray(idx[row, : -(-t // tok.frames_per_token)])
    return recon, targets, tokens


@functools.partial(jax.jit, static_argnums=3)
def _metrics(pred, target, mask, fps: float) -> dict:
    """Per-clip means over a padded batch [N, T, 15, 3] with mask [N, T] -> [N] each."""
    kw = {"mask": mask, "reduce": False}
    return {
        "mpjpe_mm": metrics.mpjpe(pred, target, **kw),
        "mpjpe_root_mm": metrics.mpjpe(pred, target, root_relative=True, **kw),
        "pa_mpjpe_mm": metrics.pa_mpjpe(pred, target, **kw),
        "vel_err_mm_s": metrics.velocity_error(pred, target, fps, **kw),
        "accel_err_mm_s2": metrics.acceleration_error(pred, target, fps, **kw),
    }


# What each metric averages over in a clip of T valid frames: frames, frame pairs, triples.
_FRAMES_LOST = {"vel_err_mm_s": 1, "accel_err_mm_s2": 2}


def _per_clip_metrics(pred, target, lengths, fps: float, chunk: int) -> dict[str, np.ndarray]:
    """Each clip's metrics [N] (float64) from a padded batch, ``chunk`` clips per compiled
    call, so the memory a call needs does not grow with the number of clips (an eval of 500
    whole clips on an H200 on 2026-12-24 compiled programs asking for over 100 GiB; which
    programs was not established). The last chunk is filled with masked copies, so every call
    has one shape."""
    n = pred.shape[0]
    chunk = max(1, min(chunk, n))
    lengths = np.asarray(lengths)
    parts: dict[str, list[np.ndarray]] = {}
    for lo in range(0, n, chunk):
        rows = np.arange(lo, lo + chunk)
        valid = rows < n
        rows = np.where(valid, rows, lo)
        mask = (np.arange(pred.shape[1])[None, :] < lengths[rows][:, None]) & valid[:, None]
        out = _metrics(pred[rows], target[rows], mask, fps)
        for k, v in out.items():
            parts.setdefault(k, []).append(np.asarray(v, np.float64)[valid])
    return {k: np.concatenate(v) for k, v in parts.items()}


def _frame_weighted(per_clip: dict[str, np.ndarray], lengths) -> dict[str, float]:
    """Per-clip means -> the mean over all valid frames (frame pairs, triples) of the clips."""
    lengths = np.asarray(lengths)
    result = {}
    for k, v in per_clip.items():
        w = np.maximum(lengths - _FRAMES_LOST.get(k, 0), 0).astype(np.float64)
        result[k] = float(np.sum(v * w) / max(w.sum(), 1.0))
    return result


def clip_metrics(
    recon: list[np.ndarray], targets: list[np.ndarray], fps: float, *, chunk: int = 64
) -> dict[str, np.ndarray]:
    """Each clip's errors, [N] per key (the keys of :func:`evaluate`'s errors), for joint arrays
    [T_i, 15, 3] of any lengths (e.g. :func:`reconstruct_batch`'s). Padded batches of one shape
    with a frame mask: one compiled program, not one per clip length (eager ops on arrays of a
    new shape each compile anew)."""
    t_max = max(t.shape[0] for t in targets)

    def padded(arrays):
        return np.stack([np.pad(a, [(0, t_max - a.shape[0]), (0, 0), (0, 0)], mode="edge")
                         for a in arrays])  # fmt: skip

    lengths = np.array([t.shape[0] for t in targets])
    return _per_clip_metrics(padded(recon), padded(targets), lengths, fps, chunk)


def evaluate(
    tok: api.MotionTokenizer,
    clips: Iterable[np.ndarray],
    *,
    bucket: int = 32,
    chunk: int = 64,
    edit=None,
) -> dict:
    """Mean errors over all frames of the clips, and codebook use (``chunk``: clips per
    compiled metrics call; ``edit``: as :func:`reconstruct_batch`'s).

    Keys: mpjpe_mm (global), mpjpe_root_mm (root-relative), pa_mpjpe_mm, vel_err_mm_s,
    accel_err_mm_s2, perplexity/<stream>, used_codes/<stream> (fraction of K), clips, frames.
    """
    clips = [np.asarray(c) for c in clips]
    if not clips:
        raise ValueError("evaluate: no clips")
    recon, targets, tokens = reconstruct_batch(tok, clips, bucket=bucket, edit=edit)
    lengths = np.array([t.shape[0] for t in targets])
    out = _frame_weighted(clip_metrics(recon, targets, tok.fps, chunk=chunk), lengths)
    frames = int(lengths.sum())
    all_idx = np.concatenate(tokens, axis=0).T  # [P, N]
    k = int(tok.codebook.shape[1])
    ppl = np.asarray(vq.perplexity(jnp.asarray(all_idx), k))
    for i, name in enumerate(stream_names(tok.cfg)):
        out[f"perplexity/{name}"] = float(ppl[i])
        out[f"perplexity_fraction/{name}"] = float(ppl[i]) / k
        out[f"used_codes/{name}"] = len(np.unique(all_idx[i])) / k
    out["clips"] = len(clips)
    out["frames"] = frames
    return out
