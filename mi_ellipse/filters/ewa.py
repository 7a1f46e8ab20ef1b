"""EWA: the truncated-Gaussian average of the texels inside the ellipse
(Heckbert's elliptical weighted average, mental ray's elliptical
projection filter), on the two levels around the minor radius's."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..ellipse import Ellipse, clamp_eccentricity, level_covariance, level_of, logical_not as _not
from .common import _LOG2_E, blend, exp2_clamped
from .tuning import _RECURRENCE_MAX_ALPHA, _UNROLL


class EwaLookup:
    """The EWA lookup and its per-level texel loop."""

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
