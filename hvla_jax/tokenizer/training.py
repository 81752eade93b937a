"""The tokenizer's training state, objective and compiled step (pure; no I/O).

Objective (per batch of normalised feature windows x [B, T, 93]):

    L = L_rec + w_vel * L_vel + beta * L_commit + w_pos * L_pos + w_head * L_head
        + w_drift * L_drift + w_rel * L_rel

* L_rec: smooth-L1 between reconstructed and input features (the padding of narrower parts is
  dropped before the loss).
* L_vel: smooth-L1 on the velocity channels (joint velocities, root velocity and yaw rate),
  the T2M-GPT velocity term.
* L_commit: ||z - sg(e)||^2, pulling encoder outputs to their codes.
* L_pos (weight ``position_weight``, 0 by default): the mean joint-position error in metres of
  the reconstruction with its root trajectory integrated, which penalises drift.
* L_head (weight ``heading_weight``, 0 by default): the mean absolute heading error in radians,
  the reconstruction's yaw-rate error integrated over the window (cumulative sum / fps): a
  heading that drifts turns every later frame of the trajectory.
* L_drift (weight ``drift_weight``, 0 by default): the mean distance in metres between the
  root trajectories integrated from the reconstructed and the true planar velocity, both
  turned by the true heading (the drift the heading term leaves).
* L_rel (weight ``root_relative_weight``, 0 by default): the mean root-relative joint
  distance in metres (each frame's joints minus its pelvis), the body's shape alone.
* ``part_weights`` (5 floats, default none: all 1) weigh L_rec's channels part by part.
* The embedding term ||sg(z) - e||^2 is minimised in closed form by the EMA codebook update
  (outside the gradient path); its value is logged as ``embedding``.

Gradients reach the encoder through the straight-through estimator. After the optimiser step
the codebooks get their EMA update and dead codes are restarted, inside the same compiled step.
"""

from __future__ import annotations

import functools
from typing import Any

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from hvla_jax import features as F
from hvla_jax import skeleton as S
from hvla_jax.config import TokenizerConfig, TokenizerTrainConfig
from hvla_jax.tokenizer import quantizer as vq
from hvla_jax.tokenizer.model import VQAutoencoder

# --------------------------------------------------------------------------------------------
# Stream layout: features [B, T, 93] <-> streams [P, B, T, F]


def stream_width(cfg: TokenizerConfig) -> int:
    return F.MAX_PART_DIM if cfg.layout == "parts" else F.FEATURE_DIM


def to_streams(x, cfg: TokenizerConfig):
    """[B, T, 93] -> [P, B, T, F] (parts padded to 19 wide; whole body: P = 1, F = 93)."""
    if cfg.layout == "parts":
        return jnp.moveaxis(F.stack_parts(x), -2, 0)
    return x[None]


def from_streams(s, cfg: TokenizerConfig):
    """Inverse of :func:`to_streams`: [P, B, T, F] -> [B, T, 93]."""
    if cfg.layout == "parts":
        return F.unstack_parts(jnp.moveaxis(s, 0, -2))
    return s[0]


def velocity_mask():
    """[93] float: 1 on velocity channels (joint velocities, root velocity, yaw rate)."""
    names = F.FEATURE_NAMES
    return jnp.asarray(
        [1.0 if (".vel_" in n or n == "root.yaw_rate") else 0.0 for n in names], jnp.float32
    )


# --------------------------------------------------------------------------------------------
# State


@flax.struct.dataclass
class TrainState:
    step: jnp.ndarray
    params: Any
    opt_state: Any
    vq: vq.VQState
    rng: jnp.ndarray


def make_optimizer(tcfg: TokenizerTrainConfig) -> optax.GradientTransformation:
    """AdamW with linear warm-up to ``learning_rate`` then cosine decay to 1% of it."""
    schedule = optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=tcfg.learning_rate,
        warmup_steps=max(1, tcfg.warmup_steps),
        decay_steps=max(tcfg.steps, tcfg.warmup_steps + 1),
        end_value=tcfg.learning_rate * 0.01,
    )
    return optax.chain(
        optax.clip_by_global_norm(tcfg.grad_clip),
        optax.adamw(schedule, weight_decay=tcfg.weight_decay),
    )


def make_model(cfg: TokenizerConfig) -> nn.Module:
    cfg.validate()
    return VQAutoencoder(cfg, stream_width(cfg))


