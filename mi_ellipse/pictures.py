"""Pictures for people (PNG, matplotlib): renders side by side, zoomed crops
and error heat maps. Library room: ``mi_ellipse.testing`` draws its failure
pictures with them; the harness's plots (``mi_ellipse.bench.figures``) build on them."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Sequence, Tuple

import numpy as np

from .images import linear_to_srgb

__all__ = ["side_by_side", "crops", "error_maps", "Panel"]

Panel = Tuple[str, np.ndarray]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path, title, dpi, title_size=9, tight="layout"):
    """Title, lay out (``tight_layout``, or a tight bounding box when saving),
    write and close ``fig``; returns the path."""
    if title:
        fig.suptitle(title, fontsize=title_size)
    if tight == "layout":
        fig.tight_layout()
    fig.savefig(path, dpi=dpi, **({"bbox_inches": "tight"} if tight == "bbox" else {}))
    _plt().close(fig)
    return Path(path)


def _grid(n: int, ncols: Optional[int]) -> Tuple[int, int]:
    ncols = ncols or min(n, 4)
    return math.ceil(n / ncols), ncols


def side_by_side(panels: Sequence[Panel], path: Path, title: str = "",
                 ncols: Optional[int] = None, dpi: int = 100) -> Path:
    """Labelled renders (linear RGB, shown in sRGB) in a grid, at 1:1 or larger."""
    plt = _plt()
    h, w = panels[0][1].shape[:2]
    rows, cols = _grid(len(panels), ncols)
    scale = max(1.0, 320 / w)  # keep small renders readable
    fig, axes = plt.subplots(rows, cols, squeeze=False,
                             figsize=(cols * w * scale / dpi, rows * (h * scale / dpi + 0.45)))
    for ax in axes.flat:
        ax.axis("off")
    for ax, (label, img) in zip(axes.flat, panels):
        ax.imshow(linear_to_srgb(img), interpolation="nearest")
        ax.set_title(label, fontsize=7)
    return _save(fig, path, title, dpi)


def crops(panels: Sequence[Panel], rect: Tuple[int, int, int, int], path: Path,
          title: str = "", ncols: Optional[int] = None, dpi: int = 100) -> Path:
    """The region ``rect`` = (x, y, w, h) of every panel, magnified with
    nearest-neighbour pixels; the first panel also shown whole with the region
    marked."""
    plt = _plt()
    from matplotlib.patches import Rectangle
    x, y, cw, ch = rect
    n = len(panels) + 1
    rows, cols = _grid(n, ncols)
    panel_w = 2.8  # inches: room for two lines of label
    panel_h = panel_w * ch / cw + 0.5
    fig, axes = plt.subplots(rows, cols, squeeze=False, figsize=(cols * panel_w, rows * panel_h))
    for ax in axes.flat:
        ax.axis("off")
    label0, img0 = panels[0]
    ax = axes.flat[0]
    ax.imshow(linear_to_srgb(img0), interpolation="nearest")
    ax.add_patch(Rectangle((x - 0.5, y - 0.5), cw, ch, fill=False, ec="red", lw=1))
    ax.set_title(f"{label0}\nregion {cw}x{ch} at ({x}, {y})", fontsize=7)
    for ax, (label, img) in zip(list(axes.flat)[1:], panels):
        ax.imshow(linear_to_srgb(img[y:y + ch, x:x + cw]), interpolation="nearest")
        ax.set_title(label, fontsize=7)
    return _save(fig, path, title, dpi)


def error_maps(rows_of_maps: Sequence[Tuple[str, Sequence[Panel], float]], path: Path,
               title: str = "", dpi: int = 100) -> Path:
    """Heat maps, one row per metric: (row name, [(label, map (H, W))...], vmax)."""
    plt = _plt()
    ncols = max(len(maps) for _, maps, _ in rows_of_maps)
    h, w = rows_of_maps[0][1][0][1].shape[:2]
    scale = max(1.0, 320 / w)
    fig, axes = plt.subplots(len(rows_of_maps), ncols, squeeze=False,
                             figsize=(ncols * w * scale / dpi + 0.8,
                                      len(rows_of_maps) * (h * scale / dpi + 0.45)))
    for ax in axes.flat:
        ax.axis("off")
    for r, (name, maps, vmax) in enumerate(rows_of_maps):
        im = None
        for c, (label, m) in enumerate(maps):
            ax = axes[r, c]
            im = ax.imshow(m, cmap="magma", vmin=0.0, vmax=vmax, interpolation="nearest")
            ax.set_title(f"{label}\n{name}", fontsize=7)
        if im is not None:
            fig.colorbar(im, ax=list(axes[r]), shrink=0.8, pad=0.01)
    return _save(fig, path, title, dpi, tight="bbox")
