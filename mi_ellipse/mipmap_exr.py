"""Mip-mapped OpenEXR textures: a pyramid's levels read from, and written to,
one tiled EXR file (``MIPMAP_LEVELS``, as ``maketx`` and ``exrmaketiled`` write).

A studio's textures come as tiled, mip-mapped files; ``ellipse_bitmap`` uses
their levels instead of building its own (:func:`texture_levels`), and
``mi-ellipse maketx IN OUT.exr`` (:func:`write_mipmap` of
:func:`mi_ellipse.pyramid.build_levels`) writes one from any image, so a large
texture loads fast the second time.

Why the file layout is handled here: the OpenEXR Python package (3.x) reads
and writes level 0 only (``OpenEXR.File`` reads a tiled part through
``InputPart``, and writes level-0 tiles; a ``MIPMAP_LEVELS`` header written
through it leaves every other level's offsets at 0). Each level is therefore
handed to the library as a single-level tiled file held in memory: the file's
own header with ``dataWindow`` and ``tiles`` patched in place (same sizes),
that level's offset-table entries and its tile chunks, their level numbers set
to 0. The library still decodes every compression (ZIP, PIZ, DWA, ...); only
the chunk bookkeeping of the single-part tiled layout is done here
(``docs/OpenEXRFileLayout.rst`` of OpenEXR). Writing works the other way
round: each level is written by the library as a single-level tiled file and
the chunks are gathered under one ``MIPMAP_LEVELS`` header.

Level sizes: our pyramid halves with rounding up (:func:`level_sizes`), which
is OpenEXR's ``ROUND_UP``. ``maketx`` writes ``ROUND_DOWN``; for
power-of-two sizes (and any size whose halvings stay even) both agree and the
file's levels are used; otherwise the file's levels are skipped with a warning
and the pyramid is built from level 0 (``mi-ellipse maketx`` rewrites such a
file once). A mip-mapped file whose levels are not all there (tiles never
written, a truncated file) is an error.
"""
from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from .pyramid import check_levels, level_sizes

__all__ = ["MipmapError", "ExrLayout", "read_layout", "is_exr", "read_levels", "write_mipmap",
           "texture_levels", "file_level_sizes", "channel_types"]

_MAGIC = b"\x76\x2f\x31\x01"
_TILED, _LONG_NAMES, _DEEP, _MULTIPART = 0x200, 0x400, 0x800, 0x1000
# Level modes and rounding modes as stored in the ``tiledesc`` attribute's
# last byte: mode | rounding << 4.
ONE_LEVEL, MIPMAP_LEVELS, RIPMAP_LEVELS = 0, 1, 2
ROUND_DOWN, ROUND_UP = 0, 1
_CHUNK_HEAD = struct.Struct("<iiiii")  # tile x, tile y, level x, level y, data size


class MipmapError(ValueError):
    """A mip-mapped EXR that cannot be used (the message says why and what to do)."""


@dataclass
class ExrLayout:
    """Where things are in a single-part EXR file (``data`` is the whole file)."""
    data: bytes
    version: int                    # version field: format version | flags
    attrs: Dict[str, Tuple[str, int, int]]  # name -> (type, value offset, value size)
    header_end: int                 # offset just past the header's terminating 0 byte
    data_window: Tuple[int, int, int, int]  # xmin, ymin, xmax, ymax
    tiled: bool
    tile_size: Tuple[int, int] = (0, 0)
    level_mode: int = ONE_LEVEL
    rounding: int = ROUND_DOWN
    sizes: List[Tuple[int, int]] = field(default_factory=list)  # (w, h) per level
    tile_counts: List[Tuple[int, int]] = field(default_factory=list)  # (nx, ny) per level

    @property
    def width(self) -> int:
        return self.data_window[2] - self.data_window[0] + 1

    @property
    def height(self) -> int:
        return self.data_window[3] - self.data_window[1] + 1

    @property
    def offsets_at(self) -> int:
        return self.header_end

    def level_first_tile(self, level: int) -> int:
        return sum(nx * ny for nx, ny in self.tile_counts[:level])

    def offsets(self) -> np.ndarray:
        n = sum(nx * ny for nx, ny in self.tile_counts)
        return np.frombuffer(self.data, dtype="<u8", count=n, offset=self.offsets_at)


def is_exr(path) -> bool:
    """Whether ``path`` starts with the OpenEXR magic number."""
    try:
        with open(path, "rb") as f:
            return f.read(4) == _MAGIC
    except OSError:
        return False


