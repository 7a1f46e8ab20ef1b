"""Footprint -> ellipse -> clamp -> level: the ellipse maths of the filter.

Everything here works on Mitsuba's active variant types (``mi.Float`` is a
Python float in ``scalar_*`` variants and a JIT array otherwise), so the same
code runs per sample in scalar variants and vectorised in JIT ones.

Conventions: the screen->texel Jacobian maps a one-pixel step in x / y to the
texel-space vectors ``a`` / ``b`` (level-0 texels). The pixel footprint is the
circle of ``radius`` pixels; its image is the ellipse ``{r (a p_x + b p_y) :
|p| <= 1}``, i.e. the image of the unit disc under ``M = r [a b]``.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi


def logical_not(mask):
    """``~mask`` that is also right for Python bools (scalar variants), where
    ``~True == -2`` would be truthy."""
    return (not mask) if isinstance(mask, bool) else ~mask


class Ellipse:
    """Semi-axes of a footprint ellipse in level-0 texels.

    ``major``/``minor`` are the semi-axis lengths, ``(cos, sin)`` the unit
    direction of the major axis (the minor one is its 90 degree rotation).
    ``valid`` is false where the footprint is undefined (NaN in the Jacobian);
    ``huge`` is true where it is infinite (covers everything).
    """

    def __init__(self, major, minor, cos, sin, valid, huge):
        self.major, self.minor, self.cos, self.sin = major, minor, cos, sin
        self.valid, self.huge = valid, huge


def ellipse_axes(a: mi.Vector2f, b: mi.Vector2f) -> Ellipse:
    """Semi-axes of the image of the unit disc under ``M = [a b]``.

    Computed without forming an ill-conditioned quadratic form's inverse:
    ``M`` is first scaled by its largest entry (no overflow for 1e30 entries,
    no underflow for denormals); the major axis and its direction come from
    ``S = M M^T`` (well conditioned for the *largest* eigenvalue), and the
    minor axis from ``|det M| / major``, which keeps full relative precision
    even at eccentricity 1e6 where ``S``'s smaller eigenvalue is rounding
    noise.
    """
    m00, m01, m10, m11 = a.x, b.x, a.y, b.y
    scale = dr.maximum(dr.maximum(dr.abs(m00), dr.abs(m01)),
                       dr.maximum(dr.abs(m10), dr.abs(m11)))
    nan = dr.isnan(m00) | dr.isnan(m01) | dr.isnan(m10) | dr.isnan(m11)
    not_nan = logical_not(nan)
    huge = not_nan & dr.isinf(scale)
    valid = not_nan & logical_not(huge) & (scale > 0)
    # Scale to max-entry 1; invalid lanes get a harmless unit circle. A
    # division, not a multiply by 1/scale: that reciprocal is a denormal for
    # scale > 2^126 (flushed to 0 where Dr.Jit's worker threads run, which
    # made the ellipse of 3e38 entries a point) and overflows to inf for
    # denormal scales (kept where small arrays run on the calling thread).
    div = dr.select(valid, scale, 1.0)
    m00, m01, m10, m11 = (dr.select(valid, m / div, d)
                          for m, d in ((m00, 1.0), (m01, 0.0), (m10, 0.0), (m11, 1.0)))

    # S = M M^T = [[p, q], [q, s]]
    p = dr.fma(m00, m00, m01 * m01)
    s = dr.fma(m10, m10, m11 * m11)
    q = dr.fma(m00, m10, m01 * m11)
    half_diff = 0.5 * (p - s)
    root = dr.sqrt(dr.fma(half_diff, half_diff, q * q))
    major_sq = 0.5 * (p + s) + root
    major = dr.sqrt(major_sq)
    det = dr.abs(dr.fma(m00, m11, -(m01 * m10)))
    minor = dr.select(major > 0, det / dr.select(major > 0, major, 1.0), 0.0)
    minor = dr.minimum(minor, major)

    # Major direction: angle phi with (cos 2phi, sin 2phi) ~ (half_diff, q).
    # Half-angle formulas avoid trigonometry; a circle (root = 0) picks x.
    # Only the larger of cos phi, sin phi comes from its half-angle formula,
    # the other from sin 2phi = 2 sin cos: sqrt((1 - cos 2phi) / 2) cancels
    # near 0 degrees (in float32 it snapped tilts below ~0.01 degrees to 0,
    # which put a lookup 2.7e-5 off the oracle), the quotient does not.
    round_ = root <= 1e-30
    inv_root = dr.rcp(dr.select(round_, 1.0, root))
    c2 = dr.select(round_, 1.0, half_diff * inv_root)   # cos 2phi
    s2 = dr.select(round_, 0.0, q * inv_root)           # sin 2phi
    larger = dr.sqrt(dr.maximum(0.5 * (1.0 + dr.abs(c2)), 0.5))
    smaller = s2 * dr.rcp(2.0 * larger)                 # signed as q
    near_x = c2 >= 0                                    # |phi| <= 45 degrees
    cos = dr.select(near_x, larger, dr.abs(smaller))
    sin = dr.select(near_x, smaller, dr.select(q < 0, -larger, larger))

    # Undo the scaling. Finite entries near FLT_MAX can give a major axis
    # beyond it (up to 2x the largest entry): such an ellipse covers every
    # texture as an infinite one does, and is that case (an inf major kept
    # as valid made anisotropic's tap count inf / inf = NaN).
    major, minor = major * scale, minor * scale
    overflow = valid & dr.isinf(major)
    return Ellipse(major, minor, cos, sin, valid & logical_not(overflow), huge | overflow)


def texel_map(duv_dx, duv_dy, to_uv, width: float, height: float, scale=1.0):
    """The uv partials (per pixel or stratum step) through ``to_uv``'s linear
    part in level-0 texels of a ``width`` x ``height`` texture, times
    ``scale``: ``(a, b, undefined, infinite)``, the map's columns and where
    it is undefined (NaN) or infinite.

    Both are decided on the raw partials: ``to_uv``'s product can turn an
    infinite one into NaN (0 * inf), and finite ones near FLT_MAX into inf or
    NaN (inf - inf) by overflow, which is the infinite case too."""
    # (Through to_uv with infinite entries as 0: its zero entries would make
    # 0 * inf = NaN where its identity, a literal, folds them away. Which
    # case a lane is in is read from the raw partials below.)
    def finite(v):
        v = mi.Vector2f(v)
        return mi.Vector2f(dr.select(dr.isinf(v.x), 0.0, v.x), dr.select(dr.isinf(v.y), 0.0, v.y))
    dx = to_uv @ finite(duv_dx)
    dy = to_uv @ finite(duv_dy)
    a = mi.Vector2f(dx.x * width * scale, dx.y * height * scale)
    b = mi.Vector2f(dy.x * width * scale, dy.y * height * scale)
    undefined = _any_nan(duv_dx.x, duv_dx.y, duv_dy.x, duv_dy.y)
    infinite = logical_not(undefined) & (dr.isinf(duv_dx.x) | dr.isinf(duv_dx.y) |
                                         dr.isinf(duv_dy.x) | dr.isinf(duv_dy.y) |
                                         _any_nan(a.x, a.y, b.x, b.y))
    return a, b, undefined, infinite


def footprint(duv_dx, duv_dy, to_uv, width: float, height: float, radius) -> Ellipse:
    """The footprint ellipse in level-0 texels of a ``width`` x ``height``
    texture: the circle of ``radius`` pixels mapped by the uv partials (per
    pixel step), then by ``to_uv``'s linear part (:func:`texel_map`, which
    also says where it is undefined or infinite)."""
    a, b, undefined, infinite = texel_map(duv_dx, duv_dy, to_uv, width, height, radius)
    e = ellipse_axes(a, b)
    huge = infinite | (logical_not(undefined) & e.huge)
    return Ellipse(e.major, e.minor, e.cos, e.sin, e.valid & logical_not(huge), huge)


def _any_nan(*values):
    out = dr.isnan(values[0])
    for v in values[1:]:
        out = out | dr.isnan(v)
    return out


def uv_partials(si):
    """``(si.duv_dx, si.duv_dy)``, or literal zeros where the interaction
    has none (a default-constructed one has empty arrays there): no
    footprint, the bilinear lookup, as ``bitmap``, which never reads them."""
    if dr.width(si.duv_dx) == 0 or dr.width(si.duv_dy) == 0:
        zero = dr.zeros(mi.Vector2f)
        return zero, zero
    return si.duv_dx, si.duv_dy


def known_zero(*vectors) -> bool:
    """Whether every component of ``vectors`` is zero and known to be before
    any kernel runs: a literal 0 in JIT variants (``dr.zeros``, as Mitsuba's
    emitters leave the partials of the interactions they sample), the value
    0 in scalar variants."""
    for v in vectors:
        for c in (v.x, v.y):
            if dr.is_jit_v(c):
                if c.state != dr.VarState.Literal or c[0] != 0:
                    return False
            elif c != 0:
                return False
    return True


def with_stand_in(e: Ellipse) -> Ellipse:
    """``e`` with a unit circle where it is undefined or infinite (these take
    the documented branches), so that no NaN reaches a level or an index
    (scalar variants raise on int(NaN), JIT ones would gather anywhere)."""
    return Ellipse(dr.select(e.valid, e.major, 1.0), dr.select(e.valid, e.minor, 1.0),
                   e.cos, e.sin, e.valid, e.huge)


def clamp_eccentricity(e: Ellipse, max_eccentricity) -> Ellipse:
    """Enlarge the minor radius so that major / minor <= max_eccentricity."""
    minor = dr.maximum(e.minor, e.major / max_eccentricity)
    return Ellipse(e.major, minor, e.cos, e.sin, e.valid, e.huge)


def level_of(radius_texels, target_texels, level_count: int):
    """Fractional pyramid level at which ``radius_texels`` (level-0 texels)
    shrinks to ``target_texels``: each level up halves it. Clamped to
    [0, level_count - 1]; 0 means the finest level."""
    ratio = dr.maximum(radius_texels / target_texels, 1.0)
    top = float(level_count - 1) if isinstance(level_count, int) else level_count - 1.0
    return dr.clip(dr.log2(ratio), 0.0, top)


def level_covariance(e: Ellipse, sx, sy, reconstruction):
    """Covariance ``(sxx, sxy, syy)`` of the clamped ellipse at a level whose
    texels are ``1/sx`` x ``1/sy`` level-0 texels, plus ``reconstruction``
    texel^2 of isotropic blur (Heckbert's unified resampling filter)."""
    ax, ay = e.major * e.cos * sx, e.major * e.sin * sy
    bx, by = -e.minor * e.sin * sx, e.minor * e.cos * sy
    sxx = dr.fma(ax, ax, dr.fma(bx, bx, reconstruction))
    syy = dr.fma(ay, ay, dr.fma(by, by, reconstruction))
    sxy = dr.fma(ax, ay, bx * by)
    return sxx, sxy, syy


def clamped_maps(a: mi.Vector2f, b: mi.Vector2f, e: Ellipse):
    """The screen->texel map ``J = [a b]`` with its singular values replaced
    by ``e``'s (semi-axes after :func:`clamp_eccentricity`), and its inverse.

    ``J = sum_i s_i u_i v_i^T`` (SVD); the texel-space directions ``u_i`` are
    ``e``'s axes, the screen-space ones ``v_1 = J^T u_1 / s_1`` and ``v_2``
    its perpendicular with the orientation of ``det J``. The clamped map
    keeps both directions and changes only the minor singular value, so it
    is defined for rank-1 Jacobians too. Returns ``(J', M)`` with ``M =
    J'^-1`` (screen per texel), each as ``((m00, m01), (m10, m11))``."""
    c, s = e.cos, e.sin
    inv_major = dr.rcp(dr.maximum(e.major, 1e-30))
    v1x = (a.x * c + a.y * s) * inv_major
    v1y = (b.x * c + b.y * s) * inv_major
    norm = dr.sqrt(dr.fma(v1x, v1x, v1y * v1y))
    ok = norm > 0
    inv_norm = dr.rcp(dr.select(ok, norm, 1.0))
    v1x = dr.select(ok, v1x * inv_norm, 1.0)
    v1y = dr.select(ok, v1y * inv_norm, 0.0)
    sign = dr.select(dr.fma(a.x, b.y, -(b.x * a.y)) < 0, -1.0, 1.0)
    v2x, v2y = -v1y * sign, v1x * sign
    u1x, u1y, u2x, u2y = c, s, -s, c
    s1, s2 = e.major, e.minor
    fwd = ((s1 * u1x * v1x + s2 * u2x * v2x, s1 * u1x * v1y + s2 * u2x * v2y),
           (s1 * u1y * v1x + s2 * u2y * v2x, s1 * u1y * v1y + s2 * u2y * v2y))
    r1, r2 = inv_major, dr.rcp(dr.maximum(s2, 1e-30))
    inv = ((r1 * v1x * u1x + r2 * v2x * u2x, r1 * v1x * u1y + r2 * v2x * u2y),
           (r1 * v1y * u1x + r2 * v2y * u2x, r1 * v1y * u1y + r2 * v2y * u2y))
    return fwd, inv
