"""mi_ellipse.upgrade: Mitsuba scenes (dicts and XML) rewritten for ellipse_bitmap/ellipse_path.

Scenes are tiny (8-16 pixel films, 4x4 textures): these check what is rewritten
and that the result renders as the original where it should, not accuracy.
"""
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest

import mi_ellipse
from mi_ellipse.bench.scenes import SceneFile, builtin_twin, load_scene, upgraded
from mi_ellipse.testing import images_close  # noqa: F401  (fixture)
from mi_ellipse.upgrade import UpgradeWarning, rebase_filenames, upgrade_file, upgrade_tree

SCENES = Path(__file__).resolve().parent.parent / "scenes"
BENCH_SCENES = ["plane.xml", "zoneplate.xml", "tunnel.xml", "mirror.xml"]


def object_kinds(scene):
    """Names of every object reachable from ``scene`` (Python plugins by their
    class, C++ ones by Mitsuba's class name)."""
    seen, kinds, held = set(), [], []  # (held: keeps every id() in seen unique)

    class Walk(mi.TraversalCallback):
        def put(self, name, value, flags, cpptype=None):
            if isinstance(value, mi.Object):
                self.put_object(name, value, flags)

        def put_value(self, *args, **kwargs):
            pass

        def put_object(self, name, obj, flags):
            if obj is None or id(obj) in seen:
                return
            seen.add(id(obj))
            held.append(obj)
            kinds.append(type(obj).__name__ if type(obj).__name__.startswith("Ellipse")
                         else obj.class_name())
            obj.traverse(Walk())

    scene.traverse(Walk())
    return kinds


def render(scene, spp=1):
    return np.array(mi.render(scene, spp=spp, seed=1), dtype=np.float64)


# ------------------------------------------------------------------ dictionaries
def _nested_dict(path, integrator=None):
    """A quad whose BSDF nests bitmaps in a blendbsdf (weight), a normalmap and
    a bumpmap; a fourth bitmap is declared once and referenced by id."""
    tex = {"type": "bitmap", "filename": str(path)}
    return {
        "type": "scene",
        "integrator": integrator or {"type": "path", "max_depth": 3},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 3], target=[0, 0, 0],
                                                              up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8,
                            "rfilter": {"type": "box"}}},
        "light": {"type": "constant"},
        "shared": dict(tex, id="shared", filter_type="bilinear"),
        "quad": {"type": "rectangle", "bsdf": {
            "type": "blendbsdf", "weight": dict(tex),
            "bsdf_0": {"type": "normalmap", "normalmap": dict(tex, raw=True, filter_type="nearest"),
                       "bsdf": {"type": "diffuse", "reflectance": {"type": "ref", "id": "shared"}}},
            "bsdf_1": {"type": "bumpmap", "arbitrary": dict(tex, raw=True),
                       "bsdf": {"type": "roughconductor"}}}},
    }


@pytest.fixture
def texture(tmp_path):
    path = tmp_path / "tex.exr"
    rng = np.random.default_rng(1)
    mi.Bitmap(rng.random((4, 4, 3)).astype(np.float32), mi.Bitmap.PixelFormat.RGB).write(str(path))
    return path


def test01_dict_every_bitmap_wherever_nested(texture, variant_llvm_ad_rgb):
    d = _nested_dict(texture)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # path has a twin: no warning
        up = mi_ellipse.upgrade(d)
    b = up["quad"]["bsdf"]
    assert up["integrator"] == {"type": "ellipse_path", "max_depth": 3}
    assert up["shared"] == {"type": "ellipse_bitmap", "filename": str(texture), "id": "shared",
                            "filter_type": "ewa"}  # bilinear given: becomes ewa
    assert b["weight"] == {"type": "ellipse_bitmap", "filename": str(texture),
                           "filter_type": "ewa"}  # none given: ewa
    assert b["bsdf_0"]["normalmap"]["filter_type"] == "nearest"  # a choice: kept
    assert b["bsdf_0"]["normalmap"]["raw"] is True
    assert b["bsdf_1"]["arbitrary"]["type"] == "ellipse_bitmap"
    assert b["bsdf_0"]["bsdf"]["reflectance"] == {"type": "ref", "id": "shared"}
    assert up["sensor"]["to_world"] is d["sensor"]["to_world"]  # leaves shared, not copied
    assert d["quad"]["bsdf"]["weight"]["type"] == "bitmap"  # the input is not modified
    # filter_type=None: a rename, every parameter as given.
    same = mi_ellipse.upgrade(d, filter_type=None)
    assert same["shared"]["filter_type"] == "bilinear" and "filter_type" not in \
        same["quad"]["bsdf"]["weight"]
    # (Mitsuba loads identical plugin nodes once: "shared" and "weight" are now one.)
    kinds = object_kinds(mi.load_dict(up))
    assert kinds.count("EllipseBitmap") == 3 and "EllipsePathIntegrator" in kinds
    assert not any(k.startswith("BitmapTexture") or k == "PathIntegrator" for k in kinds)


