"""Nearest, bilinear (both exactly as Mitsuba's ``bitmap``) and trilinear."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..ellipse import level_of
from .common import blend


class BilinearLookups:
    """Point lookups of a level, and trilinear between two."""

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
