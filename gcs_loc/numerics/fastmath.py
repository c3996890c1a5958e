"""Branch-free ``ln`` and ``exp`` for numba kernels, shared by the particle filter's kernels
(:mod:`gcs_loc.estimation.particle_kernels`) and the planner's (:mod:`gcs_loc.planning.kernels`).

numba has no vector ``log``/``exp`` without Intel's SVML: a ``math.log`` or ``math.exp`` call
per element keeps a loop scalar (5–6× slower on AVX2). These two are polynomials with bit casts
and no branches, so a loop that calls them vectorises. Both are ``inline="always"``: they are
compiled into the caller with the caller's flags.

* :func:`fast_ln` — ln x for a positive normal float64, within 2 ulp of ``math.log``;
* :func:`fast_exp` — e^x for x ≤ 709, relative error ≲ 3e−14; 0 below −708.

Their accuracy is checked against numpy in ``tests/numerics/test_fastmath.py``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

__all__ = ["FASTMATH_FLAGS", "fast_ln", "fast_exp"]

#: the LLVM fast-math flags of the core's kernels: no ``nnan``/``ninf`` (inf and nan are
#: meaningful there: an impossible step's cost, a zero weight's log)
FASTMATH_FLAGS = {"nsz", "arcp", "contract", "afn", "reassoc"}  # numba takes a set, not a frozenset


@intrinsic
def _as_i64(typingctx, x):
    """The bits of a float64 as an int64 (a bit cast, no conversion)."""
    if x != types.float64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@intrinsic
def _as_f64(typingctx, x):
    """The bits of an int64 as a float64 (a bit cast, no conversion)."""
    if x != types.int64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


# ln: fdlibm's (musl's ``log.c``): x = 2^k (1 + f), 1 + f in [√½, √2), s = f / (2 + f),
# ln(1 + f) = f − f²/2 + s (f²/2 + R(s²)) with a degree-14 minimax R (error < 1 ulp there)
_LG1, _LG2 = 6.666666666666735130e-01, 3.999999999940941908e-01
_LG3, _LG4 = 2.857142874366239149e-01, 2.222219843214978396e-01
_LG5, _LG6 = 1.818357216161805012e-01, 1.531383769920937332e-01
_LG7 = 1.479819860511658591e-01
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
_LN_SHIFT = (0x3FF00000 - 0x3FE6A09E) << 32  # moves the exponent's step from 1 to √½
_MANT_MASK = 0x000FFFFFFFFFFFFF
_SQRT_HALF_HI = 0x3FE6A09E << 32


@nb.njit(inline="always", fastmath=FASTMATH_FLAGS, error_model="numpy")
def fast_ln(x: float) -> float:
    """ln x for a positive normal float64 (within 2 ulp of ``math.log``; no checks: x ≤ 0,
    subnormal, inf or nan give garbage). Branch-free, so a loop of it vectorises."""
    ix = _as_i64(x) + _LN_SHIFT
    # the exponent as an int32 before the float conversion: AVX2 converts int32 lanes, not
    # int64 (and a 2⁵² magic-number conversion would be undone by ``reassoc``)
    dk = float(np.int32((ix >> 52) - 1023))
    f = _as_f64((ix & _MANT_MASK) + _SQRT_HALF_HI) - 1.0
    hfsq = 0.5 * f * f
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    r = z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7))) + w * (_LG2 + w * (_LG4 + w * _LG6))
    return s * (hfsq + r) + dk * _LN2_LO - hfsq + f + dk * _LN2_HI


_INV_LN2 = 1.0 / math.log(2.0)
_ROUND_BITS = 0x4338000000000000  # the bits of 1.5 · 2⁵²: k + 1.5 · 2⁵² holds k in its low bits
_EXP_LO = -708.0  # below: 0 (e^−708 ≈ 3e−308, the smallest normal's order)


@nb.njit(inline="always", fastmath=FASTMATH_FLAGS, error_model="numpy")
def fast_exp(x: float) -> float:
    """e^x for x ≤ 709 (relative error ≲ 3e−14, most of it from ``reassoc`` merging the
    two-part ln 2 of the reduction; 0 for x < −708, −inf included; nan gives garbage).
    Branch-free, so a loop of it vectorises: x = k ln 2 + r, |r| ≤ ½ ln 2, e^r by its Taylor
    polynomial of degree 12 (truncation < 2e−16), 2^k from its exponent bits."""
    xc = min(max(x, _EXP_LO), 709.0)
    kf = math.floor(xc * _INV_LN2 + 0.5)
    r = xc - kf * _LN2_HI - kf * _LN2_LO
    p = 1.0 + r * (1.0 + r * (1.0 / 2 + r * (1.0 / 6 + r * (1.0 / 24 + r * (
        1.0 / 120 + r * (1.0 / 720 + r * (1.0 / 5040 + r * (1.0 / 40320 + r * (
            1.0 / 362880 + r * (1.0 / 3628800 + r * (1.0 / 39916800 + r * (
                1.0 / 479001600))))))))))))
    scale = _as_f64((_as_i64(kf + 6755399441055744.0) - _ROUND_BITS + 1023) << 52)
    return p * scale if x >= _EXP_LO else 0.0
