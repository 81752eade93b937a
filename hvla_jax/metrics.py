"""Motion metrics: joint and smoothness errors, foot skating, penetration, FID, diversity.

Used for tokenizer reconstruction quality, controller tracking in physics (the paper's
E_mpjpe^g, E_mpjpe^pa, E_vel, E_accel) and text-to-motion evaluation (FID, Diversity).

Conventions
-----------
* Positions are metres, z up (:mod:`hvla_jax.skeleton`); every error is returned in
  millimetres (mm, mm/s, mm/s^2).
* Joint arrays are ``[..., T, J, 3]``: any leading batch dims, then frames, joints, xyz.
* ``mask`` (optional) marks valid entries of padded batches: per frame ``[..., T]`` or per
  joint ``[..., T, J]`` (1/True = valid). Means are taken over valid entries only; a mean over
  no valid entry is 0 (never NaN, so batch means stay finite).
* ``reduce=True`` (default) pools over everything, leading dims included (a frame-weighted mean
  over a batch); ``reduce=False`` returns one value per sequence, shape ``[...]``.

The joint/trajectory metrics are pure ``jax.numpy`` (jittable; pass ``reduce`` and other
Python-level options as static arguments) and accept NumPy input. :func:`diversity` is jittable
too. The Fréchet distance needs a float64 matrix square root and runs on the host in
NumPy/SciPy (:func:`calculate_activation_statistics`, :func:`frechet_distance`, :func:`fid`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from hvla_jax import skeleton

M_TO_MM = 1000.0


# --------------------------------------------------------------------------------------------
# Helpers


def _check_pair(pred, target) -> tuple[jax.Array, jax.Array]:
    pred = jnp.asarray(pred)
    target = jnp.asarray(target)
    if pred.shape != target.shape:
        raise ValueError(f"pred and target shapes differ: {pred.shape} vs {target.shape}")
    if pred.ndim < 3 or pred.shape[-1] != 3:
        raise ValueError(f"expected joints of shape [..., T, J, 3], got {pred.shape}")
    return pred, target


def _joint_mask(mask, shape: tuple[int, ...]) -> jax.Array | None:
    """A per-frame [..., T] or per-joint [..., T, J] mask as float [..., T, J] (``shape``)."""
    if mask is None:
        return None
    mask = jnp.asarray(mask)
    if mask.shape == shape[:-1]:  # per frame: broadcast over joints
        mask = mask[..., None]
    elif mask.ndim != len(shape):
        raise ValueError(
            f"mask must be per frame {list(shape[:-1])} or per joint {list(shape)}, "
            f"got {list(mask.shape)}"
        )
    return jnp.broadcast_to(mask, shape).astype(jnp.float32)


def _masked_mean(err: jax.Array, mask: jax.Array | None, reduce: bool) -> jax.Array:
    """Mean of err [..., T, J] over valid entries: scalar (reduce) or per sequence [...]."""
    axes = None if reduce else (-2, -1)
    if mask is None:
        return err.mean(axis=axes)
    # where, not a product: a NaN/Inf in a masked entry (padding) would survive ``* 0``
    total = jnp.where(mask > 0, err, 0.0).sum(axis=axes)
    count = mask.sum(axis=axes)
    return jnp.where(count > 0, total / jnp.maximum(count, 1.0), 0.0)


def _window_mask(mask: jax.Array | None, width: int) -> jax.Array | None:
    """Valid iff all ``width`` consecutive frames are valid: [..., T, J] -> [..., T-width+1, J]."""
    if mask is None:
        return None
    t_out = mask.shape[-2] - width + 1
    out = mask[..., :t_out, :]
    for k in range(1, width):
        out = out * mask[..., k : k + t_out, :]
    return out


# --------------------------------------------------------------------------------------------
# Joint position errors


def joint_errors(pred, target) -> jax.Array:
    """Euclidean error of every joint in every frame, mm. [..., T, J, 3] x2 -> [..., T, J]."""
    pred, target = _check_pair(pred, target)
    return jnp.linalg.norm(pred - target, axis=-1) * M_TO_MM


def mpjpe(pred, target, *, root_relative: bool = False, mask=None, reduce: bool = True):
    """Mean per-joint position error in mm.

    pred, target: [..., T, J, 3] metres.
    root_relative: subtract the root joint (``skeleton.ROOT``) from every joint per frame first,
      so global translation errors are ignored (the root's own error becomes 0 and still counts
      in the mean over joints, as usual). False gives the global error (E_mpjpe^g).
    mask: optional [..., T] or [..., T, J] validity.
    Returns: scalar (reduce) or [...] per sequence.
    """
    pred, target = _check_pair(pred, target)
    if root_relative:
        pred = pred - pred[..., skeleton.ROOT : skeleton.ROOT + 1, :]
        target = target - target[..., skeleton.ROOT : skeleton.ROOT + 1, :]
    err = joint_errors(pred, target)
    return _masked_mean(err, _joint_mask(mask, err.shape), reduce)


def procrustes_align(pred, target, *, eps: float = 1e-8) -> jax.Array:
    """Per-frame similarity transform of ``pred`` onto ``target`` (least squares).

    pred, target: [..., J, 3] (any leading dims; each [J, 3] set is aligned on its own).
    Returns pred aligned: s * R (pred - mu_p) + mu_t, [..., J, 3], where R is a proper rotation
    (reflections are corrected: det R = +1), s > 0 the scale and mu the centroids (Umeyama 1991).
    A degenerate pred (all joints at one point) maps to the target's centroid.
    """
    pred = jnp.asarray(pred)
    target = jnp.asarray(target)
    mu_p = pred.mean(axis=-2, keepdims=True)
    mu_t = target.mean(axis=-2, keepdims=True)
    x = pred - mu_p
    y = target - mu_t
    # Cross-covariance K = X^T Y [..., 3, 3]; with K = U S V^T the optimal rotation acting on
    # column vectors is R = V diag(1, 1, d) U^T, d = sign det(V U^T) to rule out reflections.
    k = jnp.swapaxes(x, -1, -2) @ y
    u, s, vt = jnp.linalg.svd(k)
    v = jnp.swapaxes(vt, -1, -2)
    d = jnp.sign(jnp.linalg.det(v @ jnp.swapaxes(u, -1, -2)))
    d = jnp.where(d == 0, 1.0, d)
    z = jnp.stack([jnp.ones_like(d), jnp.ones_like(d), d], axis=-1)  # [..., 3]
    r = (v * z[..., None, :]) @ jnp.swapaxes(u, -1, -2)
    var_x = (x**2).sum(axis=(-2, -1))
    scale = (s * z).sum(axis=-1) / jnp.maximum(var_x, eps)  # trace(diag(z) S) / |X|^2
    # Rows are points, so apply R as x @ R^T.
    return scale[..., None, None] * (x @ jnp.swapaxes(r, -1, -2)) + mu_t


def pa_mpjpe(pred, target, *, mask=None, reduce: bool = True):
    """Procrustes-aligned MPJPE in mm (E_mpjpe^pa).

    Each frame of pred is aligned to the target frame by the best similarity transform
    (rotation, uniform scale, translation; :func:`procrustes_align`), then the MPJPE is taken.
    pred, target: [..., T, J, 3] metres. mask: optional [..., T] or [..., T, J] (the alignment
    itself uses all joints of a frame; the mask only selects what is averaged).
    Returns: scalar (reduce) or [...] per sequence.
    """
    pred, target = _check_pair(pred, target)
    err = joint_errors(procrustes_align(pred, target), target)
    return _masked_mean(err, _joint_mask(mask, err.shape), reduce)


# --------------------------------------------------------------------------------------------
# Smoothness errors


def velocity_error(pred, target, fps: float, *, mask=None, reduce: bool = True):
    """Mean velocity error in mm/s (E_vel).

    v_t = (x_{t+1} - x_t) * fps for t = 0..T-2 (forward differences); the error is the mean over
    joints and those T-1 frame pairs of |v_pred - v_target|. Pass fps=1 for mm/frame (the
    unit PHC/UHC report). pred, target: [..., T, J, 3], T >= 2.
    mask: optional [..., T] or [..., T, J]; a difference counts only if both its frames are valid.
    Returns: scalar (reduce) or [...] per sequence.
    """
    pred, target = _check_pair(pred, target)
    if pred.shape[-3] < 2:
        raise ValueError(f"velocity_error needs at least 2 frames, got {pred.shape[-3]}")
    dv = jnp.diff(pred - target, axis=-3) * fps  # difference of velocities, by linearity
    err = jnp.linalg.norm(dv, axis=-1) * M_TO_MM
    m = _joint_mask(mask, pred.shape[:-1])
    return _masked_mean(err, _window_mask(m, 2), reduce)


def acceleration_error(pred, target, fps: float, *, mask=None, reduce: bool = True):
    """Mean acceleration error in mm/s^2 (E_accel).

    a_t = (x_{t+1} - 2 x_t + x_{t-1}) * fps^2 for t = 1..T-2 (central second differences); the
    error is the mean over joints and those T-2 frames of |a_pred - a_target|. Pass fps=1 for
    mm/frame^2 (the unit PHC/UHC report). pred, target: [..., T, J, 3], T >= 3.
    mask: optional [..., T] or [..., T, J]; an acceleration counts only if its 3 frames are valid.
    Returns: scalar (reduce) or [...] per sequence.
    """
    pred, target = _check_pair(pred, target)
    if pred.shape[-3] < 3:
        raise ValueError(f"acceleration_error needs at least 3 frames, got {pred.shape[-3]}")
    da = jnp.diff(pred - target, n=2, axis=-3) * fps**2
    err = jnp.linalg.norm(da, axis=-1) * M_TO_MM
    m = _joint_mask(mask, pred.shape[:-1])
    return _masked_mean(err, _window_mask(m, 3), reduce)


# --------------------------------------------------------------------------------------------
# Physical plausibility


class FootSkating(NamedTuple):
    """Foot skating statistics (each a scalar, or [...] per sequence with reduce=False).

    ratio: fraction of frame pairs in which at least one foot skates (GMD/OmniControl's skating
      ratio): the foot is in contact in both frames, and its horizontal speed, both in that pair
      and averaged over a centred ``avg_window``, exceeds ``speed_thresh``.
    mean_speed: mean horizontal speed (mm/s) of the feet over foot-frame-pairs in contact
      (both feet pooled); 0 if no foot ever touches the ground.
    weighted_speed: mean over all foot-frame-pairs of speed * clip(2 - 2^(h / height_thresh),
      0, 1) (mm/s), h the foot's height above the floor (the larger of the pair's two frames):
      full weight on the floor, none at or above the threshold (the height-weighted skating
      of Zhang et al. 2018 / HuMoR).
    """

    ratio: jax.Array
    mean_speed: jax.Array
    weighted_speed: jax.Array


def _uniform_filter(x: jax.Array, size: int, axis: int) -> jax.Array:
    """scipy.ndimage.uniform_filter1d(x, size, axis, mode='constant', origin=0) in jnp."""
    axis = axis % x.ndim
    left = size // 2
    right = size - 1 - left
    pad = [(0, 0)] * x.ndim
    pad[axis] = (left, right)
    xp = jnp.pad(x, pad)
    n = x.shape[axis]
    total = sum(jax.lax.slice_in_dim(xp, k, k + n, axis=axis) for k in range(size))
    return total / size


def foot_skating(
    joints,
    fps: float,
    *,
    height_thresh: float = 0.05,
    speed_thresh: float = 0.5,
    avg_window: int = 5,
    floor: float | None = None,
    feet: tuple[int, ...] = skeleton.FEET,
    mask=None,
    reduce: bool = True,
) -> FootSkating:
    """Foot skating: horizontal foot motion while the foot is on the ground.

    joints: [..., T, J, 3] metres, z up, T >= 2. fps: frames per second.
    height_thresh: a foot is in contact when its height above the floor is below this (m).
      Our feet are the ankles (``skeleton.FEET``), which sit a few cm above the sole.
    speed_thresh: horizontal speed (m/s) above which a contact frame pair counts as skating
      (GMD's 0.5 m/s at 20 fps with a 5-frame window).
    avg_window: frames in the centred moving average of the speed (zero padded, as GMD).
    floor: floor height (m); None takes, per sequence, the lowest foot height over the clip
      (as GMD/EDGE), which makes the threshold relative to where the ankle rests.
    feet: joint indices treated as feet.
    mask: optional per-frame validity [..., T]; a pair counts only if both frames are valid, and
      invalid frames (padding) neither set the floor nor enter the speed's moving average.
    Returns :class:`FootSkating` (ratio, mean_speed mm/s, weighted_speed mm/s).
    """
    joints = jnp.asarray(joints)
    if joints.ndim < 3 or joints.shape[-1] != 3 or joints.shape[-3] < 2:
        raise ValueError(f"expected joints [..., T>=2, J, 3], got {joints.shape}")
    foot = joints[..., jnp.array(feet), :]  # [..., T, F, 3]
    m = None
    if mask is not None:
        m = jnp.asarray(mask).astype(jnp.float32)
        if m.shape != joints.shape[:-2]:
            raise ValueError(f"mask must be per frame {list(joints.shape[:-2])}, got {m.shape}")
        # padding's values (NaN included) never reach a sum: every use below is masked
        foot = jnp.where(m[..., None, None] > 0, foot, 0.0)
    if floor is None:  # per sequence: the lowest foot height over its valid frames, [..., 1, 1]
        z = foot[..., 2] if m is None else jnp.where(m[..., None] > 0, foot[..., 2], jnp.inf)
        floor = z.min(axis=(-2, -1), keepdims=True)
        floor = jnp.where(jnp.isfinite(floor), floor, 0.0)  # no valid frame: nothing counts
    height = foot[..., 2] - floor  # [..., T, F]
    # Horizontal speed of each foot between consecutive frames, m/s: [..., T-1, F].
    speed = jnp.linalg.norm(jnp.diff(foot[..., :2], axis=-3), axis=-1) * fps
    if m is not None:  # padding's jumps stay out of the moving average too
        speed = speed * (m[..., :-1] * m[..., 1:])[..., None]
    speed_avg = _uniform_filter(speed, avg_window, axis=-2)
    low = height < height_thresh
    contact = low[..., :-1, :] & low[..., 1:, :]  # in contact in both frames of the pair
    skating_foot = contact & (speed > speed_thresh) & (speed_avg > speed_thresh)
    skating = skating_foot.any(axis=-1).astype(jnp.float32)  # [..., T-1]
    pair_h = jnp.maximum(height[..., :-1, :], height[..., 1:, :])
    weight = jnp.clip(2.0 - 2.0 ** (pair_h / height_thresh), 0.0, 1.0)

    valid = jnp.ones(speed.shape[:-1], jnp.float32)  # [..., T-1]
    if m is not None:
        valid = m[..., :-1] * m[..., 1:]
    axes = None if reduce else (-2, -1)
    axes_t = None if reduce else -1

    def ratio_of(num, den):
        return jnp.where(den > 0, num / jnp.maximum(den, 1e-12), 0.0)

    contact_f = contact.astype(jnp.float32) * valid[..., None]
    ratio = ratio_of((skating * valid).sum(axis=axes_t), valid.sum(axis=axes_t))
    mean_speed = ratio_of((speed * contact_f).sum(axis=axes), contact_f.sum(axis=axes))
    valid_f = jnp.broadcast_to(valid[..., None], speed.shape)
    weighted = ratio_of((speed * weight * valid_f).sum(axis=axes), valid_f.sum(axis=axes))
    return FootSkating(ratio, mean_speed * M_TO_MM, weighted * M_TO_MM)


class GroundPenetration(NamedTuple):
    """Ground penetration statistics (each a scalar, or [...] per sequence with reduce=False).

    mean_depth: mean over frames of the deepest joint's depth below the floor, 0 for frames
      with none (mm; PhysDiff's "Penetrate").
    max_depth: the largest depth of any joint in any frame (mm; 0 if none).
    frame_ratio: fraction of frames in which at least one joint is below the floor.
    """

    mean_depth: jax.Array
    max_depth: jax.Array
    frame_ratio: jax.Array


def ground_penetration(
    joints, floor: float = 0.0, *, mask=None, reduce: bool = True
) -> GroundPenetration:
    """How far joints go below the floor. joints: [..., T, J, 3] metres, z up.

    floor: floor height (m). mask: optional per-frame validity [..., T].
    Returns :class:`GroundPenetration` (mean_depth mm, max_depth mm, frame_ratio).
    """
    joints = jnp.asarray(joints)
    if joints.ndim < 3 or joints.shape[-1] != 3:
        raise ValueError(f"expected joints [..., T, J, 3], got {joints.shape}")
    depth = jnp.maximum(floor - joints[..., 2], 0.0).max(axis=-1) * M_TO_MM  # [..., T]
    valid = jnp.ones(depth.shape, jnp.float32)
    if mask is not None:
        valid = jnp.asarray(mask).astype(jnp.float32)
        if valid.shape != depth.shape:
            raise ValueError(f"mask must be per frame {list(depth.shape)}, got {valid.shape}")
        depth = jnp.where(valid > 0, depth, 0.0)  # a NaN in padding would survive ``* 0``
    axes = None if reduce else -1
    count = valid.sum(axis=axes)
    denom = jnp.maximum(count, 1.0)
    mean_depth = jnp.where(count > 0, (depth * valid).sum(axis=axes) / denom, 0.0)
    max_depth = (depth * valid).max(axis=axes)
    frames = ((depth > 0) * valid).sum(axis=axes)
    frame_ratio = jnp.where(count > 0, frames / denom, 0.0)
    return GroundPenetration(mean_depth, max_depth, frame_ratio)


# --------------------------------------------------------------------------------------------
# Distribution metrics (text-to-motion evaluation, Guo et al. 2022)


def diversity(features, num_pairs: int = 300, rng=None, *, disjoint: bool = True) -> jax.Array:
    """Diversity: mean Euclidean distance between paired samples of two random subsets.

    features: [N, D] (N >= 2). num_pairs: the subset size S (Guo et al. use 300), clipped to
      N // 2 when ``disjoint`` (to N otherwise).
    rng: a ``jax.random`` key, an int seed, or None (seed 0, deterministic).
    disjoint: draw the two subsets without overlap (one permutation, first S vs next S), so a
      sample is never paired with itself. False draws them independently, each without
      replacement, as Guo et al.'s ``calculate_diversity`` does.
    Returns a scalar: mean_i |f[a_i] - f[b_i]| over the S pairs. Jittable with ``num_pairs``
    and ``disjoint`` static.
    """
    features = jnp.asarray(features)
    if features.ndim != 2 or features.shape[0] < 2:
        raise ValueError(f"diversity needs features [N >= 2, D], got {features.shape}")
    n = features.shape[0]
    import numbers

    is_seed = rng is None or (isinstance(rng, numbers.Integral) and not isinstance(rng, bool))
    key = jax.random.key(int(rng or 0)) if is_seed else rng
    if disjoint:
        s = max(1, min(num_pairs, n // 2))
        perm = jax.random.permutation(key, n)
        first, second = perm[:s], perm[s : 2 * s]
    else:
        s = max(1, min(num_pairs, n))
        k1, k2 = jax.random.split(key)
        first = jax.random.choice(k1, n, (s,), replace=False)
        second = jax.random.choice(k2, n, (s,), replace=False)
    return jnp.linalg.norm(features[first] - features[second], axis=-1).mean()


def calculate_activation_statistics(
    features, name: str = "features"
) -> tuple[np.ndarray, np.ndarray]:
    """Mean [D] and covariance [D, D] (unbiased, float64) of features [N, D], N >= 2."""
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 2 or f.shape[0] < 2:
        raise ValueError(f"{name}: expected features [N >= 2, D], got {f.shape}")
    return f.mean(axis=0), np.cov(f, rowvar=False).reshape(f.shape[1], f.shape[1])


def _sqrt_psd(s: np.ndarray) -> np.ndarray:
    """Symmetric square root of a symmetric PSD matrix (negative eigenvalues, noise, -> 0)."""
    w, v = np.linalg.eigh((s + s.T) / 2)
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def frechet_distance(mu1, sigma1, mu2, sigma2, *, method: str = "eigh", eps: float = 1e-6) -> float:
    """Fréchet distance between N(mu1, sigma1) and N(mu2, sigma2), float64 on the host.

    d^2 = |mu1 - mu2|^2 + tr(S1 + S2 - 2 (S1 S2)^{1/2}).

    method:
      "eigh" (default): tr (S1 S2)^{1/2} = tr (S1^{1/2} S2 S1^{1/2})^{1/2}, the trace of the
        square root of a symmetric PSD matrix = sum of the square roots of its eigenvalues
        (clipped at 0). Real and stable even for singular covariances (N < D).
      "sqrtm": ``scipy.linalg.sqrtm(S1 @ S2)`` as pytorch-fid / Guo et al.; if the result is not
        finite, eps * I is added to both covariances; tiny imaginary parts (|imag| < 1e-3 on the
        diagonal) from round-off are dropped, larger ones raise ValueError.
    Returns a Python float (>= 0 up to round-off).
    """
    mu1, mu2 = (
        np.atleast_1d(np.asarray(mu1, np.float64)),
        np.atleast_1d(np.asarray(mu2, np.float64)),
    )
    s1, s2 = (
        np.atleast_2d(np.asarray(sigma1, np.float64)),
        np.atleast_2d(np.asarray(sigma2, np.float64)),
    )
    if mu1.shape != mu2.shape or s1.shape != s2.shape or s1.shape != (mu1.size, mu1.size):
        raise ValueError(
            f"inconsistent shapes: mu {mu1.shape}, {mu2.shape}; sigma {s1.shape}, {s2.shape}"
        )
    diff = mu1 - mu2
    if method == "eigh":
        r1 = _sqrt_psd(s1)
        m = r1 @ s2 @ r1
        w = np.linalg.eigvalsh((m + m.T) / 2)
        tr_covmean = float(np.sqrt(np.clip(w, 0.0, None)).sum())
    elif method == "sqrtm":
        covmean = scipy.linalg.sqrtm(s1 @ s2)
        if not np.isfinite(covmean).all():
            offset = np.eye(s1.shape[0]) * eps
            covmean = scipy.linalg.sqrtm((s1 + offset) @ (s2 + offset))
        if np.iscomplexobj(covmean):
            if not np.allclose(np.diagonal(covmean).imag, 0, atol=1e-3):
                raise ValueError(
                    f"matrix square root has a large imaginary part "
                    f"({np.abs(covmean.imag).max():.3g}); covariances may be ill-conditioned"
                )
            covmean = covmean.real
        tr_covmean = float(np.trace(covmean))
    else:
        raise ValueError(f"unknown method {method!r}; expected 'eigh' or 'sqrtm'")
    return float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * tr_covmean)


def fid(features_a, features_b, *, method: str = "eigh") -> float:
    """Fréchet Inception-style distance between two feature sets [N_a, D] and [N_b, D].

    Fits a Gaussian to each (:func:`calculate_activation_statistics`) and returns their
    :func:`frechet_distance` (float64, host).
    """
    mu_a, s_a = calculate_activation_statistics(features_a, "features_a")
    mu_b, s_b = calculate_activation_statistics(features_b, "features_b")
    if mu_a.shape != mu_b.shape:
        raise ValueError(f"feature dims differ: {mu_a.shape[0]} vs {mu_b.shape[0]}")
    return frechet_distance(mu_a, s_a, mu_b, s_b, method=method)
