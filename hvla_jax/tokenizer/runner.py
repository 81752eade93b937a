"""The tokenizer's training loop and loading: the edge where data, checkpoints and logs meet.

    state = train(cfg, data_dir="data/synth", workdir="runs/tok")   # resumes if work exists
    tok = load_tokenizer("runs/tok")                               # for encode / decode

The work directory holds ``config.json``, ``stats.npz`` (the feature statistics the tokenizer
was trained with, so it encodes without the dataset), ``checkpoints/`` (orbax),
``tensorboard/`` and ``eval.json``.
"""

from __future__ import annotations

import json
import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from data_pipelines.dataset import MotionDataset
from data_pipelines.windows import FeatureWindows, prefetch_batches
from hvla_jax import config as cfg_lib
from hvla_jax import features as F
from hvla_jax.checkpoint import (
    Checkpointer,
    config_diff,
    load_config_json,
    read_export,
    restore_export,
    without_paths,
    write_export,
)
from hvla_jax.errors import CheckpointError, MotionDataError
from hvla_jax.progress import make_progress_fn
from hvla_jax.tokenizer import api
from hvla_jax.tokenizer.evaluate import evaluate
from hvla_jax.tokenizer.training import init_state, make_train_step

# Changing these would make a checkpoint mean something else; the rest may change on resume.
MUST_MATCH = (
    "data",
    "tokenizer",
    "tokenizer_train.seed",
    # the cosine schedule decays over ``steps``: another count would bend a resumed run's
    # learning rate onto a schedule neither run follows
    "tokenizer_train.steps",
    "tokenizer_train.batch_size",
    "tokenizer_train.window",
    "tokenizer_train.learning_rate",
    "tokenizer_train.warmup_steps",
    "tokenizer_train.weight_decay",
    "tokenizer_train.grad_clip",
    "tokenizer_train.split_key",
)
# ... but for these: both stream implementations compute the same function on the same
# parameter tree (tokenizer/model.py), so a run started with one resumes with the other.
MAY_DIFFER = ("tokenizer.stream_impl",)
# The batch that seeds the codebooks: drawn apart from every training step's batch.
INIT_BATCH = 2**62
CONSOLE_KEYS = (
    "train/loss",
    "train/mpjpe_mm",
    "train/perplexity/mean_fraction",
    "eval/mpjpe_mm",
    "eval/pa_mpjpe_mm",
    "train/steps_per_s",
    "train/frames_per_s",
)


def _save_stats(workdir: str, stats: F.FeatureStats) -> None:
    np.savez(os.path.join(workdir, "stats.npz"), mean=stats.mean, std=stats.std, count=stats.count)


def _load_stats(workdir: str) -> F.FeatureStats:
    path = os.path.join(workdir, "stats.npz")
    try:
        with np.load(path) as s:
            return F.FeatureStats(np.asarray(s["mean"]), np.asarray(s["std"]), int(s["count"]))
    except (OSError, KeyError, ValueError) as e:
        raise CheckpointError(f"cannot read feature statistics: {e}", path=path) from None


def eval_clips(
    ds: MotionDataset, split: str, split_key: str, limit: int, *, min_frames: int = 2
) -> list[np.ndarray]:
    """The first ``limit`` clips of a split that hold at least ``min_frames`` frames (one
    token window; training skips shorter clips too). How many were left out is printed."""
    kept, short = [], 0
    for i in ds.indices(split, split_key):
        if len(kept) == limit:
            break
        clip = ds.joints(i)
        if clip.shape[0] < min_frames:
            short += 1
        else:
            kept.append(clip)
    if short:
        print(f"{ds.path}: {short} clips of {split_key}={split} are shorter than {min_frames} "
              "frames and are not evaluated")  # fmt: skip
    return kept