def test02_dict_upgraded_bilinear_renders_as_mitsuba(texture, variant_llvm_ad_rgb, images_close):
    """With filter_type="bilinear" the upgraded scene is Mitsuba's, lookup for lookup."""
    d = _nested_dict(texture)
    ours = render(mi.load_dict(mi_ellipse.upgrade(d, filter_type="bilinear")), spp=4)
    theirs = render(mi.load_dict(d), spp=4)
    assert theirs.mean() > 0.01
    images_close(ours, theirs, rmse=1e-5)
    ewa = render(mi.load_dict(mi_ellipse.upgrade(d)), spp=4)
    assert np.all(np.isfinite(ewa)) and ewa.mean() > 0.01


@pytest.mark.parametrize("integrator", ["volpath", "direct", "prb"])
def test03_integrator_without_twin_is_named(texture, variant_llvm_ad_rgb, integrator):
    d = _nested_dict(texture, integrator={"type": integrator})
    with pytest.warns(UpgradeWarning, match=f'integrator "{integrator}" has no '
                                            'footprint-carrying twin.*"bilinear"'):
        up = mi_ellipse.upgrade(d)
    assert up["integrator"]["type"] == integrator
    assert up["quad"]["bsdf"]["weight"]["type"] == "ellipse_bitmap"
    # Its textures see no footprint: ewa falls back to bilinear, i.e. Mitsuba's lookup
    # (rendered for one of them: compiling volpath's kernel alone takes seconds).
    if integrator == "direct":
        ours = render(mi.load_dict(up), spp=4)
        theirs = render(mi.load_dict(d), spp=4)
        assert theirs.mean() > 0.01
        assert np.sqrt(np.mean((ours - theirs) ** 2)) < 1e-5


def test04_dict_nested_integrator_and_errors(variant_scalar_rgb):
    aov = {"type": "scene", "integrator": {"type": "aov", "aovs": "dd.y:depth",
                                           "image": {"type": "path"}}}
    with pytest.warns(UpgradeWarning, match='"aov"'):
        up = mi_ellipse.upgrade(aov)
    assert up["integrator"]["image"] == {"type": "path"}  # left to the aov
    assert mi_ellipse.upgrade({"type": "path"}) == {"type": "ellipse_path"}
    assert mi_ellipse.upgrade({"type": "bitmap", "filename": "a.png"})["type"] == "ellipse_bitmap"
    with pytest.raises(ValueError, match='invalid filter_type "gauss", must be one of: '
                                         '"nearest", .*"ewa"'):
        mi_ellipse.upgrade(aov, filter_type="gauss")
    with pytest.raises(TypeError, match="expected a mi.load_dict dictionary"):
        mi_ellipse.upgrade("scene.xml")


# ------------------------------------------------------------------ XML
NESTED_XML = """<?xml version="1.0"?>
<!-- a Mitsuba scene: bitmaps nested in a blendbsdf, normalmap, bumpmap; one by reference -->
<scene version="3.0.0">
    <default name="normals" value="tex/n.exr"/>
    <integrator type="path">
        <integer name="max_depth" value="3"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, 0, 3" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <film type="hdrfilm">
            <integer name="width" value="8"/>
            <integer name="height" value="8"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="constant"/>
    <texture type="bitmap" id="shared">
        <string name="filename" value="tex/a.exr"/>
        <string name="filter_type" value="bilinear"/>
    </texture>
    <shape type="rectangle">
        <bsdf type="blendbsdf">
            <texture type="bitmap" name="weight">
                <string name="filename" value="tex/a.exr"/>
            </texture>
            <bsdf type="normalmap">
                <texture type="bitmap" name="normalmap">
                    <string name="filename" value="$normals"/>
                    <boolean name="raw" value="true"/>
                    <string name="filter_type" value="nearest"/>
                </texture>
                <bsdf type="diffuse">
                    <ref name="reflectance" id="shared"/>
                </bsdf>
            </bsdf>
            <bsdf type="bumpmap">
                <texture type="bitmap" name="arbitrary">
                    <string name="filename" value="tex/a.exr"/>
                    <boolean name="raw" value="true"/>
                </texture>
                <bsdf type="roughconductor"/>
            </bsdf>
        </bsdf>
    </shape>
</scene>
"""


@pytest.fixture
def nested_xml(tmp_path):
    rng = np.random.default_rng(2)
    (tmp_path / "tex").mkdir()
    for name in ("a", "n"):
        mi.Bitmap(rng.random((4, 4, 3)).astype(np.float32),
                  mi.Bitmap.PixelFormat.RGB).write(str(tmp_path / "tex" / f"{name}.exr"))
    path = tmp_path / "scene.xml"
    path.write_text(NESTED_XML)
    return path


