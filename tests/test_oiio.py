"""OpenImageIO as peer and as a source of textures.

OpenImageIO is an optional extra (``pip install 'mi_ellipse[oiio]'``): the
tests that need it are skipped with that message when it is absent; the
last test checks that the commands then say so instead of failing.
"""
import json
import math
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_ellipse.bench import oiio_peer
from mi_ellipse.bench.cli import main
from mi_ellipse.mipmap_exr import read_levels, write_mipmap
from mi_ellipse.pyramid import build_levels
from mi_ellipse.bench.scenes import SceneFile

ROOT = Path(__file__).resolve().parent.parent
PLANE = ROOT / "scenes" / "plane.xml"
needs_oiio = pytest.mark.skipif(not oiio_peer.available(), reason=oiio_peer.MISSING)


def _oiio_levels(path):
    import OpenImageIO as oiio
    inp = oiio.ImageInput.open(str(path))
    levels, m = [], 0
    while inp.seek_subimage(0, m):
        s = inp.spec()
        levels.append(np.asarray(inp.read_image(oiio.FLOAT)).reshape(s.height, s.width, -1))
        m += 1
    inp.close()
    return levels


@needs_oiio
def test01_oiio_reads_our_mipmaps(tmp_path):
    for shape in [(5, 7, 3), (37, 100, 3)]:
        levels = build_levels(np.random.default_rng(0).random(shape).astype(np.float32))
        path = write_mipmap(tmp_path / "ours.exr", levels, tile_size=16)
        theirs = _oiio_levels(path)
        assert len(theirs) == len(levels)
        assert all(np.array_equal(a, b) for a, b in zip(theirs, levels))


@needs_oiio
def test02_we_read_oiio_maketx(variant_scalar_rgb, tmp_path):
    """OIIO's maketx writes ROUND_DOWN: its levels are used where the sizes
    are ours (powers of two), else the pyramid is built."""
    import OpenImageIO as oiio
    rng = np.random.default_rng(1)
    for shape, used in [((16, 32, 3), True), ((5, 7, 3), False)]:
        path = tmp_path / f"tx{shape[0]}.exr"
        buf = oiio.ImageBuf(rng.random(shape).astype(np.float32))
        assert oiio.ImageBufAlgo.make_texture(oiio.MakeTxTexture, buf, str(path),
                                              oiio.ImageSpec())
        tex = mi.load_dict({"type": "ellipse_bitmap", "filename": str(path)})
        assert tex.levels_from_file == used
        if used:
            ours, _ = read_levels(path)
            theirs = _oiio_levels(path)
            assert all(np.array_equal(a, b) for a, b in zip(ours, theirs))
            assert all(np.array_equal(a, b) for a, b in zip(tex.pyramid.levels, theirs))


@needs_oiio
def test03_t_axis_is_v_unflipped(variant_scalar_rgb, tmp_path):
    """Texel row 0 (the file's first scan line) is at v = 0 in Mitsuba and at
    t = 0 in OIIO: the peer passes v as t."""
    texels = np.zeros((8, 4, 3), np.float32)
    texels[:4, :, 0] = 1.0  # first rows red
    texels[4:, :, 2] = 1.0  # last rows blue
    path = oiio_peer.make_texture(texels, tmp_path)
    s, t = np.array([0.5, 0.5]), np.array([0.1, 0.9])
    z = np.zeros(2)
    got, _ = oiio_peer.lookup(path, "clamp", s, t, z, z, z, z)
    bm = mi.Bitmap(texels)
    ref = mi.load_dict({"type": "bitmap", "bitmap": bm, "filter_type": "nearest",
                        "raw": True})
    for k in range(2):
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.uv = mi.Point2f(0.5, float(t[k]))
        want = np.array(ref.eval(si))
        assert np.argmax(got[k]) == np.argmax(want) == (0 if k == 0 else 2)


