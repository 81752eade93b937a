"""The decoder-only language-motion transformer (Llama architecture), its KV-cache decoding,
sharding rules and analytic FLOP counts.

``model``: :class:`Transformer`, :func:`init_params`, :func:`forward`.
``decode``: :func:`init_cache`, :func:`prefill`, :func:`decode_step`, :func:`generate`.
``sharding``: :data:`RULES`, :func:`make_mesh`, :func:`param_shardings`.
``flops``: FLOPs per token for MFU.
"""

from hvla_jax.lm.decode import GenerateOutput, StepState, decode_step, generate, init_cache, prefill
from hvla_jax.lm.model import Transformer, forward, init_params

__all__ = [
    "GenerateOutput",
    "StepState",
    "Transformer",
    "decode_step",
    "forward",
    "generate",
    "init_cache",
    "init_params",
    "prefill",
]
