"""The box film's magnification: where texels are large against the
strata, the mean of the bilinear interpolant at the stratum's n x n
Gauss-Legendre points (the box integral of a bilinear patch)."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..ellipse import logical_not as _not
from .common import _SUM_LOOP, _gauss_legendre, _is_jit
from .tuning import _BOX_GAUSS


class BoxMagnify:
    """A magnified box-film lookup (see :meth:`box_magnifier`)."""

    def box_magnifier(self, ua, ub, valid):
        """``magnified(uv, active)`` for the map [ua ub] (level-0 texels per
        stratum; ``valid`` lanes), and the texels it reads."""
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
        return magnified, touched