def init_state(cfg: TokenizerConfig, tcfg: TokenizerTrainConfig, x_init, rng) -> TrainState:
    """Parameters from ``rng``; codebooks seeded from the encoder outputs of x_init [B, T, 93].

    Jitted (the configs static): op by op, Flax's init of the five encoders and decoders took
    about 22 s on a 2-core CPU; compiled, 15 s once and then a persistent compilation cache's
    load. The values are the same bit for bit."""
    return _init_state(cfg, tcfg, jnp.asarray(x_init), rng)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _init_state(cfg: TokenizerConfig, tcfg: TokenizerTrainConfig, x_init, rng) -> TrainState:
    model = make_model(cfg)
    k_params, k_codes, k_state = jax.random.split(rng, 3)
    streams = to_streams(x_init, cfg)
    params = model.init(k_params, streams)["params"]
    z = model.apply({"params": params}, streams, method="encode")
    p, b, t, d = z.shape
    vq_state = vq.init_vq_state(z.reshape(p, b * t, d), cfg.codebook_size, k_codes)
    opt_state = make_optimizer(tcfg).init(params)
    return TrainState(jnp.zeros((), jnp.int32), params, opt_state, vq_state, k_state)


# --------------------------------------------------------------------------------------------
# Forward, loss, step


def _smooth_l1(err):
    a = jnp.abs(err)
    return jnp.where(a < 1.0, 0.5 * err * err, a - 0.5)


def forward(cfg: TokenizerConfig, params, vq_state: vq.VQState, x):
    """x [B, T, 93] -> (reconstruction [B, T, 93], z [P, B, T', D], idx [P, B, T'], zq)."""
    model = make_model(cfg)
    z = model.apply({"params": params}, to_streams(x, cfg), method="encode")
    p, b, t, d = z.shape
    zq_st, idx, zq = vq.quantize(z.reshape(p, b * t, d), vq_state.codebook)
    out = model.apply({"params": params}, zq_st.reshape(p, b, t, d), method="decode")
    return from_streams(out, cfg), z, idx.reshape(p, b, t), zq.reshape(p, b, t, d)


def joints_from_normalized(x, mean, std, fps: float):
    """Normalised features [..., T, 93] -> joints [..., T, 15, 3] (canonical frame)."""
    return F.recover_joints(x * std + mean, fps)


def position_error(pred, target):
    """Mean joint distance in metres, with a gradient everywhere.

    sqrt(|d|^2 + eps) instead of |d|: the plain norm has a 0/0 gradient where a joint is
    reconstructed exactly (the root at frame 0 of a window can be), and one NaN gradient
    turns the whole step into NaN.
    """
    return jnp.mean(jnp.sqrt(jnp.sum(jnp.square(pred - target), axis=-1) + 1e-12))


def root_relative_error(pred, target):
    """Mean root-relative joint distance in metres (each frame's joints minus its pelvis)."""
    r = slice(S.ROOT, S.ROOT + 1)
    return position_error(pred - pred[..., r, :], target - target[..., r, :])


def part_channel_weights(cfg: TokenizerConfig) -> np.ndarray:
    """[93] the reconstruction term's weight of each feature channel: ``cfg.part_weights[p]``
    on the channels of part p (all 1 when none are given)."""
    w = np.ones(F.FEATURE_DIM, np.float32)
    for sl, v in zip(F.PART_SLICES, cfg.part_weights or (1.0,) * len(F.PART_SLICES),
                     strict=True):  # fmt: skip
        w[sl] = v
    return w


_YAW_RATE = F.FEATURE_NAMES.index("root.yaw_rate")


def heading_error(pred, target, std, mean, fps: float):
    """Mean absolute heading error in radians of normalised features [..., T, 93]: the
    difference of the headings :func:`features.recover_root` integrates from each.
    sqrt(h^2 + eps) as position_error: frame 0's is exactly 0."""
    heading = (
        F.recover_root(pred * std + mean, fps)[0] - F.recover_root(target * std + mean, fps)[0]
    )
    return jnp.mean(jnp.sqrt(jnp.square(heading) + 1e-12))


def root_velocity_drift(pred, target, std, mean, fps: float):
    """Mean distance in metres between the root trajectory :func:`features.recover_root`
    integrates from the reconstruction's planar velocity and the true one, both turned by the
    true heading: the root's drift with the heading held true (the heading's own share is
    :func:`heading_error`'s)."""
    held = pred.at[..., _YAW_RATE].set(target[..., _YAW_RATE])
    xy = F.recover_root(held * std + mean, fps)[1][..., :2]
    true_xy = F.recover_root(target * std + mean, fps)[1][..., :2]
    return jnp.mean(jnp.sqrt(jnp.sum(jnp.square(xy - true_xy), axis=-1) + 1e-12))


