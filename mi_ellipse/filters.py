"""Texture lookups on a packed pyramid: nearest, bilinear, trilinear,
anisotropic and EWA (elliptical weighted average).

:class:`Lookups` owns the Dr.Jit copy of a :class:`~mi_ellipse.pyramid.Pyramid`
and evaluates lookups for the active Mitsuba variant. ``decode`` turns a
fetched texel (``mi.Float`` or a 4-wide ``mi.Vector4f``) into the value that is
averaged: its RGB part for RGB, an sRGB-model spectrum in spectral variants
(as Mitsuba's ``bitmap`` upsamples each texel before blending).

``nearest`` and ``bilinear`` use exactly the arithmetic of Dr.Jit's
``Texture`` (the storage of Mitsuba's ``bitmap``): same position rounding,
same corner order and fused multiply-adds, so they reproduce ``bitmap``.
"""
from __future__ import annotations

import functools
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .ellipse import (Ellipse, clamp_eccentricity, clamped_maps, ellipse_axes, level_covariance,
                      level_of,
                      logical_not as _not)
from .film_kernel import BLUR_MAX, BLUR_ROWS, LOOKUP_STEPS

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

# Largest alpha for which EWA's weights along a span come from a product
# recurrence instead of an exp2 each (see ewa_level): up to it no factor of
# the recurrence leaves exp2_clamped's range for texels inside an ellipse.
_RECURRENCE_MAX_ALPHA = 20.0

# Texels of a span handled per loop iteration in EWA (measured with
# mi_ellipse.bench.filter_bench's plane lookups on AVX-512: 2, 3, 4, 6 gave 90, 77,
# 72, 77 ms per 10^6 with an exp2 per texel; with the weight recurrence and
# consecutive indices 4, 5, 6, 8 gave 61, 60, 63, 65 ms).
_UNROLL = 4
# The same for the film kernel's loop (measured when a texel took two
# interpolated table lookups; 2 x 10^5 random footprints, gaussian film: 1,
# 2, 4, 8 gave 945, 717, 638, 664 ms; with today's four nearest-sample
# lookups 4 and 8 were within noise at 1024x768).
_FILM_UNROLL = 4
# Width of the film kernel's level blend (in levels, around the midpoint
# between two levels; 1: the whole level, trilinear). Outside it one level
# is enough: the finer one below the band, the coarser above, which saves
# the level that would weigh little and cost most (the finer one has 4x the
# texels). Measured (1024x768, 1 spp, plane; mi-ellipse bench texture-only
# RMSE over the four scenes, both films): widths 1, 0.4, 0.2 gave 480, 388,
# 352 ms (gaussian film) and 57, 52, 49 ms (box) for the same RMSE to
# +-0.0001, but tunnel's box film (0.0080, 0.0082, 0.0084).
_FILM_BLEND = 0.25
# Where the box kernel's level-0 lookup magnifies: from this std of the
# texel tent along the screen axis it is shorter on (strata), for texels
# whose axes lie along the screen's (first value: texels 2.4 strata wide) and
# for texels turned 45 degrees (second: 0.7 strata), linear in the turn
# (sin 2 theta of the more turned texel axis) between. It then takes the
# mean of the bilinear interpolant at the stratum's _BOX_GAUSS x _BOX_GAUSS
# Gauss-Legendre points, instead of the per-axis closed form. The closed
# form is exact for aligned texels of any size; for turned ones its
# per-axis model (the texel's tent as its two screen-axis marginals, their
# covariance to first order) is least exact where texels are about a stratum
# wide. Measured on the zone plate's own lookups (4 spp, texture-only pixels,
# RMSE against the 16x reference by texel width and turn): for texels
# 0.7-2 strata wide turned by sin 2 theta > 0.75 the closed form 5e-4 to
# 1.5e-3, 2 x 2 Gauss points 1.3e-3 to 2.0e-3 (a texel's kink in the
# stratum), 5 x 5 points 1e-4 to 3e-4; for aligned texels the closed form
# 2e-4 to 4e-4. Renders (texture-only RMSE, box film, 1 / 2 / 3 / 4 / 8 /
# 16 / 32 / 64 spp), against 2 x 2 points from 2.4 strata on (1 stratum for
# texels whose reconstruction is correlated across the screen axes above
# 0.5): zone plate 0.00064 / 0.00056 / 0.00054 / 0.00058 / 0.00057 /
# 0.00057 / 0.00043 / 0.00046 -> 0.00064 / 0.00056 / 0.00054 / 0.00047 /
# 0.00037 / 0.00025 / 0.00019 / 0.00019 (both its rises gone), tunnel and
# mirror at 4-64 spp 1-14% lower, the plane 1-4% lower. 4 x 4 points left
# the zone plate's 32 -> 64 step rising (0.00021 -> 0.00022), 3 x 3 its
# 3 -> 4 step, 5 x 5 only below texels 2.4 strata wide (2 x 2 above) its
# 16 spp at 0.00034; (0.7, 0.7) (aligned texels magnified early) took its
# 1 spp to 0.00083. The points' bilinear weights are summed per texel of a
# 4 x 4 block and the block read once (16 texel reads, not 100): at
# 1024x768, 1 spp, box film, against path + bitmap, interleaved in one
# process, a bilinear lookup per point had taken the plane to 1.51x and the
# mirror to 1.64x (1.11x and 1.45x before), the block 1.32x and 1.74x (the
# same run's 2 x 2 points: 1.23x, 1.61x); and in scripts/ad_bench.py the
# Cornell box's backward (no lane magnifies; the block's loops exit at once)
# 1.73x prb's, not 2.31x as with the block's reads outside a loop.
_BOX_MAGNIFY = (1.0, 0.3)
_BOX_GAUSS = 5
# Where a smooth film kernel's level-0 lookup goes over to bilinear: across
# this range of the texel tent's std along the screen axis it is shorter on
# (strata; texels 2 to 4 strata wide). The per-axis blurred kernel with its
# first-order covariance misses the texel's tent seen rotated: against the
# level-0 oracle (white-noise texels, random Jacobians, gaussian film 1x1 /
# 8x8 strata, median / max error) texels 4-10 strata wide were 2.3e-2 /
# 6.1e-2 and 1.7e-2 / 7.5e-2 off, the bilinear lookup 1.1e-3 / 5.6e-3 and
# 1.6e-3 / 2.5e-2. Renders (256x192, gaussian film, each scene's reference):
# 1-4 spp unchanged, at 64 spp plane 0.00104 -> 0.00098, zone plate 0.00093
# -> 0.00068, tunnel 0.00112 -> 0.00105, mirror 0.00135 -> 0.00123 (from 1
# to 2 strata the zone plate's box film got worse, hence not for the box).
_MAGNIFY_BLEND = (0.8, 1.6)
# The same range for texels whose axes lie along the screen's (the blend
# range slides linearly between the two with sin 2 theta of the more turned
# texel axis): for them the per-axis kernel is exact but for the tables, and
# the bilinear point is not. Level-0 oracle (white-noise texels, gaussian
# film, 1x1 / 4x4 strata, median / max error), texels 4-6 strata: aligned
# closed form 1.4e-3 / 8.3e-3, bilinear 2.1e-3 / 1.4e-2; turned at random,
# closed form 2.0e-2 / 4.5e-2, bilinear 2.1e-3 / 1.3e-2. Renders (256x192,
# gaussian film, texture-only RMSE against the 16x references, 8 / 16 / 32
# / 64 spp): zone plate 0.00036 / 0.00040 / 0.00022 / 0.00020 -> 0.00038 /
# 0.00034 / 0.00023 / 0.00020 (its 8 -> 16 rise gone: the near field's
# texels, 4 strata wide and about aligned, had gone bilinear at 16 spp),
# mirror 64 spp 0.00053 -> 0.00048, plane and tunnel within 1e-5; 1024x768
# 1 spp time: tunnel unchanged, plane +4%. (1.2, 2.4) left the plane's 16
# -> 32 spp step at 0.00082 / 0.00081; a turned texel's earlier range, (0.6,
# 1.2), took the plane's 32 spp to 0.00081 for 0.00078.)
_MAGNIFY_BLEND_ALIGNED = (1.6, 2.8)
_LOG2_E = 1.0 / math.log(2.0)


# 2^f on [0, 1): least-squares fit for relative error, 1.4e-7 at most
# (float32 ulp is 6e-8). A fraction of dr.exp2's instructions: no range
# handling beyond the clamp below, which the EWA weights never need.
_EXP2_POLY = (1.0, 0.6931529641151428, 0.24015454947948456, 0.05582358315587044,
              0.008992594666779041, 0.0018762343097478151)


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


