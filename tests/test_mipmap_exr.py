"""Mip-mapped OpenEXR textures: round trip of a pyramid, the plugin
using a file's levels (equal to its own build, and visibly the file's when
they differ), and the files it must refuse or rebuild: missing levels,
truncated files, other level sizes (ROUND_DOWN), changed precision."""

import mitsuba as mi
import numpy as np
import OpenEXR
import pytest

from lookup_utils import evaluate
from mi_ellipse.bench.cli import main
from mi_ellipse.mipmap_exr import (MIPMAP_LEVELS, ROUND_UP, MipmapError, file_level_sizes,
                                   read_layout, read_levels, texture_levels, write_mipmap)
from mi_ellipse.pyramid import build_levels, level_sizes

SHAPES = [(5, 7, 3), (1, 7, 1), (37, 100, 3), (64, 32, 3)]


def _texels(shape, seed=0):
    return np.random.default_rng(seed).random(shape).astype(np.float32)


@pytest.mark.parametrize("compression", ["zip", "piz", "none"])
@pytest.mark.parametrize("shape", SHAPES)
def test01_round_trip(tmp_path, shape, compression):
    levels = build_levels(_texels(shape))
    path = write_mipmap(tmp_path / "t.exr", levels, tile_size=16, compression=compression)
    got, layout = read_levels(path)
    assert (layout.level_mode, layout.rounding) == (MIPMAP_LEVELS, ROUND_UP)
    assert layout.sizes == level_sizes(shape[1], shape[0])
    assert len(got) == len(levels)
    for a, b in zip(got, levels):
        assert a.dtype == np.float32 and np.array_equal(a, b)
    # Level 0 is what the OpenEXR package itself reads from the file.
    with OpenEXR.File(str(path), separate_channels=True) as f:
        first = f.channels()["R" if shape[2] == 3 else "Y"].pixels
    assert np.array_equal(first, levels[0][:, :, 0])


def test02_level_sizes_are_openexr_round_up():
    for w in range(1, 70):
        for h in (1, 2, 3, 5, 8, 13, 64, 65):
            assert file_level_sizes(w, h, ROUND_UP) == level_sizes(w, h)


def test03_levels_equal_our_own_build(variants_rgb, tmp_path):
    """maketx of a PNG (8-bit sRGB, odd size) loads into the same pyramid as
    the PNG, bit for bit, with the file's levels."""
    png, exr = tmp_path / "t.png", tmp_path / "t.exr"
    rgb = (np.random.default_rng(1).random((45, 77, 3)) * 255).astype(np.uint8)
    mi.Bitmap(rgb, mi.Bitmap.PixelFormat.RGB).write(str(png))
    assert main(["maketx", str(png), str(exr)]) == 0
    a = mi.load_dict({"type": "ellipse_bitmap", "filename": str(png)})
    b = mi.load_dict({"type": "ellipse_bitmap", "filename": str(exr)})
    assert not a.levels_from_file and b.levels_from_file
    assert np.array_equal(a.pyramid.flat, b.pyramid.flat)
    uv = np.random.default_rng(2).random((16, 2))
    jac = np.tile([0.05, 0.01, -0.02, 0.03], (16, 1))
    assert np.allclose(evaluate(a, uv, jac), evaluate(b, uv, jac), atol=1e-6)


def test04_plugin_takes_the_files_levels(variant_llvm_ad_rgb, tmp_path):
    """Levels that our build would not make (one colour per level) are used as
    they are: the infinite footprint shows the file's 1x1 level."""
    texels = _texels((20, 30, 3))
    levels = [texels] + [np.full((h, w, 3), [0.1 * l, 1 - 0.1 * l, 0.5], np.float32)
                         for l, (w, h) in enumerate(level_sizes(30, 20)) if l > 0]
    path = write_mipmap(tmp_path / "levels.exr", levels)
    tex = mi.load_dict({"type": "ellipse_bitmap", "filename": str(path)})
    assert tex.levels_from_file
    for a, b in zip(tex.pyramid.levels, levels):
        assert np.array_equal(a, b)
    value = evaluate(tex, [[0.3, 0.6]], [[np.inf, 0, 0, np.inf]])[0]
    assert np.allclose(value, levels[-1][0, 0], atol=1e-6)


