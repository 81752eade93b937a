"""The language-motion model's training loop and loading: where data, checkpoints and logs meet.

    state = train(cfg, token_data="data/tokens", workdir="runs/lm")   # resumes if work exists
    lm = load_lm("runs/lm")                                          # for generation

The work directory holds ``config.json`` (the effective config: ``lm.vocab_size`` and, for a
pretrained start, the checkpoint's shape), ``text_tokenizer.json`` or ``text_tokenizer.ref``
(the pretrained file whose tokenizer is used), ``vocab.json``, ``checkpoints/`` (orbax),
``tensorboard/`` and ``eval.json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from data_pipelines.instructions import CAPTION_CROPS, PACKINGS, PackedBatches, TokenDataset
from data_pipelines.windows import prefetch
from hvla_jax import config as cfg_lib
from hvla_jax import tasks
from hvla_jax.checkpoint import (
    Checkpointer,
    load_config_json,
    read_export,
    restore_export,
    write_export,
)
from hvla_jax.errors import CheckpointError
from hvla_jax.lm import flops as lm_flops
from hvla_jax.lm import model as lm_model
from hvla_jax.lm import probe
from hvla_jax.lm.training import eval_step, init_state, make_optimizer, make_train_step
from hvla_jax.progress import make_progress_fn
from hvla_jax.text_tokenizer import TextTokenizer
from hvla_jax.vocab import Vocabulary, for_text_tokenizer

MUST_MATCH = (
    "lm",
    "lm_train.low_quality_steps",
    "lm_train.high_quality_steps",
    "lm_train.low_quality",
    "lm_train.high_quality",
    "lm_train.high_quality_captioned_only",
    "lm_train.caption_drop",
    "lm_train.caption_blank",
    "lm_train.batch_size",
    "lm_train.seq_len",
    "lm_train.learning_rate",
    "lm_train.warmup_ratio",
    "lm_train.weight_decay",
    "lm_train.b1",
    "lm_train.b2",
    "lm_train.grad_clip",
    "lm_train.seed",
    "lm_train.init",
    "lm_train.mixture",
    "lm_train.split_key",
    "lm_train.start_weight",
    "lm_train.start_steps",
    "lm_train.caption_crop",
    "lm_train.packing",
)
CONSOLE_KEYS = (
    "train/stage",
    "train/loss",
    "train/answer_accuracy",
    "eval/loss",
    "eval/answer_accuracy",
    "eval/caption_gain",
    "train/tokens_per_s",
    "train/steps_per_s",
    "train/mfu",
    "train/input_wait",
)
# eval/caption_gain: the caption-to-motion answers' prompt-swap gain (hvla_jax.lm.probe) on
# lm_train.caption_gain_clips held-out captioned clips, nats per answer token (0: the text
# is not read)
CAPTION_SUBTASK = "caption_to_motion/plain"
# Dense bf16 peak FLOP/s by device kind, for model-FLOPs utilisation (None: not reported).
PEAK_FLOPS = {"H100": 989e12, "H200": 989e12, "A100": 312e12}


def peak_flops() -> float | None:
    kind = jax.devices()[0].device_kind
    return next((v for k, v in PEAK_FLOPS.items() if k in kind), None)


@dataclasses.dataclass
class LanguageMotionModel:
    """What generation needs: parameters, the model config, the vocabulary and text tokenizer."""

    params: Any
    cfg: cfg_lib.LMConfig
    vocab: Vocabulary
    text: Any
    frames_per_token: int = 4
    fps: float = 20.0


def is_hvla_model(path: str) -> bool:
    """An hvla language model: an ``hvla lm train`` work directory or an ``hvla export``
    (config.json, vocab.json and our text-tokenizer side file; a Hugging Face folder may hold a
    config.json and a vocab.json too, but never a text_tokenizer.json or .ref)."""

    def has(n):
        return os.path.exists(os.path.join(path, n))

    return (
        os.path.isdir(path)
        and has("config.json")
        and has("vocab.json")
        and (has("text_tokenizer.json") or has("text_tokenizer.ref"))
    )


def _predating_values() -> dict:
    """What a checkpoint made before a config field existed ran with: the field's default,
    except ``lm_train.caption_crop`` and ``lm_train.packing``, whose defaults changed when they
    were added (those runs cropped every example at random, and dropped the example that did
    not fit a row)."""
    values = cfg_lib.to_dict(cfg_lib.Config())
    values["lm_train"]["caption_crop"] = "random"
    values["lm_train"]["packing"] = "drop"
    return values


def _pretrained(init: str):
    """(params, lm cfg, text tokenizer, text-tokenizer side file) of the checkpoint
    ``lm_train.init`` names. The side file is what a work directory started from it keeps:
    ``("text_tokenizer.json", its JSON)`` or ``("text_tokenizer.ref", the pretrained file)``."""
    from third_party_models import llama_import
    from third_party_models import text_tokenizer as tt

    if not os.path.exists(init):
        raise ValueError(f"lm_train.init {init!r}: no such file or folder")
    if init.endswith(".gguf"):
        params, cfg = llama_import.load_gguf(init)
        text = tt.load_gguf_tokenizer(init)
        params, cfg = _fit_to_tokenizer(params, cfg, text, init)
        return params, cfg, text, ("text_tokenizer.ref", os.path.abspath(init))
    if is_hvla_model(init):  # a model of this project: continue training it (new data, stage)
        lm = load_lm(init)
        ref = os.path.join(init, "text_tokenizer.ref")
        if os.path.exists(os.path.join(init, "text_tokenizer.json")):
            side = ("text_tokenizer.json", lm.text.to_json())
        else:
            with open(ref) as f:
                side = ("text_tokenizer.ref", f.read().strip())
        return jax.device_get(lm.params), lm.cfg, lm.text, side
    if os.path.isdir(init):
        if not os.path.exists(os.path.join(init, "tokenizer.json")):
            raise ValueError(f"lm_train.init {init}: needs a tokenizer.json beside the weights")
        params, cfg = llama_import.load_hf_safetensors(init)
        text = tt.load_hf_tokenizer(init)
        params, cfg = _fit_to_tokenizer(params, cfg, text, init)
        return params, cfg, text, ("text_tokenizer.ref", os.path.abspath(init))
    raise ValueError(
        f"lm_train.init {init!r}: expected a .gguf file, a Hugging Face folder "
        f"(config.json + model.safetensors) or an hvla language model (an `hvla lm train` "
        f"work directory or an `hvla export` of one)"
    )


def _fit_to_tokenizer(params: dict, cfg: cfg_lib.LMConfig, text, init: str):
    """A pretrained checkpoint's (params, cfg) with exactly one embedding row per text token.

    The vocabulary puts its tags and motion codes at ``text.vocab_size ...`` and
    :func:`~third_party_models.llama_import.extend_vocab` appends rows at ``cfg.vocab_size``:
    an embedding padded beyond its tokenizer (rows no token reaches, e.g. rounded up to a
    multiple of 64) loses the padding rows so the two agree. A tokenizer with more ids than the
    embedding has rows is refused."""
    n = int(text.vocab_size)
    if cfg.vocab_size == n:
        return params, cfg
    if cfg.vocab_size < n:
        raise ValueError(
            f"lm_train.init {init}: its tokenizer has {n} ids but the embedding only "
            f"{cfg.vocab_size} rows"
        )
    out = dict(params, embedding=params["embedding"][:n])
    if "lm_head" in params:
        out["lm_head"] = params["lm_head"][:, :n]
    return out, dataclasses.replace(cfg, vocab_size=n)


def _vocab(text, data: TokenDataset) -> Vocabulary:
    return for_text_tokenizer(text, num_codes=data.num_codes, num_parts=int(data.info["num_parts"]))


@dataclasses.dataclass
class StageBatches:
    """``(stage, batch)`` of a training step: stage 0's packed batches for the first
    ``boundary`` steps, stage 1's after. ``stages`` holds per stage ``None`` (no clips) or
    ``(clip indices, PackedBatches keywords)``. It pickles without its open dataset, which a
    copy reopens from ``token_data`` on first use, so that prefetch workers
    (``lm_train.data_workers``) build the same batches as the training process."""

    token_data: str
    stages: tuple
    boundary: int
    _pools: list | None = dataclasses.field(default=None, init=False, repr=False, compare=False)

    def open(self, data: TokenDataset | None = None) -> list:
        if self._pools is None:
            data = data if data is not None else TokenDataset(self.token_data)
            self._pools = [
                None if st is None else PackedBatches(data, st[0], **st[1]) for st in self.stages
            ]
        return self._pools

    def __getstate__(self):
        return {**self.__dict__, "_pools": None}

    def __call__(self, step: int):
        stage = 0 if step < self.boundary else 1
        return stage, self.open()[stage].batch(step - (0 if stage == 0 else self.boundary))


def _pack_options(tcfg: cfg_lib.LMTrainConfig, vocab, text) -> dict:
    """The PackedBatches keywords that training and held-out batches share."""
    return dict(
        vocab=vocab,
        text=text,
        seq_len=tcfg.seq_len,
        batch_size=tcfg.batch_size,
        mixture=tcfg.mixture or tasks.DEFAULT_MIXTURE,
        caption_crop=tcfg.caption_crop,
        packing=tcfg.packing,
    )


def training_batches(
    tcfg: cfg_lib.LMTrainConfig, data: TokenDataset, token_data: str, vocab, text
) -> StageBatches:
    """The training run's batch maker, opened on ``data`` (the token data at ``token_data``):
    each stage's training clips of its qualities, packed with its own seed and caption
    settings. A stage with steps but no clips is an error naming its config field."""
    common = _pack_options(tcfg, vocab, text)
    stages = []
    for stage, (steps, quality, captioned) in enumerate(
        [
            (tcfg.low_quality_steps, tcfg.low_quality, False),
            (tcfg.high_quality_steps, tcfg.high_quality, tcfg.high_quality_captioned_only),
        ]
    ):
        idx = data.indices(
            "train", split_key=tcfg.split_key, quality=quality, captioned_only=captioned
        )
        if steps > 0 and not idx:
            name = ("lm_train.low_quality", "lm_train.high_quality")[stage]
            have = sorted({r["quality"] for r in data.index})
            raise ValueError(
                f"{name} = {list(quality)}: no training clips of that quality"
                f"{' with captions' if captioned else ''} in {token_data} (it has {have})"
            )
        drop = tcfg.caption_drop if stage == 0 else 0.0
        stages.append(
            (
                idx,
                dict(
                    seed=tcfg.seed * 2 + stage,
                    caption_drop=drop,
                    caption_blank=tcfg.caption_blank,
                    start_weight=tcfg.start_weight,
                    start_steps=tcfg.start_steps,
                    **common,
                ),
            )
            if idx
            else None
        )
    if tcfg.data_workers < 0:
        raise ValueError(f"lm_train.data_workers: expected a count >= 0, got {tcfg.data_workers}")
    make_batch = StageBatches(token_data, tuple(stages), tcfg.low_quality_steps)
    make_batch.open(data)  # here, so that bad settings fail before any worker starts
    return make_batch


def train(
    cfg: cfg_lib.Config,
    token_data: str,
    workdir: str,
    *,
    progress: bool = True,
    stop_at: int | None = None,
    tensorboard: bool = True,
):
    """Train (or resume) the language-motion model; returns (state, last eval metrics).

    stop_at: leave after this step without a final save, as a killed run would (tests).
    """
    tcfg = cfg.lm_train
    if tcfg.caption_gain_clips < 0:
        raise ValueError(
            f"lm_train.caption_gain_clips: expected a count >= 0, got {tcfg.caption_gain_clips}"
        )
    if not (math.isfinite(tcfg.start_weight) and tcfg.start_weight > 0):
        raise ValueError(f"lm_train.start_weight: expected a number > 0, got {tcfg.start_weight}")
    if tcfg.start_steps < 1:
        raise ValueError(f"lm_train.start_steps: expected a count >= 1, got {tcfg.start_steps}")
    if tcfg.caption_crop not in CAPTION_CROPS:
        raise ValueError(
            f"lm_train.caption_crop: expected one of {CAPTION_CROPS}, got {tcfg.caption_crop!r}"
        )
    if tcfg.packing not in PACKINGS:
        raise ValueError(f"lm_train.packing: expected one of {PACKINGS}, got {tcfg.packing!r}")
    data = TokenDataset(token_data)
    rng = jax.random.PRNGKey(tcfg.seed)
    os.makedirs(workdir, exist_ok=True)
    # several processes (hvla_jax.distributed): one shared work directory, whose side files,
    # logs and progress bar are process 0's
    primary = jax.process_index() == 0
    if tcfg.init:
        params, lm_cfg, text, (side_name, side_text) = _pretrained(tcfg.init)
        vocab = _vocab(text, data)
        if is_hvla_model(tcfg.init):
            have = read_vocab_and_text(tcfg.init)["vocab"]
            if have != vocab:
                raise ValueError(
                    f"lm_train.init {tcfg.init}: its vocabulary ({have.num_parts} parts x "
                    f"{have.num_codes} codes, {have.size} ids) is not the one of the token data "
                    f"{token_data} ({vocab.num_parts} x {vocab.num_codes}, {vocab.size} ids): "
                    f"tokenise the data with the model's own motion tokenizer"
                )
        from third_party_models.llama_import import extend_vocab

        params, lm_cfg = extend_vocab(params, lm_cfg, vocab.size - lm_cfg.vocab_size, rng)
        lm_cfg = dataclasses.replace(
            lm_cfg,
            max_len=max(lm_cfg.max_len, tcfg.seq_len),
            attention_impl=cfg.lm.attention_impl,
            dtype=cfg.lm.dtype,
            param_dtype=cfg.lm.param_dtype,
        )
        if primary:
            with open(os.path.join(workdir, side_name), "w") as f:
                f.write(side_text)
    else:
        text = data.text
        vocab = _vocab(text, data)
        lm_cfg = dataclasses.replace(
            cfg.lm, vocab_size=vocab.size, max_len=max(cfg.lm.max_len, tcfg.seq_len)
        )
        params = None
        if primary:
            with open(os.path.join(workdir, "text_tokenizer.json"), "w") as f:
                f.write(text.to_json())
    lm_cfg.validate()
    if primary:
        with open(os.path.join(workdir, "vocab.json"), "w") as f:
            json.dump({**dataclasses.asdict(vocab), "frames_per_token": data.frames_per_token,
                       "fps": float(data.info.get("fps", 20.0))}, f, indent=2)  # fmt: skip
    cfg = dataclasses.replace(cfg, lm=lm_cfg)
    ckpt = Checkpointer(
        workdir,
        cfg_lib.to_dict(cfg),
        must_match=MUST_MATCH,
        max_to_keep=tcfg.keep_checkpoints,
        defaults=_predating_values(),
    )

    common = _pack_options(tcfg, vocab, text)
    make_batch = training_batches(tcfg, data, token_data, vocab, text)
    held_out = data.indices("test", split_key=tcfg.split_key, captioned_only=False)
    evals = None
    if held_out:
        ev = PackedBatches(data, held_out, seed=10_000 + tcfg.seed, **common)
        evals = [ev.batch(i) for i in range(tcfg.eval_batches)]
    # held-out captioned clips for the caption's prompt-swap gain (does the model read text?);
    # one process only (its rows are host arrays, its losses read back whole)
    gain_clips = []
    if jax.process_count() == 1:
        captioned = [i for i in held_out if data.index[i]["captions"]]
        gain_clips = [data.clip(i) for i in captioned[: tcfg.caption_gain_clips]]

    tx = make_optimizer(tcfg)
    abstract_params = jax.eval_shape(lambda: lm_model.init_params(lm_cfg, rng))
    abstract_state = jax.eval_shape(lambda: init_state(abstract_params, tx, tcfg.seed))
    mesh = None
    if jax.device_count() > 1:
        # data + FSDP parallel over every device (of every process), as the model's logical
        # axes declare
        mesh, shardings, put_batch = sharding_plan(abstract_state, lm_cfg, tcfg)
    else:

        def put_batch(host):
            return {k: jnp.asarray(v) for k, v in host.items()}

    if ckpt.latest_step() is not None:
        abstract = abstract_state
        if mesh is not None:  # restored straight into its shards, on every process
            abstract = jax.tree.map(
                lambda a, sh: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sh),
                abstract_state,
                shardings,
            )
        state, _ = ckpt.restore(abstract)
        if primary:
            print(f"resumed from step {int(state.step)} in {workdir}")
    else:
        if params is None:
            params = lm_model.init_params(lm_cfg, rng)
        else:
            params = jax.tree.map(lambda a, s: jnp.asarray(a, s.dtype), params, abstract_params)
        state = init_state(params, tx, tcfg.seed)
        if mesh is not None:
            state = jax.tree.map(place, state, shardings)
    if evals:
        evals = [put_batch(b) for b in evals]

    step_fn = make_train_step(lm_cfg, tx, remat=tcfg.remat)
    if mesh is not None:
        step_fn = under_mesh(step_fn, mesh)

    logdir = os.path.join(workdir, "tensorboard") if tensorboard and primary else None
    progress_fn, close_log = make_progress_fn(
        logdir, console_keys=CONSOLE_KEYS, print_fn=tqdm.write if primary else lambda _: None
    )
    flops_per_token = lm_flops.train_flops_per_token(lm_cfg, tcfg.seq_len, causal=True)
    peak = peak_flops()
    start = int(state.step)

    last_eval = None
    batches = prefetch(make_batch, range(start, tcfg.steps), workers=tcfg.data_workers)
    bar = tqdm(
        total=tcfg.steps, initial=start, desc="lm", unit="step", disable=not (progress and primary)
    )
    t_last, s_last, tok_acc, wait_acc = time.perf_counter(), start, 0.0, 0.0
    try:
        for step in range(start, tcfg.steps):
            t_wait = time.perf_counter()
            stage, host = next(batches)
            wait_acc += time.perf_counter() - t_wait
            state, m = step_fn(state, put_batch(host))
            tok_acc += float((host["segment_ids"] > 0).sum())
            done = step + 1
            bar.update(1)
            if done % tcfg.log_every == 0 or done == tcfg.steps:
                logged = {f"train/{k}": float(v) for k, v in jax.device_get(m).items()}
                now = time.perf_counter()
                tps = tok_acc / (now - t_last)
                logged.update({
                    "train/stage": stage + 1,
                    "train/steps_per_s": (done - s_last) / (now - t_last),
                    "train/tokens_per_s": tps,
                    "train/tflops_per_s": tps * flops_per_token / 1e12,
                    # the share of the interval spent waiting for the host's next batch (near
                    # 1: input-bound, raise lm_train.data_workers)
                    "train/input_wait": wait_acc / (now - t_last),
                })  # fmt: skip
                if peak:
                    logged["train/mfu"] = tps * flops_per_token / peak / jax.device_count()
                t_last, s_last, tok_acc, wait_acc = now, done, 0.0, 0.0
                progress_fn(done, logged)
            if done % tcfg.checkpoint_every == 0 or done == tcfg.low_quality_steps:
                ckpt.save(done, state, {"step": done})
            if evals and (done % tcfg.eval_every == 0 or done == tcfg.steps):
                last_eval = (under_mesh(evaluate, mesh) if mesh is not None else evaluate)(
                    state.params, lm_cfg, evals
                )
                if len(gain_clips) >= 2:
                    gains = (under_mesh(probe.prompt_gains, mesh) if mesh is not None
                             else probe.prompt_gains)(  # fmt: skip
                        LanguageMotionModel(state.params, lm_cfg, vocab, text), gain_clips,
                        (CAPTION_SUBTASK,), seed=tcfg.seed, seq_len=tcfg.seq_len,
                    )  # fmt: skip
                    if CAPTION_SUBTASK in gains:
                        last_eval["caption_gain"] = gains[CAPTION_SUBTASK]["gain"]
                progress_fn(done, {f"eval/{k}": v for k, v in last_eval.items()})
            if stop_at is not None and done >= stop_at:
                return state, last_eval
        if ckpt.latest_step() != int(state.step):
            ckpt.save(int(state.step), state, {"step": int(state.step)})
        if last_eval is not None and primary:
            with open(os.path.join(workdir, "eval.json"), "w") as f:
                json.dump({"step": int(state.step), **last_eval}, f, indent=2)
    finally:
        batches.close()  # stops the prefetch thread
        bar.close()
        ckpt.close()
        close_log()
    return state, last_eval


def sharding_plan(abstract_state, lm_cfg, tcfg, num_devices: int | None = None):
    """(mesh, state shardings, put_batch) for a (data, fsdp = ``tcfg.fsdp``) mesh of the first
    ``num_devices`` devices (default all, of all processes): parameters and both Adam moments
    sharded by the logical-axis rules, the rest replicated, batches split over the batch axis."""
    from hvla_jax.lm import sharding

    n = num_devices or jax.device_count()
    if tcfg.batch_size % n:
        raise ValueError(f"lm_train.batch_size {tcfg.batch_size} does not split over {n} devices")
    mesh = sharding.make_mesh(n, fsdp=tcfg.fsdp)
    pshard = sharding.param_shardings(lm_cfg, mesh)
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    params_struct = jax.tree.structure(abstract_state.params)

    def like_params(x):
        return jax.tree.structure(x) == params_struct

    # a subtree shaped like the parameters (Adam's mu and nu) is sharded like them
    shardings = jax.tree.map(
        lambda x: pshard if like_params(x) else replicated, abstract_state, is_leaf=like_params
    )
    bshard = sharding.batch_sharding(mesh)

    def put_batch(host):
        # every process builds the same global batch (seeded); each hands over its own rows
        return {k: place(np.asarray(v), bshard) for k, v in host.items()}

    return mesh, shardings, put_batch


def place(x, sharding):
    """A value that every process holds whole, as a global array of ``sharding`` (each process
    fills only the shards of its own devices: works across processes, unlike device_put)."""
    host = np.asarray(jax.device_get(x))
    return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])


def under_mesh(fn, mesh):
    import flax.linen as nn

    from hvla_jax.lm import sharding

    def call(*a, **kw):
        with jax.set_mesh(mesh), nn.logical_axis_rules(sharding.RULES):
            return fn(*a, **kw)

    return call


def evaluate(params, lm_cfg, batches) -> dict[str, float]:
    """Answer-token loss and accuracy over fixed held-out batches (token-weighted)."""
    tot = {"loss": 0.0, "answer_accuracy": 0.0}
    n = 0.0
    for b in batches:
        m = jax.device_get(eval_step(params, lm_cfg, b))
        w = float(m["answer_tokens"])
        tot["loss"] += float(m["loss"]) * w
        tot["answer_accuracy"] += float(m["answer_accuracy"]) * w
        n += w
    return {k: v / max(n, 1.0) for k, v in tot.items()}


def on_this_backend(cfg: cfg_lib.Config) -> cfg_lib.Config:
    """A saved run's config for loading here: cuDNN attention (``lm.attention_impl="cudnn"``,
    GPUs only) becomes XLA's where JAX has no GPU, so that a model trained on a GPU loads on a
    CPU; both compute the same function of the same parameters."""
    if cfg.lm.attention_impl == "cudnn" and jax.default_backend() != "gpu":
        return dataclasses.replace(cfg, lm=dataclasses.replace(cfg.lm, attention_impl="xla"))
    return cfg


def load_lm(workdir: str, *, step: int | None = None) -> LanguageMotionModel:
    """The trained model of a work directory (latest checkpoint unless ``step``) or of an
    exported model directory (:func:`export_lm`).

    A model trained with cuDNN attention loads with XLA's where there is no GPU
    (:func:`on_this_backend`)."""
    saved = load_config_json(workdir)
    try:
        cfg = cfg_lib.from_dict(cfg_lib.Config, saved)
    except (TypeError, ValueError) as e:
        raise CheckpointError(
            f"config.json does not describe a Config: {e}", path=workdir
        ) from None
    cfg = on_this_backend(cfg)
    base = read_vocab_and_text(workdir)
    rng = jax.random.PRNGKey(0)
    abstract_params = jax.eval_shape(lambda: lm_model.init_params(cfg.lm, rng))
    if read_export(workdir) is not None:
        params = restore_export(workdir, abstract_params, "lm", step)
    else:
        tcfg = cfg.lm_train
        tx = make_optimizer(tcfg)
        abstract = jax.eval_shape(lambda: init_state(abstract_params, tx, tcfg.seed))
        ckpt = Checkpointer(workdir, saved, must_match=MUST_MATCH, read_only=True)
        try:
            if ckpt.latest_step() is None:
                raise CheckpointError("holds no checkpoint", path=workdir)
            params = ckpt.restore(abstract, step=step)[0].params
        finally:
            ckpt.close()
    return LanguageMotionModel(
        params, cfg.lm, base["vocab"], base["text"], base["fpt"], base["fps"]
    )


# What a language model's directory holds beside its parameters.
MODEL_FILES = (
    "config.json",
    "vocab.json",
    "text_tokenizer.json",
    "text_tokenizer.ref",
    "eval.json",
)


def export_lm(workdir: str, out_dir: str, *, step: int | None = None) -> str:
    """A params-only copy of a trained language model (no optimiser state) in ``out_dir``,
    loadable by :func:`load_lm` like the work directory itself."""
    model = load_lm(workdir, step=step)
    return write_export(workdir, out_dir, model.params, kind="lm", files=MODEL_FILES, step=step)


def read_vocab_and_text(workdir: str) -> dict[str, Any]:
    """{vocab, text, fpt, fps} from a model directory's ``vocab.json`` and
    ``text_tokenizer.json`` (or ``text_tokenizer.ref``, the pretrained file it came from)."""
    vpath = os.path.join(workdir, "vocab.json")
    try:
        with open(vpath) as f:
            v = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"cannot read the vocabulary: {e}", path=vpath) from None
    fpt, fps = v.pop("frames_per_token", 4), v.pop("fps", 20.0)
    vocab = Vocabulary(**v)
    tpath = os.path.join(workdir, "text_tokenizer.json")
    if os.path.exists(tpath):
        with open(tpath) as f:
            text = TextTokenizer.from_json(f.read(), path=tpath)
    else:
        rpath = os.path.join(workdir, "text_tokenizer.ref")
        try:
            with open(rpath) as f:
                ref = f.read().strip()
        except OSError as e:
            raise CheckpointError(f"cannot read the text tokenizer: {e}", path=rpath) from None
        from third_party_models import text_tokenizer as tt

        try:  # a .gguf file or a Hugging Face folder (tokenizer.json)
            text = tt.load_pretrained_tokenizer(ref)
        except ValueError as e:
            raise CheckpointError(f"the pretrained tokenizer it names: {e}", path=rpath) from None
    return {"vocab": vocab, "text": text, "fpt": int(fpt), "fps": float(fps)}
