"""Vector quantisation with stacked codebooks [P, K, D], one quantiser vmapped over P streams.

The codebooks and their EMA statistics are a :class:`VQState`, kept outside the gradient path
(the optimiser never sees them). Per step:

* :func:`quantize` snaps each encoder output to its nearest code (squared Euclidean);
  the straight-through estimator passes gradients from the quantised latents to the encoder.
* :func:`ema_update` moves each code to the running mean of the encoder outputs assigned to it
  (van den Oord et al. 2017, appendix; the closed-form minimiser of the embedding term).
* :func:`restart_dead_codes` re-seeds codes whose running usage fell below a threshold with
  encoder outputs of the current batch, so the codebook keeps being used (big_vision's and
  T2M-GPT's restart), all inside the compiled step.

Pure JAX, no I/O.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class VQState:
    """codebook [P, K, D]; ema_count [P, K]; ema_sum [P, K, D]; usage [P, K] (EMA of
    the fraction of a batch assigned to each code, for dead-code detection)."""

    codebook: jnp.ndarray
    ema_count: jnp.ndarray
    ema_sum: jnp.ndarray
    usage: jnp.ndarray


def init_vq_state(z, num_codes: int, rng) -> VQState:
    """Codebooks seeded from encoder outputs z [P, N, D] (random rows, with replacement if N < K)."""
    p, n, _ = z.shape
    keys = jax.random.split(rng, p)
    idx = jax.vmap(lambda k: jax.random.choice(k, n, (num_codes,), replace=n < num_codes))(keys)
    codebook = jnp.take_along_axis(z, idx[..., None], axis=1)
    return VQState(
        codebook=codebook,
        ema_count=jnp.ones((p, num_codes), jnp.float32),
        ema_sum=jnp.array(codebook, copy=True),  # distinct buffers: the state is donated
        usage=jnp.full((p, num_codes), 1.0 / num_codes, jnp.float32),
    )


def _nearest(z, codebook):
    """z [N, D], codebook [K, D] -> indices [N] of the nearest codes."""
    d = (
        jnp.sum(z * z, -1, keepdims=True)
        - 2.0 * z @ codebook.T
        + jnp.sum(codebook * codebook, -1)[None, :]
    )
    return jnp.argmin(d, axis=-1)


def nearest_codes(z, codebook):
    """z [P, N, D], codebook [P, K, D] -> indices [P, N]."""
    return jax.vmap(_nearest)(z, codebook)


def lookup(codebook, idx):
    """codebook [P, K, D], idx [P, ...] -> vectors [P, ..., D]."""
    return jax.vmap(lambda cb, i: cb[i])(codebook, idx)


def quantize(z, codebook):
    """z [P, N, D] -> (z_q straight-through [P, N, D], indices [P, N], z_q [P, N, D]).

    The first output equals z_q in value and carries the gradient of z.
    """
    idx = nearest_codes(z, codebook)
    zq = lookup(codebook, idx)
    return z + jax.lax.stop_gradient(zq - z), idx, zq


def ema_update(state: VQState, z, idx, *, decay: float, eps: float = 1e-5) -> VQState:
    """One EMA step of the codebooks from assignments idx [P, N] of z [P, N, D]."""
    z = jax.lax.stop_gradient(z)
    k = state.codebook.shape[1]
    onehot = jax.nn.one_hot(idx, k, dtype=jnp.float32)  # [P, N, K]
    count = onehot.sum(1)  # [P, K]
    total = jnp.einsum("pnk,pnd->pkd", onehot, z)
    ema_count = decay * state.ema_count + (1 - decay) * count
    ema_sum = decay * state.ema_sum + (1 - decay) * total
    # Laplace smoothing keeps rarely-used codes from dividing by ~0.
    n = ema_count.sum(-1, keepdims=True)
    smoothed = (ema_count + eps) / (n + k * eps) * n
    codebook = ema_sum / smoothed[..., None]
    usage = decay * state.usage + (1 - decay) * count / idx.shape[1]
    return VQState(codebook=codebook, ema_count=ema_count, ema_sum=ema_sum, usage=usage)


def restart_dead_codes(state: VQState, z, rng, *, threshold: float) -> VQState:
    """Codes with ``usage`` below ``threshold`` become random rows of z [P, N, D], no two the
    same row when N >= K.

    Their EMA statistics are reset to match (count 1, sum = the new code), and their usage to
    the uniform share, so a restarted code gets a fair chance before it can be judged again.
    """
    z = jax.lax.stop_gradient(z)
    p, n, _ = z.shape
    k = state.codebook.shape[1]
    dead = state.usage < threshold  # [P, K]
    keys = jax.random.split(rng, p)
    # distinct rows while z has enough (drawn with replacement, two dead codes could restart
    # as the same vector and split its assignments between them from then on)
    pick = jax.vmap(lambda key: jax.random.choice(key, n, (k,), replace=n < k))(keys)
    fresh = jnp.take_along_axis(z, pick[..., None], axis=1)  # [P, K, D]
    d3 = dead[..., None]
    return VQState(
        codebook=jnp.where(d3, fresh, state.codebook),
        ema_count=jnp.where(dead, 1.0, state.ema_count),
        ema_sum=jnp.where(d3, fresh, state.ema_sum),
        usage=jnp.where(dead, 1.0 / k, state.usage),
    )


def perplexity(idx, num_codes: int):
    """exp(entropy) of the code histogram, per stream. idx [P, N] -> [P]."""
    counts = jax.nn.one_hot(idx, num_codes, dtype=jnp.float32).sum(1)
    probs = counts / counts.sum(-1, keepdims=True)
    entropy = -jnp.sum(jnp.where(probs > 0, probs * jnp.log(probs), 0.0), -1)
    return jnp.exp(entropy)


def dead_fraction(state: VQState, threshold: float):
    """Fraction of codes per stream whose usage is below threshold. -> [P]."""
    return jnp.mean(state.usage < threshold, axis=-1)
