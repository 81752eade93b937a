"""Convolutional VQ-VAE encoders and decoders, vmapped over token streams.

Every stream (a body part, or the whole body for the baseline) has its own 1-D temporal
convolutional encoder and decoder, in the T2M-GPT shape: a stride-2 convolution plus dilated
residual blocks per downsampling level; the decoder mirrors it with nearest-neighbour
upsampling. The P copies are one Flax module ``nn.vmap``-ed over a leading stream axis, so the
parameters are stacked ``[P, ...]`` and P encoders cost one batched kernel.

Shapes: inputs ``x [P, B, T, F]`` (stream features padded to a common width F), latents
``z [P, B, T / 2**down_t, D]``, outputs ``[P, B, T, F]``.
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from hvla_jax.config import TokenizerConfig


class ResBlock(nn.Module):
    width: int
    dilation: int

    @nn.compact
    def __call__(self, x):
        h = nn.relu(x)
        h = nn.Conv(self.width, (3,), kernel_dilation=(self.dilation,), padding="SAME")(h)
        h = nn.relu(h)
        h = nn.Conv(self.width, (1,))(h)
        return x + h


class ResStack(nn.Module):
    width: int
    depth: int
    growth: int
    reverse: bool = False

    @nn.compact
    def __call__(self, x):
        dilations = [self.growth**i for i in range(self.depth)]
        for d in reversed(dilations) if self.reverse else dilations:
            x = ResBlock(self.width, d)(x)
        return x


class StreamEncoder(nn.Module):
    """[B, T, F] -> [B, T / 2**down_t, D]."""

    cfg: TokenizerConfig

    @nn.compact
    def __call__(self, x):
        c = self.cfg
        h = nn.relu(nn.Conv(c.width, (3,))(x))
        for _ in range(c.down_t):
            h = nn.Conv(c.width, (4,), strides=(2,), padding=((1, 1),))(h)
            h = ResStack(c.width, c.depth, c.dilation_growth)(h)
        return nn.Conv(c.code_dim, (3,))(h)


class StreamDecoder(nn.Module):
    """[B, T', D] (+ context [B, T', C]) -> [B, T' * 2**down_t, out_dim]."""

    cfg: TokenizerConfig
    out_dim: int

    @nn.compact
    def __call__(self, z, context=None):
        c = self.cfg
        if context is not None:
            z = jnp.concatenate([z, nn.Dense(c.code_dim)(context)], axis=-1)
        h = nn.relu(nn.Conv(c.width, (3,))(z))
        for _ in range(c.down_t):
            h = ResStack(c.width, c.depth, c.dilation_growth, reverse=True)(h)
            h = jnp.repeat(h, 2, axis=1)  # nearest-neighbour upsampling in time
            h = nn.Conv(c.width, (3,))(h)
        h = nn.relu(nn.Conv(c.width, (3,))(h))
        return nn.Conv(self.out_dim, (3,))(h)


def _stacked(module_cls):
    """Stack P independent copies of a module along axis 0 of params and inputs."""
    return nn.vmap(
        module_cls,
        variable_axes={"params": 0},
        split_rngs={"params": True},
        in_axes=0,
        out_axes=0,
    )


class VQAutoencoder(nn.Module):
    """P stream encoders and decoders (the codebooks live outside, in a VQState).

    ``encode(x [P, B, T, F]) -> z [P, B, T', D]``; ``decode(zq [P, B, T', D]) -> [P, B, T, F]``.
    """

    cfg: TokenizerConfig
    feature_width: int

    def setup(self):
        self.encoder = _stacked(StreamEncoder)(self.cfg)
        if self.cfg.cross_part:
            dec = nn.vmap(
                StreamDecoder,
                variable_axes={"params": 0},
                split_rngs={"params": True},
                in_axes=(0, None),
                out_axes=0,
            )
        else:
            dec = _stacked(StreamDecoder)
        self.decoder = dec(self.cfg, self.feature_width)

    def encode(self, x):
        return self.encoder(x)

    def decode(self, zq):
        if self.cfg.cross_part:
            p, b, t, d = zq.shape
            context = jnp.transpose(zq, (1, 2, 0, 3)).reshape(b, t, p * d)
            return self.decoder(zq, context)
        return self.decoder(zq)

    def __call__(self, x):
        return self.decode(self.encode(x))
