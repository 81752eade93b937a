"""Text-to-motion and conditional-task metrics: pure functions over embeddings and joints.

The text-to-motion protocol of Guo et al. (2022), over the embeddings of a text-motion evaluator
(:mod:`hvla_jax.eval.evaluator`; any [N, D] arrays work):

* **FID**: Fréchet distance between Gaussians fitted to real and generated motion embeddings
  (:func:`hvla_jax.metrics.fid`).
* **Diversity**: mean distance between the pairs of two random disjoint subsets of 300
  generated motions (:func:`hvla_jax.metrics.diversity`).
* **R-precision top-k**: the test set is shuffled into batches of 32 (the remainder dropped);
  in each, every motion ranks its own caption and the 31 others by Euclidean distance
  (``query="motion"``, as the paper describes; ``query="text"`` ranks motions per caption, as
  the reference code does); top-k is the fraction whose match is among the k nearest.
* **MM-Dist**: mean distance between each motion and its own caption.
* **MultiModality**: per caption, the mean distance between pairs of motions generated for it
  (10 pairs of 30 generations in the protocol), averaged over captions.

Each is drawn ``repeats`` times (20 in the protocol; fresh generations, batch shuffles and
subsets per draw) and reported as mean ± 1.96 · std / sqrt(repeats) (:class:`Estimate`; std
with ddof = 0 as the reference code).

Conditional tasks (errors in mm, per clip; :func:`confidence_interval` summarises them):
trajectory error for ``<Track>``, duration error for ``<Time>``, state error at the constrained
frames for ``<State>`` and completion MPJPE on the completed parts for ``<Occlusion>``.

Ties in a ranking count with their expected value under a random order, so collapsed
(identical) embeddings score exactly chance, never a free hit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from hvla_jax import metrics, skeleton, tasks

R_PRECISION_BATCH = 32
TOP_K = 3
DIVERSITY_PAIRS = 300
MULTIMODALITY_PAIRS = 10
REPEATS = 20


# --------------------------------------------------------------------------------------------
# Confidence intervals


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A metric over repeated draws: mean, std (ddof 0), ci95 = 1.96 std / sqrt(n), n."""

    mean: float
    std: float
    ci95: float
    n: int

    def __str__(self) -> str:
        return f"{self.mean:.4g} ± {self.ci95:.2g}"

    def as_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "ci95": self.ci95, "std": self.std, "n": self.n}


def confidence_interval(values) -> Estimate:
    """values [n] (n >= 1) -> :class:`Estimate` (ci95 is 0 for a single value)."""
    v = np.asarray(values, np.float64).reshape(-1)
    if v.size == 0:
        raise ValueError("values: need at least one value")
    if not np.isfinite(v).all():
        raise ValueError("values: holds NaN or inf")
    std = float(v.std())
    return Estimate(float(v.mean()), std, 1.96 * std / np.sqrt(v.size), int(v.size))


def summarize(draws: Sequence[Mapping[str, float]]) -> dict[str, Estimate]:
    """One dict of metrics per repeat -> {name: Estimate} (every draw must have the same keys)."""
    if not draws:
        raise ValueError("draws: need at least one repeat")
    keys = list(draws[0])
    for i, d in enumerate(draws):
        if list(d) != keys:
            raise ValueError(f"draws[{i}]: keys {sorted(d)} differ from draws[0]'s {sorted(keys)}")
    return {k: confidence_interval([d[k] for d in draws]) for k in keys}


# --------------------------------------------------------------------------------------------
# Embedding metrics


def _embeddings(x, name: str, min_rows: int = 1) -> np.ndarray:
    x = np.asarray(x, np.float64)
    if x.ndim != 2:
        raise ValueError(f"{name}: expected embeddings [N, D], got shape {list(x.shape)}")
    if x.shape[0] < min_rows:
        raise ValueError(f"{name}: need at least {min_rows} rows, got {x.shape[0]}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name}: holds NaN or inf")
    return x


def _pair(text_emb, motion_emb, min_rows: int = 1) -> tuple[np.ndarray, np.ndarray]:
    t = _embeddings(text_emb, "text_emb", min_rows)
    m = _embeddings(motion_emb, "motion_emb", min_rows)
    if t.shape != m.shape:
        raise ValueError(
            f"text_emb and motion_emb must pair up row by row: shapes {list(t.shape)} vs "
            f"{list(m.shape)}"
        )
    return t, m


