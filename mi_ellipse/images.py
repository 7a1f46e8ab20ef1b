"""Image files: linear float EXR through the OpenEXR package, 8-bit sRGB PNG.

Images are numpy float32 arrays (height, width, 3) of linear radiance.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Dict, Mapping, Optional, Tuple

import numpy as np

__all__ = ["linear_to_srgb", "to_png8", "write_exr", "read_exr", "write_png", "write_image"]


def linear_to_srgb(img: np.ndarray) -> np.ndarray:
    """The sRGB transfer function of linear values, clipped to [0, 1]."""
    x = np.clip(np.asarray(img, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def to_png8(img: np.ndarray) -> np.ndarray:
    """Linear float image → uint8 sRGB (what a person looks at)."""
    return np.round(linear_to_srgb(img) * 255).astype(np.uint8)


def temporary_name(path: Path) -> Path:
    """A hidden name beside ``path`` for writing it (then ``replace`` onto
    it): a reader never sees half a file, and the process id in it keeps two
    writers of the same file (parallel test workers) off each other's."""
    path = Path(path)
    return path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")


def write_exr(path: Path, layers: Mapping[str, np.ndarray],
              metadata: Optional[Mapping[str, str]] = None) -> Path:
    """Write float32 layers (name → (H, W, 3)) to one ZIP-compressed EXR.

    A layer named ``RGB`` becomes the plain R, G, B channels; any other name
    ``N`` becomes ``N.R``, ``N.G``, ``N.B``. ``metadata`` goes into the header
    as strings. Written through a temporary name, so readers never see half a file.
    """
    import OpenEXR
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for k, v in (metadata or {}).items():
        header[str(k)] = str(v)
    channels = {name: np.ascontiguousarray(a, dtype=np.float32) for name, a in layers.items()}
    tmp = temporary_name(path.with_suffix(".exr"))
    with OpenEXR.File(header, channels) as f:
        f.write(str(tmp))
    tmp.replace(path)
    return path


def read_exr(path: Path) -> Tuple[Dict[str, np.ndarray], Dict[str, object]]:
    """Read an EXR written by :func:`write_exr`: (name → float32 (H, W, 3), header)."""
    import OpenEXR
    with OpenEXR.File(str(path)) as f:
        layers = {name: np.array(ch.pixels, dtype=np.float32) for name, ch in f.channels().items()}
        header = dict(f.header())
    return layers, header


def write_png(path: Path, img: np.ndarray) -> Path:
    """Write a linear float image (or a uint8 sRGB one) as an 8-bit sRGB PNG."""
    import mitsuba as mi
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = img if img.dtype == np.uint8 else to_png8(img)
    mi.Bitmap(np.ascontiguousarray(data), mi.Bitmap.PixelFormat.RGB).write(str(path))
    return path


def write_image(path: Path, img: np.ndarray) -> Path:
    """``.exr`` (linear float) or ``.png`` (sRGB 8-bit) by the file's suffix."""
    suffix = Path(path).suffix.lower()
    if suffix == ".exr":
        return write_exr(path, {"RGB": img})
    if suffix == ".png":
        return write_png(path, img)
    raise ValueError(f"write_image(): unsupported output '{path}'; use a .exr or .png file name")
