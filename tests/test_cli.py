"""The ``mi-ellipse`` command: argument errors, scenes, tiny end-to-end runs.

The end-to-end runs use 16-24 pixel wide films and 32-spp references so that
the whole file takes seconds; they check plumbing (files, fields, finite
numbers), not accuracy.
"""
import json
import math
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from mi_ellipse.bench.cli import main
from mi_ellipse.bench.scenes import SceneFile, builtin_twin, ensure_scene_textures, supersampled
from mi_ellipse.testing import images_close  # noqa: F401  (fixture)
from mi_ellipse.bench.textures import TEXTURES, checker, zoneplate

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes"
PLANE = SCENES / "plane.xml"
PLANE_BUILTIN = SCENES / "plane_builtin.xml"
BENCH_SCENES = ["plane.xml", "zoneplate.xml", "tunnel.xml", "mirror.xml"]
FIELDS = {"scene", "method", "settings", "spp", "seconds", "rmse", "flip", "reference"}


def usage_error(capsys, argv):
    """Run the CLI expecting a usage error; return its stderr."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    return capsys.readouterr().err


# ------------------------------------------------------------------ argument errors
@pytest.mark.parametrize("argv, message", [
    ([], "COMMAND"),
    (["render", str(PLANE)], "-o"),
    (["render", str(PLANE), "-D", "filter_type", "-o", "x.png"], "expected key=value"),
    (["render", str(PLANE), "--spp", "0", "-o", "x.png"], "positive integer"),
    (["compare", str(PLANE), "--filters", "ewa,gaussian", "-o", "d"], "unknown filter type"),
    (["compare", str(PLANE), "--builtin", "trilinear@4", "-o", "d"], "FILTER@SPP"),
    (["compare", str(PLANE), "--crop", "1,2,3", "-o", "d"], "x,y,w,h"),
    (["bench", "--quick"], "--out"),
])
def test01_argparse_errors(capsys, argv, message):
    assert message in usage_error(capsys, argv)


def test02_semantic_errors(capsys, tmp_path):
    err = usage_error(capsys, ["render", str(PLANE), "-D", "radious=0.7", "-o", "x.png"])
    assert "declares no parameter 'radious'" in err and "radius" in err  # lists the legal ones
    err = usage_error(capsys, ["render", str(tmp_path / "nope.xml"), "-o", "x.png"])
    assert "scene file not found" in err
    err = usage_error(capsys, ["render", str(PLANE), "-o", str(tmp_path / "x.jpg")])
    assert ".exr or .png" in err
    err = usage_error(capsys, ["render", str(PLANE), "--variant", "cpu_rgb",
                               "-o", str(tmp_path / "x.png")])
    assert "unknown variant 'cpu_rgb'" in err and "llvm_ad_rgb" in err
    err = usage_error(capsys, ["compare", str(PLANE_BUILTIN), "--no-upgrade", "--filters", "ewa",
                               "-o", str(tmp_path)])
    assert "no filter type ewa" in err and "nearest,bilinear" in err
    err = usage_error(capsys, ["bench", "--methods", "bitmap:ewa", "--scene", str(PLANE),
                               "--out", str(tmp_path)])
    assert "unknown method 'bitmap:ewa'" in err and "ellipse_bitmap:ewa" in err


def test03_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("render", "compare", "bench", "textures"):
        assert cmd in out


# ------------------------------------------------------------------ scenes
def _canonical(root) -> str:
    return ET.canonicalize(ET.tostring(root, encoding="unicode"), strip_text=True)


def test04_plane_builtin_is_the_twin_of_plane():
    """Same geometry, camera, film and mapping: only the plugins differ."""
    twin = builtin_twin(SceneFile.read(PLANE))
    builtin = SceneFile.read(PLANE_BUILTIN)
    assert _canonical(twin.tree.getroot()) == _canonical(builtin.tree.getroot())
    assert builtin_twin(builtin).to_xml() == builtin.to_xml()  # nothing to rewrite


@pytest.mark.parametrize("name", BENCH_SCENES)
def test05_bench_scenes_declare_the_parameters(name):
    sf = SceneFile.read(SCENES / name)
    for key in ("filter_type", "spp", "res", "res_y", "radius", "max_eccentricity",
                "max_minor_texels", "rfilter", "kernel"):
        assert key in sf.defaults
    assert sf.uses_ellipse and sf.rfilter_types() == ["box"]
    assert sf.film_size(sf.params({"res": 64})) == (64, 48)  # aspect kept
    twin = builtin_twin(sf)
    assert not twin.uses_ellipse and "ellipse_path" not in twin.plugin_types()
    # The film stays the scene's (a parameter), our texture's kernel goes.
    assert set(twin.defaults) == {"filter_type", "spp", "res", "res_y", "rfilter"}
    assert twin.defaults["filter_type"] == "bilinear"
    ss = supersampled(twin, {}, 4)
    assert ss.film_size({}) == (1024, 768) and ss.rfilter_types() == ["box"]


@pytest.mark.parametrize("name", BENCH_SCENES)
def test05b_scene_defaults_are_the_plugin_defaults(name):
    """The benchmark's "defaults" must be what ellipse_bitmap does unasked."""
    from mi_ellipse.plugins.ellipse_bitmap import DEFAULTS
    declared = SceneFile.read(SCENES / name).defaults
    for key in ("radius", "max_eccentricity", "max_minor_texels"):
        assert float(declared[key]) == DEFAULTS[key], f"{name}: {key}"


