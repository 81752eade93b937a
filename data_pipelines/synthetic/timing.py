"""Timing curves for the synthetic generator: easing, bumps, keyframe splines, smoothing.

Everything here is plain NumPy over a whole time axis at once (``t: [n]`` seconds), so a clip is
built without a Python loop over frames. Loops below run over keyframes or filter taps only.
"""

from __future__ import annotations

import numpy as np


def minjerk(u: np.ndarray | float) -> np.ndarray:
    """Minimum-jerk ease 0 -> 1 (zero velocity and acceleration at both ends); u clipped to [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def minjerk_rate(u: np.ndarray | float) -> np.ndarray:
    """d minjerk / du (multiply by 1/duration for a time derivative)."""
    u = np.clip(u, 0.0, 1.0)
    return 30.0 * u * u * (1.0 - u) ** 2


def minjerk_integral(u: np.ndarray | float) -> np.ndarray:
    """Integral of minjerk from 0 to u (u clipped to [0, 1]; equals 1/2 at u = 1)."""
    u = np.clip(u, 0.0, 1.0)
    return u**4 * (2.5 + u * (-3.0 + u))


def bump(u: np.ndarray | float) -> np.ndarray:
    """Smooth bump 0 -> 1 -> 0 over u in [0, 1] (peak at 1/2, zero slope at the ends), 0 outside."""
    u = np.clip(u, 0.0, 1.0)
    return 16.0 * (u * (1.0 - u)) ** 2


def parabola(u: np.ndarray | float) -> np.ndarray:
    """Ballistic 0 -> 1 -> 0 over u in [0, 1] (4u(1-u)), 0 outside."""
    u = np.clip(u, 0.0, 1.0)
    return 4.0 * u * (1.0 - u)


def ramp(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Minimum-jerk step from 0 (t <= t0) to 1 (t >= t1)."""
    return minjerk((t - t0) / max(t1 - t0, 1e-6))


def window(
    t: np.ndarray, t0: float, t1: float, rise: float, fall: float | None = None
) -> np.ndarray:
    """0 before t0, eases to 1 over ``rise`` s, holds, eases back to 0 by t1 (``fall`` s, default rise)."""
    fall = rise if fall is None else fall
    return ramp(t, t0, t0 + rise) * (1.0 - ramp(t, t1 - fall, t1))


def catmull_slopes(times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Slopes for a smooth spline through keys: central differences inside, zero at both ends.

    times: [k], values: [k, ...] -> [k, ...].
    """
    times = np.asarray(times, np.float64)
    values = np.asarray(values, np.float64)
    slopes = np.zeros_like(values)
    if len(times) > 2:
        dt = (times[2:] - times[:-2]).reshape((-1,) + (1,) * (values.ndim - 1))
        slopes[1:-1] = (values[2:] - values[:-2]) / dt
    return slopes


def hermite(
    t: np.ndarray,
    times: np.ndarray,
    values: np.ndarray,
    slopes: np.ndarray | str | None = None,
) -> np.ndarray:
    """Piecewise cubic Hermite spline through keys, held constant outside [times[0], times[-1]].

    t: [n]; times: [k] increasing; values: [k, ...]; slopes: [k, ...], "smooth" (Catmull-Rom,
    zero at the ends) or None (zero everywhere: each key is an ease-in/ease-out stop, the right
    shape for pose-to-pose motion). Cubic Hermite reproduces polynomials up to degree 3, so a key
    pair with ballistic end slopes gives the exact parabola. Returns [n, ...].
    """
    t = np.asarray(t, np.float64)
    times = np.asarray(times, np.float64)
    values = np.asarray(values, np.float64)
    if isinstance(slopes, str):
        slopes = catmull_slopes(times, values)
    elif slopes is None:
        slopes = np.zeros_like(values)
    else:
        slopes = np.asarray(slopes, np.float64)
    if len(times) == 1:
        return np.broadcast_to(values[0], (len(t),) + values.shape[1:]).copy()
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    h = times[i + 1] - times[i]
    u = np.clip((t - times[i]) / np.maximum(h, 1e-9), 0.0, 1.0)
    shape = (-1,) + (1,) * (values.ndim - 1)
    u = u.reshape(shape)
    h = h.reshape(shape)
    u2, u3 = u * u, u * u * u
    return (
        (2 * u3 - 3 * u2 + 1) * values[i]
        + (u3 - 2 * u2 + u) * h * slopes[i]
        + (-2 * u3 + 3 * u2) * values[i + 1]
        + (u3 - u2) * h * slopes[i + 1]
    )


def gaussian_smooth(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian low-pass along axis 0 with edge padding (ends keep their value). x: [n, ...]."""
    if sigma_frames < 0.3:
        return np.asarray(x, np.float64).copy()
    radius = int(np.ceil(3.0 * sigma_frames))
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma_frames) ** 2)
    k /= k.sum()
    x = np.asarray(x, np.float64)
    pad = np.concatenate([np.repeat(x[:1], radius, 0), x, np.repeat(x[-1:], radius, 0)], 0)
    out = np.zeros_like(x)
    n = len(x)
    # A loop over the (few) filter taps, each a whole-array multiply-add.
    for j, w in enumerate(k):
        out += w * pad[j : j + n]
    return out


def sliding_max(x: np.ndarray, radius: int) -> np.ndarray:
    """Running maximum over +-radius frames along axis 0 of x: [n]."""
    if radius <= 0:
        return x.copy()
    pad = np.concatenate([np.repeat(x[:1], radius), x, np.repeat(x[-1:], radius)])
    return np.lib.stride_tricks.sliding_window_view(pad, 2 * radius + 1).max(-1)


def smooth_upper(c: np.ndarray, sigma_frames: float) -> np.ndarray:
    """A smooth curve that is >= c everywhere (c: [n] >= 0): widened by a running max, blurred,
    then floored at c. Used to lower the pelvis where the legs cannot reach, without a kink."""
    if not np.any(c > 0):
        return np.zeros_like(c)
    r = max(1, int(round(1.5 * sigma_frames)))
    return np.maximum(gaussian_smooth(sliding_max(c, r), sigma_frames), c)


def frame_times(duration: float, fps: float) -> np.ndarray:
    """Sample times 0, 1/fps, ... covering [0, duration] (the last sample at or after it): [n]."""
    n = int(np.ceil(duration * fps - 1e-6)) + 1
    return np.arange(n) / fps
