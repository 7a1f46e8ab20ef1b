"""The film-matched kernel lookup (``kernel=film``): the level chosen from
the clamped minor radius of a stratum, two levels blended near their
midpoint, magnification (bilinear, or the box's Gauss points) where the
texels are large against the strata."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..ellipse import Ellipse, clamp_eccentricity, clamped_maps, ellipse_axes, level_of, \
    logical_not as _not
from ..film_kernel import BLUR_MAX
from .common import blend
from .tuning import _BOX_MAGNIFY, _FILM_BLEND, _MAGNIFY_BLEND, _MAGNIFY_BLEND_ALIGNED


class FilmLookup:
    """The film kernel's lookup (its per-level sums: :class:`FilmLevel`; the
    box's magnification: :class:`BoxMagnify`)."""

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
        plan = self._film_plan(a, b, kernel, params, active)
        valid, huge, ua, ub, fwd, inv, lvl, l0, t, run, magnify, at_top, partly, to_bilinear = plan
        top, top_u = self.top, self.top_u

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
        if kernel.is_box:
            magnified, touched = self.box_magnifier(ua, ub, valid)
        else:
            magnified, touched = self.bilinear, 4   # (texels a magnified lookup reads)
        value = self.branch(some, lambda uv, v, w: blend(v, magnified(uv, some), w),
                            lambda uv, v, w: v,
                            (uv, value, dr.select(magnify, 1.0, to_bilinear)))
        value = dr.select(at_top, self.coarsest(at_top), value)
        level = dr.select(run, lvl, dr.select(at_top, top, 0.0))
        count = dr.select(run, count + dr.select(partly, 4, 0), dr.select(magnify, touched, 1))
        return value, level, count

    def _film_plan(self, a, b, kernel, params, active):
        """What a film lookup does, per lane: its map [a b] (level-0 texels
        per stratum) validated and clamped, the level, and which lanes sum
        levels (``run``), magnify, go partly bilinear or take the mean."""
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
        top = self.top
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

        return (valid, huge, ua, ub, fwd, inv, lvl, l0, t, run, magnify, at_top, partly,
                to_bilinear)
