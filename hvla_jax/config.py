"""The config pytree: frozen, hashable dataclasses passed explicitly (no globals).

Experiment files in ``experiments/`` build a :class:`Config` in ``get_config()``; the CLI
overrides fields with ``--set data.fps=30``-style flags via :func:`override`. Later parts
(tokenizer, lm, vision, robot, control) add their own sections here.
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from typing import Any

from hvla_jax import features


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """How motion becomes training data.

    fps: target frame rate every clip is resampled to.
    canonicalize: move the root to the origin facing +x at frame 0 before feature extraction.
    contact_speed, contact_height: foot-contact thresholds (m/s, m) for the features.
    min_frames: clips shorter than this are rejected (with a reported error) when building.

    canonicalize, contact_speed and contact_height are fixed today: every dataset's feature
    statistics, the tokenizer's windows and its encoder use the values below, so
    :meth:`validate` refuses others rather than let them change nothing.
    """

    fps: float = 20.0
    canonicalize: bool = True
    contact_speed: float = features.CONTACT_SPEED
    contact_height: float = features.CONTACT_HEIGHT
    min_frames: int = 2

    def validate(self) -> None:
        fixed = {"canonicalize": True, "contact_speed": features.CONTACT_SPEED,
                 "contact_height": features.CONTACT_HEIGHT}  # fmt: skip
        for name, value in fixed.items():
            if getattr(self, name) != value:
                raise ValueError(
                    f"data.{name} = {getattr(self, name)!r}: only {value!r} is supported (the "
                    "features, their dataset statistics and the encoder all use it)"
                )


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    """The embedded default dataset: procedural synthetic motion."""

    num_clips: int = 2000
    seed: int = 0
    workers: int = 2


@dataclasses.dataclass(frozen=True)
class TokenizerConfig:
    """The motion tokenizer (a VQ-VAE per body part, or one whole-body VQ-VAE as baseline).

    layout: "parts" (5 encoders/codebooks/decoders, the seed's compositional tokenizer) or
      "whole_body" (one of each over all 93 features; T2M-GPT style).
    num_codes: codes per codebook (K). For "whole_body" the codebook holds
      ``num_codes * 5`` codes unless ``whole_body_codes`` is set: the same total code budget.
    code_dim: dimension of a code vector (D).
    width: channels of the convolutional encoder/decoder (per part for "parts").
    down_t: number of stride-2 temporal downsamplings (frames per token = 2 ** down_t).
    depth, dilation_growth: residual blocks per level and their dilation growth.
    cross_part: each part's decoder also sees the other parts' latents.
    stream_impl: how the P stream networks are batched: "vmap" (nn.vmap of nn.Conv) or
      "einsum" (batched matmuls over kernel taps); the same network, different kernels.
    """

    layout: str = "parts"
    num_codes: int = 1024
    whole_body_codes: int = 0
    code_dim: int = 128
    width: int = 256
    down_t: int = 2
    depth: int = 3
    dilation_growth: int = 3
    cross_part: bool = False
    stream_impl: str = "vmap"
    ema_decay: float = 0.99
    # a code whose EMA usage falls below this fraction of the uniform share 1/K is "dead" and
    # restarted from an encoder output of the current batch
    dead_threshold: float = 0.03
    commitment: float = 0.02
    velocity_weight: float = 0.5
    # weight of the mean joint-position error (metres) of the reconstruction, with the root
    # trajectory integrated as the decoder's user sees it: it penalises drift, which errors
    # in velocity channels alone let accumulate
    position_weight: float = 0.0
    # weight of the mean absolute heading error (radians) of the reconstruction, the yaw-rate
    # error integrated over the window: putting the true yaw rate back into a CPU-scale
    # tokenizer's reconstructions more than halved its global error (93.5 -> 41.6 mm;
    # experiments/tokenizer_drift_sources.py), so heading drift is most of the root's drift
    heading_weight: float = 0.0
    # weight of the mean distance (metres) between the root trajectories integrated from the
    # reconstructed and the true planar velocity, both turned by the true heading: the other
    # root channel that drifts
    drift_weight: float = 0.0
    # weight of the mean root-relative joint-position error (metres: each frame's joints minus
    # its pelvis, reconstruction against truth), the body's shape without the root's place
    root_relative_weight: float = 0.0
    # the reconstruction term's weight of each stream's feature channels ("parts" only, one
    # per part in skeleton.PART_NAMES order; empty: all 1). The torso stream, which carries the
    # root trajectory too, reconstructs worst (experiments/tokenizer_error_by_part.py)
    part_weights: tuple[float, ...] = ()

    @property
    def frames_per_token(self) -> int:
        return 2**self.down_t

    @property
    def num_streams(self) -> int:
        return 5 if self.layout == "parts" else 1

    @property
    def codebook_size(self) -> int:
        if self.layout == "parts":
            return self.num_codes
        return self.whole_body_codes or self.num_codes * 5

    def validate(self) -> None:
        if self.layout not in ("parts", "whole_body"):
            raise ValueError(
                f"tokenizer.layout: expected 'parts' or 'whole_body', got {self.layout!r}"
            )
        for name in ("num_codes", "code_dim", "width", "depth"):
            if getattr(self, name) < 1:
                raise ValueError(f"tokenizer.{name}: expected a positive integer")
        if self.down_t < 0:
            raise ValueError("tokenizer.down_t: expected >= 0")
        if self.dilation_growth < 1:
            raise ValueError(
                f"tokenizer.dilation_growth: expected >= 1, got {self.dilation_growth}"
            )
        if self.whole_body_codes < 0:
            raise ValueError(
                f"tokenizer.whole_body_codes: expected >= 0 (0: num_codes * 5), "
                f"got {self.whole_body_codes}"
            )
        if self.stream_impl not in ("vmap", "einsum"):
            raise ValueError(
                f"tokenizer.stream_impl: expected 'vmap' or 'einsum', got {self.stream_impl!r}"
            )
        if not 0.0 < self.ema_decay < 1.0:  # 1 never moves a code, 0 keeps no average
            raise ValueError(f"tokenizer.ema_decay: expected in (0, 1), got {self.ema_decay}")
        for name in ("dead_threshold", "commitment", "velocity_weight", "position_weight",
                     "heading_weight", "drift_weight", "root_relative_weight"):  # fmt: skip
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"tokenizer.{name}: expected a finite value >= 0, got {v}")
        if self.part_weights:
            if self.layout != "parts" or len(self.part_weights) != 5:
                raise ValueError(
                    f"tokenizer.part_weights: expected 5 weights (one per body part, layout "
                    f"'parts') or none, got {self.part_weights!r} with layout {self.layout!r}"
                )
            if not all(isinstance(w, int | float) and not isinstance(w, bool)
                       and math.isfinite(w) and w > 0 for w in self.part_weights):  # fmt: skip
                raise ValueError(
                    f"tokenizer.part_weights: expected finite weights > 0, got "
                    f"{self.part_weights!r}"
                )


@dataclasses.dataclass(frozen=True)
class TokenizerTrainConfig:
    """Optimisation of the tokenizer: AdamW with linear warm-up then cosine decay.

    split_key: the dataset split the tokenizer trains on (its ``train`` clips) and evaluates
      on during training (its ``test`` clips): "split_random", or "split_param" to hold out
      the synthetic motions' parameter ranges (``hvla tokenizer eval`` refuses to score clips
      the tokenizer trained on).
    """

    steps: int = 20000
    batch_size: int = 128
    window: int = 64  # frames per training window (a multiple of frames_per_token)
    learning_rate: float = 2e-4
    warmup_steps: int = 500
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    seed: int = 0
    log_every: int = 100
    eval_every: int = 2000
    checkpoint_every: int = 1000
    keep_checkpoints: int = 3
    split_key: str = "split_random"


@dataclasses.dataclass(frozen=True)
class LMConfig:
    """The decoder-only language-motion transformer (Llama architecture).

    RMSNorm, rotary positions, SwiGLU feed-forward, grouped-query attention; the defaults are
    SmolLM2-135M's shape, so its checkpoint loads into a model built from this config.

    vocab_size: rows of the token embedding (text vocabulary + motion/tag tokens).
    d_model, n_layers, n_heads, n_kv_heads, d_ff: the transformer's shape (head_dim =
      d_model // n_heads unless ``head_dim`` is set).
    rope_theta: base of the rotary frequencies.
    norm_eps: RMSNorm epsilon.
    tie_embeddings: the output projection is the transposed token embedding.
    max_len: longest sequence (the KV cache length when decoding).
    attention_impl: ``jax.nn.dot_product_attention`` implementation: "xla" or "cudnn"
      (cuDNN needs float16/bfloat16 on a GPU).
    dtype: activation/compute dtype ("float32" or "bfloat16"); param_dtype: stored weights.
    """

    vocab_size: int = 49152
    d_model: int = 576
    n_layers: int = 30
    n_heads: int = 9
    n_kv_heads: int = 3
    d_ff: int = 1536
    head_dim: int = 0
    rope_theta: float = 100000.0
    norm_eps: float = 1e-5
    tie_embeddings: bool = True
    max_len: int = 2048
    attention_impl: str = "xla"
    dtype: str = "float32"
    param_dtype: str = "float32"

    @property
    def dim_per_head(self) -> int:
        return self.head_dim or self.d_model // self.n_heads

    def validate(self) -> None:
        if self.attention_impl not in ("xla", "cudnn"):
            raise ValueError(
                f"lm.attention_impl: expected 'xla' or 'cudnn', got {self.attention_impl!r}"
            )
        for name in ("dtype", "param_dtype"):
            if getattr(self, name) not in ("float32", "bfloat16", "float16"):
                raise ValueError(f"lm.{name}: expected float32, bfloat16 or float16")
        if self.n_heads % self.n_kv_heads:
            raise ValueError(
                f"lm.n_heads ({self.n_heads}) must be a multiple of lm.n_kv_heads ({self.n_kv_heads})"
            )
        if not self.head_dim and self.d_model % self.n_heads:
            raise ValueError(f"lm.d_model ({self.d_model}) is not divisible by lm.n_heads")


@dataclasses.dataclass(frozen=True)
class LMTrainConfig:
    """Pre-alignment training of the language-motion model, in the seed's two stages.

    Stage 1 trains on the large low-quality pool (clips whose ``quality`` is in
    ``low_quality``; captions dropped from a ``caption_drop`` fraction of examples so the
    model also learns from motion alone), stage 2 on the high-quality pool (``high_quality``,
    captioned clips only if ``high_quality_captioned_only``). Each stage has its own linear
    warm-up (``warmup_ratio`` of its steps) and cosine decay from ``learning_rate``; the step
    counter runs across both, so a killed run resumes in either stage.

    init: "" for random initialisation, or a pretrained Llama-architecture checkpoint (a
      ``.gguf`` file or a Hugging Face folder with ``config.json`` + ``model.safetensors``);
      its text tokenizer is then used and its vocabulary grown by the motion tokens. The
      seed's learning rate for a pretrained start is 2e-5. Or an hvla language model (an
      ``hvla lm train`` work directory or its ``hvla export``): training continues from its
      parameters (not its optimiser state or step) on this run's data, stages and mixture;
      the token data must come from the same motion tokenizer (the vocabularies must match).
    mixture: (family, weight) pairs of :mod:`hvla_jax.tasks` (empty: the default mixture).
    caption_blank: in both stages, the fraction of examples with a caption in their prompt
      whose caption is emptied (the instruction and answer kept), so that the model also learns
      the unconditional answer that classifier-free caption guidance
      (``hvla eval t2m --guidance``) extrapolates from; 0.1 is the usual choice, 0 = off.
    caption_gain_clips: at each evaluation, ``eval/caption_gain`` (does the model read the
      caption? :mod:`hvla_jax.lm.probe`) is measured on this many held-out captioned clips;
      0 skips it (it costs two forward passes over those clips).
    caption_crop: "start" (the default) makes the examples that pair a motion with its
      caption from the clip's first steps when the clip is longer than the context, since a
      caption describes its motion from the start; other examples are cropped at a random
      token step. "random" crops every example at a random step, as runs made before
      2026-12-20 did (RESULTS.md, "Captioned examples from the clip's start"). "fit" makes
      those examples from the whole clip when it fits ``seq_len`` (the context is sized for
      the longest subtask, so "start" still cuts a long clip's later caption clauses away),
      from its first steps otherwise (before 2026-12-21, "fit" kept the crop whenever its
      random start was step 0, without trying the whole clip). Held-out batches follow the
      same rule (:class:`data_pipelines.instructions.PackedBatches`). Crops are never longer
      than a ``<Time>`` token can say (150 steps of 4 frames at 20 fps).
    packing: "carry" (the default) opens a batch's next row with the example that did not fit
      the row before; "drop" discards it, as runs made before 2026-12-21 did, which
      under-samples long examples (:class:`data_pipelines.instructions.PackedBatches`).
      Held-out batches follow the same rule.
    data_workers: 0 (the default) packs the training batches on one background thread;
      N > 0 in N worker processes instead (the same batches: each is a function of the step),
      for a device whose step is faster than one thread packs (``train/input_wait``, the share
      of each logging interval spent waiting for a batch, tells). Not part of the run's
      identity: a run may resume with another count. The workers are ``spawn``ed, so a
      script that calls ``hvla_jax.lm.runner.train`` itself must do so under
      ``if __name__ == "__main__":`` (the ``hvla`` CLI and notebooks need nothing).
    start_weight, start_steps: the training loss weighs the first ``start_steps`` token steps of
      every motion answer ``start_weight`` times as much as the rest (1 = a plain mean over
      answer tokens). The model reads its prompt mostly in those steps
      (:mod:`hvla_jax.lm.probe`), so a weight above 1 gives the prompt a larger share of the
      gradient. Held-out losses stay plain means; ``train/weighted_loss`` is the objective.
    """

    low_quality_steps: int = 2000
    high_quality_steps: int = 1000
    low_quality: tuple[str, ...] = ("synthetic", "video")
    high_quality: tuple[str, ...] = ("mocap",)
    high_quality_captioned_only: bool = True
    caption_drop: float = 0.3
    caption_blank: float = 0.0
    batch_size: int = 32
    seq_len: int = 512
    learning_rate: float = 3e-4
    warmup_ratio: float = 0.01
    weight_decay: float = 0.0
    b1: float = 0.9
    b2: float = 0.95
    grad_clip: float = 1.0
    seed: int = 0
    init: str = ""
    split_key: str = "split_random"
    mixture: tuple[tuple[str, float], ...] = ()
    remat: bool = False
    # with several devices: the size of the mesh's fsdp axis (parameters sharded over it; the
    # rest of the devices replicate them as pure data parallelism)
    fsdp: int = 1
    log_every: int = 50
    eval_every: int = 500
    eval_batches: int = 4
    caption_gain_clips: int = 64
    start_weight: float = 1.0
    start_steps: int = 2
    caption_crop: str = "start"
    packing: str = "carry"
    data_workers: int = 0
    checkpoint_every: int = 500
    keep_checkpoints: int = 3

    @property
    def steps(self) -> int:
        return self.low_quality_steps + self.high_quality_steps


NUM_OBJECT_KINDS = 6  # len(hvla_jax.vision.scenes.KINDS), which checks it


@dataclasses.dataclass(frozen=True)
class VisionConfig:
    """The vision adapter: an image encoder and gated cross-attention layers over a frozen copy
    of the language-motion model (:mod:`hvla_jax.vision.model`).

    image_size, patch_size: square RGB images cut into (image_size / patch_size)^2 patches, the
      visual tokens. d_model, n_layers, n_heads, d_ff: the ViT encoder (bidirectional,
      pre-norm, learned positions).
    cross_every: one cross-attention layer before every ``cross_every``-th language-model layer
      (it must divide lm.n_layers); cross_heads: its heads (queries from the language model's
      width, keys/values from the visual tokens).
    gate_init: initial tanh-gate value of each cross-attention and its feed-forward (0: the
      adapted model starts exactly as the language model).
    cross_mlp: whether each cross-attention is followed by its gated feed-forward (Flamingo's
      xattn-dense). False: the cross-attention alone, so whatever the adapter changes in the
      language model's computation is read from the visual tokens (the feed-forward reads
      only the sequence, and can retrain the frozen model's text-to-motion mapping without
      the image; attention over visual tokens that vary little between scenes can still
      act as a transform of the text).
    position_head: add a linear head on the mean patch token that fine-tuning trains to
      predict where the scene's target object is (its direction and distance from the robot,
      :func:`hvla_jax.vision.model.position_target`), an auxiliary loss beside the answers':
      it gives the encoder a direct reason to see the object.
    position_tokens: with position_head, append this many visual tokens made from the head's
      prediction (Fourier features -> MLP -> LayerNorm): an explicit "where is the object"
      token that the cross-attention reads beside the patch tokens, in training and in
      generation. 0: the patch tokens only.
    position_pool: how the position head reads the patch tokens: "mean" (a linear head on
      their mean) or "attention" (a learned score per patch, softmax over patches, each patch
      proposing a position from its token and its place in the image: a soft arg-max that
      keeps where in the image the object is).
    patch_tokens: whether the cross-attention reads the encoder's patch tokens (False, with
      position_tokens: it reads only the position tokens, a bottleneck through the position
      head: the image reaches the language model only as where the object is).
    position_objects: with position_head, the head predicts every object kind's presence and
      position in the scene (:data:`hvla_jax.vision.scenes.KINDS`, :func:`object_targets
      <hvla_jax.vision.model.object_targets>`) instead of the task's target alone, and
      position_tokens become that many tokens per kind. The image alone cannot say which
      object is the target (a ball may be the target of "kick" or a distractor of "wave"; any
      kind may be the target of "turn to"); the instruction, through the cross-attention's
      queries, picks the kind it names.
    """

    image_size: int = 96
    patch_size: int = 8
    d_model: int = 192
    n_layers: int = 4
    n_heads: int = 3
    d_ff: int = 768
    cross_every: int = 1
    cross_heads: int = 4
    cross_d_ff: int = 0  # 0: the language model's d_ff
    cross_mlp: bool = True
    gate_init: float = 0.0
    position_head: bool = False
    position_tokens: int = 0
    position_pool: str = "mean"
    patch_tokens: bool = True
    position_objects: bool = False
    dtype: str = "float32"

    @property
    def num_position_tokens(self) -> int:
        """The tokens made from the position head's prediction (position_tokens, per kind
        with position_objects)."""
        return self.position_tokens * (NUM_OBJECT_KINDS if self.position_objects else 1)

    @property
    def num_patches(self) -> int:
        return (self.image_size // self.patch_size) ** 2

    @property
    def num_visual_tokens(self) -> int:
        """Visual tokens the cross-attention reads: the patches and the position tokens."""
        return self.num_patches * self.patch_tokens + self.num_position_tokens

    def validate(self, lm: LMConfig | None = None) -> None:
        if self.image_size % self.patch_size:
            raise ValueError(
                f"vision.image_size {self.image_size} is not a multiple of vision.patch_size "
                f"{self.patch_size}"
            )
        if self.d_model % self.n_heads:
            raise ValueError(f"vision.d_model {self.d_model} is not divisible by vision.n_heads")
        if self.position_tokens < 0 or (self.position_tokens and not self.position_head):
            raise ValueError(
                f"vision.position_tokens {self.position_tokens}: expected 0, or a positive "
                "count with vision.position_head=true (they are made from its prediction)"
            )
        if self.position_pool not in ("mean", "attention"):
            raise ValueError(
                f"vision.position_pool {self.position_pool!r}: expected 'mean' or 'attention'"
            )
        if self.position_objects and not self.position_head:
            raise ValueError(
                "vision.position_objects=true describes the position head's targets; "
                "set vision.position_head=true"
            )
        if not self.patch_tokens and not self.position_tokens:
            raise ValueError(
                "vision.patch_tokens=false leaves the cross-attention nothing to read; "
                "set vision.position_tokens > 0 (with vision.position_head=true)"
            )
        if lm is not None:
            if self.cross_every < 1 or lm.n_layers % self.cross_every:
                raise ValueError(
                    f"vision.cross_every {self.cross_every} must divide lm.n_layers {lm.n_layers}"
                )
            if lm.d_model % self.cross_heads:
                raise ValueError(
                    f"vision.cross_heads {self.cross_heads} must divide lm.d_model {lm.d_model}"
                )


@dataclasses.dataclass(frozen=True)
class VisionTrainConfig:
    """Vision-conditioned fine-tuning: only the image encoder and the cross-attention layers
    train (AdamW, warm-up + cosine); the copied language-model layers stay frozen.

    lm: the pre-aligned language-motion model's work directory (its latest checkpoint is
      copied and frozen). blank_image_p: the fraction of training examples whose image is
      replaced by a blank one (0 keeps the task honest: with it > 0 the model also learns to
      act on text alone). position_teacher_p: with vision.position_tokens, the fraction of
      training rows whose position tokens are made from the scene's recorded target position
      instead of the head's prediction (teacher forcing: the cross-attention learns to read
      clean positions while the head learns to predict them; held-out evaluation and
      generation always use the prediction).
    position_pretrain_steps: with vision.position_head, the first this many of ``steps`` train
      the image encoder and the position head alone, on batches of
      position_pretrain_batch_size images (each mirrored left-right with probability 1/2, its
      targets with it), before the answers' steps begin: an encoder that already sees where
      the objects are, at a fraction of a language-model step's cost. The cross-attention
      layers get no gradient then (only AdamW's decoupled weight decay, ~1e-5 of their size
      per step at the default rates). Each phase has its own warm-up + cosine, and AdamW's
      moments and step count restart at the first answer step, so the answer steps run as
      they would without pretraining. 0: no pretraining.
    answer_learning_rate: the answer steps' peak learning rate (0: ``learning_rate``); with
      position_pretrain_steps, ``learning_rate`` stays the pretraining's. A lower one keeps
      the adapted model nearer the language model it starts from (with gate_init 0, exactly
      that model at step 0).
    """

    lm: str = ""
    steps: int = 2000
    batch_size: int = 32
    seq_len: int = 0  # 0: the longest example, rounded up to a multiple of 32
    learning_rate: float = 3e-4
    warmup_ratio: float = 0.05
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    blank_image_p: float = 0.0
    position_teacher_p: float = 0.0
    position_pretrain_steps: int = 0
    position_pretrain_batch_size: int = 64
    answer_learning_rate: float = 0.0
    seed: int = 0
    log_every: int = 50
    eval_every: int = 500
    checkpoint_every: int = 500
    keep_checkpoints: int = 2


@dataclasses.dataclass(frozen=True)
class Config:
    data: DataConfig = DataConfig()
    synth: SynthConfig = SynthConfig()
    tokenizer: TokenizerConfig = TokenizerConfig()
    tokenizer_train: TokenizerTrainConfig = TokenizerTrainConfig()
    lm: LMConfig = LMConfig()
    lm_train: LMTrainConfig = LMTrainConfig()
    vision: VisionConfig = VisionConfig()
    vision_train: VisionTrainConfig = VisionTrainConfig()


def load_config_file(path: str, expected: type | None = None):
    """Run an experiment file's ``get_config()`` (the big_vision / ml_collections convention).

    expected: the config class the file must return (default :class:`Config`; the evaluator
    and the controller have their own)."""
    import importlib.util
    import os

    expected = expected or Config
    if not os.path.isfile(path):
        raise ValueError(f"--config {path}: no such file")
    spec = importlib.util.spec_from_file_location("_hvla_experiment_config", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not hasattr(module, "get_config"):
        raise ValueError(f"--config {path}: the file defines no get_config()")
    cfg = module.get_config()
    if not isinstance(cfg, expected):
        raise ValueError(
            f"--config {path}: get_config() returned {type(cfg).__name__}, not {expected.__name__}"
        )
    return cfg


def to_dict(cfg) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def to_json(cfg) -> str:
    return json.dumps(to_dict(cfg), indent=2, sort_keys=True)


def from_dict(cls, d: dict[str, Any]):
    """Rebuild a (nested) config dataclass from a dict; unknown keys are an error."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(
            f"{cls.__name__}: unknown fields {sorted(unknown)}; expected {sorted(names)}"
        )
    kwargs = {}
    for k, v in d.items():
        t = hints[k]
        kwargs[k] = from_dict(t, v) if dataclasses.is_dataclass(t) else _tuples(v)
    return cls(**kwargs)


