"""Analytic FLOPs per token of the language model, for model-FLOPs utilisation (MFU).

Counts 2 FLOPs per multiply-add of every matrix product, as :mod:`hvla_jax.flops` does from a
jaxpr; norms, rotary embeddings, softmax and the embedding gather are left out (bandwidth,
not FLOPs). Per token, with D = d_model, N/K = query/KV heads, H = head dim, F = d_ff,
V = vocab, L = layers and a context of C keys:

* weights: ``2 * P_matmul`` where ``P_matmul = L * (D*N*H + 2*D*K*H + N*H*D + 3*D*F) + D*V``
  (the projections and the output head; the input embedding is a gather, not a product);
* attention: ``4 * L * N * H * C`` (scores Q K^T and the weighted sum of V).

Training counts forward + backward = 3 x forward (the backward pass is two products per
forward product: gradients of the activations and of the weights), the "6N + attention" of
Kaplan et al. / PaLM. For a training sequence of T tokens the attention context is C = T, the
PaLM appendix-B convention (``causal=False``), which is also what XLA's dense masked attention
computes; ``causal=True`` counts only the unmasked half, C = (T + 1) / 2, the work a causal
flash-attention kernel does.
"""

from __future__ import annotations

from hvla_jax.config import LMConfig


def matmul_params(cfg: LMConfig) -> int:
    """Parameters that take part in a matrix product per token (embedding gather excluded)."""
    d, n, k, h, f = cfg.d_model, cfg.n_heads, cfg.n_kv_heads, cfg.dim_per_head, cfg.d_ff
    per_layer = d * n * h + 2 * d * k * h + n * h * d + 3 * d * f
    return cfg.n_layers * per_layer + d * cfg.vocab_size


def num_params(cfg: LMConfig) -> int:
    """All parameters (embedding counted once when tied; norms included)."""
    norms = (2 * cfg.n_layers + 1) * cfg.d_model
    embed = cfg.vocab_size * cfg.d_model
    head = 0 if cfg.tie_embeddings else cfg.d_model * cfg.vocab_size
    return matmul_params(cfg) - cfg.d_model * cfg.vocab_size + embed + head + norms


def attention_flops_per_token(cfg: LMConfig, context: float) -> float:
    """Q K^T and A V of one token against ``context`` keys, over all layers."""
    return 4.0 * cfg.n_layers * cfg.n_heads * cfg.dim_per_head * context


def forward_flops_per_token(cfg: LMConfig, seq_len: int, causal: bool = False) -> float:
    """Forward FLOPs per token of a training/prefill sequence of ``seq_len`` tokens."""
    context = (seq_len + 1) / 2 if causal else seq_len
    return 2.0 * matmul_params(cfg) + attention_flops_per_token(cfg, context)


def train_flops_per_token(cfg: LMConfig, seq_len: int, causal: bool = False) -> float:
    """Forward + backward FLOPs per trained token (3 x forward; remat recomputation excluded,
    as MFU conventionally does)."""
    return 3.0 * forward_flops_per_token(cfg, seq_len, causal)


def frozen_train_flops_per_token(cfg: LMConfig, seq_len: int, causal: bool = False) -> float:
    """A frozen model inside a trained one (the vision adapter's copy): forward, and backward
    to the activations only (``stop_gradient`` leaves the weight gradients uncomputed), so
    4 x the weight products; attention's backward still takes all its products (Q, K and V are
    activations), 3 x forward."""
    context = (seq_len + 1) / 2 if causal else seq_len
    return 4.0 * matmul_params(cfg) + 3.0 * attention_flops_per_token(cfg, context)


def decode_flops_per_token(cfg: LMConfig, context: int) -> float:
    """FLOPs of one cached decode step attending to ``context`` keys."""
    return 2.0 * matmul_params(cfg) + attention_flops_per_token(cfg, context)