def _rng(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def euclidean_distances(a, b) -> np.ndarray:
    """[N, D] x [M, D] -> [N, M] Euclidean distances (float64)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
    return np.sqrt(np.maximum(d2, 0.0))


def _top_k_hits(dist: np.ndarray, top_k: int) -> np.ndarray:
    """dist [B, B] (query i's match is column i) -> [B, top_k] expected hit of top-1..top-k."""
    own = np.diagonal(dist)[:, None]
    # exact ties with the match are rare in float; a nonzero gap below this is no tie
    tol = 1e-9 * np.maximum(1.0, np.abs(own))
    less = (dist < own - tol).sum(1)
    ties = (np.abs(dist - own) <= tol).sum(1) - 1  # other columns tied with the match
    k = np.arange(1, top_k + 1)[None, :]
    # rank = less + uniform{0..ties}: P(rank < k)
    return np.clip((k - less[:, None]) / (ties[:, None] + 1.0), 0.0, 1.0)


def _batches(n: int, batch_size: int, rng) -> np.ndarray:
    """A shuffled [num_batches, batch_size] index array (the remainder dropped)."""
    if n < batch_size:
        raise ValueError(f"R-precision needs at least batch_size = {batch_size} pairs, got {n}")
    perm = _rng(rng).permutation(n)
    nb = n // batch_size
    return perm[: nb * batch_size].reshape(nb, batch_size)


def r_precision(
    text_emb,
    motion_emb,
    *,
    batch_size: int = R_PRECISION_BATCH,
    top_k: int = TOP_K,
    rng=0,
    query: str = "motion",
) -> np.ndarray:
    """R-precision top-1..top_k over shuffled batches: [top_k], cumulative (top-1 <= top-2 ...).

    text_emb, motion_emb: [N, D], row i of each a matching pair (N >= batch_size).
    query: "motion" (each motion ranks the batch's captions) or "text" (each caption ranks the
      batch's motions). rng: seed or numpy Generator for the shuffle.
    Chance level is k / batch_size.
    """
    t, m = _pair(text_emb, motion_emb)
    if query not in ("motion", "text"):
        raise ValueError(f"query: expected 'motion' or 'text', got {query!r}")
    if not 1 <= top_k <= batch_size:
        raise ValueError(f"top_k: expected 1..batch_size ({batch_size}), got {top_k}")
    return _batched_hits(t, m, _batches(t.shape[0], batch_size, rng), top_k, query)


def _batched_hits(t, m, batches: np.ndarray, top_k: int, query: str) -> np.ndarray:
    hits = []
    for idx in batches:
        q, c = (m[idx], t[idx]) if query == "motion" else (t[idx], m[idx])
        hits.append(_top_k_hits(euclidean_distances(q, c), top_k))
    return np.concatenate(hits).mean(0)


def mm_dist(text_emb, motion_emb) -> float:
    """MM-Dist: mean Euclidean distance between paired rows of text_emb and motion_emb [N, D]."""
    t, m = _pair(text_emb, motion_emb)
    return float(np.linalg.norm(t - m, axis=1).mean())


def matching_metrics(
    text_emb, motion_emb, *, batch_size: int = R_PRECISION_BATCH, top_k: int = TOP_K, rng=0,
    query: str = "motion",
) -> dict[str, float]:  # fmt: skip
    """One draw of R-precision top-1..k and MM-Dist, both over the same shuffled batches."""
    t, m = _pair(text_emb, motion_emb)
    if query not in ("motion", "text"):
        raise ValueError(f"query: expected 'motion' or 'text', got {query!r}")
    idx = _batches(t.shape[0], batch_size, _rng(rng))
    rp = _batched_hits(t, m, idx, top_k, query)
    out = {f"r_precision_top{k + 1}": float(rp[k]) for k in range(top_k)}
    used = idx.reshape(-1)
    out["mm_dist"] = mm_dist(t[used], m[used])
    return out


def fid(real_emb, gen_emb) -> float:
    """FID between real [N_r, D] and generated [N_g, D] motion embeddings (N >= 2 each).

    Clipped at 0: identical sets give round-off of either sign (~1e-8), never a real negative."""
    r = _embeddings(real_emb, "real_emb", 2)
    g = _embeddings(gen_emb, "gen_emb", 2)
    if r.shape[1] != g.shape[1]:
        raise ValueError(f"real_emb and gen_emb dims differ: {r.shape[1]} vs {g.shape[1]}")
    return max(0.0, metrics.fid(r, g))


def diversity(emb, *, num_pairs: int = DIVERSITY_PAIRS, rng=0) -> float:
    """Diversity of [N, D] embeddings: two random disjoint subsets of ``num_pairs`` (clipped to
    N // 2), mean distance between their paired rows. rng: an int seed."""
    e = _embeddings(emb, "emb", 2)
    seed = int(_rng(rng).integers(2**31))
    return float(metrics.diversity(e.astype(np.float32), num_pairs, seed, disjoint=True))


def multimodality(emb, *, num_pairs: int = MULTIMODALITY_PAIRS, rng=0) -> float:
    """MultiModality of emb [C, G, D]: G >= 2 generations for each of C captions.

    Per caption, ``num_pairs`` random pairs of two different generations; the mean of their
    distances, averaged over captions."""
    e = np.asarray(emb, np.float64)
    if e.ndim != 3:
        raise ValueError(f"emb: expected [captions, generations, D], got {list(e.shape)}")
    c, g, _ = e.shape
    if c < 1 or g < 2:
        raise ValueError(f"emb: need >= 1 caption and >= 2 generations each, got {c} x {g}")
    r = _rng(rng)
    a = r.integers(0, g, size=(c, num_pairs))
    b = (a + r.integers(1, g, size=(c, num_pairs))) % g  # never the same generation
    rows = np.arange(c)[:, None]
    return float(np.linalg.norm(e[rows, a] - e[rows, b], axis=-1).mean())


def fid_noise_floor(emb, *, gen=None, repeats: int = REPEATS, rng=0) -> Estimate:
    """FID between two random disjoint halves of one real set [N, D]: the value a perfect
    generator of N/2 samples would score against N/2 real ones (finite-sample bias).

    FID's bias falls with the sample size, so this floor (N/2 against N/2) is about twice the
    one that applies to an FID of N samples against N. Compare it with ``gen`` given: the same
    halves, but the second one's rows taken from ``gen`` (one [N, D] array per repeat, or one
    for all; row i generated for the caption of real row i): the FID of the generations for one
    half's captions against the real motion of the other half, at the floor's sample size. The
    same ``rng`` gives the same halves with and without ``gen`` (a paired comparison)."""
    e = _embeddings(emb, "emb", 4)
    gens = None
    if gen is not None:
        gens = [gen] * repeats if np.ndim(gen) == 2 else list(gen)
        if len(gens) != repeats:
            raise ValueError(f"gen: {len(gens)} arrays for {repeats} repeats")
        gens = [_embeddings(g, f"gen[{i}]", 4) for i, g in enumerate(gens)]
        if any(g.shape != e.shape for g in gens):
            raise ValueError(f"gen: each array must have emb's shape {list(e.shape)} (one "
                             "generation per real row)")  # fmt: skip
    r = _rng(rng)
    vals = []
    for k in range(repeats):
        p = r.permutation(e.shape[0])
        h = e.shape[0] // 2
        other = e if gens is None else gens[k]
        vals.append(fid(e[p[:h]], other[p[h : 2 * h]]))
    return confidence_interval(vals)


def evaluate_t2m(
    text_emb,
    gen_emb: Sequence,
    real_emb,
    *,
    mm_emb: Sequence | None = None,
    repeats: int = REPEATS,
    batch_size: int = R_PRECISION_BATCH,
    top_k: int = TOP_K,
    diversity_pairs: int = DIVERSITY_PAIRS,
    mm_pairs: int = MULTIMODALITY_PAIRS,
    query: str = "motion",
    seed: int = 0,
) -> dict[str, Estimate]:
    """The full protocol with repeats: {fid, diversity, r_precision_top1..k, mm_dist,
    [multimodality]} -> :class:`Estimate`.

    text_emb: [N, D] embeddings of the N test captions.
    gen_emb: one [N, D] array per repeat (the motions generated for those captions, row by
      row), or a single [N, D] array reused by every repeat (then only the batch shuffles and
      subsets vary — e.g. for real motion as the "generation").
    real_emb: [N_r, D] real test motion embeddings, the FID reference.
    mm_emb: optional, one [C, G, D] array per repeat (or one for all) for MultiModality.
    """
    text = _embeddings(text_emb, "text_emb")
    if np.ndim(gen_emb) == 2:  # one set for every repeat (NumPy or JAX)
        gen_emb = [gen_emb] * repeats
    if len(gen_emb) != repeats:
        raise ValueError(f"gen_emb: {len(gen_emb)} arrays for {repeats} repeats")
    if mm_emb is not None:
        if np.ndim(mm_emb) == 3:
            mm_emb = [mm_emb] * repeats
        if len(mm_emb) != repeats:
            raise ValueError(f"mm_emb: {len(mm_emb)} arrays for {repeats} repeats")
    real = _embeddings(real_emb, "real_emb", 2)
    rng = np.random.default_rng(seed)
    draws = []
    for r in range(repeats):
        g = _embeddings(gen_emb[r], f"gen_emb[{r}]", 2)
        if g.shape != text.shape:
            raise ValueError(
                f"gen_emb[{r}] has shape {list(g.shape)}; text_emb has {list(text.shape)} "
                "(one generated motion per caption)"
            )
        d = {"fid": fid(real, g), "diversity": diversity(g, num_pairs=diversity_pairs, rng=rng)}
        d.update(matching_metrics(text, g, batch_size=batch_size, top_k=top_k, rng=rng,
                                  query=query))  # fmt: skip
        if mm_emb is not None:
            d["multimodality"] = multimodality(mm_emb[r], num_pairs=mm_pairs, rng=rng)
        draws.append(d)
    return summarize(draws)


# --------------------------------------------------------------------------------------------
# Conditional tasks (per clip; errors in mm)


def _clips(x: Sequence, name: str, min_frames: int = 2) -> list[np.ndarray]:
    if isinstance(x, np.ndarray) and x.ndim == 3:
        x = [x]  # one clip
    out = []
    for i, j in enumerate(x):
        j = np.asarray(j, np.float64)
        if j.ndim != 3 or j.shape[1:] != (skeleton.NUM_JOINTS, 3):
            raise ValueError(f"{name}[{i}]: expected [T, 15, 3], got {list(j.shape)}")
        if j.shape[0] < min_frames:
            raise ValueError(f"{name}[{i}]: need at least {min_frames} frames, got {j.shape[0]}")
        out.append(j)
    return out


def _same_count(a: Sequence, b: Sequence, na: str, nb: str) -> None:
    if len(a) != len(b):
        raise ValueError(f"{na} and {nb} must have one entry per clip: {len(a)} vs {len(b)}")


def trajectory_error(
    generated: Sequence, tracks: Sequence, joint: str = "root", *, frames_per_token: int = 4
) -> np.ndarray:
    """<Track>: mean distance (mm) between the generated and the conditioned trajectory.

    generated: clips [T_i, 15, 3] (canonical frame: root at x = y = 0 at frame 0).
    tracks: per clip the conditioned trajectory [T'_i, 3] at the token rate, laid out as
      :func:`hvla_jax.tasks.compute_tracks` (root relative to its frame-0 ground point; hands
      relative to the pelvis). joint: one of ``tasks.TRACK_JOINTS``.
    The generated clip must cover the same number of token steps. Returns [N] in mm.
    """
    gen = _clips(generated, "generated")
    _same_count(gen, tracks, "generated", "tracks")
    if joint not in tasks.TRACK_JOINTS:
        raise ValueError(f"joint: expected one of {tasks.TRACK_JOINTS}, got {joint!r}")
    which = tasks.TRACK_JOINTS.index(joint)
    out = []
    for i, (g, tr) in enumerate(zip(gen, tracks, strict=True)):
        tr = np.asarray(tr, np.float64)
        if tr.ndim != 2 or tr.shape[1] != 3:
            raise ValueError(f"tracks[{i}]: expected [T', 3], got {list(tr.shape)}")
        mine = tasks.compute_tracks(g, frames_per_token)[which]
        if mine.shape[0] != tr.shape[0]:
            raise ValueError(
                f"generated[{i}] spans {mine.shape[0]} token steps ({g.shape[0]} frames), "
                f"tracks[{i}] {tr.shape[0]}"
            )
        out.append(np.linalg.norm(mine - tr, axis=-1).mean() * metrics.M_TO_MM)
    return np.asarray(out)


class DurationError(NamedTuple):
    """Absolute duration errors per clip: frames [N] and seconds [N]."""

    frames: np.ndarray
    seconds: np.ndarray


def duration_error(generated_frames, target_frames, fps: float) -> DurationError:
    """<Time>: |generated length - asked length| per clip, in frames and seconds.

    generated_frames, target_frames: [N] frame counts (or clips [T, 15, 3] for generated)."""
    gen = [g.shape[0] if isinstance(g, np.ndarray) and g.ndim == 3 else g for g in generated_frames]
    gen = np.asarray(gen, np.float64).reshape(-1)
    tgt = np.asarray(target_frames, np.float64).reshape(-1)
    _same_count(gen, tgt, "generated_frames", "target_frames")
    if fps <= 0:
        raise ValueError(f"fps: expected > 0, got {fps}")
    if (tgt < 0).any() or (gen < 0).any():
        raise ValueError("generated_frames/target_frames: frame counts must be >= 0")
    err = np.abs(gen - tgt)
    return DurationError(err, err / fps)


def state_error(
    generated: Sequence,
    target_poses: Sequence,
    frames: Sequence,
    *,
    root_relative: bool = False,
    heading_aligned: bool = False,
) -> np.ndarray:
    """<State>: MPJPE (mm) at the constrained frames.

    generated: clips [T_i, 15, 3]. target_poses: per clip the asked poses [K_i, 15, 3] (or one
    pose [15, 3]). frames: per clip the frame index of each pose [K_i] (negative counts from the
    end: -1 is the last frame, as ``<StateN>``). root_relative: compare poses with the pelvis
    subtracted (pose only, not where the body is). heading_aligned: also turn each pose to face
    +x (:func:`~hvla_jax.clip.facing_angle`), so that neither where the body is nor which way it
    faces counts — what a <State> token holds, since the features it codes are in each frame's
    own heading frame. Returns [N] in mm.
    """
    gen = _clips(generated, "generated")
    _same_count(gen, target_poses, "generated", "target_poses")
    _same_count(gen, frames, "generated", "frames")
    out = []
    for i, (g, p, f) in enumerate(zip(gen, target_poses, frames, strict=True)):
        p = np.asarray(p, np.float64)
        p = p[None] if p.ndim == 2 else p
        f = np.atleast_1d(np.asarray(f, np.int64))
        if p.ndim != 3 or p.shape[1:] != (skeleton.NUM_JOINTS, 3):
            raise ValueError(f"target_poses[{i}]: expected [K, 15, 3], got {list(p.shape)}")
        if f.shape != (p.shape[0],):
            raise ValueError(f"frames[{i}]: {f.size} frame indices for {p.shape[0]} poses")
        if ((f >= g.shape[0]) | (f < -g.shape[0])).any():
            raise ValueError(f"frames[{i}]: {f.tolist()} out of range for {g.shape[0]} frames")
        g = np.asarray(g[f], np.float64)
        if heading_aligned:
            g, p = _heading_frame(g), _heading_frame(p)
        out.append(float(metrics.mpjpe(g, p, root_relative=root_relative or heading_aligned)))
    return np.asarray(out)


def _heading_frame(poses: np.ndarray) -> np.ndarray:
    """Poses [K, 15, 3] with the pelvis at the origin, each turned to face +x."""
    from hvla_jax.clip import facing_angle, rotate_z

    centred = poses - poses[:, skeleton.ROOT : skeleton.ROOT + 1]
    return rotate_z(centred, -facing_angle(poses)[:, None])


def _part_joints(parts) -> list[int]:
    if isinstance(parts, str):
        names = dict(tasks.OCCLUSIONS)
        if parts in names:
            parts = names[parts]
        elif parts in skeleton.PART_NAMES:
            parts = (skeleton.PART_NAMES.index(parts),)
        else:
            raise ValueError(
                f"parts: unknown {parts!r}; expected a part index, one of {skeleton.PART_NAMES} "
                f"or an occlusion name {[n for n, _ in tasks.OCCLUSIONS]}"
            )
    parts = [int(p) for p in np.atleast_1d(parts)]
    for p in parts:
        if not 0 <= p < skeleton.NUM_PARTS:
            raise ValueError(f"parts: index {p} out of range 0..{skeleton.NUM_PARTS - 1}")
    return sorted({j for p in parts for j in skeleton.PART_JOINTS[p]})


def completion_mpjpe(
    generated: Sequence, target: Sequence, parts, *, root_relative: bool = False
) -> np.ndarray:
    """<Occlusion>: MPJPE (mm) of the completed (occluded) parts' joints over all frames.

    generated, target: clips [T_i, 15, 3] of equal lengths. parts: the occluded part indices,
    a part name (``skeleton.PART_NAMES``) or an occlusion name of ``tasks.OCCLUSIONS``
    ("legs", "left arm and left leg", ...). Returns [N] in mm."""
    gen = _clips(generated, "generated")
    tgt = _clips(target, "target")
    _same_count(gen, tgt, "generated", "target")
    joints = _part_joints(parts)
    out = []
    for i, (g, t) in enumerate(zip(gen, tgt, strict=True)):
        if g.shape != t.shape:
            raise ValueError(
                f"generated[{i}] {list(g.shape)} and target[{i}] {list(t.shape)} differ in length"
            )
        if root_relative:
            g = g - g[:, skeleton.ROOT : skeleton.ROOT + 1]
            t = t - t[:, skeleton.ROOT : skeleton.ROOT + 1]
        out.append(float(metrics.mpjpe(g[:, joints], t[:, joints])))
    return np.asarray(out)