def test06_textures(tmp_path):
    c = checker(64, 8)
    assert c.shape == (64, 64, 3) and c.dtype == np.uint8
    assert c[0, 0, 0] == 0 and c[0, 8, 0] == 255 and c[8, 8, 0] == 0
    assert np.array_equal(c, np.roll(c, 16, axis=(0, 1)))  # tiles
    z = zoneplate()
    assert z.shape == (360, 600, 3)  # not powers of two
    assert z[180, 300, 0] >= 254  # bright centre
    with pytest.raises(ValueError, match="multiple"):
        checker(60, 8)
    # A scene copied elsewhere gets its textures generated where it looks.
    scene = tmp_path / "scenes" / "plane.xml"
    scene.parent.mkdir()
    scene.write_text(PLANE.read_text())
    made = ensure_scene_textures(scene)
    assert [p.name for p in made] == ["checker.png"]
    assert (tmp_path / "cache" / "textures" / "checker.png").exists()
    assert ensure_scene_textures(scene) == []  # nothing left to make


# ------------------------------------------------------------------ end to end
def test07_render_png_and_exr(tmp_path, capsys):
    from mi_ellipse.images import read_exr
    png = tmp_path / "builtin.png"
    assert main(["render", str(PLANE_BUILTIN), "-D", "res=16", "--spp", "4",
                 "-o", str(png)]) == 0
    assert png.exists()
    exr = tmp_path / "ewa.exr"
    assert main(["render", str(PLANE), "-D", "res=16", "-D", "radius=0.8",
                 "-o", str(exr)]) == 0
    layers, _ = read_exr(exr)
    img = layers["RGB"]
    assert img.shape == (12, 16, 3) and np.all(np.isfinite(img))
    assert img[0].max() == 0.0 and img[-4:].mean() > 0.2  # black sky, lit checkerboard
    assert "1 spp" in capsys.readouterr().out


