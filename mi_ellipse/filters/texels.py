"""Texel access shared by every lookup: the packed pyramid as Dr.Jit (or
numpy, in scalar variants) arrays, per-level tables, wrap modes, gathers,
the symbolic branch, the two-level blend and the span loop that EWA and
the film kernel visit texels with."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .common import _FAR_TEXELS, _SUM_LOOP, _UV_REDUCE, _is_jit, blend


class Texels:
    """The Dr.Jit copy of a :class:`~mi_ellipse.pyramid.Pyramid` and the
    operations on its texels (see :class:`mi_ellipse.filters.Lookups`)."""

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

    def coarsest(self, active):
        """The single texel of the 1x1 top level: the texture's mean."""
        return self.gather(mi.Float(0.0), mi.Float(0.0), 1.0, self.top_offset, active)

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