def file_level_sizes(width: int, height: int, rounding: int) -> List[Tuple[int, int]]:
    """Sizes of a ``MIPMAP_LEVELS`` file's levels (OpenEXR's ``levelSize`` and
    ``numLevels`` for the given rounding mode)."""
    def log2(x):
        y, n = 0, x
        while n > 1:
            n >>= 1
            y += 1
        if rounding == ROUND_UP and (1 << y) < x:
            y += 1
        return y

    def size(n, level):
        s = n // (1 << level)
        if rounding == ROUND_UP and s * (1 << level) < n:
            s += 1
        return max(s, 1)

    count = log2(max(width, height)) + 1
    return [(size(width, l), size(height, l)) for l in range(count)]


def read_layout(data: bytes, name: str = "file") -> ExrLayout:
    """Parse the header of a single-part EXR (the bytes of the whole file)."""
    if data[:4] != _MAGIC:
        raise MipmapError(f"mipmap_exr: '{name}' is not an OpenEXR file")
    version, = struct.unpack_from("<I", data, 4)
    if version & _MULTIPART or version & _DEEP:
        raise MipmapError(f"mipmap_exr: '{name}' is a multi-part or deep EXR; only "
                          "single-part tiled images are read as mip maps")
    attrs, pos = {}, 8
    try:
        while data[pos] != 0:
            end = data.index(b"\0", pos)
            attr = data[pos:end].decode("latin-1")
            pos = end + 1
            end = data.index(b"\0", pos)
            typ = data[pos:end].decode("latin-1")
            pos = end + 1
            size, = struct.unpack_from("<i", data, pos)
            pos += 4
            attrs[attr] = (typ, pos, size)
            pos += size
    except (IndexError, ValueError, struct.error):
        raise MipmapError(f"mipmap_exr: '{name}': truncated or corrupt EXR header") from None
    if "dataWindow" not in attrs:
        raise MipmapError(f"mipmap_exr: '{name}': the EXR header has no dataWindow")
    dw = struct.unpack_from("<iiii", data, attrs["dataWindow"][1])
    layout = ExrLayout(data=data, version=version, attrs=attrs, header_end=pos + 1,
                       data_window=dw, tiled=bool(version & _TILED))
    if layout.tiled and "tiles" in attrs:
        tx, ty, mode = struct.unpack_from("<IIB", data, attrs["tiles"][1])
        layout.tile_size = (tx, ty)
        layout.level_mode, layout.rounding = mode & 0x0F, mode >> 4
        if layout.level_mode == MIPMAP_LEVELS:
            layout.sizes = file_level_sizes(layout.width, layout.height, layout.rounding)
        else:  # ONE_LEVEL (RIPMAP_LEVELS: only level (0, 0) is read here)
            layout.sizes = [(layout.width, layout.height)]
        layout.tile_counts = [(-(-w // tx), -(-h // ty)) for w, h in layout.sizes]
    return layout


def _level_file(layout: ExrLayout, level: int, name: str) -> bytes:
    """A single-level tiled EXR (bytes) holding level ``level`` of ``layout``."""
    data = memoryview(layout.data)
    n_bytes = len(data)
    w, h = layout.sizes[level]
    nx, ny = layout.tile_counts[level]
    first = layout.level_first_tile(level)
    offsets = layout.offsets()[first:first + nx * ny].astype(np.int64)
    header = bytearray(data[:layout.header_end])
    x0, y0 = layout.data_window[:2]
    struct.pack_into("<iiii", header, layout.attrs["dataWindow"][1], x0, y0, x0 + w - 1,
                     y0 + h - 1)
    struct.pack_into("<B", header, layout.attrs["tiles"][1] + 8,
                     ONE_LEVEL | layout.rounding << 4)
    if "chunkCount" in layout.attrs:
        struct.pack_into("<i", header, layout.attrs["chunkCount"][1], nx * ny)
    table_at = len(header)
    out = header + bytes(8 * nx * ny)
    starts = np.empty(nx * ny, dtype="<u8")
    for k, off in enumerate(offsets.tolist()):
        tx, ty = k % nx, k // nx
        ok = 0 < off <= n_bytes - _CHUNK_HEAD.size
        if ok:
            cx, cy, lx, ly, size = _CHUNK_HEAD.unpack_from(data, off)
            ok = (cx, cy, lx, ly) == (tx, ty, level, level) and \
                0 <= size <= n_bytes - off - _CHUNK_HEAD.size
        if not ok:
            raise MipmapError(
                f"mipmap_exr: '{name}' is missing mip level {level} ({w}x{h}) of "
                f"{len(layout.sizes)}: its tile ({tx}, {ty}) was never written or the file is "
                "truncated. Rewrite the file (e.g. `mi-ellipse maketx IN OUT.exr`) or give "
                "a single-level image")
        starts[k] = len(out)
        out += data[off:off + _CHUNK_HEAD.size + size]
        struct.pack_into("<ii", out, int(starts[k]) + 8, 0, 0)  # now level (0, 0)
    out[table_at:table_at + 8 * nx * ny] = starts.tobytes()
    return bytes(out)


def _pixels(file_bytes: bytes, name: str) -> np.ndarray:
    """(h, w, C) float32 texels of a single-level EXR: Y, or RGB (alpha dropped)."""
    import OpenEXR
    with OpenEXR.File(io.BytesIO(file_bytes)) as f:
        ch = {k: c.pixels for k, c in f.channels().items()}
    for key in ("RGB", "RGBA"):
        if key in ch:
            return np.asarray(ch[key][:, :, :3], dtype=np.float32)
    if "Y" in ch:
        return np.asarray(ch["Y"], dtype=np.float32)[:, :, None]
    raise MipmapError(f"mipmap_exr: '{name}' has channels {sorted(ch)}; mip-mapped textures "
                      "need R, G, B (A is ignored) or Y")


def read_levels(path, first: int = 0) -> Tuple[List[Optional[np.ndarray]], ExrLayout]:
    """All levels of a tiled EXR, level 0 first, as (h, w, C) float32 arrays
    (C = 3 for RGB[A], 1 for Y). A single-level file gives one level. Levels
    below ``first`` are neither checked nor decoded (None)."""
    path = str(path)
    with open(path, "rb") as f:
        data = f.read()
    layout = read_layout(data, path)
    if not layout.tiled:
        raise MipmapError(f"mipmap_exr: '{path}' is a scan-line EXR, not a tiled one")
    if layout.level_mode == RIPMAP_LEVELS:
        raise MipmapError(f"mipmap_exr: '{path}' is a RIPMAP_LEVELS file; only MIPMAP_LEVELS "
                          "files are read as pyramids")
    return _decode_levels(layout, path, first), layout


def _decode_levels(layout: ExrLayout, name: str, first: int) -> List[Optional[np.ndarray]]:
    return [_pixels(_level_file(layout, l, name), name) if l >= first else None
            for l in range(len(layout.sizes))]


def channel_types(layout: ExrLayout) -> Dict[str, int]:
    """Channel name -> OpenEXR pixel type (0 UINT, 1 HALF, 2 FLOAT) from the header."""
    typ, at, size = layout.attrs["channels"]
    data, out, pos = layout.data, {}, at
    while pos < at + size - 1 and data[pos] != 0:
        end = data.index(b"\0", pos)
        out[data[pos:end].decode("latin-1")], = struct.unpack_from("<i", data, end + 1)
        pos = end + 1 + 16  # pixel type, pLinear + 3 reserved bytes, x/y sampling
    return out


def write_mipmap(path, levels: Sequence[np.ndarray], tile_size: int = 64,
                 half: bool = False, compression: str = "zip",
                 metadata: Optional[Dict[str, str]] = None) -> Path:
    """Write ``levels`` ((h, w, C) arrays, C in {1, 3}, sizes of
    :func:`level_sizes`) as one tiled ``MIPMAP_LEVELS``/``ROUND_UP`` EXR.

    ``half`` stores float16 instead of float32 (lossy); ``compression`` is an
    OpenEXR compression name (``none``, ``zip``, ``zips``, ``piz``, ...).
    Written through a temporary name, so readers never see half a file.
    """
    import OpenEXR
    levels = [np.asarray(lv, dtype=np.float32) for lv in levels]
    levels = [lv[:, :, None] if lv.ndim == 2 else lv for lv in levels]
    H, W, C = levels[0].shape
    if C not in (1, 3):
        raise ValueError(f"write_mipmap(): levels need 1 or 3 channels, got {C}")
    check_levels(levels, W, H, C, "write_mipmap()")
    key = "NO" if compression.lower() == "none" else compression.upper()
    comp = getattr(OpenEXR, f"{key}_COMPRESSION", None)
    if comp is None:
        raise ValueError(f"write_mipmap(): unknown compression '{compression}'")
    dtype = np.float16 if half else np.float32

    def tiled(level):
        td = OpenEXR.TileDescription()
        td.xSize = td.ySize = int(tile_size)
        td.mode, td.roundingMode = OpenEXR.ONE_LEVEL, OpenEXR.ROUND_UP
        header = {"compression": comp, "type": OpenEXR.tiledimage, "tiles": td}
        for k, v in (metadata or {}).items():
            header[str(k)] = str(v)
        pix = np.ascontiguousarray(level, dtype=dtype)
        channels = {"RGB": pix} if C == 3 else {"Y": np.ascontiguousarray(pix[:, :, 0])}
        buf = io.BytesIO()
        with OpenEXR.File(header, channels) as f:
            f.write(buf)
        return buf.getvalue()

    # Every level is encoded once, by the library, as a single-level file of
    # the same settings; the header is level 0's with its level mode set to
    # MIPMAP_LEVELS (byte for byte what the library writes for that mode:
    # the reverse of _level_file's patch).
    chunks, header = [], None
    for l, lv in enumerate(levels):
        single = read_layout(tiled(lv), str(path))
        if header is None:
            header = bytearray(single.data[:single.header_end])
            struct.pack_into("<B", header, single.attrs["tiles"][1] + 8,
                             MIPMAP_LEVELS | ROUND_UP << 4)
        for k, off in enumerate(single.offsets()):
            cx, cy, _, _, size = _CHUNK_HEAD.unpack_from(single.data, int(off))
            body = single.data[int(off) + _CHUNK_HEAD.size:int(off) + _CHUNK_HEAD.size + size]
            chunks.append(_CHUNK_HEAD.pack(cx, cy, l, l, size) + body)
    sizes = read_layout(bytes(header), str(path)).sizes
    if sizes != level_sizes(W, H):
        raise AssertionError(f"write_mipmap(): level sizes {sizes} != {level_sizes(W, H)}")
    header = bytes(header)
    table_end = len(header) + 8 * len(chunks)
    starts = np.cumsum([0] + [len(c) for c in chunks[:-1]], dtype=np.int64) + table_end
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(header + starts.astype("<u8").tobytes() + b"".join(chunks))
    tmp.replace(path)
    return path


def texture_levels(path, texels: np.ndarray, name: str = "ellipse_bitmap",
                   warn=None, fmt: str = "auto") -> Optional[List[np.ndarray]]:
    """The pyramid levels stored in ``path`` for a texture whose level 0 was
    loaded as ``texels`` (by :func:`mi_ellipse.pyramid.load_texels`, with the
    plugin's ``format`` ``fmt``), or None when the pyramid should be built.

    None for anything but a single-part tiled ``MIPMAP_LEVELS`` EXR with R, G,
    B or Y channels; also (with a warning through ``warn``) when the file's
    level sizes are not ours (``ROUND_DOWN`` with odd sizes on the way) or
    ``fmt`` rounds the texels to a precision the file does not have. Level 0
    is ``texels`` itself (the loader read it already), the others come from
    the file. Raises :class:`MipmapError` for a mip-mapped file with missing
    levels.
    """
    # One open: the header decides from its first 64 KiB, the rest of the
    # file is read only for a mip map we use.
    try:
        f = open(path, "rb")
    except OSError:
        return None
    with f:
        head = f.read(1 << 16)
        if head[:4] != _MAGIC:
            return None
        try:
            layout = read_layout(head, str(path))
            types = channel_types(layout)
        except (MipmapError, KeyError, ValueError, struct.error):
            return None  # multi-part, deep, odd or huge header: the loader's level 0 only
        if not layout.tiled or layout.level_mode != MIPMAP_LEVELS:
            return None
        color = ["R", "G", "B"] if {"R", "G", "B"} <= set(types) else \
            ["Y"] if "Y" in types else []
        H, W = texels.shape[:2]
        if not color or len(color) != texels.shape[2] or layout.sizes[0] != (W, H):
            return None
        say = warn or (lambda message: None)
        ours = level_sizes(W, H)
        if layout.sizes != ours:
            mode = "ROUND_UP" if layout.rounding == ROUND_UP else "ROUND_DOWN"
            say(f"{name}: '{path}' has mip levels {layout.sizes[:4]}... ({mode}), not the "
                f"sizes ellipse_bitmap uses ({ours[:4]}..., halving rounded up); its levels "
                "are ignored and the pyramid is built from level 0 (write the file with "
                "`mi-ellipse maketx` to load it ready-made)")
            return None
        half = all(types[c] == 1 for c in color)
        if fmt == "uint8" or (fmt == "float16" and not half):
            say(f"{name}: parameter 'format' = \"{fmt}\" rounds the texels of '{path}'; the "
                "pyramid is built from them instead of taken from the file's levels")
            return None
        data = head + f.read()
    layout = read_layout(data, str(path))
    return [texels] + _decode_levels(layout, str(path), first=1)[1:]
