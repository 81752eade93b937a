"""Vision-conditioned fine-tuning: the optimiser that freezes the language model, one jitted step.

The optimiser is ``optax.multi_transform``: the ``vision`` subtree (image encoder and
cross-attention layers) gets global-norm clipping and AdamW with warm-up + cosine; the ``lm``
subtree gets ``optax.set_to_zero()`` (no optimiser state, a zero update), and the forward pass
wraps it in ``stop_gradient`` as well, so the copied layers stay bit-identical however long
the adapter trains. The loss is the language model's answer-token cross-entropy.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import optax

from hvla_jax.config import LMConfig, VisionConfig, VisionTrainConfig
from hvla_jax.lm.training import LMTrainState, answer_loss, init_state
from hvla_jax.vision import model as vision_model

__all__ = ["LMTrainState", "init_state", "make_optimizer", "loss_fn", "make_train_step"]


def _warmup_cosine(tcfg: VisionTrainConfig, steps: int, peak: float) -> optax.Schedule:
    warmup = max(1, int(round(steps * tcfg.warmup_ratio)))
    return optax.warmup_cosine_decay_schedule(0.0, peak, warmup, max(steps, warmup + 1), 0.0)


def answer_learning_rate(tcfg: VisionTrainConfig) -> float:
    """The answer steps' peak rate: ``answer_learning_rate``, or ``learning_rate`` when 0."""
    if tcfg.answer_learning_rate < 0:
        raise ValueError(
            f"vision_train.answer_learning_rate: expected >= 0 (0: learning_rate), got "
            f"{tcfg.answer_learning_rate}"
        )
    return tcfg.answer_learning_rate or tcfg.learning_rate


def make_schedule(tcfg: VisionTrainConfig) -> optax.Schedule:
    """Warm-up + cosine over ``steps``; with ``position_pretrain_steps`` P, one over the first
    P steps (the position pretraining) and a fresh one over the remaining answer steps, so
    the answers train at the same rates whether or not pretraining came first. The answer
    phase peaks at :func:`answer_learning_rate`, the pretraining at ``learning_rate``."""
    p = tcfg.position_pretrain_steps
    answers = answer_learning_rate(tcfg)
    if p <= 0:
        return _warmup_cosine(tcfg, tcfg.steps, answers)
    return optax.join_schedules(
        [_warmup_cosine(tcfg, p, tcfg.learning_rate),
         _warmup_cosine(tcfg, tcfg.steps - p, answers)], [p]
    )  # fmt: skip


_NO_DECAY_LEAVES = ("attn_gate", "mlp_gate", "bias", "pos")


def decay_mask(params) -> Any:
    """Weight decay on the adapter's projection kernels only: not on norms, biases, the
    learned positions or the tanh gates (decay would pull the gates shut)."""

    def decays(path, _):
        names = [str(getattr(k, "key", k)) for k in path]
        return names[-1] not in _NO_DECAY_LEAVES and not any("norm" in n for n in names)

    return jax.tree_util.tree_map_with_path(decays, params)


def make_optimizer(tcfg: VisionTrainConfig) -> optax.GradientTransformation:
    """AdamW on the ``vision`` subtree, nothing (``set_to_zero``) on ``lm``."""
    train = optax.chain(
        optax.clip_by_global_norm(tcfg.grad_clip),
        optax.adamw(make_schedule(tcfg), weight_decay=tcfg.weight_decay, mask=decay_mask),
    )
    return optax.multi_transform(
        {"train": train, "frozen": optax.set_to_zero()}, vision_model.param_labels
    )


def loss_fn(params, cfg: LMConfig, vcfg: VisionConfig, batch: dict, remat: bool = False):
    """batch: tokens, targets, loss_mask, segment_ids, positions [B, L] int32 and images
    [B, H, W, 3] uint8 (and, for ``vcfg.position_head``, ``target_position`` [B, 3] float32:
    :func:`~hvla_jax.vision.model.position_target`, or with ``position_objects``
    ``object_positions`` [B, K, 3] and ``object_present`` [B, K]; ``position_teacher`` [B]
    bool: those rows' position tokens from the recorded positions). Returns (loss, metrics): the answer loss,
    plus the position head's mean squared error (``position_mse``) when it has one."""
    teacher = None
    if "position_teacher" in batch:  # [B] bool: position tokens from the recorded position
        true = batch["target_position"]
        if vcfg.position_objects:
            true = (batch["object_positions"], batch["object_present"])
        teacher = (true, batch["position_teacher"])
    visual, pred = vision_model.encode(params, vcfg, batch["images"], teacher)
    logits, _ = vision_model.apply(
        params, cfg, vcfg, batch["tokens"], visual, batch["positions"], batch["segment_ids"],
        remat=remat,
    )  # fmt: skip
    loss, metrics = answer_loss(logits, batch)
    if vcfg.position_head and _has_position_targets(vcfg, batch):
        pl = vision_model.position_loss(vcfg, pred, batch)
        metrics["position_mse"] = pl
        loss = loss + pl
    return loss, metrics


def _has_position_targets(vcfg: VisionConfig, batch: dict) -> bool:
    return ("object_present" if vcfg.position_objects else "target_position") in batch


def position_loss_fn(params, vcfg: VisionConfig, batch: dict):
    """The position head's loss alone (``vision_train.position_pretrain_steps``): batch holds
    images and the head's targets; the language model is not run."""
    patches = vision_model.ImageEncoder(vcfg).apply(
        {"params": params["vision"]["encoder"]}, batch["images"]
    )
    pred = vision_model.predict_position(params, vcfg, patches)
    loss = vision_model.position_loss(vcfg, pred, batch)
    return loss, {"position_mse": loss}


def position_step(state: LMTrainState, batch: dict, *, vcfg, tx):
    (_, metrics), grads = jax.value_and_grad(position_loss_fn, has_aux=True)(
        state.params, vcfg, batch
    )
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = dict(
        state.params, vision=optax.apply_updates(state.params["vision"], updates["vision"])
    )
    metrics["grad_norm"] = optax.global_norm(grads["vision"])
    return state.replace(params=params, opt_state=opt_state, step=state.step + 1), metrics


def make_position_step(vcfg: VisionConfig, tx):
    """The jitted position-pretraining step (same state and optimiser as the main step's,
    so a run resumes across the two phases); donates the state."""
    return jax.jit(functools.partial(position_step, vcfg=vcfg, tx=tx), donate_argnums=0)


def train_step(state: LMTrainState, batch: dict, *, cfg, vcfg, tx, remat=False):
    (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        state.params, cfg, vcfg, batch, remat
    )
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    # the frozen subtree is passed through as it is (its update is zero by construction)
    params = dict(
        state.params, vision=optax.apply_updates(state.params["vision"], updates["vision"])
    )
    metrics["grad_norm"] = optax.global_norm(grads["vision"])
    return state.replace(params=params, opt_state=opt_state, step=state.step + 1), metrics


def make_train_step(cfg: LMConfig, vcfg: VisionConfig, tx, remat: bool = False):
    """The jitted step; donates the state."""
    return jax.jit(
        functools.partial(train_step, cfg=cfg, vcfg=vcfg, tx=tx, remat=remat), donate_argnums=0
    )


@functools.partial(jax.jit, static_argnames=("cfg", "vcfg"))
def eval_step(params, cfg: LMConfig, vcfg: VisionConfig, batch: dict) -> dict:
    _, metrics = loss_fn(params, cfg, vcfg, batch)
    return metrics
