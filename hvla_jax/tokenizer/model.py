"""Convolutional VQ-VAE encoders and decoders, one per token stream, batched over streams.

Every stream (a body part, or the whole body for the baseline) has its own 1-D temporal
convolutional encoder and decoder, in the T2M-GPT shape: a stride-2 convolution plus dilated
residual blocks per downsampling level; the decoder mirrors it with nearest-neighbour
upsampling. The P streams' weights are stacked ``[P, ...]``, in one of two implementations
(``TokenizerConfig.stream_impl``), the same network either way:

* ``"vmap"``: one Flax ``nn.Conv`` network ``nn.vmap``-ed over the stream axis (XLA lowers the
  convolutions to grouped convolutions);
* ``"einsum"``: every layer is one batched matrix product over the stream axis,
  ``einsum('pbtkc,pkcd->pbtd')`` over the kernel taps.

``experiments/bench_tokenizer.py`` times both; they train alike.

Shapes: inputs ``x [P, B, T, F]`` (stream features padded to a common width F), latents
``z [P, B, T / 2**down_t, D]``, outputs ``[P, B, T, F]``.
"""

from __future__ import annotations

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


class StreamDense(nn.Module):
    """P independent dense layers. x [P, B, T, C] -> [P, B, T, features]."""

    features: int

    @nn.compact
    def __call__(self, x):
        p, c = x.shape[0], x.shape[-1]
        init = nn.initializers.lecun_normal(in_axis=1, out_axis=2, batch_axis=(0,))
        w = self.param("kernel", init, (p, c, self.features))
        b = self.param("bias", nn.initializers.zeros, (p, self.features))
        return jnp.einsum("pbtc,pcd->pbtd", x, w) + b[:, None, None, :]


class ResBlock(nn.Module):
    width: int
    dilation: int

    @nn.compact
    def __call__(self, x):
        h = nn.relu(x)
        h = StreamConv(self.width, 3, dilation=self.dilation)(h)
        h = nn.relu(h)
        h = StreamConv(self.width, 1)(h)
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
    """[P, B, T, F] -> [P, B, T / 2**down_t, D]."""

    cfg: TokenizerConfig

    @nn.compact
    def __call__(self, x):
        c = self.cfg
        h = nn.relu(StreamConv(c.width, 3)(x))
        for _ in range(c.down_t):
            h = StreamConv(c.width, 4, stride=2, padding=(1, 1))(h)
            h = ResStack(c.width, c.depth, c.dilation_growth)(h)
        return StreamConv(c.code_dim, 3)(h)


class StreamDecoder(nn.Module):
    """[P, B, T', D] (+ context [P, B, T', C]) -> [P, B, T' * 2**down_t, out_dim]."""

    cfg: TokenizerConfig
    out_dim: int

    @nn.compact
    def __call__(self, z, context=None):
        c = self.cfg
        if context is not None:
            z = jnp.concatenate([z, StreamDense(c.code_dim)(context)], axis=-1)
        h = nn.relu(StreamConv(c.width, 3)(z))
        for _ in range(c.down_t):
            h = ResStack(c.width, c.depth, c.dilation_growth, reverse=True)(h)
            h = jnp.repeat(h, 2, axis=2)  # nearest-neighbour upsampling in time
            h = StreamConv(c.width, 3)(h)
        h = nn.relu(StreamConv(c.width, 3)(h))
        return StreamConv(self.out_dim, 3)(h)


class _EinsumAutoencoder(nn.Module):
    """P stream encoders and decoders (the codebooks live outside, in a VQState).

    ``encode(x [P, B, T, F]) -> z [P, B, T', D]``; ``decode(zq [P, B, T', D]) -> [P, B, T, F]``.
    With ``cfg.cross_part`` each stream's decoder also sees every stream's latents.
    """

    cfg: TokenizerConfig
    feature_width: int

    def setup(self):
        self.encoder = StreamEncoder(self.cfg)
        self.decoder = StreamDecoder(self.cfg, self.feature_width)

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


# ---- the nn.vmap implementation


class _ResBlock(nn.Module):
    width: int
    dilation: int

    @nn.compact
    def __call__(self, x):
        h = nn.relu(x)
        h = nn.Conv(self.width, (3,), kernel_dilation=(self.dilation,), padding="SAME")(h)
        h = nn.relu(h)
        h = nn.Conv(self.width, (1,))(h)
        return x + h


class _ResStack(nn.Module):
    width: int
    depth: int
    growth: int
    reverse: bool = False

    @nn.compact
    def __call__(self, x):
        dilations = [self.growth**i for i in range(self.depth)]
        for d in reversed(dilations) if self.reverse else dilations:
            x = _ResBlock(self.width, d)(x)
        return x


class _ConvEncoder(nn.Module):
    """[B, T, F] -> [B, T / 2**down_t, D]."""

    cfg: TokenizerConfig

    @nn.compact
    def __call__(self, x):
        c = self.cfg
        h = nn.relu(nn.Conv(c.width, (3,))(x))
        for _ in range(c.down_t):
            h = nn.Conv(c.width, (4,), strides=(2,), padding=((1, 1),))(h)
            h = _ResStack(c.width, c.depth, c.dilation_growth)(h)
        return nn.Conv(c.code_dim, (3,))(h)


class _ConvDecoder(nn.Module):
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
            h = _ResStack(c.width, c.depth, c.dilation_growth, reverse=True)(h)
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


class _VmapAutoencoder(nn.Module):
    """P stream encoders and decoders (the codebooks live outside, in a VQState).

    ``encode(x [P, B, T, F]) -> z [P, B, T', D]``; ``decode(zq [P, B, T', D]) -> [P, B, T, F]``.
    """

    cfg: TokenizerConfig
    feature_width: int

    def setup(self):
        self.encoder = _stacked(_ConvEncoder)(self.cfg)
        if self.cfg.cross_part:
            dec = nn.vmap(
                _ConvDecoder,
                variable_axes={"params": 0},
                split_rngs={"params": True},
                in_axes=(0, None),
                out_axes=0,
            )
        else:
            dec = _stacked(_ConvDecoder)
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


def VQAutoencoder(cfg: TokenizerConfig, feature_width: int) -> nn.Module:  # noqa: N802
    """P stream encoders and decoders (the codebooks live outside, in a VQState), in the
    implementation ``cfg.stream_impl`` names. ``.encode(x)``, ``.decode(zq)`` as above."""
    impls = {"einsum": _EinsumAutoencoder, "vmap": _VmapAutoencoder}
    if cfg.stream_impl not in impls:
        raise ValueError(
            f"tokenizer.stream_impl: expected one of {sorted(impls)}, got {cfg.stream_impl!r}"
        )
    return impls[cfg.stream_impl](cfg, feature_width)
