"""One ``progress_fn(step, metrics)`` for every trainer: console lines and TensorBoard scalars.

Metric keys are namespaced as Brax does (``train/loss``, ``eval/mpjpe_mm``); values arrive on
the host only at logging boundaries, never per step.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping

import numpy as np

ProgressFn = Callable[[int, Mapping[str, float]], None]


def format_metrics(metrics: Mapping[str, float], keys: tuple[str, ...] | None = None) -> str:
    items = [(k, metrics[k]) for k in (keys or sorted(metrics)) if k in metrics]
    return "  ".join(f"{k} {float(v):.4g}" for k, v in items)


def make_progress_fn(
    logdir: str | None,
    *,
    console_keys: tuple[str, ...] | None = None,
    print_fn: Callable[[str], None] = print,
) -> tuple[ProgressFn, Callable[[], None]]:
    """(progress_fn, close). Writes TensorBoard event files under ``logdir`` when given."""
    writer = None
    if logdir is not None:
        try:
            from tensorboardX import SummaryWriter
        except ImportError:  # logging to the console still works
            print_fn(
                "tensorboardX is not installed: no TensorBoard logs (pip install tensorboardx)"
            )
        else:
            os.makedirs(logdir, exist_ok=True)
            writer = SummaryWriter(logdir)

    def progress_fn(step: int, metrics: Mapping[str, float]) -> None:
        host = {k: float(np.asarray(v)) for k, v in metrics.items()}
        print_fn(f"step {step}: {format_metrics(host, console_keys)}")
        if writer is not None:
            for k, v in host.items():
                writer.add_scalar(k, v, step)
            writer.flush()

    def close() -> None:
        if writer is not None:
            writer.close()

    return progress_fn, close