def test08_bench_end_to_end(tmp_path):
    out, cache = tmp_path / "bench", tmp_path / "cache"
    argv = ["bench", "--quick", "--scene", str(PLANE), "-D", "res=24", "--max-spp", "4",
            "--ref-spp", "32", "--methods", "bitmap:bilinear,ellipse_bitmap:ewa",
            "--cache", str(cache), "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    for name in ("bench.json", "bench.md", "accuracy_vs_time.png"):
        assert (out / name).stat().st_size > 0
    records = json.loads((out / "bench.json").read_text())
    assert isinstance(records, list) and records
    for r in records:
        assert FIELDS <= set(r)
        assert r["scene"] == "plane" and r["seconds"] > 0
        assert math.isfinite(r["rmse"]) and 0 <= r["flip"] <= 1
    methods = {r["method"] for r in records}
    assert methods == {"bitmap:bilinear", "ellipse_bitmap:ewa"}
    assert {r["spp"] for r in records if r["method"] == "bitmap:bilinear"} == {1, 4}
    refs = {r["reference"] for r in records}
    assert "box" in refs and any(x.startswith("gaussian(radius=") for x in refs)
    ewa = [r for r in records if r["method"] == "ellipse_bitmap:ewa"]
    assert {"radius", "max_eccentricity", "max_minor_texels"} <= set(ewa[0]["settings"])
    md = (out / "bench.md").read_text()
    assert "Equal-error speed-up" in md and "| bitmap:bilinear" in md
    # The reference is cached: a second run renders none.
    assert len(list((cache / "references").glob("plane-*.exr"))) == 1
    assert main(argv) == 0
    assert len(list((cache / "references").glob("plane-*.exr"))) == 1


def test09_compare_end_to_end(tmp_path):
    out = tmp_path / "cmp"
    assert main(["compare", str(PLANE), "-D", "res=16", "--filters", "bilinear,ewa",
                 "--builtin", "bilinear@2", "--ref-spp", "32", "--cache",
                 str(tmp_path / "cache"), "-o", str(out), "--no-progress"]) == 0
    for name in ("compare.png", "crops.png", "errors.png", "compare.md", "compare.json",
                 "reference_box.exr"):
        assert (out / name).stat().st_size > 0
    records = json.loads((out / "compare.json").read_text())
    assert {(r["method"], r["spp"]) for r in records} == {
        ("ellipse_bitmap:bilinear", 1), ("ellipse_bitmap:ewa", 1), ("bitmap:bilinear", 2)}


def test09b_tunnel_cylinder_projection_is_its_uv(tmp_path, images_close):
    """tunnel.xml's projection_transform makes the cylinder projection give
    the shape's own uv (so Mitsuba's bitmap is a valid reference for both)."""
    from mi_ellipse.images import read_exr
    scene = str(SCENES / "tunnel.xml")
    imgs = {}
    for proj in ("uv", "cylinder"):
        out = tmp_path / f"{proj}.exr"
        assert main(["render", scene, "-D", "res=24", "-D", f"projection={proj}",
                     "-D", "filter_type=ewa", "-o", str(out)]) == 0
        imgs[proj] = read_exr(out)[0]["RGB"]
    assert imgs["uv"].mean() > 0.1
    images_close(imgs["cylinder"], imgs["uv"], rmse=1e-3)


def test10_python_dash_m(tmp_path):
    """``python -m mi_ellipse`` is the same command (and its exit status)."""
    run = subprocess.run([sys.executable, "-m", "mi_ellipse", "textures", "--out",
                          str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"{n}.png" for n in TEXTURES)
    run = subprocess.run([sys.executable, "-m", "mi_ellipse", "render"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "SCENE" in run.stderr


# ------------------------------------------------------------------ readable errors
def _line_of(path, text):
    return next(i for i, line in enumerate(path.read_text().splitlines(), 1) if text in line)


@pytest.mark.parametrize("scene, define, expected", [
    (PLANE, "filter_type=gauss", 'ellipse_bitmap: invalid filter_type "gauss", must be one of: '
     '"nearest", "bilinear", "trilinear", "anisotropic", or "ewa"!'),
    (PLANE, "radius=-1", "ellipse_bitmap: parameter 'radius' = -1.0 is out of range, it must "
     "be finite and > 0 and <= 10000"),
    (PLANE_BUILTIN, "filter_type=gauss", 'bitmap: Invalid filter type "gauss", must be one of: '
     '"nearest", or "bilinear"!'),
])
def test11_plugin_error_is_one_line(capsys, tmp_path, scene, define, expected):
    """The scene file and line, the plugin, the parameter and its legal values:
    one line, no traceback, a non-zero exit."""
    status = main(["render", str(scene), "-D", define, "-D", "res=8",
                   "-o", str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert status == 1 and not (tmp_path / "x.png").exists()
    line = _line_of(scene, 'type="ellipse_bitmap"' if scene == PLANE else 'type="bitmap"')
    assert err == f"mi-ellipse render: error: {scene}:{line}: {expected}\n"


def test12_file_error_is_one_line(capsys, tmp_path):
    assert main(["render", str(PLANE), "-D", "max_eccentricity=abc", "-D", "res=8",
                 "-o", str(tmp_path / "x.png")]) == 1
    line = _line_of(PLANE, 'name="max_eccentricity" value="$max_eccentricity"')
    assert capsys.readouterr().err == (f"mi-ellipse render: error: {PLANE}:{line}: could not "
                                       'parse floating point value "abc"\n')


# ------------------------------------------------------------------ a Mitsuba scene
def test13_upgrade_command(tmp_path, capsys, images_close):
    """mi-ellipse upgrade of plane_builtin.xml renders as plane.xml, from
    another folder (its texture path rewritten)."""
    from mi_ellipse.images import read_exr
    out = tmp_path / "mine" / "plane_ellipse.xml"
    assert main(["upgrade", str(PLANE_BUILTIN), str(out)]) == 0
    assert capsys.readouterr().out == f"{out}: 1 bitmap -> ellipse_bitmap, 1 path -> ellipse_path\n"
    # (ewa and bilinear: plane.xml's radius is ewa's default, not the other filters')
    for ft in ("ewa", "bilinear"):
        for scene, name in ((out, "upgraded"), (PLANE, "plane")):
            assert main(["render", str(scene), "-D", "res=16", "-D", f"filter_type={ft}",
                         "-o", str(tmp_path / f"{name}.exr")]) == 0
        images = [read_exr(tmp_path / f"{n}.exr")[0]["RGB"] for n in ("upgraded", "plane")]
        assert images[1].mean() > 0.1
        images_close(images[0], images[1], rmse=1e-6, name=ft)
    # A scene whose integrator has no twin: written, with a warning naming it.
    volpath = tmp_path / "volpath.xml"
    volpath.write_text(PLANE_BUILTIN.read_text().replace('type="path"', 'type="volpath"'))
    assert main(["upgrade", str(volpath), str(tmp_path / "v.xml")]) == 0
    captured = capsys.readouterr()
    assert 'mi-ellipse upgrade: warning: upgrade_file(): integrator "volpath" has no ' \
        'footprint-carrying twin' in captured.err
    assert "1 bitmap -> ellipse_bitmap, 0 path -> ellipse_path" in captured.out
    err = usage_error(capsys, ["upgrade", str(tmp_path / "nope.xml"), str(tmp_path / "o.xml")])
    assert "scene file not found" in err
    assert "must end in .xml" in usage_error(capsys, ["upgrade", str(PLANE_BUILTIN), "o.exr"])
    assert "invalid choice: 'gauss'" in usage_error(
        capsys, ["upgrade", str(PLANE_BUILTIN), "o.xml", "--filter-type", "gauss"])


def test14_compare_upgrades_a_mitsuba_scene(tmp_path, capsys):
    """compare on a Mitsuba-only scene shows our filters against Mitsuba's."""
    out = tmp_path / "cmp"
    assert main(["compare", str(PLANE_BUILTIN), "-D", "res=16", "--filters", "ewa",
                 "--builtin", "bilinear@2", "--ref-spp", "32", "--cache",
                 str(tmp_path / "cache"), "-o", str(out), "--no-progress"]) == 0
    assert "uses Mitsuba's bitmap only; comparing it upgraded" in capsys.readouterr().err
    records = json.loads((out / "compare.json").read_text())
    assert {(r["method"], r["spp"]) for r in records} == {
        ("ellipse_bitmap:ewa", 1), ("bitmap:bilinear", 2)}
    box = {r["method"]: r["rmse"] for r in records if r["reference"] == "box"}
    assert box["ellipse_bitmap:ewa"] < box["bitmap:bilinear"]  # EWA at 1 spp beats 2 spp


def test15_library_never_imports_the_harness():
    """The two rooms: importing every library module (and registering the
    plugins) loads nothing of mi_ellipse.bench."""
    import subprocess
    import sys
    code = ("import mitsuba as mi; mi.set_variant('llvm_ad_rgb'); import sys, pkgutil, importlib;"
            "import mi_ellipse;"
            "[importlib.import_module('mi_ellipse.' + m.name) for m in pkgutil.iter_modules("
            "mi_ellipse.__path__) if m.name not in ('bench', '__main__')];"
            "bad = sorted(m for m in sys.modules if m.startswith('mi_ellipse.bench'));"
            "print(bad); sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
