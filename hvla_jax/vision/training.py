"""Vision-conditioned fine-tuning: the optimiser that freezes the language model, one jitted step.

The optimiser is ``optax.multi_transform``: the ``vision`` subtree (image encoder and
cross-attention layers) gets global-norm clipping and AdamW with warm-up + cosine; the ``lm``
subtree gets ``optax.set_to_zero()`` (no optimiser state, a zero update), and the forward pass
wraps it in ``stop_gradient`` as well, so the copied layers stay bit-identical however long
the adapter trains. The loss is the language model's answer-token cross-entropy.

With ``position_pretrain_steps`` P the two phases share the optimiser state (one checkpoint
layout), and AdamW's moments and step count restart at the first answer step (step P: see
:func:`restart_adam`), the schedule's count kept, so the answer steps' Adam runs as it would
without pretraining (moments that the pretraining's zero gradients left at zero, with a bias
correction as if they were not, would make the first answer updates several times too large).
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import optax

from hvla_jax.config import LMConfig, VisionConfig, VisionTrainConfig
from hvla_jax.lm.training import LMTrainState, answer_loss, init_state
from hvla_jax.vision import model as vision_model

__all__ = [
    "LMTrainState",
    "init_state",
    "make_optimizer",
    "loss_fn",
    "make_train_step",
    "restart_adam",
]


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


# gates, biases, the encoder's learned positions, the soft arg-max's per-patch offsets
# (position/soft_argmax/place) and the position tokens' per-kind embeddings (where/kind)
_NO_DECAY_LEAVES = ("attn_gate", "mlp_gate", "bias", "pos", "place", "kind")


def decay_mask(params) -> Any:
    """Weight decay on the adapter's projection kernels only: not on norms, biases, the
    learned positions (the encoder's, the position head's per-patch offsets), the per-kind
    embeddings of the position tokens or the tanh gates (decay would pull the gates shut)."""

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


def _is_adam(s) -> bool:
    return isinstance(s, optax.ScaleByAdamState)


def restart_adam(opt_state, when) -> Any:
    """``opt_state`` (:func:`make_optimizer`'s) with AdamW's first and second moments and its
    step count zeroed where ``when`` (a bool scalar, may be traced) holds, as a fresh AdamW's;
    the learning-rate schedule's count is kept, so the schedule goes on where it was."""

    def fresh(s):
        if not _is_adam(s):
            return s
        return jax.tree.map(lambda x: jnp.where(when, jnp.zeros_like(x), x), s)

    return jax.tree.map(fresh, opt_state, is_leaf=_is_adam)


def adam_count(opt_state) -> jax.Array:
    """AdamW's step count in ``opt_state`` (:func:`make_optimizer`'s): how many updates its
    moments' bias correction assumes."""
    found = [s.count for s in jax.tree.leaves(opt_state, is_leaf=_is_adam) if _is_adam(s)]
    if len(found) != 1:
        raise ValueError(f"opt_state: expected one AdamW state, found {len(found)}")
    return found[0]


def adam_predates_restart(opt_state, step: int, answer_start: int) -> bool:
    """True for a state of ``step``, past the first answer step ``answer_start`` > 0, whose
    AdamW never restarted there (its count is the step: a checkpoint made before
    :func:`restart_adam` existed); its answer steps go on with the shared moments."""
    if answer_start <= 0 or step <= answer_start:
        return False
    return int(adam_count(opt_state)) == step


def loss_fn(params, cfg: LMConfig, vcfg: VisionConfig, batch: dict, remat: bool = False):
    """batch: tokens, targets, loss_mask, segment_ids, positions [B, L] int32 and images
    [B, H, W, 3] uint8 (and, for ``vcfg.position_head``, ``target_position`` [B, 3] float32:
    :func:`~hvla_jax.vision.model.position_target`, or with ``position_objects``
    ``object_positions`` [B, K, 3] and ``object_present`` [B, K]; ``position_teacher`` [B]
    bool: those rows' position tokens from the recorded positions; ``position_mask`` [B]: the
    rows the position loss covers, 0 for blank images). Returns (loss, metrics): the answer
    loss, plus the position head's mean squared error (``position_mse``) when it has one."""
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
    so a run resumes across the two phases; the answer phase restarts AdamW: see
    :func:`make_train_step`); donates the state."""
    return jax.jit(functools.partial(position_step, vcfg=vcfg, tx=tx), donate_argnums=0)


def train_step(state: LMTrainState, batch: dict, *, cfg, vcfg, tx, remat=False, answer_start=0):
    (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        state.params, cfg, vcfg, batch, remat
    )
    opt_state = state.opt_state
    if answer_start > 0:  # the first answer step after position pretraining: a fresh AdamW
        opt_state = restart_adam(opt_state, state.step == answer_start)
    updates, opt_state = tx.update(grads, opt_state, state.params)
    # the frozen subtree is passed through as it is (its update is zero by construction)
    params = dict(
        state.params, vision=optax.apply_updates(state.params["vision"], updates["vision"])
    )
    metrics["grad_norm"] = optax.global_norm(grads["vision"])
    return state.replace(params=params, opt_state=opt_state, step=state.step + 1), metrics


def make_train_step(
    cfg: LMConfig, vcfg: VisionConfig, tx, remat: bool = False, answer_start: int = 0
):
    """The jitted step; donates the state. answer_start: ``position_pretrain_steps``; the
    step of that number restarts AdamW (:func:`restart_adam`) before its update, so a run
    resumed from any checkpoint, before the boundary or after it, is the uninterrupted one."""
    step = functools.partial(
        train_step, cfg=cfg, vcfg=vcfg, tx=tx, remat=remat, answer_start=answer_start
    )
    return jax.jit(step, donate_argnums=0)


@functools.partial(jax.jit, static_argnames=("cfg", "vcfg"))
def eval_step(params, cfg: LMConfig, vcfg: VisionConfig, batch: dict) -> dict:
    _, metrics = loss_fn(params, cfg, vcfg, batch)
    return metrics