def loss_fn(params, vq_state, x, cfg: TokenizerConfig, mean, std, fps: float):
    recon, z, idx, zq = forward(cfg, params, vq_state, x)
    err = _smooth_l1(recon - x)  # from_streams drops the padding of narrow parts
    rec = jnp.mean(err * part_channel_weights(cfg)) if cfg.part_weights else jnp.mean(err)
    vmask = velocity_mask()
    vel = jnp.sum(err * vmask) / (jnp.sum(vmask) * x.shape[0] * x.shape[1])
    commit = jnp.mean(jnp.square(z - jax.lax.stop_gradient(zq)))
    pred = joints_from_normalized(recon, mean, std, fps)
    target = joints_from_normalized(x, mean, std, fps)
    pos = position_error(pred, target)
    head = heading_error(recon, x, std, mean, fps)
    drift = root_velocity_drift(recon, x, std, mean, fps)
    rel = root_relative_error(pred, target)
    loss = rec + cfg.velocity_weight * vel + cfg.commitment * commit + cfg.position_weight * pos
    loss = loss + cfg.heading_weight * head + cfg.drift_weight * drift
    loss = loss + cfg.root_relative_weight * rel
    aux = {
        "recon": recon,
        "mpjpe_mm": pos * 1000.0,
        "z": z,
        "idx": idx,
        "losses": {
            "loss": loss,
            "reconstruction": rec,
            "velocity": vel,
            "commitment": commit,
            "position": pos,
            "heading": head,
            "root_drift": drift,
            "root_relative": rel,
            "embedding": commit,  # same value; minimised by the EMA update, not by gradients
        },
    }
    return loss, aux


def train_step(
    state: TrainState,
    x,
    *,
    cfg: TokenizerConfig,
    tcfg: TokenizerTrainConfig,
    mean,
    std,
    fps: float,
):
    """One optimisation step. x [B, T, 93] normalised features -> (new state, metrics)."""
    optimizer = make_optimizer(tcfg)
    (_, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        state.params, state.vq, x, cfg, mean, std, fps
    )
    updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    z = aux["z"]
    p, b, t, d = z.shape
    zf, idx = z.reshape(p, b * t, d), aux["idx"].reshape(p, b * t)
    rng, k_restart = jax.random.split(state.rng)
    k = cfg.codebook_size
    threshold = cfg.dead_threshold / k
    new_vq = vq.ema_update(state.vq, zf, idx, decay=cfg.ema_decay)
    dead = vq.dead_fraction(new_vq, threshold)
    new_vq = vq.restart_dead_codes(new_vq, zf, k_restart, threshold=threshold)
    m = dict(aux["losses"])
    m["grad_norm"] = optax.global_norm(grads)
    ppl = vq.perplexity(idx, k)
    for i, name in enumerate(stream_names(cfg)):
        m[f"perplexity/{name}"] = ppl[i]
        # codes found dead (usage under the threshold) and re-seeded at this step; a restart
        # resets a code's usage, so a code that stays unused is found dead again only some
        # hundred steps later: the runner sums this over each logging interval
        m[f"restarted_codes/{name}"] = dead[i] * k
    m["perplexity/mean_fraction"] = jnp.mean(ppl) / k
    m["mpjpe_mm"] = aux["mpjpe_mm"]
    new_state = TrainState(state.step + 1, params, opt_state, new_vq, rng)
    return new_state, m


def stream_names(cfg: TokenizerConfig) -> tuple[str, ...]:
    from hvla_jax import skeleton

    return skeleton.PART_NAMES if cfg.layout == "parts" else ("whole_body",)


def make_train_step(cfg: TokenizerConfig, tcfg: TokenizerTrainConfig, stats, fps: float):
    """The jitted step, donating its state: (state, x) -> (state, metrics)."""
    step = functools.partial(
        train_step,
        cfg=cfg,
        tcfg=tcfg,
        mean=jnp.asarray(np.asarray(stats.mean)),
        std=jnp.asarray(np.asarray(stats.std)),
        fps=fps,
    )
    return jax.jit(step, donate_argnums=0)
