"""Fixed-length windows of normalised features, sampled deterministically from a dataset.

A batch is a function of (seed, step) alone, so a resumed run sees exactly the batches an
uninterrupted run would have seen.
"""

from __future__ import annotations

import collections
import itertools
import multiprocessing
import os
import queue
import threading
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor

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


def prefetch(make, steps: range, *, depth: int = 2, workers: int = 0) -> Iterator:
    """``make(step)`` for each step in order, built ``depth`` ahead on a background thread.
    Errors in ``make`` surface in the consumer; the thread stops when the consumer does.

    workers > 0: built instead by that many worker processes (``spawn``ed, so nothing of the
    parent's JAX runtime is forked), at most ``max(depth, 2 * workers)`` steps ahead, still
    yielded in step order. For a ``make`` that is pure Python and slower than the device step
    (one thread holds the GIL for all of it); ``make`` must pickle, and is sent to each worker
    once; its result for a step must not depend on which process made it or on the steps
    made before (a function of the step alone, as the seeded batch makers here are)."""
    if workers < 0:
        raise ValueError(f"prefetch workers {workers}: expected a count >= 0")
    if workers:
        return _prefetch_processes(make, steps, depth=max(depth, 2 * workers), workers=workers)
    return _prefetch_thread(make, steps, depth=depth)


def _prefetch_thread(make, steps: range, *, depth: int) -> Iterator:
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


_WORKER_MAKE = None


def _install(make) -> None:
    global _WORKER_MAKE
    # A worker builds host arrays only. Unpickling ``make`` has imported JAX already, but no
    # backend has started, so this still keeps any JAX a later ``make`` runs off the GPU.
    os.environ["CUDA_VISIBLE_DEVICES"] = ""
    import jax

    jax.config.update("jax_platforms", "cpu")
    # and leave when the training process does, even when it is killed without cleaning up
    # (SIGKILL, the OOM killer): otherwise a worker waits on its queue for ever
    parent = multiprocessing.parent_process()
    if parent is not None:

        def exit_with_parent():
            parent.join()
            os._exit(1)

        threading.Thread(target=exit_with_parent, daemon=True, name="exit-with-parent").start()
    _WORKER_MAKE = make


def _make_installed(step):
    return _WORKER_MAKE(step)


def _prefetch_processes(make, steps: range, *, depth: int, workers: int) -> Iterator:
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_install, initargs=(make,))
    pending: collections.deque = collections.deque()
    todo = iter(steps)
    try:
        for step in itertools.islice(todo, depth):
            pending.append(pool.submit(_make_installed, step))
        while pending:
            item = pending.popleft().result()
            for step in itertools.islice(todo, 1):
                pending.append(pool.submit(_make_installed, step))
            yield item
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
