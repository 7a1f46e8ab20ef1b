"""Test textures for the scenes in ``scenes/``, generated on demand.

The scenes refer to ``../cache/textures/<name>.png``;
:func:`mi_ellipse.bench.scenes.ensure_scene_textures` (called by every
``mi-ellipse`` command before it loads a scene) writes the ones that are missing
(:func:`write_missing`), and ``mi-ellipse textures`` writes them all. Nothing binary is
committed: each texture is a few lines of numpy below, and generation is
deterministic, so a clean clone renders the same images.

=============  =========  ===============================================================
name           size       what it stresses
=============  =========  ===============================================================
checker        256x256    black/white checks of 16 texels: aliasing towards a horizon
zoneplate      600x360    non-power-of-two cosine chirp from DC to 0.45 cycles/texel:
                          moiré from any filter that is too small or lopsided
=============  =========  ===============================================================

Plain ``mitsuba`` (without ``mi-ellipse``) needs ``mi-ellipse textures`` once first.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Dict, Iterable, List, Optional

import numpy as np

from ..images import temporary_name, write_png

__all__ = ["TEXTURES", "checker", "zoneplate", "write_texture", "write_textures",
           "write_missing", "default_texture_dir"]


def checker(size: int = 256, check: int = 16) -> np.ndarray:
    """Black/white checkerboard, ``size``² texels, squares of ``check`` texels.

    Returns uint8 RGB (``size``, ``size``, 3). Tiles seamlessly when ``size`` is a
    multiple of ``2·check``.
    """
    if size % (2 * check):
        raise ValueError(f"checker(): size={size} must be a multiple of 2*check={2 * check} "
                         "for the pattern to tile")
    i = np.arange(size) // check
    a = ((i[:, None] + i[None, :]) % 2).astype(np.uint8) * 255
    return np.repeat(a[:, :, None], 3, axis=2)


def zoneplate(width: int = 600, height: int = 360, max_freq: float = 0.45) -> np.ndarray:
    """Cosine zone plate centred in a ``width``×``height`` texture (uint8 RGB).

    The phase is π·f_max·r²/r_max, so the local frequency grows linearly from 0 at
    the centre to ``max_freq`` cycles/texel at the corners (0.5 is Nyquist). Texel
    (i, j) is sampled at its centre, as Mitsuba's ``bitmap`` places it. The default
    size is deliberately not a power of two (nor a multiple of 64).
    """
    if not 0 < max_freq <= 0.5:
        raise ValueError(f"zoneplate(): max_freq={max_freq} must be in (0, 0.5] cycles/texel")
    y = np.arange(height) + 0.5 - height / 2
    x = np.arange(width) + 0.5 - width / 2
    r2 = x[None, :] ** 2 + y[:, None] ** 2
    r_max = np.hypot(width / 2, height / 2)
    v = 0.5 + 0.5 * np.cos(np.pi * max_freq * r2 / r_max)
    a = np.round(v * 255).astype(np.uint8)
    return np.repeat(a[:, :, None], 3, axis=2)


#: Name → generator of a uint8 RGB array (height, width, 3).
TEXTURES: Dict[str, Callable[[], np.ndarray]] = {
    "checker": checker,
    "zoneplate": zoneplate,
}


def default_texture_dir() -> Path:
    """``cache/textures`` next to ``scenes/`` in the repository (where scenes look)."""
    return Path(__file__).resolve().parents[2] / "cache" / "textures"


def write_texture(name: str, path: Path) -> Path:
    """Generate texture ``name`` and write it to ``path`` as 8-bit sRGB PNG."""
    if name not in TEXTURES:
        raise ValueError(f"write_texture(): unknown texture '{name}', must be one of: "
                         + ", ".join(sorted(TEXTURES)))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = TEXTURES[name]()
    tmp = temporary_name(path)
    write_png(tmp, data)  # (uint8 sRGB, written as it is)
    tmp.replace(path)
    return path


def write_textures(out_dir: Optional[Path] = None, names: Optional[Iterable[str]] = None,
                   force: bool = False) -> List[Path]:
    """Write the textures ``names`` (default: all) into ``out_dir``; return their paths.

    Existing files are kept unless ``force``.
    """
    out_dir = Path(out_dir) if out_dir is not None else default_texture_dir()
    written = []
    for name in (list(names) if names is not None else sorted(TEXTURES)):
        path = out_dir / f"{name}.png"
        if force or not path.exists():
            write_texture(name, path)
        written.append(path)
    return written


def write_missing(paths: Iterable[Path]) -> List[Path]:
    """Generate each of ``paths`` that is missing and whose stem names one of
    :data:`TEXTURES` (a ``.png``) there; other missing files are left alone.
    Returns the paths generated."""
    made = []
    for path in paths:
        path = Path(path)
        if not path.exists() and path.stem in TEXTURES and path.suffix.lower() == ".png":
            made.append(write_texture(path.stem, path))
    return made