def _is_jit() -> bool:
    return dr.is_jit_v(mi.Float)


class Lookups:
    def __init__(self, pyramid, wrap_mode: str, decode, zero):
        self.wrap_mode = wrap_mode
        self.decode = decode          # texel -> value to average
        self.zero = zero              # () -> zero of the decoded type
        self.count_texels = False     # count EWA's texel visits (footprint_info)
        self.always_hits = False      # every ellipse holds a texel centre (see ewa)
        self.alpha = 2.0              # the alpha the lookups will get (picks the weights' code)
        self.channels = pyramid.channels
        self.level_count = pyramid.level_count
        self.w0, self.h0 = pyramid.sizes[0]
        # One RGBA texel is one 4-wide packet gather.
        self.vec4 = mi.Vector4f if _is_jit() else dr.scalar.Array4f
        self.texel_type = mi.Float if self.channels == 1 else self.vec4
        if _is_jit():
            # The Dr.Jit-built buffer keeps the AD graph back to the texels.
            flat_jit = getattr(pyramid, "flat_jit", None)
            self.buf = flat_jit if flat_jit is not None else mi.Float(pyramid.flat)
        else:
            # Scalar variants: plain indexing (Dr.Jit has no scalar gather).
            self.buf = pyramid.flat.reshape(-1, self.channels)
        # With gradients tracked an RGBA gather stays one packet: its adjoint
        # is one 4-wide scatter-add per texel, not three scalar ones (plane
        # of scripts/ad_bench.py, 1024x768: backward 131 -> 92 ms, gradients
        # equal to 5e-7). It was split into three since the seed, whose EWA
        # loop of the time Dr.Jit refused to differentiate with packets;
        # today's loops differentiate with them (the whole suite passes).
        self.track_grad = _is_jit() and dr.grad_enabled(self.buf)
        # Per-level tables, gathered per lane when the level varies.
        self.widths = [w for w, _ in pyramid.sizes]
        self.heights = [h for _, h in pyramid.sizes]
        self.offsets = [int(o) for o in pyramid.offsets]
        # The top level's index, and its offset (the 1x1 mean texel).
        self.top, self.top_u = float(self.level_count - 1), self.level_count - 1
        self.top_offset = self.offsets[-1]
        self.levels_arg = self.level_count
        self.tables = [self._table_numbers(lv) for lv in range(self.level_count)]
        if _is_jit():
            self.widths_f = mi.Float(self.widths)
            self.heights_f = mi.Float(self.heights)
            self.offsets_u = mi.UInt32(self.offsets)
            self.nominal_f = mi.Float([2.0 ** -lv for lv in range(self.level_count)])
            self.inv_widths_f = mi.Float([1.0 / w for w in self.widths])
            self.inv_heights_f = mi.Float([1.0 / h for h in self.heights])
            # Everything a lookup knows of this texture's size as opaque
            # values, not literals: the code traced for a texture is then the
            # same for every texture of a scene (whatever its size), and
            # Dr.Jit merges their callables into one, each reading its sizes
            # from its call data (32 textures of 5 sizes: 5 callables before).
            self.w0, self.h0 = dr.opaque(mi.Float, self.w0), dr.opaque(mi.Float, self.h0)
            self.top = dr.opaque(mi.Float, self.level_count - 1)
            self.top_u = dr.opaque(mi.UInt32, self.level_count - 1)
            self.top_offset = dr.opaque(mi.UInt32, self.offsets[-1])
            self.levels_arg = dr.opaque(mi.Float, self.level_count)
            self.tables = [(dr.opaque(mi.Float, w), dr.opaque(mi.Float, h),
                            dr.opaque(mi.UInt32, o), dr.opaque(mi.Float, iw),
                            dr.opaque(mi.Float, ih))
                           for w, h, o, iw, ih in self.tables]

    def _table_numbers(self, lv):
        w, h = float(self.widths[lv]), float(self.heights[lv])
        return w, h, self.offsets[lv], 1.0 / w, 1.0 / h

    def jit_arrays(self):
        """The JIT arrays the lookups read (for dr.freeze, which finds a
        function's inputs on the plugin objects it traverses)."""
        if not _is_jit():
            return ()
        return (self.buf, self.widths_f, self.heights_f, self.offsets_u, self.nominal_f,
                self.inv_widths_f, self.inv_heights_f, self.w0, self.h0, self.top,
                self.top_u, self.top_offset, self.levels_arg) + tuple(
                    v for table in self.tables for v in table)

    # ------------------------------------------------------------------ utils
    def level_table(self, level):
        """(width, height, offset, 1/width, 1/height) of ``level``: Python
        numbers for a constant level, per-lane arrays for a per-lane
        ``mi.UInt32`` level."""
        if isinstance(level, int) or not _is_jit():
            return self.tables[int(level)]
        return (dr.gather(mi.Float, self.widths_f, level),
                dr.gather(mi.Float, self.heights_f, level),
                dr.gather(mi.UInt32, self.offsets_u, level),
                dr.gather(mi.Float, self.inv_widths_f, level),
                dr.gather(mi.Float, self.inv_heights_f, level))

    def nominal_scale(self, level):
        """2^-level: level-0 texels per texel of ``level`` on a power-of-two
        pyramid (rounding sizes up makes a real level's texels smaller)."""
        if isinstance(level, int) or not _is_jit():
            return 2.0 ** -int(level)
        return dr.gather(mi.Float, self.nominal_f, level)

    def branch(self, cond, true_fn, false_fn, args):
        """``true_fn(*args)`` where ``cond``, else ``false_fn(*args)``. In JIT
        variants a symbolic conditional: a SIMD packet (or GPU warp) in which
        no lane takes a side skips it, so rarely needed work (magnification,
        fallbacks) costs nothing where no lane needs it, unlike a
        ``dr.select`` of both. With gradients tracked through the texels it
        is that select: Dr.Jit 1.5 cannot forward-propagate a texel tangent
        into a symbolic conditional that reads the texels without its
        arguments ("outside of the current dr.isolate_grad() scope"). So it
        is where an argument carries a gradient (uv, when geometry is
        differentiated): through the symbolic conditional the EWA and film
        lookups' uv derivative came out zero, forward and reverse. (Its
        callers mask ``true_fn``'s gathers by ``cond``: on the select path
        the other lanes then neither read texels nor, in reverse mode,
        scatter their zero adjoints.)"""
        if not (self.track_grad or any(dr.grad_enabled(a) for a in args)):
            return dr.if_stmt(args=args, cond=cond, true_fn=true_fn, false_fn=false_fn)
        a, b = true_fn(*args), false_fn(*args)
        if isinstance(a, tuple):
            return tuple(dr.select(cond, x, y) for x, y in zip(a, b))
        return dr.select(cond, a, b)

    def loops_over_levels(self, uv):
        """Whether a lookup's two levels are visited by a loop (JIT variants,
        no gradients tracked): the level's code is then traced once, not
        twice. Each texture of a scene is traced in every render (a BSDF's
        callable per instance), so the traced code is the cost per texture.
        With gradients the levels stay two calls (the loops' reverse mode
        is the sum-style replay, which a blend of two levels is not)."""
        return _is_jit() and not (self.track_grad or dr.grad_enabled(uv))

    def two_levels(self, level_sums, level_value, l0u, l1u, t, run0, run1):
        """The blend ``(1 - t) v0 + t v1`` of a lookup at levels ``l0u``
        (lanes ``run0``) and ``l1u`` (``run1``), as a loop of at most two
        iterations. ``level_sums(level, mask)`` gives (reference texel,
        weighted sum of differences, weight sum, texels), ``level_value``
        the level's value from them. Returns (value, texels)."""
        t1 = dr.select(run1, t, 0.0)

        def body(k, v0, value, count):
            first = k == 0
            lv = dr.select(first, l0u, l1u)
            mask = dr.select(first, run0, run1)
            ref, acc, wsum, n = level_sums(lv, mask)
            v = level_value(lv, mask, ref, acc, wsum)
            # (As blend(v0, v1, t): exactly v0 where both levels agree.)
            value = dr.select(first, v, blend(v0, v, t1))
            return k + 1, dr.select(first, v, v0), value, count + mi.UInt32(n)

        _, _, value, count = dr.while_loop(
            state=(mi.UInt32(0), self.zero(), self.zero(), mi.UInt32(0)),
            cond=lambda k, v0, value, count: (run0 | run1) & ((k == 0) | ((k == 1) & run1)),
            body=body, labels=("k", "v0", "value", "count"), label="two_levels")
        return value, count

    def wrap(self, x, n, inv_n):
        """Wrap integer-valued float coordinates ``x`` into [0, n) (floats).

        A float Euclidean modulo with a reciprocal multiply (no per-lane
        integer or float division): exact for |x| < 2^20, since texel
        coordinates + 1/2 stay half a texel away from multiples of n."""
        if self.wrap_mode == "clamp":
            return dr.clip(x, 0.0, n - 1.0)
        q = dr.floor((x + 0.5) * inv_n)
        r = dr.fma(-q, n, x)
        if self.wrap_mode == "mirror":
            odd = dr.fma(-2.0, dr.floor(q * 0.5), q) > 0.5
            r = dr.select(odd, n - 1.0 - r, r)
        return dr.clip(r, 0.0, n - 1.0)

    def gather(self, xw, yw, width, offset, active):
        """Decoded texel at wrapped (in-range) float coordinates."""
        return self.gather_index(offset + mi.UInt32(dr.fma(yw, width, xw)), active)

    def step_wrapped(self, xw, x, n, inv_n):
        """The wrapped coordinate of ``x``, knowing ``xw`` is that of x - 1:
        cheaper than :meth:`wrap` for repeat and clamp."""
        if self.wrap_mode == "repeat":
            xw = xw + 1.0
            return dr.select(xw >= n, xw - n, xw)
        if self.wrap_mode == "clamp":
            return dr.clip(x, 0.0, n - 1.0)
        return self.wrap(x, n, inv_n)

    def gather_index(self, idx, active):
        """Decoded texel ``idx`` (in texels) of the flat buffer."""
        if _is_jit():
            return self.decode(dr.gather(self.texel_type, self.buf, idx, active))
        row = self.buf[int(idx)] if active else np.zeros(self.channels, np.float32)
        texel = float(row[0]) if self.channels == 1 else self.vec4(*[float(v) for v in row])
        return self.decode(texel)

    def fetch(self, x, y, level_table, active):
        """Decoded texel at integer-valued float coordinates (x, y) of a level."""
        width, height, offset, inv_w, inv_h = level_table
        return self.gather(self.wrap(x, width, inv_w), self.wrap(y, height, inv_h),
                           width, offset, active)

    def periods_off(self, uv):
        """``uv`` less whole periods of a repeat (1) or mirror (2) texture:
        the same texels, in [0, period), exactly (no rounding)."""
        period = 1.0 if self.wrap_mode == "repeat" else 2.0
        return dr.fma(-period, dr.floor(uv / period), uv)

    def reduce_uv(self, uv):
        if self.wrap_mode == "clamp":
            return dr.clip(uv, -_UV_REDUCE, _UV_REDUCE)
        return dr.select(dr.abs(uv) > _UV_REDUCE, self.periods_off(uv), uv)

    def texel_position(self, uv, width, height):
        """``uv`` in continuous texel coordinates of a ``width`` x ``height``
        level (centres at integers), less whole periods (repeat, mirror) or
        clipped far out (clamp): finite and exact for any finite uv, so that
        loops over the texels around it stay bounded."""
        if self.wrap_mode == "clamp":
            return (dr.clip(dr.fma(uv.x, width, -0.5), -_FAR_TEXELS, _FAR_TEXELS),
                    dr.clip(dr.fma(uv.y, height, -0.5), -_FAR_TEXELS, _FAR_TEXELS))
        u = self.periods_off(uv)
        return dr.fma(u.x, width, -0.5), dr.fma(u.y, height, -0.5)

    # ------------------------------------------------- bitmap-exact filters
    def nearest(self, uv, active, level=0):
        table = self.level_table(level)
        width, height = table[0], table[1]
        uv = self.reduce_uv(uv)
        pos = mi.Point2f(uv.x * width, uv.y * height)
        pos_i = mi.Point2i(dr.floor(pos))
        return self.fetch(mi.Float(pos_i.x), mi.Float(pos_i.y), table, active)

    def bilinear(self, uv, active, level=0):
        width, height, offset, inv_w, inv_h = self.level_table(level)
        uv = self.reduce_uv(uv)
        pos = mi.Point2f(dr.fma(uv.x, width, -0.5), dr.fma(uv.y, height, -0.5))
        pos_i = mi.Point2i(dr.floor(pos))
        w1 = pos - mi.Point2f(pos_i)
        w0 = 1.0 - w1
        x0, y0 = mi.Float(pos_i.x), mi.Float(pos_i.y)
        xs = (self.wrap(x0, width, inv_w), self.wrap(x0 + 1.0, width, inv_w))
        ys = (self.wrap(y0, height, inv_h), self.wrap(y0 + 1.0, height, inv_h))
        # Corner order and weights as Dr.Jit's Texture::eval, but blended as
        # differences to the first corner: a constant texture then comes out
        # exactly constant (bitmap's sum(w c) is off by rounding; the two
        # agree to a few ulp).
        ref = self.gather(xs[0], ys[0], width, offset, active)
        out = self.zero()
        for bx, by in ((1, 0), (0, 1), (1, 1)):
            weight = (1.0 * (w1.x if bx else w0.x)) * (w1.y if by else w0.y)
            texel = self.gather(xs[bx], ys[by], width, offset, active)
            out = dr.fma(texel - ref, weight, out)
        return ref + out

    # ------------------------------------------------------- mip filters
    def level_of_major(self, e):
        """Trilinear's level: where the major *diameter* is one texel (GPUs)."""
        return level_of(2.0 * e.major, 1.0, self.levels_arg)

    def trilinear(self, uv, lvl, active):
        """Bilinear lookups at the two levels around fractional ``lvl``."""
        l0 = dr.floor(lvl)
        t = lvl - l0
        l0u = mi.UInt32(l0)
        l1u = dr.minimum(l0u + 1, self.top_u)
        v0 = self.bilinear(uv, active, l0u)
        v1 = self.bilinear(uv, active & (t > 0), l1u)
        return blend(v0, v1, t)

    def anisotropic(self, uv, e, max_eccentricity, active):
        """Equal-weight trilinear taps along the major axis (the GPU scheme).

        The level is where the clamped minor *diameter* is one texel; the
        number of taps is major/minor (at most ``max_eccentricity``) spread
        evenly over the major axis. Returns (value, number of taps)."""
        e = clamp_eccentricity(e, max_eccentricity)
        lvl = level_of(2.0 * e.minor, 1.0, self.levels_arg)
        taps = dr.clip(dr.ceil(e.major / e.minor - 1e-3), 1.0, max_eccentricity)
        axis = mi.Vector2f(e.major * e.cos / self.w0, e.major * e.sin / self.h0)
        # Whole periods off first: at |uv| = 1e7 float32 steps by 1 and
        # every tap offset would round away (all taps at the centre).
        uv = self.reduce_uv(uv)

        def tap(k, mask):
            return self.trilinear(uv + axis * (2.0 * (k + 0.5) / taps - 1.0), lvl, mask)

        # Average as differences to the first tap (exact for constants).
        # The loop sees it detached (see ewa_level); its gradient, 1 / taps,
        # is added after the loop.
        ref_ad = tap(0.0, active)
        ref = dr.detach(ref_ad)

        def body(k, acc):
            acc = acc + (tap(k, active) - ref)
            return k + 1.0, acc

        k, acc = dr.while_loop(
            state=(mi.Float(1.0), self.zero()),
            cond=lambda k, acc: active & (k < taps),
            body=body, labels=("k", "acc"), label="anisotropic_taps",
            max_iterations=_SUM_LOOP)
        # (ref_ad - ref) is 0 with ref_ad's gradient: the value is unchanged.
        return ref + acc / taps + (ref_ad - ref) / taps, taps

    def span_loop(self, span, t_start, t_end, unroll, visit, label, active):
        """The loop of EWA and of the film kernel: the spans of a region's
        texels, line ``t_start`` to ``t_end``, ``span(t)`` giving line t's
        first and last s; ``visit(s, s_end, t, acc, wsum, count)`` adds the
        ``unroll`` slots from s on and returns (acc, wsum, count), count
        being () or (texels counted,). Returns (acc, wsum, count or 0)."""
        def body(s, s_end, t, acc, wsum, *count):
            acc, wsum, count = visit(s, s_end, t, acc, wsum, count)
            # Advance along the span, or to the next line's span.
            s = s + float(unroll)
            next_line = s > s_end
            t = dr.select(next_line, t + 1.0, t)
            s0, s1 = span(t)
            s = dr.select(next_line, s0, s)
            s_end = dr.select(next_line, s1, s_end)
            return (s, s_end, t, acc, wsum) + count

        s_start, s_end = span(t_start)
        # The texel count is loop state only when it is wanted: an unchanged
        # state variable makes Dr.Jit trace the loop body a second time (to
        # drop it), which doubled the Python cost of every EWA lookup.
        counting = (mi.UInt32(0),) if self.count_texels else ()
        state = dr.while_loop(
            state=(s_start, s_end, t_start, self.zero(), mi.Float(0.0)) + counting,
            cond=lambda s, s_end, t, *rest: active & (t <= t_end),
            body=body, labels=("s", "s_end", "t", "acc", "wsum", "count")[:5 + len(counting)],
            label=label, max_iterations=_SUM_LOOP)
        return state[3], state[4], (state[5] if self.count_texels else 0)

    def slot_indices(self, offset, stride_s, stride_t, ns, nt, inv_ns, inv_nt, unroll):
        """``indices(s, t)``: the texel indices of an iteration's ``unroll``
        slots, s to s + unroll - 1 on line t of a level (``offset``, strides
        and sizes along the span axis s and the line axis t). Inside the
        level (the common case) they are consecutive texels of the line; a
        span that runs over the level's edge wraps (repeat, mirror) or is
        clamped per slot. The edge case is a symbolic branch, which a SIMD
        packet with no such lane skips: inside, a slot costs an add instead
        of a wrap, a conversion and a multiply, and the line no wrap at all."""
        last = float(unroll - 1)
        offsets = [None] + [stride_s * k for k in range(1, unroll)]

        def edge_indices(s, t):
            line = offset + mi.UInt32(self.wrap(t, nt, inv_nt)) * stride_t
            sw = self.wrap(s, ns, inv_ns)
            out = [line + mi.UInt32(sw) * stride_s]
            for k in range(1, unroll):
                sw = self.step_wrapped(sw, s + float(k), ns, inv_ns)
                out.append(line + mi.UInt32(sw) * stride_s)
            return tuple(out)

        def inner_indices(s, t):
            first = offset + mi.UInt32(t) * stride_t + mi.UInt32(s) * stride_s
            return (first,) + tuple(first + offsets[k] for k in range(1, unroll))

        def indices(s, t):
            # (In [0, n) every wrap mode is the identity.)
            edge = (t < 0.0) | (t >= nt) | (s < 0.0) | (s + last >= ns)
            return self.branch(edge, edge_indices, inner_indices, (s, t))
        return indices

    def shrink_single_texel_axes(self, lvl, table, width_per_extent, height_per_extent):
        """Per-axis factors (<= 1) that shrink a footprint on a level that
        has shrunk to one texel along an axis (the 17x1 level of a 4097x3
        texture), which no longer halves the footprint there: without them
        EWA's ellipse spanned hundreds of rows of a one-row level (1.6 M
        texels a lookup), the film kernel's support thousands (2.1 M). Such
        an axis is shrunk to its extent on a power-of-two pyramid, never
        below the level's size (the footprint still covers a period): the
        loop bound holds. A no-op on power-of-two textures and wherever the
        footprint fits in the level. ``*_per_extent``: the level's size over
        the footprint's half-extent along that axis."""
        _, _, _, inv_w, inv_h = table
        nominal = self.nominal_scale(lvl)
        return (dr.minimum(1.0, dr.maximum(nominal * self.w0 * inv_w, width_per_extent)),
                dr.minimum(1.0, dr.maximum(nominal * self.h0 * inv_h, height_per_extent)))

    def level_value(self, uv, ref, acc, wsum, empty_below, run, level, fallback=True):
        """A level's average, ``ref + acc / wsum``; where the footprint
        holds (almost) no weight (``wsum <= empty_below``, ``run`` lanes),
        the bilinear lookup at that level instead (only those lanes gather:
        on the select path of :meth:`branch` the others would read four
        texels and, in reverse mode, scatter zero adjoints to them)."""
        value = ref + acc / dr.select(wsum > empty_below, wsum, 1.0)
        if not fallback:
            return value
        empty = run & (wsum <= empty_below)
        return self.branch(empty, lambda uv, v: self.bilinear(uv, empty, level),
                           lambda uv, v: v, (uv, value))

    def ewa_level(self, uv, e, lvl, alpha, reconstruction, active):
        """Truncated-Gaussian average of the texels of level ``lvl`` whose
        centres lie inside the (clamped) ellipse ``e``, visiting only its
        spans (the runs of such texels along a row or a column). Returns
        (reference texel, weighted sum of differences to it, weight sum,
        texels visited)."""
        table = self.level_table(lvl)
        width, height, offset, inv_w, inv_h = table
        sxx, sxy, syy = level_covariance(e, width / self.w0, height / self.h0,
                                         reconstruction)
        kx, ky = self.shrink_single_texel_axes(lvl, table, width * dr.rsqrt(sxx),
                                               height * dr.rsqrt(syy))
        sxx, sxy, syy = sxx * (kx * kx), sxy * (kx * ky), syy * (ky * ky)
        det = dr.maximum(dr.fma(sxx, syy, -(sxy * sxy)), 1e-20)
        inv_det = dr.rcp(det)
        # Centre in level texels, whole periods off (repeat, mirror) or at
        # most _FAR_TEXELS out (clamp): from 2^24 on x + 1 == x in float32,
        # and the row loop never ended (uv = 1e6 on a 53-wide texture).
        cx, cy = self.texel_position(uv, width, height)
        # Spans run along the ellipse's longer extent: a thin ellipse near
        # the horizon is ~3 texels wide and ~20 long, and per-span work (the
        # span ends, the line's wrap) and the unrolled tail are paid per
        # span. (s, t) are the span and line axes: (x, y) or (y, x).
        along_y = syy > sxx
        ss = dr.select(along_y, syy, sxx)
        tt = dr.select(along_y, sxx, syy)
        cs = dr.select(along_y, cy, cx)
        ct = dr.select(along_y, cx, cy)
        ns = dr.select(along_y, height, width)
        nt = dr.select(along_y, width, height)
        inv_ns = dr.select(along_y, inv_h, inv_w)
        inv_nt = dr.select(along_y, inv_w, inv_h)
        width_u = mi.UInt32(width)
        stride_s = dr.select(along_y, width_u, 1)
        stride_t = dr.select(along_y, 1, width_u)
        # The quadratic form scaled by -alpha log2(e): exp(-alpha q) is
        # then the exp2 of it.
        scale = -alpha * _LOG2_E * inv_det
        qa, qb, qc = tt * scale, -2.0 * sxy * scale, ss * scale
        inv_tt = dr.rcp(tt)
        et = dr.sqrt(tt)
        w_edge = dr.exp(-alpha)

        def span(t):
            # s range of line t inside the ellipse: solve q(ds, dt) = 1.
            dt = t - ct
            half = dr.sqrt(dr.maximum(det * (tt - dt * dt), 0.0)) * inv_tt
            sc = dr.fma(sxy * inv_tt, dt, cs)
            return dr.ceil(sc - half), dr.floor(sc + half)

        t_start = dr.ceil(ct - et)
        t_end = dr.floor(ct + et)
        # Average differences to the texel nearest the centre: a constant
        # texture then gives exactly its value (sum(w c) / sum(w) would be
        # off by rounding), and HDR values keep their precision. It carries
        # no gradient: d value / d ref = 1 - wsum / wsum = 0, and detached
        # it is no differentiable input of the loop (inside a C++ AD
        # integrator's loop Dr.Jit 1.5 miscompiled one: "Instruction does
        # not dominate all uses").
        ref = dr.detach(self.fetch(dr.round(cx), dr.round(cy), table, active))

        # Along a span the scaled q is a quadratic in s, so the Gaussian of
        # texel k + 1 of an iteration is texel k's times 2^(q(s+1) - q(s))
        # times 2^(2 k qa) (loop-invariant): two exp2 per iteration (the first
        # texel's and the ratio), none per texel. Each factor is a ratio of weights of neighbouring
        # texels inside the ellipse, so it stays in exp2_clamped's range for
        # alpha up to _RECURRENCE_MAX_ALPHA (a slot k is inside only where
        # the span is >= k texels long, which bounds qa; slots past the span
        # end are masked).
        recurrence = self.alpha <= _RECURRENCE_MAX_ALPHA
        if recurrence:
            steps = [None, None] + [exp2_clamped(qa * float(2 * k)) for k in range(1, _UNROLL - 1)]

        indices_of = self.slot_indices(offset, stride_s, stride_t, ns, nt, inv_ns, inv_nt,
                                       _UNROLL)

        def visit(s, s_end, t, acc, wsum, count):
            # _UNROLL texels of the span per iteration: the per-iteration
            # work (line wrap, next span's ends, loop test) is shared by them,
            # at the price of (_UNROLL - 1) / 2 masked slots per span.
            dt = t - ct
            q_line, qb_line = qc * dt * dt, qb * dt
            indices = indices_of(s, t)
            if recurrence:
                ds = s - cs
                gauss = exp2_clamped(dr.fma(dr.fma(qa, ds, qb_line), ds, q_line))
                ratio = exp2_clamped(dr.fma(qa, ds + ds + 1.0, qb_line))  # q(s+1) - q(s)
            for k in range(_UNROLL):
                sk = s + float(k)
                if recurrence:
                    if k == 1:
                        gauss = gauss * ratio
                    elif k:
                        gauss = gauss * (ratio * steps[k])
                else:
                    ds = sk - cs
                    gauss = exp2_clamped(dr.fma(dr.fma(qa, ds, qb_line), ds, q_line))
                # Past the rim (q >= 1) the weight is <= 0: cut to 0.
                inside = sk <= s_end
                w = dr.select(inside, dr.maximum(gauss - w_edge, 0.0), 0.0)
                texel = self.gather_index(indices[k], inside)
                acc = dr.fma(texel - ref, w, acc)
                wsum = wsum + w
                if count:  # only for footprint_info (AOVs, tests)
                    count = (count[0] + dr.select(inside, 1, 0),)
            return acc, wsum, count

        acc, wsum, count = self.span_loop(span, t_start, t_end, _UNROLL, visit, "ewa_texels",
                                          active)
        return ref, acc, wsum, count

    def footprint_filter(self, filter_type, uv, e, params, active):
        """``ewa``, ``trilinear`` or ``anisotropic`` at ``uv`` for the
        footprint ``e`` (with stand-ins, see ``with_stand_in``), with the
        degenerate cases of ellipse_bitmap's docstring: an undefined
        footprint (NaN or zero Jacobian) is the bilinear lookup, an infinite
        one the texture's mean (a NaN level or tap count would gather
        anywhere); EWA also magnifies footprints below a texel.

        Returns (value, level, texels touched)."""
        if filter_type == "ewa":
            return self.ewa(uv, e, params, active)
        fine = active & e.valid
        undefined = active & _not(e.valid) & _not(e.huge)
        huge = active & e.huge
        level = 0.0
        if filter_type == "trilinear":
            level = dr.select(fine, self.level_of_major(e), 0.0)
            value, count = self.trilinear(uv, level, fine), 8
        else:
            value, taps = self.anisotropic(uv, e, params[1], fine)
            count = dr.select(fine, 8 * taps, 4)
        value = self.branch(undefined, lambda uv, v: self.bilinear(uv, undefined), lambda uv, v: v,
                            (uv, value))
        value = dr.select(huge, self.coarsest(huge), value)
        return value, level, count

    def coarsest(self, active):
        """The single texel of the 1x1 top level: the texture's mean."""
        return self.gather(mi.Float(0.0), mi.Float(0.0), 1.0, self.top_offset, active)

    def ewa(self, uv, e, params, active):
        """Elliptical weighted average between the two levels around the one
        where the clamped minor radius covers ``max_minor_texels``.

        Returns (value, level, texels touched)."""
        radius, max_ecc, max_minor, alpha, recon = params
        e = clamp_eccentricity(e, max_ecc)
        lvl = level_of(e.minor, max_minor, self.levels_arg)
        l0 = dr.floor(lvl)
        t = lvl - l0
        top, top_u = self.top, self.top_u
        # Magnification (footprint below a texel) or an undefined footprint
        # (NaN/zero Jacobian): bilinear at level 0. Infinite: the mean.
        magnify = active & _not(e.huge) & (_not(e.valid) | (e.major < 1.0))
        at_top = active & _not(magnify) & (e.huge | (l0 >= top))
        run = active & _not(magnify) & _not(at_top)

        def levels(uv, major, minor, cos, sin, l0, t):
            # The two levels around lvl, blended: the level never pops.
            e = Ellipse(major, minor, cos, sin, True, False)
            l0u = mi.UInt32(dr.minimum(l0, top))
            l1u = dr.minimum(l0u + 1, top_u)
            # An ellipse that catches no texel centre (possible only with
            # reconstruction <= 1/2 and a tiny minor radius) falls back to
            # bilinear. With more, the ellipse holds a disc of radius > 0.71
            # texel, which always holds a texel centre: no fallback traced
            # (were one missed, the value would be the centre's texel).
            fallback = not self.always_hits
            run1 = run & (t > 0)
            if self.loops_over_levels(uv):
                return self.two_levels(
                    lambda lv, mask: self.ewa_level(uv, e, lv, alpha, recon, mask),
                    lambda lv, mask, ref, acc, wsum: self.level_value(
                        uv, ref, acc, wsum, 0.0, mask, lv, fallback),
                    l0u, l1u, t, run, run1)
            ref0, acc0, wsum0, n0 = self.ewa_level(uv, e, l0u, alpha, recon, run)
            ref1, acc1, wsum1, n1 = self.ewa_level(uv, e, l1u, alpha, recon, run1)
            v0 = self.level_value(uv, ref0, acc0, wsum0, 0.0, run, l0u, fallback)
            v1 = self.level_value(uv, ref1, acc1, wsum1, 0.0, run1, l1u, fallback)
            return blend(v0, v1, dr.select(run1, t, 0.0)), mi.UInt32(n0 + n1)

        def no_levels(uv, major, minor, cos, sin, l0, t):
            return self.zero(), mi.UInt32(0)

        value, count = self.branch(run, levels, no_levels, (uv, e.major, e.minor, e.cos, e.sin, l0, t))
        value = self.branch(magnify, lambda uv, v: self.bilinear(uv, magnify), lambda uv, v: v,
                            (uv, value))
        value = dr.select(at_top, self.coarsest(at_top), value)
        level = dr.select(run, lvl, dr.select(at_top, top, 0.0))
        count = dr.select(run, count, dr.select(magnify, 4, 1))
        return value, level, count

    # ------------------------------------------------- film-matched kernel
    def _kernel_pair(self, packed, x, extent, size, base):
        """A continuous film kernel's row (from ``base`` in the packed
        (value, derivative) table) at ``x`` strata: the nearest of its
        samples (LOOKUP_STEPS a stratum), or, where ``x`` carries a gradient
        (uv positions differentiated), their linear interpolation, whose
        derivative is the kernel's (the nearest sample's is zero); 0 outside
        the table. Returns (value, derivative)."""
        if _is_jit() and dr.grad_enabled(x):
            pos = (x + extent) * float(LOOKUP_STEPS)
            inside = (pos >= 0.0) & (pos <= float(size - 1))
            pos = dr.clip(pos, 0.0, float(size - 1))
            i = dr.minimum(dr.floor(pos), float(size - 2))
            idx = base + mi.UInt32(dr.detach(i))
            (k0, d0), (k1, d1) = (_split_pair(dr.gather(mi.UInt64, packed, j, inside))
                                  for j in (idx, idx + 1))
            frac = pos - i
            return (dr.select(inside, dr.fma(k1 - k0, frac, k0), 0.0),
                    dr.select(inside, dr.fma(d1 - d0, frac, d0), 0.0))
        # (The rows' first and last samples are 0: an index clipped to the
        # table reads 0 outside it, with no mask; pos + 1/2 truncated rounds.)
        i = dr.clip(dr.fma(x, float(LOOKUP_STEPS), extent * LOOKUP_STEPS + 0.5),
                    0.0, float(size - 1))
        if not _is_jit():
            value, slope = packed[base + int(i)]
            return float(value), float(slope)
        return _split_pair(dr.gather(mi.UInt64, packed, base + mi.UInt32(i)))

    def film_level(self, uv, fwd, inv, lvl, kernel, active):
        """Film-kernel average of the texels of level ``lvl``: texel ``d``
        (offset from the centre, level texels) weighs ``kx(s_x) ky(s_y)``,
        ``s = M d`` its screen offset in strata, each axis's kernel blurred
        by the texel's own reconstruction projected onto that axis (its
        tent at level 0, the extent of its box on coarser levels, which
        already average their area). Only the texels of the kernel's support
        (a parallelogram less its corners) are visited, by spans along its
        longer extent. Returns (reference texel, weighted sum of differences
        to it, weight sum, texels visited)."""
        table = self.level_table(lvl)
        width, height, offset, inv_w, inv_h = table
        kx_tab, ky_tab = kernel.tables
        # (The rows' reach, x rows then y rows; the rows themselves are read
        # from the packed table.)
        if not kernel.is_box:  # (the box's weights are a closed form)
            reach_buf = kernel.reach_buffer(mi.Float) if _is_jit() else kernel.reach
            packed = (kernel.packed_buffer(mi.UInt64) if _is_jit() else
                      kernel.packed.view(np.float32).reshape(-1, 2))
        # Maps at this level: texel sizes grow by w0 / width per axis.
        sx, sy = width / self.w0, height / self.h0
        (f00, f01), (f10, f11) = fwd
        # (The unblurred support's half-extents, level texels.)
        hx = dr.fma(dr.abs(f00), kx_tab.support, dr.abs(f01) * ky_tab.support) * sx
        hy = dr.fma(dr.abs(f10), kx_tab.support, dr.abs(f11) * ky_tab.support) * sy
        kx, ky = self.shrink_single_texel_axes(lvl, table, width / hx, height / hy)
        sx, sy = sx * kx, sy * ky
        f00, f01, f10, f11 = f00 * sx, f01 * sx, f10 * sy, f11 * sy
        (m00, m01), (m10, m11) = inv
        m00, m10, m01, m11 = m00 / sx, m10 / sx, m01 / sy, m11 / sy
        # Reconstruction variance of a texel (texel^2): the tent of the
        # bilinear interpolant at level 0, the box of its extent above.
        var = dr.select(lvl == 0, 1.0 / 6.0, 1.0 / 12.0) if not isinstance(lvl, int) else (
            1.0 / 6.0 if lvl == 0 else 1.0 / 12.0)
        blur_x = dr.sqrt(var * dr.fma(m00, m00, m01 * m01))
        blur_y = dr.sqrt(var * dr.fma(m10, m10, m11 * m11))
        if not kernel.is_box:
            # A screen axis along which the texel blurs the kernel more than
            # the tables' widest row (BLUR_MAX strata; the other axis within
            # them: non-square strata, texels long on screen) is measured in
            # strata stretched to make it that row: the kernel along it is
            # then widened by the stretch, and the row is still about the
            # texel's tent blurred by a kernel much narrower than it. The
            # bilinear lookup these lanes took instead point-sampled the
            # texels along the other axis too (plane, gaussian film,
            # texture-only RMSE, 16 / 32 / 64 spp: 0.00104 / 0.00118 /
            # 0.00096 -> 0.00104 / 0.00102 / 0.00096; at 32 spp, 8 x 4 strata,
            # the near field's rows 144-160 1.6e-3 -> 4.1e-4).
            stretch_x = BLUR_MAX / dr.maximum(blur_x, BLUR_MAX)
            stretch_y = BLUR_MAX / dr.maximum(blur_y, BLUR_MAX)
            m00, m01, m10, m11 = m00 * stretch_x, m01 * stretch_x, m10 * stretch_y, m11 * stretch_y
            f00, f10 = f00 / stretch_x, f10 / stretch_x
            f01, f11 = f01 / stretch_y, f11 / stretch_y
            blur_x, blur_y = blur_x * stretch_x, blur_y * stretch_y
        # Per axis, what weighs a texel: a box's closed form needs the
        # triangle's half-width; a table kernel the start of the row nearest
        # to this lookup's blur (rows at blurs BLUR_MAX (r / (BLUR_ROWS - 1))^2).
        def axis_weight(blur, tab, start, reach_start):
            if tab.is_box:
                # The stratum's box blurred by the triangle of half-width
                # ``half``: the triangle's CDF differenced at the box's edges,
                # what its table rows hold, with no gather (measured at
                # 1024x768, box film, against path + bitmap: plane 2.21x ->
                # 1.65x, tunnel 2.17x -> 1.65x, mirror 1.73x -> 1.45x). It
                # holds for any blur: an axis beyond BLUR_MAX (the other
                # within it) is exact too.
                half = dr.maximum(math.sqrt(6.0) * blur, 1e-4)
                inv = dr.rcp(2.0 * half * half)

                def cdf(x):
                    x = dr.clip(x, -half, half)
                    lo, hi = x + half, half - x
                    return dr.select(x < 0.0, lo * lo * inv, 1.0 - hi * hi * inv)

                def pdf(x):
                    return dr.maximum(half - dr.abs(x), 0.0) * (2.0 * inv)
                return (lambda p: (cdf(p + 0.5) - cdf(p - 0.5), pdf(p + 0.5) - pdf(p - 0.5)),
                        tab.support + math.sqrt(6.0) * blur)
            r = dr.minimum(dr.sqrt(blur * (1.0 / BLUR_MAX)) * (BLUR_ROWS - 1),
                           float(BLUR_ROWS - 1))
            r = mi.UInt32(dr.round(r))
            base = start + r * tab.size
            # (The row's reach: where it and its derivative have fallen
            # below REACH_TOLERANCE, short of the triangle's edge.)
            if _is_jit():
                reach = dr.gather(mi.Float, reach_buf, reach_start + r)
            else:
                reach = float(reach_buf[reach_start + int(r)])
            return (lambda p: self._kernel_pair(packed, p, tab.extent, tab.size, base),
                    reach)
        # (weight, slope) of a screen offset along x and y.
        pair_x, rx = axis_weight(blur_x, kx_tab, 0, 0)
        pair_y, ry = axis_weight(blur_y, ky_tab, kernel.y_offset, BLUR_ROWS)
        # The texel's reconstruction seen in screen space has covariance
        # var M M^T; the rows hold its two variances, and its covariance
        # across the axes enters to first order as cov kx'(s_x) ky'(s_y).
        # (For rotated texels about a stratum wide this is the lookup's main
        # error: 1.6e-2 off the level-0 oracle at the median, 2 x 2 strata.
        # Each tent as four points (+-a, +-a), a^2 = 1/12, blurred by the rest
        # of it halved that, but on the bench, gaussian film, 2-64 spp, it
        # moved texture-only RMSE by -14% to +21% (about 0 on average) for
        # 7-13% more time at 1024x768: not kept.)
        cov = var * dr.fma(m00, m10, m01 * m11)
        # A kernel without negative lobes (the box) keeps non-negative
        # weights: where the texel is large against the kernel the first-order
        # term overshoots (a 1x7 texture's lookup left the texels' range).
        positive = kx_tab.negative_mass == 0.0 and ky_tab.negative_mass == 0.0
        # Half-extents of the support's bounding box (level texels): the
        # octagon's vertices, (+-1, +-(c - 1)) and (+-(c - 1), +-1) in units
        # of the reach (rx, ry), mapped to texels.
        corner = kernel.corner
        cut = corner - 1.0

        def extent(a, b):
            return dr.maximum(dr.fma(cut, b, a), dr.fma(cut, a, b))
        ex = extent(dr.abs(f00) * rx, dr.abs(f01) * ry)
        ey = extent(dr.abs(f10) * rx, dr.abs(f11) * ry)
        cx, cy = self.texel_position(uv, width, height)
        # (s, t): span and line axes, spans along the longer extent.
        along_y = ey > ex
        cs, ct = dr.select(along_y, cy, cx), dr.select(along_y, cx, cy)
        es, et = dr.select(along_y, ey, ex), dr.select(along_y, ex, ey)
        ns, nt = dr.select(along_y, height, width), dr.select(along_y, width, height)
        inv_ns, inv_nt = dr.select(along_y, inv_h, inv_w), dr.select(along_y, inv_w, inv_h)
        width_u = mi.UInt32(width)
        stride_s = dr.select(along_y, width_u, 1)
        stride_t = dr.select(along_y, 1, width_u)
        # Screen offset per texel step along s and t: columns of M.
        msx, msy = dr.select(along_y, m01, m00), dr.select(along_y, m11, m10)
        mtx, mty = dr.select(along_y, m00, m01), dr.select(along_y, m10, m11)

        def interval_of(ms, mt, r):
            # ds with |ms ds + mt dt| <= r: [slope dt - half, slope dt + half],
            # or, if ms ~ 0, all of the line or none of it.
            flat = dr.abs(ms) * es <= 1e-6 * r
            inv_ms = dr.rcp(dr.select(flat, 1.0, ms))
            slope, half = -mt * inv_ms, r * dr.abs(inv_ms)

            def interval(dt):
                hit = dr.abs(mt * dt) <= r
                mid = slope * dt
                lo = dr.select(flat, dr.select(hit, -es, 1.0), mid - half)
                hi = dr.select(flat, dr.select(hit, es, -1.0), mid + half)
                return lo, hi
            return interval

        # The support: |s_x| <= rx, |s_y| <= ry (the square of the two
        # reaches), less its corners, |s_x / rx +- s_y / ry| <= kernel.corner
        # (film_kernel.CORNER_TOLERANCE): four strips in texel space.
        intervals = (interval_of(msx, mtx, rx), interval_of(msy, mty, ry))
        if corner < 2.0:
            inv_rx, inv_ry = dr.rcp(rx), dr.rcp(ry)
            intervals += (interval_of(dr.fma(msx, inv_rx, msy * inv_ry),
                                      dr.fma(mtx, inv_rx, mty * inv_ry), corner),
                          interval_of(dr.fma(msx, inv_rx, -msy * inv_ry),
                                      dr.fma(mtx, inv_rx, -mty * inv_ry), corner))

        def span(t):
            dt = t - ct
            lo, hi = -es, es
            for interval in intervals:
                a, b = interval(dt)
                lo, hi = dr.maximum(lo, a), dr.minimum(hi, b)
            return dr.ceil(cs + lo), dr.floor(cs + hi)

        t_start = dr.ceil(ct - et)
        t_end = dr.floor(ct + et)
        ref = dr.detach(self.fetch(dr.round(cx), dr.round(cy), table, active))

        indices_of = self.slot_indices(offset, stride_s, stride_t, ns, nt, inv_ns, inv_nt,
                                       _FILM_UNROLL)

        def visit(s, s_end, t, acc, wsum, count):
            # _FILM_UNROLL texels of the span per iteration: the line's wrap,
            # the next span and the loop test are shared by them.
            dt = t - ct
            indices = indices_of(s, t)
            ds = s - cs
            px, py = dr.fma(msx, ds, mtx * dt), dr.fma(msy, ds, mty * dt)
            for k in range(_FILM_UNROLL):
                if k:
                    px, py = px + msx, py + msy
                inside = s + float(k) <= s_end
                (wx, dx), (wy, dy) = pair_x(px), pair_y(py)
                w = dr.fma(cov * dx, dy, wx * wy)
                if positive:
                    w = dr.maximum(w, 0.0)
                w = dr.select(inside, w, 0.0)
                texel = self.gather_index(indices[k], inside & (w != 0.0))
                acc = dr.fma(texel - ref, w, acc)
                wsum = wsum + w
                if count:
                    count = (count[0] + dr.select(inside, 1, 0),)
            return acc, wsum, count

        acc, wsum, count = self.span_loop(span, t_start, t_end, _FILM_UNROLL, visit,
                                          "film_texels", active)
        return ref, acc, wsum, count

    def film(self, uv, a, b, kernel, params, active):
        """The film-matched kernel lookup (``kernel=film``): the screen->
        texel map ``[a b]`` (level-0 texels per stratum) with its
        eccentricity clamped, the two levels around the one where half the
        clamped minor singular value (the minor radius of a stratum) covers
        ``max_minor_texels`` (times the kernel's ``level_texels``; up to
        a level coarser where the clamp widened the minor axis), blended within
        ``_FILM_BLEND`` of their midpoint (one level elsewhere).

        Degenerate cases as :meth:`ewa`: a footprint below a texel along
        both screen axes (the kernel's blur by the texel's own
        reconstruction would exceed the tables' widest, BLUR_MAX strata,
        along both) is the bilinear lookup, so is an undefined one; an
        infinite one is the texture's mean. A smooth kernel's lookup goes
        over to bilinear earlier, across ``_MAGNIFY_BLEND``, where the
        texels are 2 to 4 strata wide along both screen axes (4 to 7,
        ``_MAGNIFY_BLEND_ALIGNED``, for texels whose axes lie along the
        screen's, the range sliding with their turn); the box's is
        the mean of the bilinear interpolant at the stratum's 5 x 5
        Gauss points from ``_BOX_MAGNIFY`` on (texels 2.4 strata wide if
        aligned with the screen axes, 0.7 if turned 45 degrees).
        Returns (value, level, texels touched)."""
        _, max_ecc, max_minor, _, _ = params
        e = ellipse_axes(a, b)
        huge = e.huge | dr.isinf(e.major)
        valid = e.valid & _not(huge) & (e.minor * 0.0 == 0.0)
        e = Ellipse(dr.select(valid, e.major, 1.0), dr.select(valid, e.minor, 1.0),
                    e.cos, e.sin, valid, huge)
        unclamped_minor = e.minor
        e = clamp_eccentricity(e, max_ecc * kernel.eccentricity_scale)
        ua = mi.Vector2f(dr.select(valid, a, mi.Vector2f(1.0, 0.0)))
        ub = mi.Vector2f(dr.select(valid, b, mi.Vector2f(0.0, 1.0)))
        fwd, inv = clamped_maps(ua, ub, e)
        # The level as EWA's: where the minor *radius* (half a stratum, the
        # half-width of the pixel box at 1 spp) covers max_minor_texels.
        # Measured (mi-ellipse bench, 1 spp, max_minor_texels 2 with the full
        # stratum, i.e. this): zoneplate RMSE 0.0164 -> 0.0069 (box film),
        # 0.0081 -> 0.0057 (gaussian), tunnel 0.0244 -> 0.0082 / 0.0095 ->
        # 0.0040, plane and mirror unchanged or better.
        # Where the clamp widened the minor axis by c, the kernel is already
        # c times too wide along it, and a level coarser by log2 c (one at
        # most) adds little blur to that: measured (mi-ellipse bench, 1-4
        # spp, both films) no RMSE rose by more than 1e-4, the plane's box
        # film fell 0.0105 -> 0.0095, and the plane's gaussian film took 43
        # -> 29 ms at 256x192 (a cap of two levels gained no more).
        widen = dr.clip(e.minor / dr.maximum(unclamped_minor, 1e-30), 1.0, 2.0)
        lvl = level_of(0.5 * e.minor * widen, max_minor * kernel.level_texels,
                       self.levels_arg)
        l0 = dr.floor(lvl)
        t = lvl - l0
        top, top_u = self.top, self.top_u
        # Level-0 blur of a texel's tent in strata along the screen axis
        # where it is least: beyond the tables, the texel is larger than the
        # kernel along both (magnification; one axis beyond them is
        # stretched to them, or for the box exact: see film_level).
        (m00, m01), (m10, m11) = inv
        var_x, var_y = dr.fma(m00, m00, m01 * m01), dr.fma(m10, m10, m11 * m11)
        blur_min = dr.sqrt(dr.minimum(var_x, var_y) / 6.0)
        # Texels large against the strata along both screen axes: a kernel
        # without a box's edge goes over to bilinear across _MAGNIFY_BLEND
        # (later, _MAGNIFY_BLEND_ALIGNED, for texels along the screen axes);
        # the box (integrated over the texel, not point-sampled) magnifies
        # from _BOX_MAGNIFY on, earlier the more the texels are turned (see
        # there).
        # How far the texel's axes are turned from the screen's: sin 2 theta
        # of the more turned one (0 along the axes, 1 at 45 deg).
        turn_u = 2.0 * dr.abs(m00 * m10) / dr.maximum(dr.fma(m00, m00, m10 * m10), 1e-30)
        turn_v = 2.0 * dr.abs(m01 * m11) / dr.maximum(dr.fma(m01, m01, m11 * m11), 1e-30)
        turn = dr.maximum(turn_u, turn_v)
        # (NaN, from an infinite map, as 1: such a box lookup magnifies, as
        # before the turn counted; left NaN its loop ran without end.)
        turn = dr.select(turn < 1.0, turn, 1.0)
        if kernel.is_box:
            aligned_from, turned_from = _BOX_MAGNIFY
            to_bilinear = 0.0
            magnify_from = dr.fma(turned_from - aligned_from, turn, aligned_from)
        else:
            lo, hi = _MAGNIFY_BLEND
            lo_aligned, hi_aligned = _MAGNIFY_BLEND_ALIGNED
            lo = dr.fma(lo - lo_aligned, turn, lo_aligned)
            hi = dr.fma(hi - hi_aligned, turn, hi_aligned)
            to_bilinear = dr.select(l0 <= 0, dr.clip((blur_min - lo) / (hi - lo), 0.0,
                                                     1.0), 0.0)
            magnify_from = BLUR_MAX
        magnify = active & _not(huge) & (_not(valid) | ((l0 <= 0) & (blur_min > magnify_from))
                                         | (to_bilinear >= 1.0))
        at_top = active & _not(magnify) & (huge | (l0 >= top))
        run = active & _not(magnify) & _not(at_top)
        partly = run & (to_bilinear > 0.0)

        def levels(uv, l0, t):
            l0u = mi.UInt32(dr.minimum(l0, top))
            l1u = dr.minimum(l0u + 1, top_u)
            # The coarser level's weight: 0 to 1 across _FILM_BLEND around
            # the midpoint (continuous: no level pops).
            t = dr.clip((t - 0.5) * (1.0 / _FILM_BLEND) + 0.5, 0.0, 1.0)
            run0 = run & (t < 1.0)
            run1 = run & (t > 0.0)
            if self.loops_over_levels(uv):
                return self.two_levels(
                    lambda lv, mask: self.film_level(uv, fwd, inv, lv, kernel, mask),
                    lambda lv, mask, ref, acc, wsum: self.level_value(
                        uv, ref, acc, wsum, 1e-6, mask, lv),
                    l0u, l1u, t, run0, run1)
            ref0, acc0, wsum0, n0 = self.film_level(uv, fwd, inv, l0u, kernel, run0)
            ref1, acc1, wsum1, n1 = self.film_level(uv, fwd, inv, l1u, kernel, run1)
            # A support that holds (almost) no weight: bilinear at that level.
            v0 = self.level_value(uv, ref0, acc0, wsum0, 1e-6, run0, l0u)
            v1 = self.level_value(uv, ref1, acc1, wsum1, 1e-6, run1, l1u)
            return blend(v0, v1, dr.select(run1, t, 0.0)), mi.UInt32(n0 + n1)

        def no_levels(uv, l0, t):
            return self.zero(), mi.UInt32(0)

        value, count = self.branch(run, levels, no_levels, (uv, l0, t))
        some = magnify | partly
        touched = 4   # texels a magnified lookup reads
        if kernel.is_box:
            # The stratum's n x n Gauss-Legendre points: nodes x_i in
            # [-1/2, 1/2] strata, weights w_i summing to 1 per axis.
            n = _BOX_GAUSS
            taps = n * n
            xs, ws = _gauss_legendre(n)
            scale = mi.Vector2f(1.0 / self.w0, 1.0 / self.h0)
            da = dr.select(valid, ua * scale, mi.Vector2f(0.0))
            db = dr.select(valid, ub * scale, mi.Vector2f(0.0))
            if _is_jit():
                def node(i):
                    # Literals picked by selects, not a gathered buffer: a
                    # buffer made at trace time cannot be recorded by dr.freeze.
                    x, w = mi.Float(xs[-1]), mi.Float(ws[-1])
                    for j in range(n - 2, -1, -1):
                        x = dr.select(i == j, xs[j], x)
                        w = dr.select(i == j, ws[j], w)
                    return x, w
            else:
                def node(i):
                    return xs[int(i)], ws[int(i)]

            def point(k):
                # Point k of the n x n grid: its nodes (x, y) and weight.
                i = k // n
                (x, wx), (y, wy) = node(i), node(k - i * n)
                return x, y, wx * wy

            # The points' reach from the centre in level-0 texels, per axis:
            # within 1 the bilinear texels of every point lie in one 4 x 4
            # block (texels about a stratum wide or more, not strongly
            # sheared).
            reach_x = xs[-1] * (dr.abs(ua.x) + dr.abs(ub.x))
            reach_y = xs[-1] * (dr.abs(ua.y) + dr.abs(ub.y))
            in_block = valid & (reach_x <= 0.999) & (reach_y <= 0.999)
            touched = dr.select(in_block, 16, 4 * taps)

            def block(uv, active):
                # The 16 texels' weights (each point's bilinear weights times
                # its own, summed over the points), then the texels row by
                # row: 16 texel reads a lookup, not 4 per point. Both are
                # loops, which lanes that do not magnify leave at once, also
                # where gradients make the branches selects.
                cx, cy = self.texel_position(uv, self.w0, self.h0)
                ox, oy = dr.floor(cx - reach_x), dr.floor(cy - reach_y)
                rx, ry = cx - ox, cy - oy   # the centre within the block

                def weigh(k, *weights):
                    x, y, w = point(k)
                    px = dr.fma(x, ua.x, dr.fma(y, ub.x, rx))
                    py = dr.fma(x, ua.y, dr.fma(y, ub.y, ry))
                    tx = [dr.maximum(1.0 - dr.abs(px - float(c)), 0.0) * w for c in range(4)]
                    ty = [dr.maximum(1.0 - dr.abs(py - float(r)), 0.0) for r in range(4)]
                    return (k + 1,) + tuple(dr.fma(tx[c], ty[r], weights[4 * r + c])
                                            for r in range(4) for c in range(4))
                weights = dr.while_loop(
                    state=(mi.UInt32(0),) + tuple(mi.Float(0.0) for _ in range(16)),
                    cond=lambda k, *weights: active & (k < taps),
                    body=weigh, labels=("k",) + tuple(f"w{i}" for i in range(16)),
                    label="box_gauss_weights", max_iterations=_SUM_LOOP)[1:]
                table = self.level_table(0)
                # As differences to one texel (a constant texture comes out
                # exactly), detached: the loop's differentiable state then
                # only has terms added to it (_SUM_LOOP), and the weights
                # sum to 1, so d value / d texel is the texel's weight.
                ref = dr.detach(self.fetch(ox + 1.0, oy + 1.0, table, active))

                def row(r, acc):
                    line = oy + mi.Float(r)
                    for c in range(4):
                        w = weights[c]
                        for other in range(1, 4):
                            w = dr.select(r == other, weights[4 * other + c], w)
                        texel = self.fetch(ox + float(c), line, table, active)
                        acc = dr.fma(texel - ref, w, acc)
                    return r + 1, acc
                _, acc = dr.while_loop(
                    state=(mi.UInt32(0), self.zero()),
                    cond=lambda r, acc: active & (r < 4),
                    body=row, labels=("r", "acc"), label="box_gauss_texels",
                    max_iterations=_SUM_LOOP)
                return ref + acc

            def magnified(uv, active):
                # A loop over the points, not n^2 lookups in line: with
                # gradients tracked the branch below is a select, and the
                # loop leaves the lanes that do not magnify after no
                # iteration (Cornell box of scripts/ad_bench.py, max_depth 2,
                # 2 x 2 points: backward 322 -> 297 ms, as without them).
                # Here only for footprints too long for the block (strongly
                # sheared maps; a bilinear lookup per point) and undefined
                # maps (one point, the centre: the bilinear lookup, exactly).
                def body(k, acc):
                    x, y, w = point(k)
                    at = mi.Point2f(dr.fma(x, da, dr.fma(y, db, uv)))
                    w = dr.select(valid, w, 1.0)
                    return k + 1, dr.fma(self.bilinear(at, active), w, acc)
                blocked = active & in_block
                value = self.branch(blocked, block, lambda uv, active: self.zero(), (uv, blocked))
                points = active & _not(in_block)
                points_n = dr.select(valid, taps, 1)
                _, acc = dr.while_loop(
                    state=(mi.UInt32(0), self.zero()), cond=lambda k, acc: points & (k < points_n),
                    body=body, labels=("k", "acc"), label="box_gauss_points",
                    max_iterations=_SUM_LOOP)
                return dr.select(in_block, value, acc)
        else:
            magnified = self.bilinear
        value = self.branch(some, lambda uv, v, w: blend(v, magnified(uv, some), w),
                            lambda uv, v, w: v,
                            (uv, value, dr.select(magnify, 1.0, to_bilinear)))
        value = dr.select(at_top, self.coarsest(at_top), value)
        level = dr.select(run, lvl, dr.select(at_top, top, 0.0))
        count = dr.select(run, count + dr.select(partly, 4, 0), dr.select(magnify, touched, 1))
        return value, level, count