def train(
    cfg: cfg_lib.Config,
    data_dir: str,
    workdir: str,
    *,
    progress: bool = True,
    stop_at: int | None = None,
    eval_split: tuple[str, str] | None = None,
    eval_limit: int = 256,
    tensorboard: bool = True,
):
    """Train (or resume) the tokenizer; returns (state, last eval metrics or None).

    stop_at: leave the loop after this step without a final save, as a killed run would
      (for tests of resumption).
    eval_split: (split, split_key) of the held-out clips; default ``("test",
      tokenizer_train.split_key)``. eval_limit: how many of them are evaluated every
      ``eval_every`` steps and at the last (0: no evaluation while training).
    """
    tcfg, tk = cfg.tokenizer_train, cfg.tokenizer
    cfg.data.validate()
    tk.validate()
    if tcfg.window % tk.frames_per_token:
        raise ValueError(
            f"tokenizer_train.window ({tcfg.window}) must be a multiple of frames per token "
            f"({tk.frames_per_token})"
        )
    ds = MotionDataset(data_dir)
    if abs(ds.fps - cfg.data.fps) > 1e-6:
        raise MotionDataError(f"dataset is at {ds.fps} fps, config data.fps is {cfg.data.fps}",
                              path=data_dir)  # fmt: skip
    ckpt = Checkpointer(
        workdir,
        cfg_lib.to_dict(cfg),
        must_match=MUST_MATCH,
        may_differ=MAY_DIFFER,
        max_to_keep=tcfg.keep_checkpoints,
        defaults=cfg_lib.to_dict(cfg_lib.Config()),
    )
    stats = ds.stats
    if ckpt.latest_step() is not None and os.path.exists(os.path.join(workdir, "stats.npz")):
        stats = _load_stats(workdir)  # a resumed run keeps the statistics it started with
        if not (np.array_equal(stats.mean, ds.stats.mean) and np.array_equal(stats.std, ds.stats.std)
                and stats.count == ds.stats.count):  # fmt: skip
            raise CheckpointError(
                f"was trained on other data: the feature statistics of --data {data_dir} "
                f"({ds.stats.count} frames) are not the ones it started with ({stats.count} "
                "frames); resume with the same data, or use a new --workdir",
                path=workdir,
            )
    else:
        _save_stats(workdir, stats)
    windows = FeatureWindows(ds, window=tcfg.window, split="train", split_key=tcfg.split_key,
                             stats=stats)  # fmt: skip
    if windows.skipped:
        n = len(windows) + windows.skipped
        print(f"{data_dir}: {windows.skipped} of {n} training clips "
              f"({100 * windows.skipped / n:.1f}%) are shorter than the {tcfg.window}-frame "
              "window and are not trained on")  # fmt: skip
    eval_split = eval_split or ("test", tcfg.split_key)
    held_out = eval_clips(ds, *eval_split, eval_limit, min_frames=max(tk.frames_per_token, 2))

    rng = jax.random.PRNGKey(tcfg.seed)
    x0 = jnp.asarray(windows.batch(tcfg.seed, INIT_BATCH, tcfg.batch_size))
    if ckpt.latest_step() is not None:
        abstract = jax.eval_shape(lambda: init_state(tk, tcfg, x0, rng))
        state, _ = ckpt.restore(abstract)
        print(f"resumed from step {int(state.step)} in {workdir}")
    else:
        state = init_state(tk, tcfg, x0, rng)
    step_fn = make_train_step(tk, tcfg, stats, ds.fps)
    logdir = os.path.join(workdir, "tensorboard") if tensorboard else None
    progress_fn, close_log = make_progress_fn(logdir, console_keys=CONSOLE_KEYS,
                                              print_fn=tqdm.write)  # fmt: skip
    start = int(state.step)
    last_eval = None
    t_last, s_last = time.perf_counter(), start
    batches = None
    bar = tqdm(total=tcfg.steps, initial=start, desc="tokenizer", unit="step", disable=not progress)
    try:
        steps = range(start, tcfg.steps)
        batches = prefetch_batches(windows, tcfg.seed, steps, tcfg.batch_size)
        restarted = None  # codes restarted since the last logging point, summed on device
        for step, host_batch in zip(steps, batches, strict=True):
            state, m = step_fn(state, jnp.asarray(host_batch))
            r = {k: v for k, v in m.items() if k.startswith("restarted_codes/")}
            restarted = r if restarted is None else jax.tree.map(jnp.add, restarted, r)
            done = step + 1
            bar.update(1)
            if done % tcfg.log_every == 0 or done == tcfg.steps:
                m = {**m, **restarted}
                restarted = None
                host = jax.device_get(m)  # the only host sync between logging points
                now = time.perf_counter()
                rate = (done - s_last) / (now - t_last)
                t_last, s_last = now, done
                logged = {f"train/{k}": v for k, v in host.items()}
                logged["train/steps_per_s"] = rate
                logged["train/frames_per_s"] = rate * tcfg.batch_size * tcfg.window
                progress_fn(done, logged)
            if done % tcfg.checkpoint_every == 0:
                ckpt.save(done, state, {"step": done})
            if held_out and (done % tcfg.eval_every == 0 or done == tcfg.steps):
                last_eval = evaluate(to_tokenizer(state, tk, stats, ds.fps), held_out)
                progress_fn(done, {f"eval/{k}": v for k, v in last_eval.items()})
            if stop_at is not None and done >= stop_at:
                return state, last_eval
        if ckpt.latest_step() != int(state.step):
            ckpt.save(int(state.step), state, {"step": int(state.step)})
        eval_path = os.path.join(workdir, "eval.json")
        if last_eval is not None:
            with open(eval_path, "w") as f:
                json.dump({"step": int(state.step), "split": list(eval_split), **last_eval}, f,
                          indent=2)  # fmt: skip
        elif not held_out and os.path.exists(eval_path):
            # trained on without evaluating (eval_limit 0): an earlier call's figures describe
            # an older state, and an export would copy them as this one's
            os.remove(eval_path)
    finally:
        if batches is not None:
            batches.close()  # stops the prefetch thread
        bar.close()
        ckpt.close()
        close_log()
    return state, last_eval


