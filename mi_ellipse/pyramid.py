"""Texel loading and the mip pyramid.

Data flows one way: an image (file, ``mi.Bitmap`` or tensor) is decoded to
linear float texels exactly as Mitsuba's ``bitmap`` would see them, then
reduced into a pyramid of levels that all cover the same uv square [0, 1]^2,
and finally packed into one flat buffer (RGB padded to RGBA so that a texel is
one 4-wide packet gather) with a per-level offset table.

Two builds, one result: :func:`build_levels` (numpy; scalar variants,
ready-made levels, spectral coefficients) and :func:`pack_levels_jit` (Dr.Jit
gathers and sums; JIT variants), which keeps the automatic-differentiation
graph from the level-0 texels to every packed texel and is the faster one.

Why a fractional box filter: for a level of odd size ``n`` the next level has
``ceil(n / 2)`` texels, each covering ``n / ceil(n / 2)`` finer texels, so the
levels keep covering exactly [0, 1] (texel ``i`` of a ``w``-wide level is
centred at ``(i + 1/2) / w`` on every level) and no row or column is dropped or
duplicated. Each coarse texel is the area-weighted average of the finer texels
it covers, so the mean is preserved level to level; no wrap mode is involved
because the coverage never leaves the image.
"""
from __future__ import annotations

import functools
import math
import os

from typing import Optional

import numpy as np

from .registry import choice

FORMATS = ("auto", "variant", "float16", "uint8")

#: Rec. 709 luminance weights, as Mitsuba's ``luminance()``.
LUMINANCE = np.array([0.212671, 0.715160, 0.072169], dtype=np.float64)


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


class TexelSource(str):
    """A short description of where texels came from (a ``str``), with the
    resolved ``path`` of a file (None otherwise), the validated ``format``
    (what a mip-mapped EXR reader needs next, resolved once) and ``stored``,
    the storage Mitsuba's ``bitmap`` resolves it to for these texels
    (``uint8``, ``float16`` or ``variant``; see :func:`stored_format`)."""

    def __new__(cls, desc: str, path: Optional[str] = None, fmt: str = "auto",
                stored: str = "variant"):
        obj = str.__new__(cls, desc)
        obj.path, obj.format, obj.stored = path, fmt, stored
        return obj


def load_texels(props, name: str = "ellipse_bitmap"):
    """Read ``filename`` / ``bitmap`` / ``data`` from plugin properties.

    Returns ``(texels, source)``: a float32 array of shape (H, W, C), C in
    {1, 3}, in linear space unless ``raw``, and a :class:`TexelSource`.
    Raises ``ValueError`` naming the parameter on bad input.

    ``format`` is resolved as Mitsuba 3.9.1's ``bitmap`` resolves it, and
    the texels are the values ``bitmap`` stores, decoded to float32 (see
    :func:`_decode_bitmap`); a ``data`` tensor is kept as it is whatever
    ``format`` says, as ``bitmap`` keeps it.
    """
    import mitsuba as mi

    raw = bool(props.get("raw", False))
    if "format" in props and str(props["format"]) == "fp16":
        fmt = "float16"  # bitmap's older spelling, still accepted there
    else:
        fmt = choice(props, "format", "auto", FORMATS, name)
    if fmt == "uint8" and mi.is_spectral:
        # bitmap's check and wording (before any source is read).
        raise ValueError(
            f'{name}: format="uint8" is not supported in spectral variants (8-bit storage '
            f'cannot hold spectral upsampling coefficients). In spectral variants, parameter '
            f'\'format\' must be one of: "auto", "variant", or "float16".')

    sources = [k for k in ("filename", "bitmap", "data") if k in props]
    if len(sources) != 1:
        raise ValueError(
            f"{name}: exactly one of the parameters 'filename', 'bitmap' or 'data' "
            f"must be given (got {sources or 'none'})")
    source = sources[0]
    stored = "variant"  # a tensor is kept in the variant's floats

    if source == "data":
        try:
            data = np.array(props["data"].numpy(), dtype=np.float32)
        except Exception as e:  # pragma: no cover - depends on the tensor type
            raise ValueError(f"{name}: parameter 'data' must be a tensor: {e}") from e
        if data.ndim == 2:
            data = data[:, :, None]
        if data.ndim != 3 or data.shape[2] not in (1, 3):
            raise ValueError(
                f"{name}: parameter 'data' must be a tensor of shape (height, width, C) "
                f"with C = 1 or 3 channels, got shape {tuple(data.shape)}")
        texels = data  # Tensors are taken as linear values, as bitmap does.
        desc = f"tensor {data.shape[1]}x{data.shape[0]}"
    else:
        if source == "filename":
            fname = str(props["filename"])
            resolved = str(mi.file_resolver().resolve(fname))
            if not os.path.exists(resolved):
                # Mitsuba's wording (its FileStream's, which bitmap reports).
                raise ValueError(
                    f"{name}: parameter 'filename': \"{resolved}\": I/O error while "
                    f"attempting to open file: No such file or directory")
            try:
                bitmap = mi.Bitmap(resolved)
            except Exception as e:
                raise ValueError(
                    f"{name}: parameter 'filename': could not read \"{fname}\": {e}") from e
            desc = os.path.basename(fname)
        else:
            bitmap = props["bitmap"]
            if not isinstance(bitmap, mi.Bitmap):
                raise ValueError(f"{name}: parameter 'bitmap' must be a mitsuba.Bitmap")
            desc = "bitmap"
        stored = stored_format(bitmap, fmt)
        texels = _decode_bitmap(bitmap, raw, stored, name)

    if texels.shape[0] < 1 or texels.shape[1] < 1:
        raise ValueError(
            f"{name}: the texture must be at least 1x1 texels, got "
            f"{texels.shape[1]}x{texels.shape[0]}")
    if not np.all(np.isfinite(texels)):
        bad = int(np.count_nonzero(~np.isfinite(texels)))
        raise ValueError(
            f"{name}: the texture '{desc}' contains {bad} NaN or infinite values; "
            f"texels must be finite (replace them, e.g. with numpy.nan_to_num)")
    path = resolved if source == "filename" else None
    return (np.ascontiguousarray(texels, dtype=np.float32),
            TexelSource(desc, path, fmt, stored))


