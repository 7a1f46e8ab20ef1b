"""The film kernel's weights on one pyramid level: each texel weighs the
film-matched kernel (``mi_ellipse.film_kernel``) at its screen offset,
blurred by the texel's own reconstruction, over the kernel's support."""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..film_kernel import BLUR_MAX, BLUR_ROWS, LOOKUP_STEPS
from .common import _is_jit, _split_pair
from .tuning import _FILM_UNROLL


class FilmLevel:
    """A film-kernel average of one level's texels (see :meth:`film_level`)."""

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
        fwd, inv, var, blur_x, blur_y = self._film_maps(fwd, inv, lvl, table, kernel)
        (f00, f01), (f10, f11) = fwd
        (m00, m01), (m10, m11) = inv
        kx_tab, ky_tab = kernel.tables
        pair_x, rx, pair_y, ry = self._film_axis_weights(kernel, blur_x, blur_y)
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
        spans = self._film_spans(uv, table, kernel, fwd, inv, rx, ry)
        span, t_start, t_end, cx, cy, cs, ct, msx, msy, mtx, mty, indices_of = spans
        ref = dr.detach(self.fetch(dr.round(cx), dr.round(cy), table, active))

        def visit(s, s_end, t, acc, wsum, count):
            # _FILM_UNROLL texels of the span per iteration: the line's wrap,
            # the next span and the loop test are shared by them.
            dt = t - ct
            indices = indices_of(s, t)
            ds = s - cs
            px, py = dr.fma(msx, ds, mtx * dt), dr.fma(msy, ds, mty * dt)
            left = s_end - s
            for k in range(_FILM_UNROLL):
                if k:
                    px, py = px + msx, py + msy
                inside = left >= float(k)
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

    def _film_maps(self, fwd, inv, lvl, table, kernel):
        """The screen<->texel maps of level ``lvl`` (``fwd``: level texels
        per stratum, ``inv`` its inverse), shrunk on single-texel axes and,
        for a table kernel, stretched where the texel's blur exceeds the
        tables; the texel's reconstruction variance and its blur along each
        screen axis. Returns (fwd, inv, var, blur_x, blur_y)."""
        width, height = table[0], table[1]
        kx_tab, ky_tab = kernel.tables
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
        return ((f00, f01), (f10, f11)), ((m00, m01), (m10, m11)), var, blur_x, blur_y

    def _film_axis_weights(self, kernel, blur_x, blur_y):
        """Per screen axis, ``pair(p)`` -> (weight, slope) of a screen offset
        ``p`` (strata), and the axis's reach. Returns (pair_x, rx, pair_y, ry)."""
        kx_tab, ky_tab = kernel.tables
        # (The rows' reach, x rows then y rows; the rows themselves are read
        # from the packed table.)
        if not kernel.is_box:  # (the box's weights are a closed form)
            reach_buf = kernel.reach_buffer(mi.Float) if _is_jit() else kernel.reach
            packed = (kernel.packed_buffer(mi.UInt64) if _is_jit() else
                      kernel.packed.view(np.float32).reshape(-1, 2))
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
        return pair_x, rx, pair_y, ry

    def _film_spans(self, uv, table, kernel, fwd, inv, rx, ry):
        """The texels of the kernel's support on this level as spans along
        its longer extent: ``span(t)`` (line t's first and last s), the lines
        ``t_start`` to ``t_end``, the centre (cx, cy) and in span axes (cs,
        ct), the screen offset per step along s and t, and the slots'
        indices."""
        width, height, offset, inv_w, inv_h = table
        (f00, f01), (f10, f11) = fwd
        (m00, m01), (m10, m11) = inv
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
            # or, if ms ~ 0, all of the line: the strip then bounds dt alone,
            # and every line from t_start to t_end (the support's bounding
            # box, which lies inside every strip) meets it. (A line's span
            # is then a pair of affine bounds a strip, no tests.)
            flat = dr.abs(ms) * es <= 1e-6 * r
            inv_ms = dr.rcp(dr.select(flat, 1.0, ms))
            return (dr.select(flat, 0.0, -mt * inv_ms),
                    dr.select(flat, es, r * dr.abs(inv_ms)))

        # The support: |s_x| <= rx, |s_y| <= ry (the square of the two
        # reaches), less its corners, |s_x / rx +- s_y / ry| <= kernel.corner
        # (film_kernel.CORNER_TOLERANCE): four strips in texel space.
        intervals = [interval_of(msx, mtx, rx), interval_of(msy, mty, ry)]
        if corner < 2.0:
            inv_rx, inv_ry = dr.rcp(rx), dr.rcp(ry)
            intervals += [interval_of(dr.fma(msx, inv_rx, msy * inv_ry),
                                      dr.fma(mtx, inv_rx, mty * inv_ry), corner),
                          interval_of(dr.fma(msx, inv_rx, -msy * inv_ry),
                                      dr.fma(mtx, inv_rx, -mty * inv_ry), corner)]

        def span(t):
            dt = t - ct
            lo, hi = -es, es
            for slope, half in intervals:
                mid = slope * dt
                lo, hi = dr.maximum(lo, mid - half), dr.minimum(hi, mid + half)
            return dr.ceil(cs + lo), dr.floor(cs + hi)

        t_start = dr.ceil(ct - et)
        t_end = dr.floor(ct + et)
        indices_of = self.slot_indices(offset, stride_s, stride_t, ns, nt, inv_ns, inv_nt,
                                       _FILM_UNROLL)
        return span, t_start, t_end, cx, cy, cs, ct, msx, msy, mtx, mty, indices_of
