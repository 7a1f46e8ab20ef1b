"""Importance sampling of textured emitters, as Mitsuba 3.9.1's ``bitmap``.

An ``area`` emitter whose radiance varies over the surface (and a
``projector``) asks its texture for ``sample_position`` / ``pdf_position``
(uv in proportion to the texture) and ``sample_spectrum``. ``bitmap``
(``src/textures/bitmap.cpp``) samples a texel from a
``DiscreteDistribution2D`` over one value per level-0 texel, then a position
in it: uniform in the texel for ``nearest``, a tent around the texel centre
for ``bilinear`` (the mixture of tents is the bilinear interpolant of the
texel values), folded back into [0, 1] at the edges as its wrap mode says.
The density it reports is that of the reconstruction: the texel's value
(``nearest``) or the bilinear interpolant of the texels' (``bilinear``), as
the texture itself reconstructs them. This module does the same with
``mi.warp.square_to_tent`` and the discrete distribution of Mitsuba's
``DiscreteDistribution2D``, so that the same samples land at the same
positions with the same pdfs: in scalar variants that very class; in JIT
variants the same construction and search in Dr.Jit (:func:`jit_tables`,
:func:`_jit_pick`), whose tables are plain JIT arrays that a plugin keeps as
its own attributes and can rebuild on the device from new texels (what
``dr.freeze`` needs: it finds its inputs on the plugin objects, and it cannot
record host copies, which ``mi.DiscreteDistribution2D``'s constructor makes).

What bitmap does that we keep on purpose: ``to_uv`` is not applied (the
emitter's uv are the shape's, the distribution is over the stored texels),
the pdf of a sampled position is recomputed by ``pdf_position`` (not the
discrete pick's), and the distribution is built on first use and rebuilt
with the texels once it exists.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


def texel_weights(texels: np.ndarray, spectral_coefficients: bool) -> np.ndarray:
    """(H, W) float32: the value per texel the distribution is proportional
    to, bitmap's choice: the texel itself (1 channel), ``mi.luminance`` of it
    (RGB), or ``mi.srgb_model_mean`` of its sRGB-model coefficients (spectral
    variants, ``raw=false``, where bitmap stores those coefficients)."""
    texels = np.asarray(texels, dtype=np.float32)
    h, w, channels = texels.shape
    if channels == 1:
        return np.ascontiguousarray(texels[:, :, 0])
    rgb = texels.reshape(-1, 3)
    if spectral_coefficients:
        rgb = np.array([mi.srgb_model_fetch(mi.ScalarColor3f(*(float(v) for v in c)))
                        for c in rgb], dtype=np.float32).reshape(-1, 3)
        reduce = mi.srgb_model_mean
    else:
        reduce = mi.luminance
    return _per_color(reduce, rgb).reshape(h, w)


def _per_color(fn, rgb):
    """fn (a Mitsuba function of a Color3f) of each row of ``rgb``, float32.
    Mitsuba's own functions, so that the float32 rounding is bitmap's (its
    scalar build contracts multiply-adds: a numpy formula was 2e-7 off,
    which the CDF's differences amplify)."""
    if not dr.is_jit_v(mi.Float):
        return np.array([fn(mi.ScalarColor3f(*(float(v) for v in c))) for c in rgb],
                        dtype=np.float32)
    # Built lazily, possibly while a call is traced: evaluated outside the
    # symbolic scope (as bitmap's init_distr does); element-wise only.
    with dr.scoped_set_flag(dr.JitFlag.SymbolicScope, False):
        value = fn(mi.Color3f(rgb[:, 0], rgb[:, 1], rgb[:, 2]))
        return np.array(value.numpy(), dtype=np.float32)


def device_weights(data_array, channels: int):
    """JIT variants: bitmap's texel weights computed on the device from the
    flat (H W C) texel array (detached): the texel (1 channel) or
    ``mi.luminance`` of it (RGB, as bitmap's JIT build gathers it). Not
    while a call is traced (see :func:`jit_tables`)."""
    with dr.scoped_set_flag(dr.JitFlag.SymbolicScope, False):
        values = mi.Float(dr.detach(data_array))
        if channels == 3:
            n = dr.width(values) // 3
            values = mi.luminance(dr.gather(mi.Color3f, values, dr.arange(mi.UInt32, n)))
        dr.eval(values)
    return values


def build_distribution(weights, width: int, height: int):
    """The discrete distribution over texel weights, row by row as bitmap
    builds it. Scalar variants: ``mi.DiscreteDistribution2D`` of the (H, W)
    numpy ``weights``. JIT variants: the tuple of :func:`jit_tables`, summed
    on the host from numpy ``weights`` (exactly that class's sums) or on the
    device from a ``mi.Float``. Not checked, as bitmap: an all-black
    texture gives NaN pdfs, which Mitsuba's emitters weigh as zero."""
    if not dr.is_jit_v(mi.Float):
        return mi.DiscreteDistribution2D(np.ascontiguousarray(weights, dtype=np.float32)
                                         .reshape(height, width))
    if not isinstance(weights, np.ndarray):
        return jit_tables(weights, width, height)
    w = np.asarray(weights, dtype=np.float64).reshape(height, width)
    cond = np.cumsum(w, axis=1)                 # double sums, sequential
    marg = np.cumsum(cond[:, -1])
    total = float(marg[-1])
    with dr.scoped_set_flag(dr.JitFlag.SymbolicScope, False):  # (see jit_tables)
        tables = (mi.Float(cond.ravel().astype(np.float32)), mi.Float(marg.astype(np.float32)),
                  dr.opaque(mi.Float, 1.0 / total), dr.opaque(mi.Float, total))
        dr.eval(*tables)
    return tables


def distribution_of(texture):
    """The emitter sampling distribution of an ``ellipse_bitmap`` (built
    from its texels as ``bitmap`` builds its own; in JIT variants on the
    device, from ``data``, which also works inside dr.freeze)."""
    tracing = dr.flag(dr.JitFlag.SymbolicScope)
    if dr.is_jit_v(mi.Float) and not texture._coefficients and not tracing:
        weights = device_weights(texture.data.array, texture.channels)
    elif dr.flag(dr.JitFlag.FreezingScope):
        # (The host copy below would abort the process there.)
        raise RuntimeError(
            "sample_position(): ellipse_bitmap builds its emitter sampling "
            "distribution on first use, which cannot happen while dr.freeze "
            "records: render once without dr.freeze first (as for bitmap)")
    else:
        with dr.scoped_set_flag(dr.JitFlag.SymbolicScope, False):
            texels = texture.texels
        weights = texel_weights(texels, texture._coefficients)
    return build_distribution(
        weights, texture.pyramid.width, texture.pyramid.height)


def jit_tables(values, width: int, height: int):
    """(conditional CDF per row (H W), marginal CDF (H), 1 / total, total):
    ``DiscreteDistribution2D``'s tables (sums in double, stored as float32)
    computed with Dr.Jit, so without host copies (recordable by
    ``dr.freeze``). Evaluated at once, outside any symbolic scope. Not while
    a call is traced: gathers there take the call's mask (build from numpy
    weights then, as :func:`build_distribution` does)."""
    with dr.scoped_set_flag(dr.JitFlag.SymbolicScope, False):
        v = mi.Float64(values)
        cond = dr.block_prefix_sum(v, width, exclusive=False)
        marg = dr.cumsum(dr.block_sum(v, width))
        total = dr.gather(mi.Float64, marg, height - 1)
        tables = (mi.Float(cond), mi.Float(marg), mi.Float(1.0 / total), mi.Float(total))
        dr.eval(*tables)
    return tables


def _jit_pick(tables, width, height, sample, active):
    """``DiscreteDistribution2D.sample`` on :func:`jit_tables`: (texel,
    its probability, the sample re-uniformised within it)."""
    cond, marg, norm, inv_norm = tables
    sample = dr.clip(sample, dr.smallest(mi.Float), dr.one_minus_epsilon(mi.Float))
    sx, sy = sample.x, sample.y * inv_norm
    row = mi.UInt32(dr.binary_search(
        0, height - 1, lambda i: dr.gather(mi.Float, marg, mi.UInt32(i), active) < sy))
    offset = row * width
    sx = sx * dr.gather(mi.Float, cond, offset + (width - 1), active)
    col = mi.UInt32(dr.binary_search(
        0, width - 1, lambda i: dr.gather(mi.Float, cond, mi.UInt32(i) + offset, active) < sx))
    col0 = dr.gather(mi.Float, cond, offset + col - 1, active & (col > 0))
    col1 = dr.gather(mi.Float, cond, offset + col, active)
    row0 = dr.gather(mi.Float, marg, row - 1, active & (row > 0))
    row1 = dr.gather(mi.Float, marg, row, active)
    sx, sy = sx - col0, sy - row0
    sx = dr.select(col1 != col0, sx / (col1 - col0), sx)
    sy = dr.select(row1 != row0, sy / (row1 - row0), sy)
    return mi.Point2u(col, row), (col1 - col0) * norm, mi.Point2f(sx, sy)


def _pick(distr, width, height, sample, active):
    if isinstance(distr, tuple):
        return _jit_pick(distr, width, height, sample, active)
    return distr.sample(sample, active)


def _probability(distr, width, x, y, active):
    """Probability of texel (x, y) (UInt32, in range):
    ``DiscreteDistribution2D.pdf``."""
    if not isinstance(distr, tuple):
        return distr.pdf(mi.Point2u(x, y), active)
    cond, _, norm, _ = distr
    index = x + y * width
    value = (dr.gather(mi.Float, cond, index, active)
             - dr.gather(mi.Float, cond, index - 1, active & (x > 0)))
    return value * norm


def wrap_texel(i, n: int, wrap_mode: str):
    """Integer texel coordinate ``i`` (Int32) wrapped into [0, n), as
    Dr.Jit's ``Texture::wrap`` (what bitmap's pdf uses)."""
    if wrap_mode == "clamp":
        return dr.clip(i, 0, n - 1)
    period = n if wrap_mode == "repeat" else 2 * n
    q = type(i)(dr.floor(mi.Float(i) * (1.0 / period)))
    m = i - q * period
    m = dr.select(m < 0, m + period, m)          # float rounding of the quotient
    m = dr.select(m >= period, m - period, m)
    if wrap_mode == "mirror":
        m = dr.select(m < n, m, 2 * n - 1 - m)
    return m


def _floor_int(q):
    """floor(q) as Int32 (x, y); NaN/inf (and |q| > 2^24) made finite first,
    as a float->int conversion of those is undefined (INT_MIN in JIT code,
    an exception in scalar variants)."""
    q = dr.clip(dr.select(dr.isfinite(q), q, 0.0), -16777216.0, 16777216.0)
    return mi.Int32(dr.floor(q.x)), mi.Int32(dr.floor(q.y))


def _texel_pdf(distr, x, y, width, height, wrap_mode, active):
    xw, yw = wrap_texel(x, width, wrap_mode), wrap_texel(y, height, wrap_mode)
    return _probability(distr, width, mi.UInt32(xw), mi.UInt32(yw), active)


def pdf_position(distr, width: int, height: int, bilinear: bool, wrap_mode: str, p,
                 active=True):
    """Density in uv of :func:`sample_position`: the texel's probability
    times W H (``nearest``), or the bilinear interpolant of those."""
    area = float(width * height)
    res = mi.ScalarVector2f(width, height)
    if not bilinear:
        x, y = _floor_int(p * res)
        return _texel_pdf(distr, x, y, width, height, wrap_mode, active) * area
    q = dr.fma(p, res, -0.5)
    x, y = _floor_int(q)
    w1 = q - mi.Point2f(mi.Float(x), mi.Float(y))
    w0 = 1.0 - w1
    v00 = _texel_pdf(distr, x, y, width, height, wrap_mode, active)
    v10 = _texel_pdf(distr, x + 1, y, width, height, wrap_mode, active)
    v01 = _texel_pdf(distr, x, y + 1, width, height, wrap_mode, active)
    v11 = _texel_pdf(distr, x + 1, y + 1, width, height, wrap_mode, active)
    v0 = dr.fma(w0.x, v00, w1.x * v10)
    v1 = dr.fma(w0.x, v01, w1.x * v11)
    return dr.fma(w0.y, v0, w1.y * v1) * area


def sample_position(distr, width: int, height: int, bilinear: bool, wrap_mode: str,
                    sample, active=True):
    """(uv, pdf): pick a texel from ``distr``, then a position uniform in it
    (``nearest``) or in a tent around its centre (``bilinear``), folded back
    into [0, 1] (periodically for ``repeat``, mirrored otherwise)."""
    pos, _, rest = _pick(distr, width, height, sample, active)
    inv_res = mi.ScalarVector2f(1.0 / width, 1.0 / height)
    if not bilinear:
        uv = (mi.Point2f(pos) + rest) * inv_res
    else:
        uv = (mi.Point2f(pos) + 0.5 + mi.warp.square_to_tent(rest)) * inv_res
        if wrap_mode == "repeat":
            uv = dr.select(uv < 0.0, uv + 1.0, uv)
            uv = dr.select(uv > 1.0, uv - 1.0, uv)
        else:
            # Only one row/column beyond the edge is reached: clamp and
            # mirror fold alike (as bitmap).
            uv = dr.select(uv < 0.0, -uv, uv)
            uv = dr.select(uv > 1.0, 2.0 - uv, uv)
    # bitmap reports the reconstruction's density at the sampled position.
    return uv, pdf_position(distr, width, height, bilinear, wrap_mode, uv)


def sample_spectrum(texture, si, sample, active=True):
    """bitmap's ``sample_spectrum``: in spectral variants wavelengths uniform
    over Mitsuba's CIE range, weighted by the texture's value times the
    range; elsewhere no wavelengths and the value itself."""
    if mi.is_spectral:
        si = mi.SurfaceInteraction3f(si)
        span = float(mi.MI_CIE_MAX - mi.MI_CIE_MIN)
        si.wavelengths = float(mi.MI_CIE_MIN) + span * sample
        return si.wavelengths, texture.eval(si, active) * span
    return dr.zeros(type(si.wavelengths)), texture.eval(si, active)