def stored_format(bitmap, fmt: str) -> str:
    """The storage ``bitmap`` resolves ``format`` to for this image:
    ``uint8``, ``float16`` or ``variant``. Under ``auto`` (outside spectral
    variants, which always store the variant's floats) the bytes per channel
    decide: 1 is uint8, 2 (16-bit PNG as well as half EXR) float16."""
    import mitsuba as mi

    if fmt != "auto":
        return fmt
    if mi.is_spectral:
        return "variant"
    per_channel = bitmap.bytes_per_pixel() // max(bitmap.channel_count(), 1)
    return {1: "uint8", 2: "float16"}.get(per_channel, "variant")


def _decode_bitmap(bitmap, raw: bool, stored: str, name: str):
    """Convert a ``mi.Bitmap`` to linear float32 Y or RGB texels, with the
    values Mitsuba's ``bitmap`` stores as ``stored`` (see
    :func:`stored_format`): one ``Bitmap.convert`` to the stored pixel and
    component format, as bitmap does (so rounding to 8 bits or half is
    bitmap's own, not a second rounding of float32), then 8-bit values
    decoded as its lookups decode them (``/ 255``, then sRGB to linear
    unless ``raw`` or linear data)."""
    import mitsuba as mi

    PF = mi.Bitmap.PixelFormat
    pf = bitmap.pixel_format()
    if pf in (PF.Y, PF.YA):
        target = PF.Y
    elif pf in (PF.RGB, PF.RGBA, PF.XYZ, PF.XYZA):
        target = PF.RGB
    else:
        raise ValueError(
            f"{name}: the image has pixel format {pf}; supported are Y[A], RGB[A] "
            f"and XYZ[A]")
    if raw:
        # Keep the stored values as they are (e.g. normal maps), as bitmap.
        bitmap.set_srgb_gamma(False)
    T = mi.Struct.Type
    component = {"uint8": T.UInt8, "float16": T.Float16}.get(stored, T.Float32)
    # 8-bit storage keeps sRGB-encoded bytes (decoded per texel on lookup);
    # float storage is linearised here.
    srgb = stored == "uint8" and bitmap.srgb_gamma()
    converted = bitmap.convert(target, component, srgb)
    texels = np.array(converted, copy=True)
    if texels.ndim == 2:
        texels = texels[:, :, None]
    if stored == "uint8":
        texels = texels.astype(np.float32) * np.float32(1 / 255)
        if srgb:
            texels = srgb_to_linear(texels)
    return texels.astype(np.float32)


