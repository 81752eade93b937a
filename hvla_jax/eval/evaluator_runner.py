"""The evaluator's training loop and loading: the edge where data, checkpoints and logs meet.

    ev, metrics = train_evaluator(cfg, "data/synth", "runs/evaluator")  # resumes if work exists
    ev = load_evaluator("runs/evaluator")                               # frozen, for metrics
    m = ev.embed_motion([joints_a, joints_b])                           # [2, D]
    t = ev.embed_text(["a person waves.", "someone jumps."])            # [2, D]

Training reads only the clips of ``cfg.split`` under ``cfg.split_key`` (train by default); the
held-out clips it logs R-precision on are those of ``eval_split`` and are never trained on.
The work directory holds ``config.json`` ({"evaluator": ..., "fps": ...}, the text encoder
resolved), ``stats.npz`` (feature normalisation of the train clips), ``text_cache.npz`` (the
frozen MiniLM embeddings of the training captions), ``checkpoints/`` (orbax), ``tensorboard/``
and ``eval.json``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from data_pipelines.dataset import MotionDataset
from hvla_jax import features as F
from hvla_jax import skeleton
from hvla_jax.checkpoint import Checkpointer, load_config_json
from hvla_jax.errors import CheckpointError, MotionDataError
from hvla_jax.eval import evaluator as E
from hvla_jax.eval import t2m
from hvla_jax.progress import make_progress_fn

# Changing these would make a checkpoint mean something else; steps, logging may change.
MUST_MATCH = tuple(
    f"evaluator.{f.name}"
    for f in dataclasses.fields(E.EvaluatorConfig)
    if f.name
    not in ("steps", "log_every", "eval_every", "checkpoint_every", "keep_checkpoints",
            "length_buckets")
) + ("fps",)  # fmt: skip
CONSOLE_KEYS = (
    "train/loss",
    "train/accuracy_m2t",
    "train/temperature",
    "eval/r_precision_top1",
    "eval/r_precision_top3",
    "eval/mm_dist",
    "train/steps_per_s",
)
EMBED_BATCH = 64


# --------------------------------------------------------------------------------------------
# Config and text encoder


def resolve_text_encoder(cfg: E.EvaluatorConfig, *, print_fn=print) -> E.EvaluatorConfig:
    """``text_encoder="auto"`` -> "minilm" if its package is installed, else "small" (said so)."""
    from third_party_models import minilm

    cfg.validate()
    if cfg.text_encoder == "auto":
        if minilm.find_minilm() is not None:
            return dataclasses.replace(cfg, text_encoder="minilm")
        print_fn(
            "all-MiniLM-L6-v2 is not installed: training the small text encoder from scratch "
            f"instead (for the pretrained one: {minilm.INSTALL_HINT})"
        )
        return dataclasses.replace(cfg, text_encoder="small")
    if cfg.text_encoder == "minilm":
        minilm.require_minilm()  # a clear error now rather than after loading the data
    return cfg


@functools.lru_cache(maxsize=2)
def _minilm_encoder():
    from third_party_models import minilm

    return minilm.load_minilm(batch_size=EMBED_BATCH)


def _config_dict(cfg: E.EvaluatorConfig, fps: float) -> dict[str, Any]:
    return {"evaluator": dataclasses.asdict(cfg), "fps": float(fps)}


def _config_from_dict(d: dict[str, Any], path: str) -> tuple[E.EvaluatorConfig, float]:
    try:
        raw = dict(d["evaluator"])
        names = {f.name for f in dataclasses.fields(E.EvaluatorConfig)}
        unknown = set(raw) - names
        if unknown:
            raise ValueError(f"unknown fields {sorted(unknown)}")
        raw = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
        return E.EvaluatorConfig(**raw), float(d["fps"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(
            f"config.json does not describe an evaluator: {e}", path=path
        ) from None


# --------------------------------------------------------------------------------------------
# Motion input


def _crop_or_pad(f: np.ndarray, length: int, start: int) -> tuple[np.ndarray, int]:
    """features [T, 93] -> ([length, 93] zero padded, number of valid frames)."""
    f = f[start : start + length]
    n = f.shape[0]
    out = np.zeros((length, f.shape[1]), np.float32)
    out[:n] = f
    return out, n


def _check_joints(joints_list: Sequence, name: str = "joints") -> list[np.ndarray]:
    if isinstance(joints_list, np.ndarray) and joints_list.ndim == 3:
        raise ValueError(
            f"{name}: expected a list of [T, 15, 3] clips, got one array {joints_list.shape}"
        )
    out = []
    for i, j in enumerate(joints_list):
        j = np.asarray(j, np.float32)
        if j.ndim != 3 or j.shape[1:] != (skeleton.NUM_JOINTS, 3):
            raise ValueError(f"{name}[{i}]: expected [T, 15, 3], got {list(j.shape)}")
        if j.shape[0] < 2:
            raise ValueError(f"{name}[{i}]: need at least 2 frames, got {j.shape[0]}")
        if not np.isfinite(j).all():
            raise ValueError(f"{name}[{i}]: holds NaN or inf")
        out.append(j)
    return out


class ClipBank:
    """The features and captions of the captioned clips of one split (host memory).

    stats: normalise the features with these; None keeps them raw (to compute statistics)."""

    def __init__(self, ds: MotionDataset, split: str, split_key: str, stats: F.FeatureStats | None):
        self.indices = ds.indices(split, split_key)
        self.features: list[np.ndarray] = []
        self.captions: list[list[str]] = []
        for i in self.indices:
            caps = [E.normalize_caption(c) for c in ds.index[i]["captions"] if c.strip()]
            if not caps:
                continue  # an unlabelled clip has nothing to align with
            f = F.extract_features(ds.joints(i), ds.fps)
            if stats is not None:
                f = (f - stats.mean) / stats.std
            self.features.append(f.astype(np.float32))
            self.captions.append(caps)
        if not self.features:
            raise MotionDataError(
                f"no captioned clip in split {split_key}={split} ({len(self.indices)} clips)",
                path=ds.path,
            )
        self.texts = sorted({c for caps in self.captions for c in caps})
        text_id = {t: k for k, t in enumerate(self.texts)}
        self.caption_ids = [[text_id[c] for c in caps] for caps in self.captions]

    def __len__(self) -> int:
        return len(self.features)


def sample_batch(bank: ClipBank, seed: int, step: int, batch_size: int, max_frames: int) -> dict:
    """A batch that depends on (seed, step) alone, so a resumed run sees the same batches.

    Distinct clips, one of each clip's captions at random, a random crop of clips longer than
    ``max_frames``. Returns x [B, max_frames, 93], mask [B, max_frames], caption_ids [B]."""
    rng = np.random.default_rng([seed, step])
    clips = rng.choice(len(bank), size=batch_size, replace=len(bank) < batch_size)
    x = np.zeros((batch_size, max_frames, F.FEATURE_DIM), np.float32)
    mask = np.zeros((batch_size, max_frames), np.float32)
    ids = np.zeros(batch_size, np.int32)
    for r, c in enumerate(clips):
        f = bank.features[c]
        start = int(rng.integers(0, f.shape[0] - max_frames + 1)) if f.shape[0] > max_frames else 0
        x[r], n = _crop_or_pad(f, max_frames, start)
        mask[r, :n] = 1.0
        opts = bank.caption_ids[c]
        ids[r] = opts[int(rng.integers(0, len(opts)))]
    return {"x": x, "mask": mask, "caption_ids": ids}


# --------------------------------------------------------------------------------------------
# The frozen evaluator


@dataclasses.dataclass
class TextMotionEvaluator:
    """A trained evaluator, frozen: embeddings only (no training state is kept).

    embed_motion(list of joints [T_i, 15, 3] at ``fps``) -> [N, D]; embed_text(list of str)
    -> [N, D]. Unit vectors (Euclidean distances in [0, 2]). Clips are padded to the next
    length bucket (longer than ``max_frames``: the middle ``max_frames`` frames) and run in
    fixed batches, so there are at most len(buckets) compilations per tower.
    """

    params: Any
    cfg: E.EvaluatorConfig
    stats: F.FeatureStats
    fps: float
    batch_size: int = EMBED_BATCH

    def __post_init__(self):
        self.params = jax.tree_util.tree_map(jnp.asarray, self.params)
        self._motion_fn, self._text_fn = _embed_fns(self.cfg)
        self._minilm = _minilm_encoder() if self.cfg.text_encoder == "minilm" else None

    @property
    def embed_dim(self) -> int:
        return self.cfg.embed_dim

    def embed_features(self, features: Sequence[np.ndarray]) -> np.ndarray:
        """Normalised features [T_i, 93] -> [N, D]."""
        buckets = self.cfg.buckets
        out = np.zeros((len(features), self.cfg.embed_dim), np.float32)
        lengths = np.array([min(f.shape[0], self.cfg.max_frames) for f in features])
        for bucket in buckets:
            lo = max([b for b in buckets if b < bucket], default=0)
            sel = np.flatnonzero((lengths > lo) & (lengths <= bucket))
            for s in range(0, len(sel), self.batch_size):
                chunk = sel[s : s + self.batch_size]
                x = np.zeros((self.batch_size, bucket, F.FEATURE_DIM), np.float32)
                mask = np.zeros((self.batch_size, bucket), np.float32)
                for r, i in enumerate(chunk):
                    f = features[i]
                    start = max(0, (f.shape[0] - self.cfg.max_frames) // 2)
                    x[r], n = _crop_or_pad(f, bucket, start)
                    mask[r, :n] = 1.0
                emb = self._motion_fn(self.params, x, mask)
                out[chunk] = np.asarray(emb)[: len(chunk)]
        return out

    def embed_motion(self, joints: Sequence, *, fps: float | None = None) -> np.ndarray:
        """joints: a list of [T_i, 15, 3] clips (metres, z up, T_i >= 2) -> [N, D]."""
        if fps is not None and abs(fps - self.fps) > 1e-6:
            raise ValueError(
                f"fps: the evaluator was trained at {self.fps} fps, got {fps}; resample first"
            )
        clips = _check_joints(joints)
        feats = [
            ((F.extract_features(j, self.fps) - self.stats.mean) / self.stats.std).astype(
                np.float32
            )
            for j in clips
        ]
        return self.embed_features(feats)

    def embed_text(self, texts: Sequence[str]) -> np.ndarray:
        """Captions -> [N, D]."""
        if isinstance(texts, str):
            raise ValueError("texts: expected a list of captions, got one string")
        texts = [E.normalize_caption(str(t)) for t in texts]
        for i, t in enumerate(texts):
            if not t:
                raise ValueError(f"texts[{i}]: empty caption")
        return text_embeddings(self, texts)


def text_embeddings(ev: TextMotionEvaluator, texts: list[str]) -> np.ndarray:
    """Normalised captions -> [N, D] through the text tower (MiniLM run frozen first)."""
    out = np.zeros((len(texts), ev.cfg.embed_dim), np.float32)
    if ev._minilm is not None:
        base = ev._minilm.embed(texts)
    for s in range(0, len(texts), ev.batch_size):
        n = min(ev.batch_size, len(texts) - s)
        if ev._minilm is not None:
            b = np.zeros((ev.batch_size, E.MINILM_DIM), np.float32)
            b[:n] = base[s : s + n]
            inputs = {"minilm": b}
        else:
            ids, mask = E.hash_words(texts[s : s + n], ev.cfg.text_vocab, ev.cfg.max_words)
            pad = ev.batch_size - n
            inputs = {
                "ids": np.pad(ids, ((0, pad), (0, 0))),
                "mask": np.pad(mask, ((0, pad), (0, 0)), constant_values=0),
            }
            inputs["mask"][n:, 0] = 1
        out[s : s + n] = np.asarray(ev._text_fn(ev.params, inputs))[:n]
    return out


@functools.lru_cache(maxsize=8)
def _embed_fns(cfg: E.EvaluatorConfig):
    return E.make_embed_fns(cfg)


@functools.lru_cache(maxsize=8)
def _train_step(cfg: E.EvaluatorConfig):
    return E.make_train_step(cfg)  # cached: a resumed run in the same process compiles once


# --------------------------------------------------------------------------------------------
# Held-out evaluation during training


def held_out_metrics(
    ev: TextMotionEvaluator, bank: ClipBank, *, repeats: int = 5, seed: int = 0
) -> dict[str, float]:
    """R-precision top-1/2/3 and MM-Dist on held-out clips (first caption of each)."""
    motion = ev.embed_features(bank.features)
    text = ev.embed_text([caps[0] for caps in bank.captions])
    if len(bank) < t2m.R_PRECISION_BATCH:
        return {"mm_dist": float(t2m.mm_dist(text, motion))}
    draws = [t2m.matching_metrics(text, motion, rng=seed + r) for r in range(repeats)]
    return {k: v.mean for k, v in t2m.summarize(draws).items()}


# --------------------------------------------------------------------------------------------
# Training


def _save_stats(workdir: str, stats: F.FeatureStats) -> None:
    np.savez(os.path.join(workdir, "stats.npz"), mean=stats.mean, std=stats.std, count=stats.count)


def _load_stats(workdir: str) -> F.FeatureStats:
    path = os.path.join(workdir, "stats.npz")
    try:
        with np.load(path) as s:
            return F.FeatureStats(np.asarray(s["mean"]), np.asarray(s["std"]), int(s["count"]))
    except (OSError, KeyError, ValueError) as e:
        raise CheckpointError(f"cannot read feature statistics: {e}", path=path) from None


def _train_stats(bank: ClipBank) -> F.FeatureStats:
    """Statistics of the training clips themselves (the dataset's may use another split key)."""
    return F.compute_stats(bank.features)


def _text_cache(workdir: str, texts: list[str], progress: bool) -> np.ndarray:
    """Frozen MiniLM embeddings [len(texts), 384] of the training captions, cached on disk."""
    path = os.path.join(workdir, "text_cache.npz")
    if os.path.exists(path):
        with np.load(path, allow_pickle=False) as z:
            if list(z["texts"]) == texts:
                return np.asarray(z["embeddings"])
    t0 = time.perf_counter()
    emb = _minilm_encoder().embed(texts)
    if progress:
        tqdm.write(f"embedded {len(texts)} training captions with MiniLM in "
                   f"{time.perf_counter() - t0:.1f} s")  # fmt: skip
    np.savez(path, texts=np.array(texts), embeddings=emb)
    return emb


def train_evaluator(
    cfg: E.EvaluatorConfig,
    data_dir: str,
    workdir: str,
    *,
    stop_at: int | None = None,
    progress: bool = True,
    eval_split: tuple[str, str] | None = None,
    tensorboard: bool = True,
) -> tuple[TextMotionEvaluator, dict[str, float] | None]:
    """Train (or resume) the evaluator; returns (frozen evaluator, last held-out metrics).

    Trains on the clips of ``cfg.split`` under ``cfg.split_key`` only. eval_split: (split,
    split_key) of the clips R-precision is logged on; default "val" under ``cfg.split_key``
    if that split has clips, else "test". It may share no clip with the training split.
    stop_at: leave the loop after this step without a final save, as a killed run would (for
    tests of resumption).
    """
    cfg = resolve_text_encoder(cfg, print_fn=tqdm.write)
    if eval_split is not None and tuple(eval_split) == (cfg.split, cfg.split_key):
        raise ValueError(f"eval_split {tuple(eval_split)}: that is the training split")
    ds = MotionDataset(data_dir)
    if eval_split is None:
        has_val = bool(ds.indices("val", cfg.split_key))
        eval_split = ("val" if has_val else "test", cfg.split_key)
    overlap = set(ds.indices(*eval_split)) & set(ds.indices(cfg.split, cfg.split_key))
    if overlap:
        raise ValueError(
            f"eval_split {tuple(eval_split)} shares {len(overlap)} clips with the training "
            f"split {cfg.split_key}={cfg.split}; held-out metrics need disjoint clips"
        )
    bank = ClipBank(ds, cfg.split, cfg.split_key, None)
    ckpt = Checkpointer(
        workdir,
        _config_dict(cfg, ds.fps),
        must_match=MUST_MATCH,
        max_to_keep=cfg.keep_checkpoints,
        defaults=_config_dict(E.EvaluatorConfig(), ds.fps),
    )
    if os.path.exists(os.path.join(workdir, "stats.npz")):
        stats = _load_stats(workdir)  # a resumed run keeps the statistics it started with
    else:
        stats = _train_stats(bank)
        _save_stats(workdir, stats)
    bank.features = [((f - stats.mean) / stats.std).astype(np.float32) for f in bank.features]
    held_out = None
    if ds.indices(*eval_split):
        try:
            held_out = ClipBank(ds, *eval_split, stats)
        except MotionDataError:
            held_out = None
    cache = _text_cache(workdir, bank.texts, progress) if cfg.text_encoder == "minilm" else None
    if cfg.text_encoder == "small":
        words = E.hash_words(bank.texts, cfg.text_vocab, cfg.max_words)

    def text_inputs(ids: np.ndarray) -> dict:
        if cache is not None:
            return {"minilm": cache[ids]}
        return {"ids": words[0][ids], "mask": words[1][ids]}

    rng = jax.random.PRNGKey(cfg.seed)
    if ckpt.latest_step() is not None:
        abstract = jax.eval_shape(lambda: E.init_state(cfg, rng))
        state, _ = ckpt.restore(abstract)
        if progress:
            tqdm.write(f"resumed from step {int(state.step)} in {workdir}")
    else:
        state = E.init_state(cfg, rng)
    step_fn = _train_step(cfg)
    logdir = os.path.join(workdir, "tensorboard") if tensorboard else None
    progress_fn, close_log = make_progress_fn(
        logdir, console_keys=CONSOLE_KEYS, print_fn=tqdm.write if progress else lambda s: None
    )
    start = int(state.step)
    last_eval = None
    t_last, s_last = time.perf_counter(), start
    bar = tqdm(total=cfg.steps, initial=start, desc="evaluator", unit="step", disable=not progress)

    def frozen(st) -> TextMotionEvaluator:
        return TextMotionEvaluator(jax.device_get(st.params), cfg, stats, ds.fps)

    try:
        for step in range(start, cfg.steps):
            b = sample_batch(bank, cfg.seed, step, cfg.batch_size, cfg.max_frames)
            b["text"] = text_inputs(b["caption_ids"])
            state, m = step_fn(state, b)
            done = step + 1
            bar.update(1)
            if done % cfg.log_every == 0 or done == cfg.steps:
                host = jax.device_get(m)  # the only host sync between logging points
                now = time.perf_counter()
                logged = {f"train/{k}": v for k, v in host.items()}
                logged["train/steps_per_s"] = (done - s_last) / (now - t_last)
                t_last, s_last = now, done
                progress_fn(done, logged)
            if done % cfg.checkpoint_every == 0:
                ckpt.save(done, state, {"step": done})
            if held_out is not None and (done % cfg.eval_every == 0 or done == cfg.steps):
                last_eval = held_out_metrics(frozen(state), held_out)
                progress_fn(done, {f"eval/{k}": v for k, v in last_eval.items()})
            if stop_at is not None and done >= stop_at:
                return frozen(state), last_eval
        if ckpt.latest_step() != int(state.step):
            ckpt.save(int(state.step), state, {"step": int(state.step)})
        if last_eval is not None:
            with open(os.path.join(workdir, "eval.json"), "w") as f:
                json.dump({"step": int(state.step), "split": list(eval_split), **last_eval}, f,
                          indent=2)  # fmt: skip
    finally:
        bar.close()
        ckpt.close()
        close_log()
    return frozen(state), last_eval


def load_evaluator(workdir: str, *, step: int | None = None) -> TextMotionEvaluator:
    """The frozen evaluator of a work directory (latest checkpoint unless ``step``)."""
    saved = load_config_json(workdir)
    cfg, fps = _config_from_dict(saved, os.path.join(workdir, "config.json"))
    if cfg.text_encoder == "minilm":
        from third_party_models import minilm

        minilm.require_minilm()
    stats = _load_stats(workdir)
    ckpt = Checkpointer(workdir, saved, must_match=MUST_MATCH, read_only=True)
    try:
        abstract = jax.eval_shape(lambda: E.init_state(cfg, jax.random.PRNGKey(0)))
        state, _ = ckpt.restore(abstract, step)
    finally:
        ckpt.close()
    return TextMotionEvaluator(jax.device_get(state.params), cfg, stats, fps)
