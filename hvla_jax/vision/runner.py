"""Vision-conditioned fine-tuning runs and loading: where the vision dataset, the pre-aligned
language model, the motion tokenizer and checkpoints meet.

    state, ev = train(cfg, data="data/vision", tokenizer="runs/tok", workdir="runs/vision")
    vlm = load_vision_lm("runs/vision")
    tokens = generate_motions(vlm, ["kick the ball"], images, rng)   # [T', 5] each

``cfg.vision_train.lm`` names the language model's work directory; its latest checkpoint is
copied into the adapted model (the frozen ``lm`` subtree) and saved with it, so a vision work
directory is self-contained: ``config.json`` (the effective config), ``vocab.json`` and the
text tokenizer (copied from the language model's directory), ``checkpoints/`` (orbax: the whole
state, frozen copy included), ``tensorboard/`` and ``eval.json``.

Examples are one per row (an image belongs to one sequence), padded to ``seq_len``: the prompt
is the language model's caption-to-motion request with the instruction as the caption, the
answer the motion span of the scripted motion's tokens, loss on the answer only.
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

from hvla_jax import config as cfg_lib
from hvla_jax import tasks
from hvla_jax.checkpoint import (
    Checkpointer,
    copy_model_files,
    load_config_json,
    params_fingerprint,
    read_export,
    restore_export,
    write_export,
)
from hvla_jax.errors import CheckpointError
from hvla_jax.lm import flops as lm_flops
from hvla_jax.lm import generation
from hvla_jax.lm.runner import PEAK_FLOPS, LanguageMotionModel, load_lm, on_this_backend
from hvla_jax.progress import make_progress_fn
from hvla_jax.vision import model as vision_model
from hvla_jax.vision import training as vt

MUST_MATCH = (
    "lm",
    "vision",
    "vision_train.lm",
    "vision_train.steps",  # the cosine schedule runs over it
    "vision_train.batch_size",
    "vision_train.seq_len",
    "vision_train.learning_rate",
    "vision_train.warmup_ratio",
    "vision_train.weight_decay",
    "vision_train.grad_clip",
    "vision_train.blank_image_p",
    "vision_train.position_teacher_p",
    "vision_train.position_pretrain_steps",
    "vision_train.position_pretrain_batch_size",
    "vision_train.answer_learning_rate",
    "vision_train.seed",
)
CONSOLE_KEYS = ("train/loss", "train/answer_accuracy", "train/position_mse", "eval/loss",
                "eval/answer_accuracy", "eval/image_gain", "train/examples_per_s",
                "pretrain/position_mse", "eval/position/bearing_error_median_deg")  # fmt: skip
_LM_FILES = ("vocab.json", "text_tokenizer.json", "text_tokenizer.ref")


@dataclasses.dataclass
class VisionLM(LanguageMotionModel):
    """A language-motion model with the vision adapter: what generation needs, plus vcfg."""

    vcfg: cfg_lib.VisionConfig = cfg_lib.VisionConfig()
    # the batch axis of visual_tokens' arrays ([G, B, N, heads, head_dim])
    context_batch_axis = 1

    @property
    def apply_fn(self):
        return vision_model.make_apply_fn(self.vcfg)

    def visual_tokens(self, images, true_positions=None) -> dict:
        """[B, H, W, 3] uint8 -> decoding's context: every cross-attention layer's keys and
        values of the images' visual tokens ({'k', 'v': [G, B, N, heads, head_dim]}).

        true_positions: with ``vcfg.position_tokens``, make the position tokens from these
        recorded positions instead of the head's prediction (the oracle evaluation): [B, 3]
        target positions, or with ``position_objects`` (positions [B, K, 3], present [B, K])."""
        images = jnp.asarray(images)
        if true_positions is None:
            return _context(self.params, self.cfg, self.vcfg, images)
        if not self.vcfg.position_tokens:
            raise ValueError("true_positions: this adapter has no position tokens")
        use = jnp.ones((images.shape[0],), bool)
        return _context_true(self.params, self.cfg, self.vcfg, images, true_positions, use)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _context(params, cfg, vcfg, images):
    visual = vision_model.encode_images(params, vcfg, images)
    return vision_model.cross_keys_values(params, cfg, visual)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _context_true(params, cfg, vcfg, images, true, use):
    visual = vision_model.encode(params, vcfg, images, (true, use))[0]
    return vision_model.cross_keys_values(params, cfg, visual)


def blank_images(n: int, size: int) -> np.ndarray:
    """The "no image" input: mid-grey frames."""
    return np.full((n, size, size, 3), 128, np.uint8)


def tokenize_examples(
    lm: LanguageMotionModel,
    motion_tokens: Sequence[np.ndarray],
    instructions: Sequence[str],
    seq_len: int = 0,
) -> dict[str, np.ndarray]:
    """One padded row per example: tokens, targets, loss_mask, segment_ids, positions [N, L]
    int32 (L = seq_len, or the longest example rounded up to 32)."""
    if len(motion_tokens) != len(instructions):
        raise ValueError("tokenize_examples: one instruction per motion")
    rows = []
    for tok, text in zip(motion_tokens, instructions, strict=True):
        ex = tasks.Example("vision", generation.caption_prompt(text), (tasks.motion_span(tok),))
        rows.append(tasks.tokenize_example(ex, lm.vocab, lm.text))
    longest = max(len(p) + len(a) for p, a in rows) - 1  # inputs: every token but the last
    length = seq_len or -(-longest // 32) * 32
    if longest > length:
        raise ValueError(f"vision_train.seq_len {seq_len}: an example needs {longest} input tokens")
    n = len(rows)
    out = {k: np.zeros((n, length), np.int32) for k in ("tokens", "targets", "loss_mask")}
    out["segment_ids"] = np.zeros((n, length), np.int32)
    for i, (p, a) in enumerate(rows):
        seq = np.concatenate([p, a])
        m = len(seq)
        out["tokens"][i, : m - 1] = seq[:-1]
        out["targets"][i, : m - 1] = seq[1:]
        out["loss_mask"][i, len(p) - 1 : m - 1] = 1  # predicting the answer tokens
        out["segment_ids"][i, : m - 1] = 1
        out["tokens"][i, m - 1 :] = lm.vocab.pad_id
    out["positions"] = np.broadcast_to(np.arange(length, dtype=np.int32), (n, length)).copy()
    return out


def pad_rows(rows: dict[str, np.ndarray], length: int, pad_id: int) -> dict[str, np.ndarray]:
    """Right-pad tokenised rows (:func:`tokenize_examples`) to ``length`` columns."""
    n, cur = rows["tokens"].shape
    if cur == length:
        return rows
    out = dict(rows)
    for k in ("tokens", "targets", "loss_mask", "segment_ids"):
        fill = pad_id if k == "tokens" else 0
        out[k] = np.concatenate([rows[k], np.full((n, length - cur), fill, np.int32)], axis=1)
    out["positions"] = np.broadcast_to(np.arange(length, dtype=np.int32), (n, length)).copy()
    return out


def _take(arrays: dict[str, np.ndarray], idx: np.ndarray) -> dict[str, np.ndarray]:
    return {k: v[idx] for k, v in arrays.items()}


def make_batch(
    data: dict[str, np.ndarray],
    step: int,
    batch_size: int,
    seed: int,
    blank_p: float,
    teacher_p: float = 0.0,
) -> dict[str, np.ndarray]:
    """Training batch ``step``: a function of (seed, step) only, so a resumed run sees the same
    batches. A ``blank_p`` fraction of rows get a blank image, and with ``blank_p`` > 0 a
    ``position_mask`` [B] float32 (0 on those rows) keeps them out of the position head's loss
    (a grey frame shows no position); with ``teacher_p`` > 0 a ``position_teacher`` [B] bool
    marks the rows whose position tokens are teacher-forced (never a blank row: "no image"
    must not bring the scene's position in through the tokens)."""
    n = len(data["tokens"])
    rng = np.random.default_rng([seed, step, 0x715])
    idx = rng.choice(n, batch_size, replace=n < batch_size)
    b = _take(data, idx)
    blank = np.zeros(batch_size, bool)
    if blank_p > 0:
        blank = rng.random(batch_size) < blank_p
        b["images"] = np.where(
            blank[:, None, None, None], blank_images(1, b["images"].shape[1]), b["images"]
        )
        b["position_mask"] = (~blank).astype(np.float32)
    if teacher_p > 0:
        teach = np.random.default_rng([seed, step, 0x7EA]).random(batch_size)
        b["position_teacher"] = (teach < teacher_p) & ~blank
    return b


def _copy_lm_files(lm_dir: str, workdir: str) -> None:
    copy_model_files(lm_dir, workdir, _LM_FILES)


def prepare_data(lm, tokenizer, dataset, seq_len: int = 0) -> dict[str, np.ndarray]:
    """Tokenised rows + images of a vision dataset split (``dataset``: a sequence of examples
    with 'image', 'instruction' and 'joints')."""
    from hvla_jax.tokenizer import api

    items = [dataset[i] for i in range(len(dataset))]
    if not items:
        info = getattr(dataset, "info", None) or {}
        raise ValueError(
            f"{getattr(dataset, 'path', '<in-memory dataset>')}: vision dataset split "
            f"{info.get('split', '<unknown>')!r} is empty (no items)"
        )
    if abs(float(dataset.info["fps"]) - float(tokenizer.fps)) > 1e-6:
        raise ValueError(
            f"{dataset.path}: motions at {dataset.info['fps']} fps, but the tokenizer reads "
            f"{tokenizer.fps} fps"
        )
    motion = api.encode_many(tokenizer, [it["joints"] for it in items])
    rows = tokenize_examples(lm, motion, [it["instruction"] for it in items], seq_len)
    rows["images"] = np.stack([np.asarray(it["image"], np.uint8) for it in items])
    scenes = [it.get("scene") for it in items]
    if all(hasattr(sc, "target") for sc in scenes):  # what the position head learns
        rows.update(position_rows(scenes))
    return rows


def position_rows(scenes) -> dict[str, np.ndarray]:
    """The position head's targets for scenes: target_position [N, 3], object_positions
    [N, K, 3] and object_present [N, K] (:func:`hvla_jax.vision.model.object_targets`)."""
    from hvla_jax.vision.scenes import KINDS

    pos, present = vision_model.object_targets(
        [{KINDS.index(o.kind): o.xy for o in sc.objects} for sc in scenes]
    )
    return {
        "target_position": vision_model.position_target([sc.target.xy for sc in scenes]),
        "object_positions": pos,
        "object_present": present,
    }


_POSITION_KEYS = ("target_position", "object_positions", "object_present")


def make_position_batch(
    data: dict[str, np.ndarray], step: int, batch_size: int, seed: int
) -> dict[str, np.ndarray]:
    """Position-pretraining batch ``step`` (a function of (seed, step) only): images and the
    head's targets, each row mirrored left-right with probability 1/2 (image columns
    reversed, y -> -y in the targets: image column 0 is the robot's left)."""
    n = len(data["images"])
    rng = np.random.default_rng([seed, step, 0x905])
    idx = rng.choice(n, batch_size, replace=n < batch_size)
    flip = rng.random(batch_size) < 0.5
    b = {k: data[k][idx].copy() for k in ("images", *_POSITION_KEYS) if k in data}
    b["images"][flip] = b["images"][flip][:, :, ::-1]
    b["target_position"][flip, 1] *= -1.0
    b["object_positions"][flip, :, 1] *= -1.0
    return b


def check_position_targets(vcfg, rows: dict, path: str) -> None:
    """vision.position_head needs every example's target position (from its scene record);
    without them the head would silently train on nothing."""
    if vcfg.position_head and not all(k in rows for k in _POSITION_KEYS):
        raise ValueError(
            f"{path}: vision.position_head needs every example's scene (its target object's "
            "position), and some examples have none; set vision.position_head=false"
        )


def check_teacher(tcfg, vcfg) -> None:
    """vision_train.position_teacher_p is a fraction, and means something only with
    vision.position_tokens; position_pretrain_steps needs the head and leaves answer steps."""
    n = tcfg.position_pretrain_steps
    if n < 0 or (n and not vcfg.position_head) or n >= max(tcfg.steps, 1):
        raise ValueError(
            f"vision_train.position_pretrain_steps {n}: expected 0, or fewer than "
            f"vision_train.steps ({tcfg.steps}) with vision.position_head=true"
        )
    if n and tcfg.position_pretrain_batch_size < 1:
        raise ValueError(
            "vision_train.position_pretrain_batch_size "
            f"{tcfg.position_pretrain_batch_size}: expected a positive batch size"
        )
    p = tcfg.position_teacher_p
    if not 0.0 <= p <= 1.0 or (p and not vcfg.position_tokens):
        raise ValueError(
            f"vision_train.position_teacher_p {p}: expected 0, or a fraction in (0, 1] with "
            "vision.position_tokens > 0"
        )


def open_split(data: str, split: str, image_size: int):
    """The ``split`` folder of a vision data root (``hvla vision data`` writes train/ and
    test/), checked against the model's image size."""
    from data_pipelines.vision_data import VisionDataset

    path = os.path.join(data, split)
    ds = VisionDataset(path)
    hw = tuple(int(v) for v in ds.info["image_size"])
    if hw != (image_size, image_size):
        raise ValueError(
            f"{path}: images are {hw[0]} x {hw[1]} px, but vision.image_size is {image_size}"
        )
    return ds


def evaluate(
    params, lm_cfg, vcfg, data, batch_size: int, *, image_ablation: bool = True
) -> dict[str, float]:
    """Answer loss / accuracy over every row of ``data`` (token-weighted).

    image_ablation: also the loss with every row given another row's image (a real image of
    another scene: ``loss_other_image``) and ``image_gain`` = that minus ``loss``: how much the
    answers depend on the image (0: the adapter ignores it).
    """
    out = _evaluate(params, lm_cfg, vcfg, data, batch_size)
    if image_ablation and len(data["images"]) > 1:
        other = dict(data, images=np.roll(data["images"], 1, axis=0))
        out["loss_other_image"] = _evaluate(params, lm_cfg, vcfg, other, batch_size)["loss"]
        out["image_gain"] = out["loss_other_image"] - out["loss"]
    if vcfg.position_head and all(k in data for k in _POSITION_KEYS):
        pred = predict_positions(params, vcfg, data["images"], batch_size)
        out.update({f"position/{k}": v for k, v in
                    vision_model.position_metrics(vcfg, pred, data).items()})  # fmt: skip
    return out


@functools.partial(jax.jit, static_argnums=(1,))
def _predict(params, vcfg, images):
    return vision_model.encode(params, vcfg, images)[1]


def predict_positions(params, vcfg, images: np.ndarray, batch_size: int = 32) -> np.ndarray:
    """The position head's predictions for images [N, H, W, 3], in batches of one shape."""
    out = []
    for lo in range(0, len(images), batch_size):
        chunk = images[lo : lo + batch_size]
        pad = np.concatenate([chunk, np.repeat(chunk[-1:], batch_size - len(chunk), 0)])
        out.append(
            np.asarray(jax.device_get(_predict(params, vcfg, jnp.asarray(pad))))[: len(chunk)]
        )
    return np.concatenate(out)


def _evaluate(params, lm_cfg, vcfg, data, batch_size: int) -> dict[str, float]:
    tot = {"loss": 0.0, "answer_accuracy": 0.0}
    w_sum = 0.0
    n = len(data["tokens"])
    for lo in range(0, n, batch_size):
        idx = np.arange(lo, min(lo + batch_size, n))
        idx = np.concatenate([idx, np.full(batch_size - len(idx), idx[-1])])  # one shape
        b = {k: jnp.asarray(v) for k, v in _take(data, idx).items()}
        keep = np.zeros(batch_size, np.float32)
        keep[: min(batch_size, n - lo)] = 1
        b["loss_mask"] = b["loss_mask"] * jnp.asarray(keep)[:, None].astype(jnp.int32)
        m = jax.device_get(vt.eval_step(params, lm_cfg, vcfg, b))
        w = float(m["answer_tokens"])
        tot["loss"] += float(m["loss"]) * w
        tot["answer_accuracy"] += float(m["answer_accuracy"]) * w
        w_sum += w
    return {k: v / max(w_sum, 1.0) for k, v in tot.items()}


def train(
    cfg: cfg_lib.Config,
    data: str,
    tokenizer: str,
    workdir: str,
    *,
    progress: bool = True,
    stop_at: int | None = None,
    tensorboard: bool = True,
):
    """Fine-tune (or resume) the vision adapter; returns (state, last eval metrics).

    data: a vision data root with ``train/`` (and optionally ``test/``) dataset folders
    (:mod:`data_pipelines.vision_data`, ``hvla vision data``); tokenizer: the motion
    tokenizer's work directory (the one the language model's token data was made with).
    stop_at: leave after this step without a final save, as a killed run would (tests).
    """
    from hvla_jax.tokenizer.runner import load_tokenizer

    tcfg, vcfg = cfg.vision_train, cfg.vision
    if not tcfg.lm:
        raise ValueError("vision_train.lm: the pre-aligned language model's work directory")
    lm = load_lm(tcfg.lm)
    tok = load_tokenizer(tokenizer)
    if tok.codebook.shape[:2] != (lm.vocab.num_parts, lm.vocab.num_codes):
        raise ValueError(
            f"--tokenizer {tokenizer}: {tok.codebook.shape[0]} parts x {tok.codebook.shape[1]} "
            f"codes, but {tcfg.lm} has {lm.vocab.num_parts} x {lm.vocab.num_codes}"
        )
    # the language model's shape and stored weights; how it computes (activation dtype,
    # attention kernel) from this run's config
    lm_cfg = dataclasses.replace(lm.cfg, dtype=cfg.lm.dtype, attention_impl=cfg.lm.attention_impl)
    lm_cfg.validate()
    vcfg.validate(lm_cfg)
    check_teacher(tcfg, vcfg)
    lm = dataclasses.replace(lm, cfg=lm_cfg)
    cfg = dataclasses.replace(cfg, lm=lm_cfg)
    os.makedirs(workdir, exist_ok=True)
    ckpt = Checkpointer(
        workdir, cfg_lib.to_dict(cfg), must_match=MUST_MATCH, max_to_keep=tcfg.keep_checkpoints,
        defaults=cfg_lib.to_dict(cfg_lib.Config()),
    )  # fmt: skip
    if ckpt.latest_step() is None:  # a resumed run keeps the vocabulary it started with
        _copy_lm_files(tcfg.lm, workdir)
    rows = prepare_data(lm, tok, open_split(data, "train", vcfg.image_size), tcfg.seq_len)
    check_position_targets(vcfg, rows, os.path.join(data, "train"))
    evals = None
    if os.path.isdir(os.path.join(data, "test")):
        evals = prepare_data(lm, tok, open_split(data, "test", vcfg.image_size), tcfg.seq_len)
        # one row length for both (the longest example of either, unless seq_len is set)
        seq_len = max(rows["tokens"].shape[1], evals["tokens"].shape[1])
        rows, evals = (
            pad_rows(rows, seq_len, lm.vocab.pad_id),
            pad_rows(evals, seq_len, lm.vocab.pad_id),
        )
    seq_len = rows["tokens"].shape[1]

    tx = vt.make_optimizer(tcfg)
    rng = jax.random.PRNGKey(tcfg.seed)

    def fresh():
        params = {"lm": lm.params, "vision": vision_model.init_vision_params(lm.cfg, vcfg, rng)}
        return vt.init_state(params, tx, tcfg.seed)

    pretrain = tcfg.position_pretrain_steps
    if ckpt.latest_step() is not None:
        state, _ = ckpt.restore(jax.eval_shape(fresh))
        print(f"resumed from step {int(state.step)} in {workdir}")
        if vt.adam_predates_restart(state.opt_state, int(state.step), pretrain):
            print(
                f"note: {workdir}: this checkpoint predates AdamW's restart at the first answer "
                f"step ({pretrain}); its answer steps go on with the optimiser state shared "
                "with the position pretraining (a new --workdir trains them afresh)"
            )
    else:
        state = fresh()
    step_fn = vt.make_train_step(lm.cfg, vcfg, tx, answer_start=pretrain)
    position_fn = vt.make_position_step(vcfg, tx) if pretrain else None
    logdir = os.path.join(workdir, "tensorboard") if tensorboard else None
    progress_fn, close_log = make_progress_fn(
        logdir, console_keys=CONSOLE_KEYS, print_fn=tqdm.write
    )
    kind = jax.devices()[0].device_kind
    peak = next((v for k, v in PEAK_FLOPS.items() if k in kind), None)
    flops_tok = lm_flops.frozen_train_flops_per_token(lm.cfg, seq_len, causal=True)
    start = int(state.step)
    last_eval = None
    bar = tqdm(total=tcfg.steps, initial=start, desc="vision", unit="step", disable=not progress)
    t_last, s_last, tok_acc = time.perf_counter(), start, 0.0
    try:
        for step in range(start, tcfg.steps):
            done = step + 1
            if step < pretrain:  # the encoder and the position head alone
                host = make_position_batch(rows, step, tcfg.position_pretrain_batch_size,
                                           tcfg.seed)  # fmt: skip
                state, m = position_fn(state, {k: jnp.asarray(v) for k, v in host.items()})
                bar.update(1)
                if done % tcfg.log_every == 0 or done == pretrain:
                    logged = {f"pretrain/{k}": float(v) for k, v in jax.device_get(m).items()}
                    progress_fn(done, logged)
                if done == pretrain:
                    t_last, s_last, tok_acc = time.perf_counter(), done, 0.0
            else:
                host = make_batch(  # check_teacher: position_teacher_p is 0 without tokens
                    rows, step, tcfg.batch_size, tcfg.seed, tcfg.blank_image_p,
                    tcfg.position_teacher_p,
                )  # fmt: skip
                state, m = step_fn(state, {k: jnp.asarray(v) for k, v in host.items()})
                tok_acc += float((host["segment_ids"] > 0).sum())  # real tokens, padding aside
                bar.update(1)
            if step >= pretrain and (done % tcfg.log_every == 0 or done == tcfg.steps):
                logged = {f"train/{k}": float(v) for k, v in jax.device_get(m).items()}
                now = time.perf_counter()
                logged["train/examples_per_s"] = (done - s_last) * tcfg.batch_size / (now - t_last)
                logged["train/tokens_per_s"] = tok_acc / (now - t_last)
                if peak:  # the frozen model's share of the work only (the adapter aside)
                    logged["train/lm_mfu"] = logged["train/tokens_per_s"] * flops_tok / peak
                t_last, s_last, tok_acc = now, done, 0.0
                progress_fn(done, logged)
            if done % tcfg.checkpoint_every == 0:
                ckpt.save(done, state, {"step": done})
            if evals is not None and (done % tcfg.eval_every == 0 or done == tcfg.steps):
                last_eval = evaluate(state.params, lm.cfg, vcfg, evals, tcfg.batch_size)
                progress_fn(done, {f"eval/{k}": v for k, v in last_eval.items()})
            if stop_at is not None and done >= stop_at:
                return state, last_eval
        if ckpt.latest_step() != int(state.step):
            ckpt.save(int(state.step), state, {"step": int(state.step)})
        if last_eval is not None:
            with open(os.path.join(workdir, "eval.json"), "w") as f:
                json.dump({"step": int(state.step), **last_eval}, f, indent=2)
    finally:
        bar.close()
        ckpt.close()
        close_log()
    return state, last_eval


def load_vision_lm(workdir: str, *, step: int | None = None) -> VisionLM:
    """The fine-tuned adapted model of a vision work directory (latest checkpoint unless
    ``step``) or of an exported one (:func:`export_vision`: the adapter alone, beside the
    exported language model it was trained on). An adapter trained with cuDNN attention loads
    with XLA's where there is no GPU (:func:`hvla_jax.lm.runner.on_this_backend`)."""
    saved = load_config_json(workdir)
    try:
        cfg = cfg_lib.from_dict(cfg_lib.Config, saved)
    except (TypeError, ValueError) as e:
        raise CheckpointError(
            f"config.json does not describe a Config: {e}", path=workdir
        ) from None
    cfg = on_this_backend(cfg)
    meta = read_export(workdir)
    if meta is not None and meta["kind"] != "vision":
        what = {"lm": "language model"}.get(meta["kind"], meta["kind"])
        raise CheckpointError(
            f"is an exported {what} (export.json 'kind': {meta['kind']!r}), not a vision "
            "adapter ('kind': 'vision')",
            path=workdir,
        )
    base = _lm_files(workdir)
    rng = jax.random.PRNGKey(0)
    if meta is not None:
        if not meta.get("lm"):
            raise CheckpointError(
                "export.json names no language model ('lm': the exported LM folder, relative)",
                path=os.path.join(workdir, "export.json"),
            )
        lm_dir = os.path.normpath(os.path.join(workdir, meta["lm"]))
        lm = load_lm(lm_dir)
        if params_fingerprint(lm.params) != meta.get("lm_fingerprint"):
            raise CheckpointError(
                f"the adapter was trained on another language model than {lm_dir} "
                "(parameter fingerprints differ)",
                path=workdir,
            )
        abstract = jax.eval_shape(lambda: vision_model.init_vision_params(cfg.lm, cfg.vision, rng))
        params = {"lm": lm.params, "vision": restore_export(workdir, abstract, "vision", step)}
    else:
        tx = vt.make_optimizer(cfg.vision_train)

        def abstract():
            from hvla_jax.lm import model as lm_model

            params = {
                "lm": lm_model.init_params(cfg.lm, rng),
                "vision": vision_model.init_vision_params(cfg.lm, cfg.vision, rng),
            }
            return vt.init_state(params, tx, 0)

        ckpt = Checkpointer(workdir, saved, must_match=MUST_MATCH, read_only=True)
        try:
            if ckpt.latest_step() is None:
                raise CheckpointError("holds no checkpoint", path=workdir)
            params = ckpt.restore(jax.eval_shape(abstract), step=step)[0].params
        finally:
            ckpt.close()
    return VisionLM(
        params, cfg.lm, base["vocab"], base["text"], base["fpt"], base["fps"], cfg.vision
    )


def export_vision(workdir: str, out_dir: str, lm_dir: str, *, step: int | None = None) -> str:
    """The trained adapter (vision encoder + cross-attention, no optimiser state, no frozen
    copy) in ``out_dir``, pointing at ``lm_dir``: an exported (or work) directory of the
    language model it was fine-tuned on, whose parameters must equal the frozen copy's."""
    vlm = load_vision_lm(workdir, step=step)
    lm = load_lm(lm_dir)
    fingerprint = params_fingerprint(vlm.params["lm"])
    if params_fingerprint(lm.params) != fingerprint:
        raise CheckpointError(
            "is not the language model this adapter was fine-tuned on (its parameters differ "
            "from the frozen copy's)",
            path=lm_dir,
        )
    lm_rel = os.path.relpath(os.path.abspath(lm_dir), os.path.abspath(out_dir))
    return write_export(workdir, out_dir, vlm.params["vision"], kind="vision",
                        files=("config.json", "eval.json") + _LM_FILES, step=step, lm=lm_rel,
                        lm_fingerprint=fingerprint)  # fmt: skip


def _lm_files(workdir: str) -> dict[str, Any]:
    """vocab + text tokenizer saved beside a model (the language model's reader)."""
    from hvla_jax.lm import runner as lm_runner

    return lm_runner.read_vocab_and_text(workdir)


def generate_motions(
    vlm: VisionLM,
    instructions: Sequence[str],
    images: np.ndarray,
    rng: jax.Array,
    *,
    max_steps: int = 50,
    min_steps: int = 1,
    temperature: float = 1.0,
    top_k: int = 0,
    top_p: float = 1.0,
    true_positions=None,
    image_guidance: float = 1.0,
    guidance: float = 1.0,
) -> list[np.ndarray]:
    """Motion tokens [T', P] for each (instruction, image) pair, grammar-constrained.
    true_positions: see :meth:`VisionLM.visual_tokens` (the oracle evaluation).
    image_guidance: classifier-free guidance on the image (1 = off): each row's twin is the
    same instruction with a blank image, and tokens are sampled from
    ``log p(blank) + w (log p(image) - log p(blank))``. guidance: guidance on the instruction
    instead (the twin has the same image and an empty instruction); one of the two at a time."""
    images = np.asarray(images)
    if images.ndim != 4 or len(images) != len(instructions):
        raise ValueError(
            f"images: expected [{len(instructions)}, H, W, 3] (one per instruction), "
            f"got {list(images.shape)}"
        )
    visual = vlm.visual_tokens(images, true_positions)
    prompts = [generation.caption_prompt(t) for t in instructions]
    guided = {}
    if image_guidance != 1.0 and guidance != 1.0:
        raise ValueError(
            f"image_guidance {image_guidance} and guidance {guidance}: guide on the image or on "
            "the instruction, not both"
        )
    if guidance != 1.0:
        guided = dict(guidance=guidance)
    if image_guidance != 1.0:
        blank = vlm.visual_tokens(blank_images(len(images), images.shape[1]))
        guided = dict(guidance=image_guidance, uncond_prompts=prompts, uncond_context=blank)
    answers = generation.generate_answers(
        vlm, prompts, rng, kind="motion", max_steps=max_steps, min_steps=min_steps,
        temperature=temperature, top_k=top_k, top_p=top_p, context=visual, **guided,
    )  # fmt: skip
    return [generation.answer_to_motion(vlm, a) for a in answers]