@needs_oiio
def test04_wrap_modes(tmp_path):
    texels = np.random.default_rng(2).random((8, 8, 3)).astype(np.float32)
    path = oiio_peer.make_texture(texels, tmp_path)
    z = np.zeros(3)
    t = np.full(3, 0.55)
    rep, _ = oiio_peer.lookup(path, "repeat", np.array([0.3, 1.3, -0.7]), t, z, z, z, z)
    assert np.allclose(rep[0], rep[1], atol=1e-5) and np.allclose(rep[0], rep[2], atol=1e-5)
    cl, _ = oiio_peer.lookup(path, "clamp", np.array([0.99, 1.5, 7.0]), t, z, z, z, z)
    assert np.allclose(cl[1], cl[2], atol=1e-5)
    mir, _ = oiio_peer.lookup(path, "mirror", np.array([0.3, 1.7, 2.3]), t, z, z, z, z)
    assert np.allclose(mir[0], mir[1], atol=1e-5)


@needs_oiio
def test05_aov_partials_are_ray_differential_partials(variant_llvm_ad_rgb):
    """Mitsuba's aov integrator does fill duv_dx/duv_dy (unlike path/prb):
    they equal compute_uv_partials of the camera's ray differentials."""
    sf = SceneFile.read(PLANE)
    params = sf.params({"res": 16})
    uv, dx, dy, direct, indirect, _ = oiio_peer.pixel_footprints(sf, params)
    from mi_ellipse.bench.scenes import builtin_twin, load_scene
    from mi_ellipse.bench.filter_bench import primary_hits
    scene = load_scene(builtin_twin(sf), params)
    W, H = 16, 12
    si = primary_hits(scene)
    want = [np.array(v).T.reshape(H, W, 2) for v in (si.uv, si.duv_dx, si.duv_dy)]
    assert direct.sum() > 0.5 * W * H and not direct[0].any()  # floor below, sky above
    assert not indirect.any()
    for got, w in zip((uv, dx, dy), want):
        assert np.allclose(got[direct], w[direct], rtol=1e-5, atol=1e-9)
    assert np.abs(dx[direct]).max() > 0 and np.abs(dy[direct]).max() > 0


@needs_oiio
def test06_peer_in_bench_and_compare(tmp_path):
    out, cache = tmp_path / "bench", tmp_path / "cache"
    assert main(["bench", "--quick", "--scene", str(PLANE), "-D", "res=16", "--max-spp", "1",
                 "--ref-spp", "32", "--methods", "ellipse_bitmap:ewa,oiio:default",
                 "--cache", str(cache), "--out", str(out), "--no-progress"]) == 0
    records = json.loads((out / "bench.json").read_text())
    peer = [r for r in records if r["method"] == "oiio:default"]
    assert {r["reference"] for r in peer} == {"box", "gaussian(radius=0.8,alpha=2)"}
    for r in peer:
        assert r["spp"] == 1 and r["settings"] == {} and math.isfinite(r["rmse"])
        assert r["lookup_seconds"] > 0 and 0.5 < r["direct_fraction"] < 1
        assert r["missed_fraction"] == 0 and "not comparable" in r["timing"]
    md = (out / "bench.md").read_text()
    assert "Peer: OpenImageIO's TextureSystem" in md and "EWA at 1 spp vs oiio:default" in md
    assert main(["compare", str(PLANE), "-D", "res=16", "--filters", "ewa", "--builtin",
                 "none", "--peers", "oiio:default", "--ref-spp", "32", "--cache", str(cache),
                 "-o", str(tmp_path / "cmp"), "--no-progress"]) == 0
    records = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert {r["method"] for r in records} == {"ellipse_bitmap:ewa", "oiio:default"}
    assert (tmp_path / "cmp" / "oiio_default_1spp.png").stat().st_size > 0


def test07_without_openimageio_the_commands_say_what_to_install(monkeypatch, capsys,
                                                                 tmp_path):
    monkeypatch.setattr(oiio_peer, "available", lambda: False)
    for argv in (["bench", "--scene", str(PLANE), "--methods", "oiio:default",
                  "--out", str(tmp_path)],
                 ["compare", str(PLANE), "--peers", "oiio:default", "-o", str(tmp_path)]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2
        assert "pip install 'mi_ellipse[oiio]'" in capsys.readouterr().err
    from mi_ellipse.bench.accuracy import peer_runs
    assert peer_runs(SceneFile.read(PLANE)) == ([], oiio_peer.MISSING)
    with pytest.raises(SystemExit):
        main(["compare", str(PLANE), "--peers", "pbrt:default", "-o", str(tmp_path)])
    assert "unknown peer" in capsys.readouterr().err
