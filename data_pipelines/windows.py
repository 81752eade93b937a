"""Fixed-length windows of normalised features, sampled deterministically from a dataset.

A batch is a function of (seed, step) alone, so a resumed run sees exactly the batches an
uninterrupted run would have seen.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator

import numpy as np

from data_pipelines.dataset import MotionDataset
from hvla_jax import features as F
from hvla_jax.errors import MotionDataError


class FeatureWindows:
    """Normalised feature windows [window, 93] from the clips of one split.

    Clips shorter than ``window`` frames are not sampled (they are counted in ``skipped``).
    Windows are drawn uniformly over all valid start frames of all clips.
    """

    def __init__(
        self,
        ds: MotionDataset,
        *,
        window: int,
        split: str | None = "train",
        split_key: str = "split_random",
        stats: F.FeatureStats | None = None,
    ):
        if window < 2:
            raise ValueError(f"window: expected at least 2 frames, got {window}")
        self.window = window
        self.fps = ds.fps
        self.stats = stats or ds.stats
        idx = ds.indices(split, split_key)
        self.features: list[np.ndarray] = []
        self.skipped = 0
        for i in idx:
            joints = ds.joints(i)
            if joints.shape[0] < window:
                self.skipped += 1
                continue
            f = F.extract_features(joints, ds.fps)
            self.features.append(((f - self.stats.mean) / self.stats.std).astype(np.float32))
        if not self.features:
            raise MotionDataError(
                f"no clip of split {split_key}={split} has {window} frames or more "
                f"({len(idx)} clips in the split, {self.skipped} shorter)",
                path=ds.path,
            )
        starts = np.array([f.shape[0] - window + 1 for f in self.features])
        self._cum = np.cumsum(starts)
        self.num_windows = int(self._cum[-1])

    def __len__(self) -> int:
        return len(self.features)

    def batch(self, seed: int, step: int, batch_size: int) -> np.ndarray:
        """[batch_size, window, 93] float32; the same (seed, step) gives the same batch."""
        rng = np.random.default_rng([seed, step])
        flat = rng.integers(0, self.num_windows, size=batch_size)
        clip = np.searchsorted(self._cum, flat, side="right")
        start = flat - np.concatenate([[0], self._cum[:-1]])[clip]
        return np.stack(
            [self.features[c][s : s + self.window] for c, s in zip(clip, start, strict=True)]
        )


def prefetch_batches(
    windows: FeatureWindows, seed: int, steps: range, batch_size: int, *, depth: int = 2
) -> Iterator[np.ndarray]:
    """The batches of ``steps`` in order, sampled ``depth`` ahead on a background thread, so
    host sampling overlaps the device step. Deterministic: batch i is windows.batch(seed, i).
    Stops its thread when the consumer stops early (break, exception, garbage collection)."""
    return prefetch(lambda step: windows.batch(seed, step, batch_size), steps, depth=depth)


def prefetch(make, steps: range, *, depth: int = 2) -> Iterator:
    """``make(step)`` for each step in order, built ``depth`` ahead on a background thread.
    Errors in ``make`` surface in the consumer; the thread stops when the consumer does."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def produce():
        try:
            for step in steps:
                item = make(step)
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
        except BaseException as e:  # surfaced in the consumer
            q.put(e)

    thread = threading.Thread(target=produce, daemon=True, name="batch-prefetch")
    thread.start()
    try:
        for _ in steps:
            item = q.get()
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        thread.join(timeout=5)