def _tuples(v):
    """JSON lists back to the (hashable) tuples config fields hold."""
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def override(cfg, assignments: list[str]):
    """Apply 'a.b=value' strings (values parsed as JSON when they parse, else as text; a bool
    field also takes Python's True / False)."""
    for item in assignments:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected FIELD=VALUE, e.g. data.fps=30")
        path, raw = item.split("=", 1)
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        cfg = _replace_path(cfg, path.split("."), value, path)
    return cfg


def _replace_path(obj, keys: list[str], value, full: str):
    names = {f.name: f for f in dataclasses.fields(obj)}
    if keys[0] not in names:
        raise ValueError(
            f"--set {full}: no field {keys[0]!r} in {type(obj).__name__} ({sorted(names)})"
        )
    current = getattr(obj, keys[0])
    if len(keys) > 1:
        if not dataclasses.is_dataclass(current):
            raise ValueError(f"--set {full}: {keys[0]!r} is not a config section")
        return dataclasses.replace(obj, **{keys[0]: _replace_path(current, keys[1:], value, full)})
    if dataclasses.is_dataclass(current):
        raise ValueError(f"--set {full}: {keys[0]!r} is a section; set one of its fields")
    if current is None:  # an optional field left unset: any JSON value (null keeps it unset)
        return dataclasses.replace(obj, **{keys[0]: value})
    expected = type(current)
    if expected is tuple:
        value = _tuples(value)
    if expected is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if expected is bool and isinstance(value, str) and value in ("True", "False"):
        value = value == "True"  # Python spelling, as in the config files
    if not isinstance(value, expected):
        raise ValueError(f"--set {full}: expected {expected.__name__}, got {value!r}")
    return dataclasses.replace(obj, **{keys[0]: value})
