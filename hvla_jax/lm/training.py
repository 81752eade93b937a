"""Training of the language-motion model: state, optimiser, answer-only loss, one jitted step.

The loss is next-token cross-entropy on answer tokens only (``loss_mask``); prompts, padding
and the boundaries between packed examples carry no loss. The optimiser is AdamW after global
norm clipping; the learning rate warms up linearly over ``warmup_ratio`` of each stage's steps
and decays by a cosine to zero within the stage (the seed's schedule, once per stage).
"""

from __future__ import annotations

import functools
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax

from hvla_jax.config import LMConfig, LMTrainConfig
from hvla_jax.lm import model as lm_model


@flax.struct.dataclass
class LMTrainState:
    params: Any
    opt_state: Any
    step: jax.Array
    rng: jax.Array


def _stage_schedule(lr: float, steps: int, warmup_ratio: float) -> optax.Schedule:
    warmup = max(1, int(round(steps * warmup_ratio)))
    return optax.warmup_cosine_decay_schedule(0.0, lr, warmup, max(steps, warmup + 1), 0.0)


def make_schedule(tcfg: LMTrainConfig) -> optax.Schedule:
    """Warm-up + cosine within stage 1, then again within stage 2."""
    s1 = _stage_schedule(tcfg.learning_rate, tcfg.low_quality_steps, tcfg.warmup_ratio)
    if tcfg.high_quality_steps <= 0:
        return s1
    s2 = _stage_schedule(tcfg.learning_rate, tcfg.high_quality_steps, tcfg.warmup_ratio)
    if tcfg.low_quality_steps <= 0:
        return s2
    return optax.join_schedules([s1, s2], [tcfg.low_quality_steps])


def decay_mask(params) -> Any:
    """Weight decay on projection matrices and embeddings, not on norm scales (which are 2-D
    once the layers are stacked, so the test is by name)."""
    return jax.tree_util.tree_map_with_path(
        lambda path, _: not any("norm" in str(getattr(k, "key", k)) for k in path), params
    )


def make_optimizer(tcfg: LMTrainConfig) -> optax.GradientTransformation:
    return optax.chain(
        optax.clip_by_global_norm(tcfg.grad_clip),
        optax.adamw(
            make_schedule(tcfg),
            b1=tcfg.b1,
            b2=tcfg.b2,
            weight_decay=tcfg.weight_decay,
            mask=decay_mask,
        ),
    )


def init_state(params, tx: optax.GradientTransformation, seed: int) -> LMTrainState:
    return LMTrainState(
        params=params,
        opt_state=tx.init(params),
        step=jnp.zeros((), jnp.int32),
        rng=jax.random.PRNGKey(seed),
    )


def loss_fn(params, cfg: LMConfig, batch: dict, remat: bool = False):
    """Mean cross-entropy over answer tokens. batch: tokens, targets, loss_mask, segment_ids,
    positions, each [B, L] int32. Returns (loss, metrics)."""
    logits = lm_model.forward(
        params, cfg, batch["tokens"], batch["positions"], batch["segment_ids"], remat=remat
    )
    return answer_loss(logits, batch)


def answer_loss(logits: jax.Array, batch: dict):
    """(objective, metrics) of logits [B, L, V] against ``batch['targets']`` (the loss of every
    model that trains on answer tokens). The objective is the mean cross-entropy over
    ``loss_mask`` tokens, or, when the batch holds ``loss_weight`` (``lm_train.start_weight``),
    the ``loss_weight``-weighted mean; ``metrics['loss']`` is always the plain mean."""
    mask = batch["loss_mask"].astype(jnp.float32)
    ce = optax.softmax_cross_entropy_with_integer_labels(logits, batch["targets"])
    n = jnp.maximum(mask.sum(), 1.0)
    loss = (ce * mask).sum() / n
    objective = loss
    correct = (jnp.argmax(logits, -1) == batch["targets"]).astype(jnp.float32)
    metrics = {
        "loss": loss,
        "answer_accuracy": (correct * mask).sum() / n,
        "answer_tokens": mask.sum(),
        "tokens": (batch["segment_ids"] > 0).sum().astype(jnp.float32),
    }
    if "loss_weight" in batch:
        w = batch["loss_weight"].astype(jnp.float32) * mask
        objective = (ce * w).sum() / jnp.maximum(w.sum(), 1e-6)
        metrics["weighted_loss"] = objective
    return objective, metrics


def train_step(state: LMTrainState, batch: dict, *, cfg, tx, remat=False):
    (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        state.params, cfg, batch, remat
    )
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    metrics["grad_norm"] = optax.global_norm(grads)
    return state.replace(params=params, opt_state=opt_state, step=state.step + 1), metrics


def make_train_step(cfg: LMConfig, tx, remat: bool = False):
    """The jitted step; donates the state (its buffers are reused for the new one)."""
    return jax.jit(functools.partial(train_step, cfg=cfg, tx=tx, remat=remat), donate_argnums=0)


@functools.partial(jax.jit, static_argnames=("cfg",))
def eval_step(params, cfg: LMConfig, batch: dict) -> dict:
    _, metrics = loss_fn(params, cfg, batch)
    return metrics