def level_sizes(width: int, height: int):
    """Sizes (w, h) of all levels, from (width, height) down to 1x1."""
    sizes = [(width, height)]
    while sizes[-1] != (1, 1):
        w, h = sizes[-1]
        sizes.append(((w + 1) // 2, (h + 1) // 2))
    return sizes


def check_levels(levels, width: int, height: int, channels: int, who: str) -> None:
    """Raise ValueError (message starting with ``who``) unless ``levels``
    ((h, w, C) arrays, level 0 first) have the sizes :func:`level_sizes` and
    ``channels`` channels each."""
    expected = level_sizes(width, height)
    got = [(lv.shape[1], lv.shape[0]) for lv in levels]
    if got != expected or any(lv.shape[2] != channels for lv in levels):
        raise ValueError(f"{who}: levels must have sizes {expected} and {channels} "
                         f"channel(s), got {got}")


@functools.lru_cache(maxsize=128)
def _box_taps(n_fine: int, n_coarse: int):
    """The fractional box filter from ``n_fine`` to ``n_coarse`` texels as
    taps: coarse texel i averages the finer texels covered by [i, i+1) *
    n_fine / n_coarse, weighted by overlap. Fine indices and weights, both
    (n_coarse, k), k <= 3 (a coarse texel spans at most two finer ones),
    zero-weight padding. (A dense matrix would cost O(n^3): 38 s for a 2048^2
    texture, ~40 min for 8192^2; the taps O(n^2).)
    Cached per size (the pyramid is rebuilt at every optimisation step);
    callers must not modify the arrays."""
    scale = n_fine / n_coarse
    rows = []
    for i in range(n_coarse):
        lo, hi = i * scale, (i + 1) * scale
        rows.append([(j, (min(hi, j + 1) - max(lo, j)) / scale)
                     for j in range(int(math.floor(lo)), min(n_fine, int(math.ceil(hi))))])
    k = max(len(r) for r in rows)
    idx = np.zeros((n_coarse, k), dtype=np.int64)
    wgt = np.zeros((n_coarse, k), dtype=np.float64)
    for i, r in enumerate(rows):
        for t, (j, v) in enumerate(r):
            idx[i, t], wgt[i, t] = j, v
    return idx, wgt


def downsample(level: np.ndarray, w: int, h: int) -> np.ndarray:
    """Reduce a (H, W, C) level to (h, w, C) with the fractional box filter."""
    H, W, _ = level.shape
    x = np.asarray(level, dtype=np.float64)  # (no copy of a float64 level)
    if W != w:
        idx, wgt = _box_taps(W, w)
        x = sum(x[:, idx[:, t], :] * wgt[None, :, t, None] for t in range(idx.shape[1]))
    if H != h:
        idx, wgt = _box_taps(H, h)
        x = sum(x[idx[:, t], :, :] * wgt[:, t, None, None] for t in range(idx.shape[1]))
    return x


def build_levels(texels: np.ndarray):
    """All pyramid levels of ``texels`` (H, W, C), level 0 unchanged."""
    H, W, _ = texels.shape
    levels = [texels.astype(np.float32)]
    current = texels.astype(np.float64)
    for w, h in level_sizes(W, H)[1:]:
        current = downsample(current, w, h)
        levels.append(current.astype(np.float32))
    return levels


def _reduce_axis_jit(src, width, height, n_out, axis):
    """One separable pass of :func:`downsample` in Dr.Jit: reduce the
    (height, width) texels ``src`` to ``n_out`` along ``axis`` ("x" or "y")
    with the taps of :func:`_box_taps`, gathered and summed in the order
    numpy sums them. Sizes are opaque, so a new size does not recompile."""
    import drjit as dr
    import mitsuba as mi

    UInt32, Float64 = mi.UInt32, dr.float64_array_t(mi.Float)
    texel64 = dr.float64_array_t(type(src))
    w_out, h_out = (n_out, height) if axis == "x" else (width, n_out)
    n_in = width if axis == "x" else height
    idx, _ = _box_taps(n_in, n_out)
    o = dr.arange(UInt32, w_out * h_out)
    y = o // dr.opaque(UInt32, w_out)
    x = o - y * dr.opaque(UInt32, w_out)
    coord = x if axis == "x" else y
    # The taps of _box_taps computed per coarse texel with its float64
    # arithmetic (the same values bit for bit), not uploaded from numpy: a
    # rebuild inside dr.freeze (a frozen optimisation step) cannot copy host
    # memory. Tap t of coarse texel i is fine texel floor(i s) + t, weighted
    # by its overlap with [i s, (i + 1) s) over s; past the row's taps 0.
    scale = n_in / n_out
    i = Float64(coord)
    lo, hi = i * scale, (i + 1.0) * scale
    first = dr.floor(lo)
    acc = None
    for t in range(idx.shape[1]):
        jf = first + float(t)
        valid = (jf < hi) & (jf < float(n_in))
        j = dr.select(valid, UInt32(jf), 0)
        weight = dr.select(valid, (dr.minimum(hi, jf + 1.0) - dr.maximum(lo, jf)) / scale, 0.0)
        index = (y * dr.opaque(UInt32, width) + j) if axis == "x" else \
            (j * dr.opaque(UInt32, width) + x)
        term = texel64(dr.gather(type(src), src, index)) * weight
        acc = term if acc is None else acc + term
    return acc


def pack_levels_jit(level0, width: int, height: int, channels: int):
    """Dr.Jit twin of :func:`build_levels` + :class:`Pyramid` packing.

    ``level0`` is the flat (height, width, channels) float32 texel array of
    the active variant (e.g. a ``TensorXf``'s ``.array``, possibly tracked by
    automatic differentiation). Returns the flat packed buffer (RGB padded to
    RGBA) built with gathers and sums only, so that gradients flow from any
    lookup back to ``level0``. Coarse levels are reduced in float64 from the
    float64 level below, as the numpy build does: the buffers are identical
    (checked bit for bit). About 20x faster than the numpy build (4096^2 RGB:
    0.2 s against 4.4 s on 2 cores)."""
    import drjit as dr
    import mitsuba as mi

    Float = mi.Float
    texel = Float if channels == 1 else mi.Vector3f
    source = dr.unravel(texel, level0) if channels == 3 else Float(level0)
    parts = [source]
    current, (w, h) = source, (width, height)
    for w_next, h_next in level_sizes(width, height)[1:]:
        if w_next != w:
            current = _reduce_axis_jit(current, w, h, w_next, "x")
        if h_next != h:
            current = _reduce_axis_jit(current, w_next, h, h_next, "y")
        dr.eval(current)  # the next level gathers from it
        parts.append(texel(current))
        w, h = w_next, h_next
    if channels == 3:
        parts = [dr.ravel(mi.Vector4f(p.x, p.y, p.z, 0.0)) for p in parts]
    flat = dr.concat(parts) if len(parts) > 1 else Float(parts[0])
    dr.eval(flat)
    return flat


class Pyramid:
    """Pyramid levels packed into one flat buffer for fast gathers.

    ``channels`` is the stored texel width (1, or 4 for RGB padded to RGBA,
    so one texel is one aligned 4-wide packet). ``offsets[l]`` is the index
    of level ``l``'s first texel (in texels, not floats).

    ``flat_jit`` is the Dr.Jit buffer of a pyramid built by
    :func:`pack_levels_jit` (JIT variants), else None; ``levels`` and
    ``flat`` are then numpy copies made from it on first use.
    """

    def __init__(self, texels: np.ndarray, levels=None, flat_jit=None):
        """Build the pyramid of ``texels``, or take ready-made ``levels``
        (level 0 first, sizes as :func:`level_sizes`), e.g. from a file, or
        the packed buffer ``flat_jit`` made by :func:`pack_levels_jit`."""
        self.height, self.width, self.source_channels = texels.shape
        self.channels = 1 if self.source_channels == 1 else 4
        self.flat_jit = flat_jit
        self.sizes = level_sizes(self.width, self.height)
        self._set_offsets()
        if flat_jit is not None:
            self._levels, self._flat = None, None
            return
        if levels is None:
            levels = build_levels(texels)
        check_levels(levels, self.width, self.height, self.source_channels, "Pyramid")
        self._levels = [np.asarray(lv, dtype=np.float32) for lv in levels]
        flat = np.zeros((self._counts.sum(), self.channels), dtype=np.float32)
        for lv, off in zip(self._levels, self.offsets):
            n = lv.shape[0] * lv.shape[1]
            flat[off:off + n, :self.source_channels] = lv.reshape(n, -1)
        self._flat = flat.reshape(-1)

    def _set_offsets(self):
        self._counts = np.array([w * h for w, h in self.sizes], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self._counts)[:-1]]).astype(np.int64)

    @property
    def flat(self) -> np.ndarray:
        if self._flat is None:
            self._flat = np.array(self.flat_jit.numpy(), dtype=np.float32)
        return self._flat

    @property
    def levels(self):
        if self._levels is None:
            flat = self.flat.reshape(-1, self.channels)
            self._levels = [
                flat[off:off + w * h, :self.source_channels].reshape(h, w, -1).copy()
                for (w, h), off in zip(self.sizes, self.offsets)]
        return self._levels

    @property
    def level_count(self) -> int:
        return len(self.sizes)

    def mean(self) -> np.ndarray:
        """Mean texel (the 1x1 top level), per source channel."""
        return self.levels[-1].reshape(-1).astype(np.float64)
