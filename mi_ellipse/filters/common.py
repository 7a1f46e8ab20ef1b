"""Small pieces every lookup uses: the filter types and wrap modes, a cheap exp2, the blend
that is exact where its ends agree, and the loop-hint constant."""
from __future__ import annotations

import functools
import math

import drjit as dr
import mitsuba as mi
import numpy as np

FILTER_TYPES = ("nearest", "bilinear", "trilinear", "anisotropic", "ewa")
WRAP_MODES = ("repeat", "mirror", "clamp")

# Beyond this |uv| a repeat/mirror coordinate is reduced by whole periods
# first (exact in floating point), so uv * resolution never overflows int32.
_UV_REDUCE = 1024.0
# EWA keeps a clamp-mode centre within this many texels of the texture: the
# edge texels repeat beyond it, and float32 still steps by 1 (2^24 does not).
_FAR_TEXELS = float(2 ** 22)

# Reverse-mode AD of the filter loops: -1 selects Dr.Jit's "sum-style" path,
# which replays the loop once and propagates the output gradient into each
# iteration's increment. It is exact here because the differentiable state
# (``acc``) only ever has terms added to it (the filters are linear in the
# texels, the weights do not depend on them); it needs no trajectory storage
# (a positive bound would store every iteration's state, ~120 iterations per
# EWA lane). Forward mode needs no hint.
_SUM_LOOP = -1

_LOG2_E = 1.0 / math.log(2.0)

# 2^f on [0, 1): least-squares fit for relative error, 1.4e-7 at most
# (float32 ulp is 6e-8). A fraction of dr.exp2's instructions: no range
# handling beyond the clamp below, which the EWA weights never need.
_EXP2_POLY = (1.0, 0.6931529641151428, 0.24015454947948456, 0.05582358315587044,
              0.008992594666779041, 0.0018762343097478151)


def _is_jit() -> bool:
    return dr.is_jit_v(mi.Float)


def exp2_clamped(x):
    """2^x for x in [-126, 126] (relative error <= 1.4e-7), x clamped to that
    range (a float32 exponent holds no more): never 0, inf or a denormal."""
    if not _is_jit():
        return 2.0 ** min(max(x, -126.0), 126.0)
    x = dr.clip(x, -126.0, 126.0)
    xi = dr.floor(x)
    f = x - xi
    p = _EXP2_POLY[-1]
    for c in reversed(_EXP2_POLY[:-1]):
        p = dr.fma(p, f, c)
    return p * dr.reinterpret_array(mi.Float, (mi.Int32(xi) + 127) << 23)


def blend(a, b, t):
    """a + t (b - a): exactly a when a == b (dr.lerp is not)."""
    return dr.fma(b - a, t, a)


def _split_pair(word):
    """The two float32 halves (low, high) of 64-bit words: a film kernel
    table's (value, derivative)."""
    low = dr.reinterpret_array(mi.Float, mi.UInt32(word & 0xFFFFFFFF))
    high = dr.reinterpret_array(mi.Float, mi.UInt32(word >> 32))
    return low, high


@functools.lru_cache(maxsize=None)
def _gauss_legendre(n):
    """Nodes and weights of n-point Gauss-Legendre on [-1/2, 1/2] (weights
    summing to 1), as Python floats."""
    xs, ws = np.polynomial.legendre.leggauss(n)
    return tuple(float(v) for v in 0.5 * xs), tuple(float(v) for v in 0.5 * ws)
