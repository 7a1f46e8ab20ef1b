"""Image-diff assertions for tests of renders (yours and ours).

:func:`assert_images_close` compares a render with a reference under an RMSE
and/or a FLIP bound and, when it fails, says which bound failed by how much and
(given ``out_dir``) writes pictures to look at: the two images side by side,
a heat map of the error and the FLIP map. In pytest, the fixture
:func:`images_close` is the same function with ``out_dir`` set to the test's
``tmp_path``; make it available with one line in your ``conftest.py`` (or test
module)::

    from mi_ellipse.testing import images_close  # noqa: F401  (a pytest fixture)

    def test_my_render(images_close):
        image = mi.render(mi.load_file("my_scene.xml"), spp=64)
        images_close(image, "reference.exr", rmse=0.01, flip=0.05)

Images are linear radiance: numpy arrays (H, W) or (H, W, C), ``mi.Bitmap``,
``mi.TensorXf`` (what ``mi.render`` returns) or the path of an image file
``mi.Bitmap`` reads (EXR, PNG, ...). 8-bit sRGB data (a PNG) is decoded to
linear values first, as Mitsuba's ``bitmap`` does.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Dict, Optional

import numpy as np

from .pictures import error_maps, side_by_side
from .images import write_exr
from .metrics import flip_map
from .metrics import rmse as rmse_of

__all__ = ["assert_images_close", "as_image"]  # and images_close, where pytest is installed


def as_image(image, what: str = "image") -> np.ndarray:
    """``image`` as a float64 array (H, W, C) of linear values.

    Accepts a numpy array (H, W) or (H, W, C), an ``mi.Bitmap``, an
    ``mi.TensorXf`` (any Dr.Jit tensor) or a path (``str``/``os.PathLike``) of
    an image ``mi.Bitmap`` reads. Integer sRGB data are decoded to linear
    floats. ``what`` names the argument in error messages.
    """
    import mitsuba as mi
    if isinstance(image, (str, os.PathLike)):
        path = Path(image)
        if not path.is_file():
            raise ValueError(f"assert_images_close(): {what} file not found: '{path}'")
        try:
            image = mi.Bitmap(str(path))
        except Exception as e:  # noqa: BLE001 - Mitsuba raises RuntimeError subclasses
            raise ValueError(f"assert_images_close(): cannot read {what} '{path}': {e}") from None
    if isinstance(image, mi.Bitmap):
        # Same channels, float32, linear (a no-op for float data without gamma).
        image = image.convert(image.pixel_format(), mi.Struct.Type.Float32, srgb_gamma=False)
        array = np.array(image, dtype=np.float64)
    elif isinstance(image, np.ndarray):
        array = np.asarray(image, dtype=np.float64)
    elif type(image).__module__.startswith("drjit") and hasattr(image, "shape"):
        array = np.array(image, dtype=np.float64)
    else:
        raise TypeError(f"assert_images_close(): {what} must be a numpy array, an mi.Bitmap, "
                        f"an mi.TensorXf or the path of an image file, got "
                        f"{type(image).__name__}")
    if array.ndim == 2:
        array = array[..., None]
    if array.ndim != 3:
        raise ValueError(f"assert_images_close(): {what} must have shape (H, W) or "
                         f"(H, W, C), got {array.shape}")
    if array.size == 0:
        raise ValueError(f"assert_images_close(): {what} is empty (shape {array.shape})")
    return array


def _check_finite(array: np.ndarray, what: str) -> None:
    bad = ~np.isfinite(array)
    if bad.any():
        y, x, c = (int(i) for i in np.argwhere(bad)[0])
        n_nan = int(np.isnan(array).sum())
        raise AssertionError(
            f"assert_images_close(): {what} has {int(bad.sum())} non-finite value(s) "
            f"({n_nan} NaN, {int(bad.sum()) - n_nan} inf), the first at pixel (x={x}, y={y}), "
            f"channel {c}; images to compare must be finite")


def _rgb(array: np.ndarray) -> np.ndarray:
    """The RGB part for FLIP and figures: the first three channels, or one
    channel as grey."""
    c = array.shape[2]
    if c >= 3:
        return array[..., :3]
    return np.repeat(array[..., :1], 3, axis=2)


def _bound(value, name: str) -> Optional[float]:
    if value is None:
        return None
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"assert_images_close(): {name} must be a number, got {value!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"assert_images_close(): {name}={value} must be finite and >= 0")
    return value


def assert_images_close(actual, reference, *, rmse: Optional[float] = None,
                        flip: Optional[float] = None, mask=None,
                        out_dir: Optional[os.PathLike] = None,
                        name: str = "image") -> Dict[str, float]:
    """Assert that ``actual`` matches ``reference`` within the given bounds.

    Parameters
        actual, reference: the images (see :func:`as_image`); same shape, all
            values finite.
        rmse: largest allowed root mean square error of the linear values over
            the compared pixels and every channel (:func:`mi_ellipse.metrics.rmse`).
        flip: largest allowed mean LDR-FLIP (NVIDIA's perceptual error, in [0, 1],
            of the images after the sRGB transfer function and clipping to [0, 1];
            :func:`mi_ellipse.metrics.flip_map`) over the compared pixels. FLIP
            sees the first three channels (alpha ignored), or one channel as grey.
        mask: (H, W) booleans, the pixels to compare (default: all).
        out_dir: on failure, write ``<name>_side_by_side.png`` (actual,
            reference), ``<name>_error.png`` (heat map of |actual - reference|,
            mean of the channels), ``<name>_flip.png`` (the FLIP map) and the two
            images as ``<name>_actual.exr`` / ``<name>_reference.exr`` there.
        name: prefix of those files.

    A bound is met when the error is at most the bound. At least one of
    ``rmse`` and ``flip`` must be given. Returns the measured errors
    (``{"rmse": ..., "flip": ...}``, those bounded).

    Raises ``AssertionError`` when a bound is missed (the message gives each
    error, its bound and by how much it is exceeded), when the shapes differ
    and when an image holds NaN or inf (a render should never); ``ValueError``
    or ``TypeError`` for unusable arguments.
    """
    rmse_bound, flip_bound = _bound(rmse, "rmse"), _bound(flip, "flip")
    if rmse_bound is None and flip_bound is None:
        raise ValueError("assert_images_close(): no bound given; pass rmse=... and/or flip=...")
    a = as_image(actual, "actual")
    r = as_image(reference, "reference")
    if a.shape != r.shape:
        raise AssertionError(f"assert_images_close(): shapes differ: actual {a.shape}, "
                             f"reference {r.shape} (height, width, channels)")
    _check_finite(a, "actual")
    _check_finite(r, "reference")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != a.shape[:2]:
            raise ValueError(f"assert_images_close(): mask has shape {mask.shape}, the images "
                             f"(H, W) = {a.shape[:2]}")
        mask = mask.astype(bool)
        if not mask.any():
            raise ValueError("assert_images_close(): the mask selects no pixel")

    measured: Dict[str, float] = {}
    fmap = None
    if rmse_bound is not None:
        measured["rmse"] = rmse_of(a, r, mask)
    if flip_bound is not None:
        fmap = flip_map(_rgb(a), _rgb(r)).astype(np.float64)
        measured["flip"] = float(fmap[mask].mean() if mask is not None else fmap.mean())

    verdicts, failed = [], False
    for key, label, bound in (("rmse", "RMSE", rmse_bound), ("flip", "FLIP", flip_bound)):
        if bound is None:
            continue
        value = measured[key]
        if value > bound:
            failed = True
            over = f" ({(value - bound) / bound:.1%})" if bound > 0 else ""
            verdicts.append(f"{label} {value:.6g} exceeds the bound {bound:.6g} by "
                            f"{value - bound:.3g}{over}")
        else:
            verdicts.append(f"{label} {value:.6g} is within the bound {bound:.6g}")
    if not failed:
        return measured

    h, w, c = a.shape
    n = int(mask.sum()) if mask is not None else h * w
    message = (f"assert_images_close(): images differ: {'; '.join(verdicts)} "
               f"({w}x{h}, {c} channel(s), {n} pixel(s) compared)")
    if out_dir is not None:
        written = _write_figures(Path(out_dir), name, a, r, mask, fmap, measured)
        message += "\nimages written: " + ", ".join(str(p) for p in written)
    raise AssertionError(message)


def _write_figures(out_dir: Path, name: str, a: np.ndarray, r: np.ndarray, mask, fmap,
                   measured: Dict[str, float]) -> list:
    """The failure's pictures (see :func:`assert_images_close`); returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    a3, r3 = _rgb(a).astype(np.float32), _rgb(r).astype(np.float32)
    if fmap is None:
        fmap = flip_map(a3, r3).astype(np.float64)
    err = np.abs(a - r).mean(axis=2)
    if mask is not None:  # pixels left out are blank in the heat maps
        err, fmap = np.where(mask, err, np.nan), np.where(mask, fmap, np.nan)
    scores = ", ".join(f"{k.upper()} {v:.4g}" for k, v in measured.items())
    vmax = float(np.nanmax(err)) or 1.0
    paths = [
        side_by_side([("actual", a3), ("reference", r3)], out_dir / f"{name}_side_by_side.png",
                     title=f"{name}: {scores}"),
        error_maps([("|actual - reference| (mean of channels)", [("actual", err)], vmax)],
                   out_dir / f"{name}_error.png", title=f"{name}: error, max {vmax:.4g}"),
        error_maps([("FLIP", [("actual", fmap)], 1.0)], out_dir / f"{name}_flip.png",
                   title=f"{name}: FLIP, mean {float(np.nanmean(fmap)):.4g}"),
        write_exr(out_dir / f"{name}_actual.exr", {"RGB": a3}),
        write_exr(out_dir / f"{name}_reference.exr", {"RGB": r3}),
    ]
    return paths


try:  # the fixture, for pytest users; the assertion works without pytest
    import pytest
except ImportError:  # pragma: no cover
    pytest = None

if pytest is not None:
    __all__.append("images_close")

    @pytest.fixture
    def images_close(tmp_path):
        """:func:`assert_images_close` writing its failure images into the
        test's ``tmp_path`` (pytest prints where; pass ``out_dir=`` to choose)."""
        def check(actual, reference, **kwargs):
            kwargs.setdefault("out_dir", tmp_path)
            return assert_images_close(actual, reference, **kwargs)
        return check