def to_tokenizer(state, tk, stats: F.FeatureStats, fps: float) -> api.MotionTokenizer:
    return api.MotionTokenizer(
        params=state.params,
        codebook=state.vq.codebook,
        mean=jnp.asarray(stats.mean),
        std=jnp.asarray(stats.std),
        cfg=tk,
        fps=float(fps),
    )


def load_tokenizer(
    workdir: str, *, step: int | None = None, expect: cfg_lib.Config | None = None
) -> api.MotionTokenizer:
    """The tokenizer of a work directory (latest checkpoint unless ``step``).

    expect: if given, its data and tokenizer sections must equal the checkpoint's (but
      ``tokenizer.stream_impl``, which changes how the same network runs, not what it is).
    """
    saved = load_config_json(workdir)
    try:
        cfg = cfg_lib.from_dict(cfg_lib.Config, saved)
    except (TypeError, ValueError) as e:
        raise CheckpointError(
            f"config.json does not describe a Config: {e}", path=workdir
        ) from None
    if expect is not None:

        def meaning(c: dict) -> dict:  # what decides the tokens (not MAY_DIFFER's fields)
            return without_paths({k: c[k] for k in ("data", "tokenizer")}, MAY_DIFFER)

        # compared as JSON sees them (a tuple field is a list once saved); a field the
        # checkpoint predates counts as its default
        diffs = config_diff(
            meaning(saved),
            meaning(cfg_lib.to_dict(expect)),
            defaults=meaning(cfg_lib.to_dict(cfg_lib.Config())),
        )
        if diffs:
            raise CheckpointError(
                "was made with another config; differs in " + "; ".join(diffs), path=workdir
            )
    stats = _load_stats(workdir)
    tk, tcfg = cfg.tokenizer, cfg.tokenizer_train
    x0 = jnp.zeros((2, tcfg.window, F.FEATURE_DIM), jnp.float32)
    abstract = jax.eval_shape(lambda: init_state(tk, tcfg, x0, jax.random.PRNGKey(0)))
    if read_export(workdir) is not None:
        want = {"params": abstract.params, "codebook": abstract.vq.codebook}
        tree = restore_export(workdir, want, "tokenizer", step)
        return api.MotionTokenizer(
            params=tree["params"], codebook=tree["codebook"], mean=jnp.asarray(stats.mean),
            std=jnp.asarray(stats.std), cfg=tk, fps=float(cfg.data.fps),
        )  # fmt: skip
    ckpt = Checkpointer(workdir, saved, must_match=MUST_MATCH, read_only=True)
    try:
        state, _ = ckpt.restore(abstract, step)
    finally:
        ckpt.close()
    return to_tokenizer(state, tk, stats, cfg.data.fps)


def export_tokenizer(workdir: str, out_dir: str, *, step: int | None = None) -> str:
    """A params-only copy of a trained tokenizer (what encoding and decoding need) in
    ``out_dir``, loadable by :func:`load_tokenizer` like the work directory itself."""
    tok = load_tokenizer(workdir, step=step)
    return write_export(workdir, out_dir, {"params": tok.params, "codebook": tok.codebook},
                        kind="tokenizer", files=("config.json", "stats.npz", "eval.json"),
                        step=step)  # fmt: skip


def summarize(metrics: dict[str, Any]) -> str:
    keys = ["mpjpe_mm", "mpjpe_root_mm", "pa_mpjpe_mm", "vel_err_mm_s", "accel_err_mm_s2"]
    parts = [f"{k} {metrics[k]:.2f}" for k in keys if k in metrics]
    ppl = [f"{k.split('/')[1]} {v:.0f}" for k, v in metrics.items() if k.startswith("perplexity/")]
    return "  ".join(parts) + "\nperplexity: " + ", ".join(ppl)
