"""Logical axis names -> device mesh: one rules table, so the same model runs on 1 or N devices.

The mesh has two axes: ``data`` (pure data parallelism: parameters replicated) and ``fsdp``
(data parallelism whose parameters, gradients and optimizer state are sharded along their
``embed`` dimension and all-gathered layer by layer by XLA's SPMD partitioner). A batch is
split over both. Every other parameter axis stays whole: the 135M-parameter base is small
enough that tensor parallelism would only add communication, and SmolLM2's 3 KV heads do not
divide over 2 or 4 devices anyway.

Typical use::

    mesh = make_mesh(jax.device_count(), fsdp=jax.device_count())
    params = jax.device_put(params, param_shardings(cfg, mesh))
    tokens = jax.device_put(tokens, batch_sharding(mesh))
    with jax.set_mesh(mesh), nn.logical_axis_rules(RULES):
        logits = jax.jit(forward, static_argnums=1)(params, cfg, tokens)
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import mesh_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from hvla_jax.config import LMConfig
from hvla_jax.lm.model import Transformer, init_params

MESH_AXES = ("data", "fsdp")

# (logical axis, mesh axes). Parameter axes first, then the activation axes that
# nn.with_logical_constraint names inside the model.
RULES: tuple[tuple[str, Any], ...] = (
    ("embed", "fsdp"),
    ("vocab", None),
    ("heads", None),
    ("kv_heads", None),
    ("head_dim", None),
    ("mlp", None),
    ("layers", None),
    ("act_batch", ("data", "fsdp")),
    ("act_length", None),
    ("act_embed", None),
    ("act_heads", None),
    ("act_mlp", None),
    ("act_vocab", None),
)


def make_mesh(num_devices: int | None = None, fsdp: int = 1, devices=None) -> Mesh:
    """A (data, fsdp) mesh over the first ``num_devices`` devices (default all).

    data = num_devices // fsdp. Device order comes from ``mesh_utils`` so that on GPUs the
    fsdp axis, which carries the most traffic, lies within fast-connected groups.
    """
    devices = list(devices if devices is not None else jax.devices())
    n = num_devices or len(devices)
    if n > len(devices) or n % fsdp:
        raise ValueError(
            f"make_mesh: {n} devices (of {len(devices)}) do not split into fsdp={fsdp} groups"
        )
    shape = (n // fsdp, fsdp)
    try:
        grid = mesh_utils.create_device_mesh(shape, devices[:n])
    except (ValueError, NotImplementedError, AssertionError):
        grid = np.asarray(devices[:n]).reshape(shape)
    return Mesh(grid, MESH_AXES)


def logical_specs(cfg: LMConfig) -> Any:
    """PartitionSpecs of logical axis names for every parameter (nothing is computed)."""
    boxed = jax.eval_shape(
        lambda: Transformer(cfg).init(jax.random.key(0), jnp.zeros((1, 1), jnp.int32))["params"]
    )
    return nn.get_partition_spec(boxed)


def param_shardings(cfg: LMConfig, mesh: Mesh, rules=RULES) -> Any:
    """The NamedSharding tree matching :func:`hvla_jax.lm.model.init_params`'s (unboxed) params."""
    return nn.logical_to_mesh_sharding(logical_specs(cfg), mesh, rules)


def batch_sharding(mesh: Mesh, ndim: int = 2) -> NamedSharding:
    """Leading (batch) axis over every mesh axis, the rest whole: for tokens [B, T] etc."""
    return NamedSharding(mesh, PartitionSpec(MESH_AXES, *([None] * (ndim - 1))))


def init_sharded(cfg: LMConfig, rng: jax.Array, mesh: Mesh, rules=RULES) -> Any:
    """Random parameters created directly in their shards (no full copy on one device)."""
    shardings = param_shardings(cfg, mesh, rules)
    return jax.jit(lambda r: init_params(cfg, r), out_shardings=shardings)(rng)
