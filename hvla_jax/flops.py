"""Analytic FLOP counts from a function's jaxpr (matrix products and convolutions).

XLA's ``cost_analysis()`` is backend-specific and, on some backends, leaves convolutions out;
this walks the traced program instead and counts 2 * multiply-adds of every ``dot_general``
and ``conv_general_dilated`` (nested jaxprs included: jit, custom_vjp, scan bodies times
their length, ...). Elementwise work is not counted: it is bandwidth, not FLOPs, at these sizes.
"""

from __future__ import annotations

import math

import jax
from jax.extend import core as jcore


def _dot_flops(eqn) -> float:
    (lhs, rhs) = (v.aval for v in eqn.invars[:2])
    (lc, rc), (lb, _) = eqn.params["dimension_numbers"]
    contract = math.prod(lhs.shape[d] for d in lc)
    out = math.prod(eqn.outvars[0].aval.shape)
    return 2.0 * out * contract


def _conv_flops(eqn) -> float:
    rhs = eqn.invars[1].aval
    dn = eqn.params["dimension_numbers"]
    # rhs spec: (out feature dim, in feature dim, spatial dims...)
    kernel = rhs.shape
    spec = dn.rhs_spec
    in_features = kernel[spec[1]]
    spatial = math.prod(kernel[d] for d in spec[2:])
    out = math.prod(eqn.outvars[0].aval.shape)
    return 2.0 * out * in_features * spatial


def _jaxpr_flops(jaxpr) -> float:
    total = 0.0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name == "dot_general":
            total += _dot_flops(eqn)
        elif name == "conv_general_dilated":
            total += _conv_flops(eqn)
        mult = eqn.params.get("length", 1) if name == "scan" else 1
        for p in eqn.params.values():
            for sub in p if isinstance(p, (list, tuple)) else (p,):
                if isinstance(sub, jcore.ClosedJaxpr):
                    total += mult * _jaxpr_flops(sub.jaxpr)
                elif isinstance(sub, jcore.Jaxpr):
                    total += mult * _jaxpr_flops(sub)
    return total


def count_flops(fn, *args, **kwargs) -> float:
    """FLOPs of one call of ``fn(*args, **kwargs)`` (traced abstractly; nothing runs)."""
    closed = jax.make_jaxpr(fn)(*args, **kwargs)
    return _jaxpr_flops(closed.jaxpr)
