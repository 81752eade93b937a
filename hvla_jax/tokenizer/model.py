"""Convolutional VQ-VAE encoders and decoders, one per token stream, batched over streams.

Every stream (a body part, or the whole body for the baseline) has its own 1-D temporal
convolutional encoder and decoder, in the T2M-GPT shape: a stride-2 convolution plus dilated
residual blocks per downsampling level; the decoder mirrors it with nearest-neighbour
upsampling. The P streams' weights are stacked ``[P, ...]``. The network is written once, over
a convolution it is given; ``TokenizerConfig.stream_impl`` picks how the P streams run:

* ``"vmap"``: Flax's ``nn.Conv`` on one stream, the whole network ``nn.vmap``-ed over the
  stream axis (XLA lowers the convolutions to grouped convolutions);
* ``"einsum"``: :class:`StreamConv`, every layer one batched matrix product over the stream
  axis, ``einsum('pbtkc,pkcd->pbtd')`` over the kernel taps.

Both give the same parameter tree (kernels ``[P, k, C_in, C_out]``, biases ``[P, C_out]``) and
the same function; ``experiments/bench_tokenizer.py`` times them.

Shapes: inputs ``x [P, B, T, F]`` (stream features padded to a common width F), latents
``z [P, B, T / 2**down_t, D]``, outputs ``[P, B, T, F]``.
"""

from __future__ import annotations

from collections.abc import Callable

import flax.linen as nn
import jax.numpy as jnp

from hvla_jax.config import TokenizerConfig

# fan-in over (taps, input channels), separately for each stream: nn.Conv's default init
_KERNEL_INIT = nn.initializers.lecun_normal(in_axis=(1, 2), out_axis=3, batch_axis=(0,))


class StreamConv(nn.Module):
    """P independent 1-D convolutions. x [P, B, T, C] -> [P, B, T_out, features].

    padding: "SAME" (stride 1) or explicit (left, right) frames.
    """

    features: int
    kernel: int
    stride: int = 1
    dilation: int = 1
    padding: str | tuple[int, int] = "SAME"

    @nn.compact
    def __call__(self, x):
        p, _, t, c = x.shape
        w = self.param("kernel", _KERNEL_INIT, (p, self.kernel, c, self.features))
        b = self.param("bias", nn.initializers.zeros, (p, self.features))
        span = self.dilation * (self.kernel - 1)
        lo, hi = (span // 2, span - span // 2) if self.padding == "SAME" else self.padding
        xp = jnp.pad(x, ((0, 0), (0, 0), (lo, hi), (0, 0)))
        t_out = (t + lo + hi - span - 1) // self.stride + 1
        end = self.stride * (t_out - 1) + 1
        taps = jnp.stack(
            [xp[:, :, k * self.dilation : k * self.dilation + end : self.stride]
             for k in range(self.kernel)],
            axis=3,
        )  # [P, B, T_out, K, C]  # fmt: skip
        return jnp.einsum("pbtkc,pkcd->pbtd", taps, w) + b[:, None, None, :]


def single_stream_conv(features, kernel, stride=1, dilation=1, padding="SAME", name=None):
    """Flax's nn.Conv on one stream [B, T, C], with StreamConv's arguments."""
    pad = padding if isinstance(padding, str) else (tuple(padding),)
    return nn.Conv(features, (kernel,), strides=(stride,), kernel_dilation=(dilation,),
                   padding=pad, name=name)  # fmt: skip


Conv = Callable[..., nn.Module]


class ResBlock(nn.Module):
    width: int
    dilation: int
    conv: Conv

    @nn.compact
    def __call__(self, x):
        h = self.conv(self.width, 3, dilation=self.dilation, name="dilated")(nn.relu(x))
        return x + self.conv(self.width, 1, name="project")(nn.relu(h))


class ResStack(nn.Module):
    width: int
    depth: int
    growth: int
    conv: Conv
    reverse: bool = False

    @nn.compact
    def __call__(self, x):
        dilations = [self.growth**i for i in range(self.depth)]
        for i, d in enumerate(reversed(dilations) if self.reverse else dilations):
            x = ResBlock(self.width, d, self.conv, name=f"block_{i}")(x)
        return x


class StreamEncoder(nn.Module):
    """[..., T, F] -> [..., T / 2**down_t, D] (time is axis -2)."""

    cfg: TokenizerConfig
    conv: Conv

    @nn.compact
    def __call__(self, x):
        c, conv = self.cfg, self.conv
        h = nn.relu(conv(c.width, 3, name="conv_in")(x))
        for i in range(c.down_t):
            h = conv(c.width, 4, stride=2, padding=(1, 1), name=f"down_{i}")(h)
            h = ResStack(c.width, c.depth, c.dilation_growth, conv, name=f"res_{i}")(h)
        return conv(c.code_dim, 3, name="conv_out")(h)


class StreamDecoder(nn.Module):
    """[..., T', D] (+ context [..., T', C]) -> [..., T' * 2**down_t, out_dim]."""

    cfg: TokenizerConfig
    out_dim: int
    conv: Conv

    @nn.compact
    def __call__(self, z, context=None):
        c, conv = self.cfg, self.conv
        if context is not None:
            z = jnp.concatenate([z, conv(c.code_dim, 1, name="context")(context)], axis=-1)
        h = nn.relu(conv(c.width, 3, name="conv_in")(z))
        for i in range(c.down_t):
            h = ResStack(c.width, c.depth, c.dilation_growth, conv, reverse=True,
                         name=f"res_{i}")(h)  # fmt: skip
            h = jnp.repeat(h, 2, axis=-2)  # nearest-neighbour upsampling in time
            h = conv(c.width, 3, name=f"up_{i}")(h)
        h = nn.relu(conv(c.width, 3, name="conv_mid")(h))
        return conv(self.out_dim, 3, name="conv_out")(h)


def _over_streams(module_cls, in_axes=0):
    return nn.vmap(module_cls, variable_axes={"params": 0}, split_rngs={"params": True},
                   in_axes=in_axes, out_axes=0)  # fmt: skip


class VQAutoencoder(nn.Module):
    """P stream encoders and decoders (the codebooks live outside, in a VQState).

    ``encode(x [P, B, T, F]) -> z [P, B, T', D]``; ``decode(zq [P, B, T', D]) -> [P, B, T, F]``.
    With ``cfg.cross_part`` each stream's decoder also sees every stream's latents.
    """

    cfg: TokenizerConfig
    feature_width: int

    def setup(self):
        c = self.cfg
        if c.stream_impl == "einsum":
            self.encoder = StreamEncoder(c, StreamConv)
            self.decoder = StreamDecoder(c, self.feature_width, StreamConv)
        elif c.stream_impl == "vmap":
            self.encoder = _over_streams(StreamEncoder)(c, single_stream_conv)
            dec = _over_streams(StreamDecoder, in_axes=(0, 0) if c.cross_part else 0)
            self.decoder = dec(c, self.feature_width, single_stream_conv)
        else:
            raise ValueError(
                f"tokenizer.stream_impl: expected 'einsum' or 'vmap', got {c.stream_impl!r}"
            )

    def encode(self, x):
        return self.encoder(x)

    def decode(self, zq):
        if self.cfg.cross_part:
            p, b, t, d = zq.shape
            context = jnp.transpose(zq, (1, 2, 0, 3)).reshape(b, t, p * d)
            return self.decoder(zq, jnp.broadcast_to(context, (p, b, t, p * d)))
        return self.decoder(zq)

    def __call__(self, x):
        return self.decode(self.encode(x))