def test05_xml_file_nested_references_filenames(nested_xml, tmp_path, variant_llvm_ad_rgb,
                                                images_close):
    out = tmp_path / "elsewhere" / "deeper" / "scene_ellipse.xml"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert upgrade_file(nested_xml, out) == (4, 1)
    text = out.read_text()
    assert text.startswith('<?xml version="1.0"?>\n<!-- a Mitsuba scene')  # header kept
    assert "<!-- Upgraded from scene.xml by mi_ellipse.upgrade: 4 bitmap -> ellipse_bitmap" \
        in text
    root = ET.fromstring(text)
    textures = [e for e in root.iter("texture")]
    assert [e.get("type") for e in textures] == ["ellipse_bitmap"] * 4
    ft = {e.get("id") or e.get("name"): next((p.get("value") for p in e
                                              if p.get("name") == "filter_type"), None)
          for e in textures}
    assert ft == {"shared": "$filter_type", "weight": "$filter_type", "normalmap": "nearest",
                  "arbitrary": "$filter_type"}
    assert [(d.get("name"), d.get("value")) for d in root.findall("default")] == [
        ("normals", "../../tex/n.exr"), ("filter_type", "ewa")]
    assert {p.get("value") for p in root.iter("string") if p.get("name") == "filename"} == {
        "../../tex/a.exr", "$normals"}
    assert root.find("integrator").get("type") == "ellipse_path"
    # The new file loads from its own folder; at bilinear it renders as the original.
    ours = mi.load_file(str(out), filter_type="bilinear")
    kinds = object_kinds(ours)
    assert "EllipseBitmap" in kinds and "EllipsePathIntegrator" in kinds
    assert not any(k.startswith("BitmapTexture") or k == "PathIntegrator" for k in kinds)
    theirs = render(mi.load_file(str(nested_xml)), spp=4)
    assert theirs.mean() > 0.01
    images_close(render(ours, spp=4), theirs, rmse=1e-5)
    assert np.all(np.isfinite(render(mi.load_file(str(out)), spp=4)))  # ewa
    # In memory (what compare loads): a file-name parameter given at its
    # default is the default, made absolute (not relative to the working folder).
    assert load_scene(upgraded(SceneFile.read(nested_xml)), {"normals": "tex/n.exr"})
    with pytest.raises(ValueError, match="is the input"):
        upgrade_file(nested_xml, nested_xml)


def test06_xml_warnings_and_no_parameter():
    root = ET.fromstring('<scene version="3.0.0"><integrator type="volpath"/>'
                         '<include filename="more.xml"/>'
                         '<shape type="sphere"><bsdf type="diffuse">'
                         '<texture type="bitmap" name="reflectance">'
                         '<string name="filename" value="a.png"/></texture></bsdf></shape></scene>')
    with pytest.warns(UpgradeWarning) as caught:
        assert upgrade_tree(root, parameter=None) == (1, 0)
    messages = [str(w.message) for w in caught]
    assert any('<include filename="more.xml"/> is not upgraded' in m for m in messages)
    assert any('integrator "volpath" has no footprint-carrying twin' in m for m in messages)
    tex = next(root.iter("texture"))
    assert tex.get("type") == "ellipse_bitmap" and tex[0].get("value") == "ewa"
    assert root.find("default") is None  # no parameter asked for
    with pytest.raises(ValueError, match="expected a <scene> element"):
        upgrade_tree(tex)


def test07_rebase_filenames(tmp_path):
    root = ET.fromstring('<scene><default name="t" value="t.png"/>'
                         '<string name="filename" value="a/b.png"/>'
                         '<string name="filename" value="/abs/c.png"/>'
                         '<string name="filename" value="$t"/>'
                         '<string name="filename" value="tex/$t"/>'
                         '<include filename="inc.xml"/></scene>')
    src = tmp_path / "scenes"
    rebase_filenames(root, src, tmp_path / "out")
    values = [e.get("value") or e.get("filename") for e in root]
    assert values == ["../scenes/t.png", "../scenes/a/b.png", "/abs/c.png", "$t",
                      "../scenes/tex/$t", "../scenes/inc.xml"]
    rebase_filenames(root, tmp_path / "out")  # no destination: absolute
    assert root[1].get("value") == str((src / "a" / "b.png").resolve())


# ------------------------------------------------------------------ the bench scenes' twins
@pytest.mark.parametrize("name", BENCH_SCENES)
def test08_twins_of_the_bench_scenes(name, variant_llvm_ad_rgb, images_close):
    """upgraded() undoes builtin_twin(): the twin of the upgraded twin is the
    twin, and the upgraded twin renders as the scene itself (its ellipse-only
    parameters were at ellipse_bitmap's defaults)."""
    scene = SceneFile.read(SCENES / name)
    twin = builtin_twin(scene)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        up = upgraded(twin)
    types = up.plugin_types()
    assert {"ellipse_bitmap", "ellipse_path"} <= types and not {"bitmap", "path"} & types
    assert up.defaults["filter_type"] == "ewa" and up.filters == scene.filters
    canon = [ET.canonicalize(ET.tostring(s.tree.getroot(), encoding="unicode"), strip_text=True)
             for s in (builtin_twin(up), twin)]
    assert canon[0] == canon[1]
    params = {"res": "16", "res_y": "12"}
    ours = render(load_scene(up, {**params, "filter_type": "ewa"}))
    reference = render(load_scene(scene, {**params, "filter_type": "ewa"}))
    assert reference.mean() > 0.01
    images_close(ours, reference, rmse=1e-6, name=name)