def test05_missing_levels_rejected(variant_scalar_rgb, tmp_path):
    """A MIPMAP_LEVELS file with only level 0 written (what the OpenEXR package
    itself writes for such a header) and a truncated one: clear errors."""
    texels = _texels((9, 12, 3))
    td = OpenEXR.TileDescription()
    td.xSize = td.ySize = 8
    td.mode, td.roundingMode = OpenEXR.MIPMAP_LEVELS, OpenEXR.ROUND_UP
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.tiledimage, "tiles": td}
    partial = tmp_path / "partial.exr"
    with OpenEXR.File(header, {"RGB": texels}) as f:
        f.write(str(partial))
    with pytest.raises(MipmapError, match=r"missing mip level 1 \(6x5\) of 5"):
        read_levels(partial)
    with pytest.raises(Exception, match="missing mip level 1"):
        mi.load_dict({"type": "ellipse_bitmap", "filename": str(partial)})
    full = write_mipmap(tmp_path / "full.exr", build_levels(texels), tile_size=8)
    cut = tmp_path / "cut.exr"
    cut.write_bytes(full.read_bytes()[:-5])
    with pytest.raises(MipmapError, match="missing mip level 4 .* truncated"):
        read_levels(cut)


def _set_rounding(path, rounding):
    data = bytearray(path.read_bytes())
    layout = read_layout(bytes(data))
    data[layout.attrs["tiles"][1] + 8] = MIPMAP_LEVELS | rounding << 4
    path.write_bytes(bytes(data))


def test06_other_files_build_their_own_pyramid(variant_scalar_rgb, tmp_path):
    """ROUND_DOWN with odd sizes (maketx's default), a format that changes
    level 0, scan-line and single-level files: the pyramid is built."""
    texels = _texels((5, 7, 3))
    warnings = []
    down = write_mipmap(tmp_path / "down.exr", build_levels(texels))
    _set_rounding(down, 0)  # ROUND_DOWN: levels 7x5, 3x2, 1x1
    assert texture_levels(down, texels, warn=warnings.append) is None
    assert "ROUND_DOWN" in warnings[-1] and "mi-ellipse maketx" in warnings[-1]
    tex = mi.load_dict({"type": "ellipse_bitmap", "filename": str(down)})
    assert not tex.levels_from_file and tex.pyramid.level_count == 4
    pot = _texels((8, 16, 3))  # power of two: both roundings give the same sizes
    pot_file = write_mipmap(tmp_path / "pot.exr", build_levels(pot))
    _set_rounding(pot_file, 0)
    assert texture_levels(pot_file, pot) is not None
    ok = write_mipmap(tmp_path / "ok.exr", build_levels(texels))
    assert texture_levels(ok, texels, warn=warnings.append, fmt="float16") is None
    assert "'format'" in warnings[-1]
    tex = mi.load_dict({"type": "ellipse_bitmap", "filename": str(ok), "format": "float16"})
    assert not tex.levels_from_file
    scan = tmp_path / "scan.exr"
    mi.Bitmap(texels).write(str(scan))
    assert texture_levels(scan, texels) is None
    assert texture_levels(tmp_path / "nope.exr", texels) is None


def test07_maketx_cli(variant_scalar_rgb, tmp_path, capsys):
    src = tmp_path / "y.exr"
    mi.Bitmap(_texels((3, 11, 1)), mi.Bitmap.PixelFormat.Y).write(str(src))
    out = tmp_path / "y_mip.exr"
    assert main(["maketx", str(src), str(out), "--tile", "4", "--compression", "piz"]) == 0
    assert "11x3 Y, 5 levels" in capsys.readouterr().out
    levels, layout = read_levels(out)
    assert layout.tile_size == (4, 4) and levels[0].shape == (3, 11, 1)
    half = tmp_path / "half.exr"
    assert main(["maketx", str(src), str(half), "--half"]) == 0
    tex = mi.load_dict({"type": "ellipse_bitmap", "filename": str(half)})
    assert tex.levels_from_file  # format auto keeps float16 texels as they are
    assert np.array_equal(tex.pyramid.levels[2], read_levels(half)[0][2])
    for argv, words in [([str(src), str(tmp_path / "x.png")], "must end in .exr"),
                        ([str(tmp_path / "none.png"), str(out)], "not found"),
                        ([str(src), str(out), "--compression", "zap"], "unknown compression")]:
        with pytest.raises(SystemExit) as e:
            main(["maketx"] + argv)
        assert e.value.code == 2 and words in capsys.readouterr().err
