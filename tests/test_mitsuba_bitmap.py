"""Mitsuba 3.9.1's own checks of ``bitmap``, run on ``bitmap`` and ``ellipse_bitmap``.

Ported (rewritten, not copied) from Mitsuba 3.9.1's test suite:
``src/textures/tests/test_bitmap.py`` (test01-test11 here),
``src/core/tests/test_parser.py`` (test59 upgrade, test62 relocate, test63
``<path>``, test67 ``resources``: test12-test15), ``src/integrators/tests/
test_aov.py`` (test07 normal map: test16), ``src/integrators/tests/
test_ptracer.py`` (the textured area emitter of test01, test03, test05:
test17-test19) and ``src/render/tests/test_freeze.py`` (test04-test07 with
their bitmap textures: test20-test23).

Every check runs on ``bitmap`` and on ``ellipse_bitmap``; checks of lookups
without a footprint (all of them here: no integrator gives one) run
``ellipse_bitmap`` with every ``filter_type``, since ``ewa``, ``trilinear``
and ``anisotropic`` give the bilinear lookup there. Mitsuba's resource
files are not available: each is replaced by a small synthetic image of the
same kind (8-bit PNG for its PNG, JPEG and BMP files, Y or RGB[A] as theirs,
plus 16-bit PNG and half / float EXR where the storage matters), written
with ``mi.Bitmap(...).write``; expected values are computed from the pixels
written instead of Mitsuba's literals. Renders are small (8x8 to 16x16, few
spp) to keep the file fast.
"""
import math
import traceback

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_ellipse.pyramid import srgb_to_linear

BITMAP = ["bitmap:nearest", "bitmap:bilinear"]
ELLIPSE_EXACT = ["ellipse_bitmap:nearest", "ellipse_bitmap:bilinear"]
ELLIPSE_FILTERED = ["ellipse_bitmap:ewa", "ellipse_bitmap:trilinear",
                    "ellipse_bitmap:anisotropic"]
#: A check of lookups without a footprint: every filter_type of both plugins.
FOOTPRINT_FREE = BITMAP + ELLIPSE_EXACT + ELLIPSE_FILTERED
#: A check that names nearest or bilinear (filter_type is its parameter).
EXACT = BITMAP + ELLIPSE_EXACT
#: Checks that render: bitmap's default (bilinear), ours as bitmap and with
#: its own default (ewa, whose fallback trilinear and anisotropic share).
RENDERED = ["bitmap:bilinear", "ellipse_bitmap:nearest", "ellipse_bitmap:bilinear",
            "ellipse_bitmap:ewa"]
WRAP_MODES = ["repeat", "clamp", "mirror"]


def texture(config, **props):
    """The plugin dict of ``config`` ("plugin:filter_type") with ``props``."""
    plugin, filter_type = config.split(":")
    return {"type": plugin, "filter_type": filter_type, **props}


def bitmap_twin(config):
    """The bitmap config whose lookups ``config``'s equal without a footprint."""
    return "bitmap:nearest" if config.endswith(":nearest") else "bitmap:bilinear"


# ------------------------------------------------------------------ images
GREEN = (7, 1)          # carrot's green pixel, as in Mitsuba's test
GRAY = (0, 15)          # noise_02's gray pixel


def _rng(seed):
    return np.random.default_rng(seed)


def _synthesize(folder):
    """Stand-ins for Mitsuba's resource textures (same pixel formats)."""
    PF = mi.Bitmap.PixelFormat
    u8 = lambda a: (np.asarray(a) * 255).round().astype(np.uint8)
    files = {}

    def write(name, array, pf):
        path = str(folder / name)
        mi.Bitmap(array, pf).write(path)
        files[name.split(".")[0]] = path

    carrot = u8(_rng(1).random((16, 20, 4)))           # carrot.png: 8-bit RGBA
    carrot[..., 3] = 255
    carrot[GREEN[1], GREEN[0], :3] = (10, 122, 43)
    write("carrot.png", carrot, PF.RGBA)
    write("noise_8x8.png", u8(_rng(2).random((8, 8, 3))), PF.RGB)   # 8-bit RGB
    noise_02 = u8(_rng(3).random((20, 12, 1)))          # noise_02.png: 8-bit Y
    noise_02[GRAY[1], GRAY[0]] = 193
    write("noise_02.png", noise_02, PF.Y)
    write("wood.png", u8(_rng(4).random((12, 12, 3))), PF.RGB)       # wood.jpg
    write("leaf_mask.png", u8(_rng(5).random((12, 12, 1)) > 0.3), PF.Y)
    # floor_tiles_bumpmap.png, here 16-bit (what bitmap keeps as float16).
    write("bumpmap.png", (_rng(6).random((12, 12, 1)) * 65535).astype(np.uint16), PF.Y)
    normals = _rng(7).normal(size=(12, 12, 3)) * 0.3 + [0, 0, 1]
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    write("normalmap.png", u8((normals + 1) / 2), PF.RGB)            # normalmap.jpg
    write("noise_01.exr", _rng(8).random((12, 12, 3)).astype(np.float16), PF.RGB)
    write("flower.png", u8(_rng(9).random((10, 14, 3))), PF.RGB)     # flower.bmp
    write("gradient.exr", np.linspace(0, 1, 12 * 10 * 3, dtype=np.float32)
          .reshape(10, 12, 3), PF.RGB)
    return files, carrot, noise_02


@pytest.fixture(scope="module")
def resources(tmp_path_factory):
    mi.set_variant("scalar_rgb")
    return _synthesize(tmp_path_factory.mktemp("resources"))


@pytest.fixture
def files(resources):
    return resources[0]


# ---------------------------------------------------------------- helpers
def interactions(uv, wavelengths=None):
    """A SurfaceInteraction3f batch at uv (N, 2) (JIT variants only)."""
    si = dr.zeros(mi.SurfaceInteraction3f, len(uv))
    si.uv = mi.Point2f(np.asarray(uv, np.float32)[:, 0], np.asarray(uv, np.float32)[:, 1])
    if wavelengths is not None:
        si.wavelengths = type(si.wavelengths)(*[float(w) for w in wavelengths])
    return si


def texel_centre(tex, x, y):
    w, h = tex.resolution()
    return [(x + 0.5) / w, (y + 0.5) / h]


def _f(v):
    return np.array(v, dtype=np.float64)


def _scalar(v):
    return float(_f(v).ravel()[0])


# ------------------------------------------- src/textures/tests/test_bitmap.py
@pytest.mark.parametrize("wrap_mode", WRAP_MODES)
@pytest.mark.parametrize("config", EXACT)
def test01_sample_position(variant_llvm_ad_rgb, files, config, wrap_mode):
    """sample_position draws uv with the density pdf_position reports
    (chi-square test over the unit square)."""
    tex = mi.load_dict(texture(config, filename=files["carrot"], wrap_mode=wrap_mode))
    chi2 = mi.chi2.ChiSquareTest(
        domain=mi.chi2.PlanarDomain(mi.ScalarBoundingBox2f([0, 0], [1, 1])),
        sample_func=lambda s: tex.sample_position(s)[0],
        pdf_func=lambda p: tex.pdf_position(p),
        sample_dim=2, res=201, ires=8)
    assert chi2.run(), chi2.messages


def _seam_distance(x):
    return np.abs(x - np.round(x))


@pytest.mark.parametrize("config", FOOTPRINT_FREE)
def test02_eval_grad(variant_scalar_rgb, files, config):
    """eval_1_grad equals the central difference of eval_1 under rotated
    to_uv transforms, at random uv away from the texel seams where the
    interpolant's slope jumps (Mitsuba's own check, atol=1e04, cannot fail;
    this one can), and equals bitmap's gradient."""
    delta = 1e-3
    rng = np.random.default_rng(12)
    si = mi.SurfaceInteraction3f()
    checked = 0
    for angle in 360.0 * rng.random(10):
        to_uv = mi.ScalarTransform4f().rotate([0, 0, 1], float(angle))
        tex = mi.load_dict(texture(config, filename=files["noise_8x8"], to_uv=to_uv))
        ref = mi.load_dict(texture(bitmap_twin(config), filename=files["noise_8x8"],
                                   to_uv=to_uv))
        w, h = tex.resolution()
        m = np.array(to_uv.matrix)[:2, :2]
        for uv in rng.random((10, 2)):
            st = (m @ uv) * [w, h]   # texel coordinates; seams at integers and half-integers
            if min(_seam_distance(st).min(), _seam_distance(st - 0.5).min()) < 4 * delta * w:
                continue
            values = []
            for du, dv in ((delta, 0), (-delta, 0), (0, delta), (0, -delta)):
                si.uv = mi.Point2f(float(uv[0] + du), float(uv[1] + dv))
                values.append(float(tex.eval_1(si)))
            fd = np.array([values[0] - values[1], values[2] - values[3]]) / (2 * delta)
            si.uv = mi.Point2f(*uv)
            grad = _f(tex.eval_1_grad(si))
            np.testing.assert_allclose(grad, fd, rtol=2e-3, atol=2e-3)
            np.testing.assert_allclose(grad, _f(ref.eval_1_grad(si)), rtol=1e-5, atol=1e-5)
            checked += 1
    assert checked >= 30


@pytest.mark.parametrize("wrap_mode", WRAP_MODES)
@pytest.mark.parametrize("config", FOOTPRINT_FREE)
def test03_wrap(variant_llvm_ad_rgb, files, config, wrap_mode):
    """repeat: the texture is periodic; clamp: outside [0, 1] it is the
    border's value; mirror: it is mirrored at the borders."""
    tex = mi.load_dict(texture(config, filename=files["noise_8x8"], wrap_mode=wrap_mode,
                               format="variant"))
    n = 20

    def grid(x0, x1, y0, y1):
        x, y = dr.meshgrid(dr.linspace(mi.Float, x0, x1, n), dr.linspace(mi.Float, y0, y1, n))
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.uv = mi.Point2f(x, y)
        return _f(tex.eval_3(si))

    def close(a, b):
        np.testing.assert_allclose(a, b, atol=1e-4, rtol=0)

    ref = grid(0, 1, 0, 1)
    if wrap_mode == "repeat":
        close(ref, grid(-1, 0, -1, 0))
        close(ref, grid(1, 2, 1, 2))
    elif wrap_mode == "clamp":
        close(grid(0, 1, 0, 0), grid(0, 1, -1, 0))
        close(grid(0, 1, 1, 1), grid(0, 1, 1, 2))
        close(grid(0, 0, 0, 1), grid(-1, 0, 0, 1))
        close(grid(1, 1, 0, 1), grid(1, 2, 0, 1))
    else:
        close(ref, grid(0, -1, 0, -1))
        close(ref, grid(2, 1, 2, 1))


@pytest.mark.parametrize("config", FOOTPRINT_FREE)
def test04_eval_rgb(variant_llvm_ad_rgb, resources, config):
    """At a texel centre: eval_3 and eval give the texel's linear RGB, eval_1
    its luminance; a Y image answers eval and eval_1 and refuses eval_3."""
    files, carrot, noise_02 = resources
    tex = mi.load_dict(texture(config, filename=files["carrot"]))
    si = interactions([texel_centre(tex, *GREEN)])
    expected = srgb_to_linear(carrot[GREEN[1], GREEN[0], :3] / 255.0)
    color, spec, mono = _f(tex.eval_3(si)), _f(tex.eval(si)), _f(tex.eval_1(si))
    np.testing.assert_allclose(color, spec, atol=1e-6)
    np.testing.assert_allclose(color[:, 0], expected, atol=1e-4)
    np.testing.assert_allclose(mono, [expected @ [0.212671, 0.715160, 0.072169]], atol=1e-4)

    tex = mi.load_dict(texture(config, filename=files["noise_02"], format="variant"))
    si = interactions([texel_centre(tex, *GRAY)])
    expected = srgb_to_linear(noise_02[GRAY[1], GRAY[0], 0] / 255.0)
    with pytest.raises(RuntimeError):
        tex.eval_3(si)
    np.testing.assert_allclose(_f(tex.eval(si)), expected, atol=1e-4)
    np.testing.assert_allclose(_f(tex.eval_1(si)), [expected], atol=1e-4)


@pytest.mark.parametrize("config", FOOTPRINT_FREE)
def test05_eval_spectral(variant_llvm_ad_spectral, resources, config):
    """Spectral variants: an sRGB texture answers spectra (the sRGB model's
    upsampling of the texel) and refuses eval_1 / eval_3; a Y texture
    answers eval and eval_1, not eval_3."""
    files, carrot, noise_02 = resources
    wavelengths = np.linspace(mi.MI_CIE_MIN, mi.MI_CIE_MAX, mi.MI_WAVELENGTH_SAMPLES)
    tex = mi.load_dict(texture(config, filename=files["carrot"]))
    si = interactions([texel_centre(tex, *GREEN)], wavelengths)
    with pytest.raises(RuntimeError):
        tex.eval_1(si)
    with pytest.raises(RuntimeError):
        tex.eval_3(si)
    rgb = srgb_to_linear(carrot[GREEN[1], GREEN[0], :3] / 255.0)
    coeff = mi.srgb_model_fetch(mi.ScalarColor3f(*rgb.tolist()))
    expected = [_model_eval(coeff, lam) for lam in wavelengths]
    np.testing.assert_allclose(_f(tex.eval(si))[:, 0], expected, atol=1e-4)

    tex = mi.load_dict(texture(config, filename=files["noise_02"]))
    si = interactions([texel_centre(tex, *GRAY)], wavelengths)
    expected = srgb_to_linear(noise_02[GRAY[1], GRAY[0], 0] / 255.0)
    np.testing.assert_allclose(_f(tex.eval_1(si)), [expected], atol=1e-4)
    with pytest.raises(RuntimeError):
        tex.eval_3(si)
    np.testing.assert_allclose(_f(tex.eval(si)), expected, atol=1e-4)


def _model_eval(coeff, lam):
    """Mitsuba's sRGB model (srgb_model_eval) of one wavelength, in float64."""
    x = (coeff[0] * lam + coeff[1]) * lam + coeff[2]
    return 0.5 * x / math.sqrt(1.0 + x * x) + 0.5


@pytest.mark.parametrize("config", FOOTPRINT_FREE)
def test06_tensor_load(variants_rgb, config):
    """A constant ``data`` tensor's mean is its value."""
    for value in (1.0, 3.0):
        tex = mi.load_dict(texture(config, data=dr.full(mi.TensorXf, value, shape=[30, 30, 3]),
                                   raw=True))
        assert abs(_scalar(tex.mean()) - value) < 1e-6


@pytest.mark.parametrize("wrap_mode", WRAP_MODES)
@pytest.mark.parametrize("config", EXACT)
def test07_sample_position_consistency(variant_llvm_ad_rgb, files, config, wrap_mode):
    """The pdf sample_position returns is pdf_position at the sampled point
    (on a 256 x 256 grid of samples; Mitsuba's 10000 x 10000 would take this
    file's whole time budget). Added: both equal bitmap's, sampled points
    too (a uniform sample_position with pdf 1, what a texture inherits,
    passes Mitsuba's checks here and in test01)."""
    tex = mi.load_dict(texture(config, filename=files["carrot"], wrap_mode=wrap_mode))
    x = dr.linspace(mi.Float, 0, 1, 256)
    x, y = dr.meshgrid(x, x)
    pos, pdf = tex.sample_position(mi.Point2f(x, y))
    np.testing.assert_allclose(_f(pdf), _f(tex.pdf_position(mi.Point2f(pos))),
                               rtol=1e-5, atol=1e-5)
    ref = mi.load_dict(texture(bitmap_twin(config), filename=files["carrot"],
                               wrap_mode=wrap_mode))
    np.testing.assert_allclose(_f(pos), _f(ref.sample_position(mi.Point2f(x, y))[0]),
                               rtol=0, atol=1e-4)  # (a texel is 0.05 wide)
    grid = mi.Point2f(x, y)  # (the pdf at the sampled points amplifies those 1e-4)
    np.testing.assert_allclose(_f(tex.pdf_position(grid)), _f(ref.pdf_position(grid)),
                               rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("config", FOOTPRINT_FREE)
def test08_to_uv(variant_scalar_rgb, files, config):
    """to_uv is exposed through traverse as given."""
    transform = mi.ScalarTransform3f().translate([2, 4]).scale([3, 9]).rotate(45)
    tex = mi.load_dict(texture(config, filename=files["noise_8x8"], to_uv=transform))
    assert mi.traverse(tex)["to_uv"] == transform


@pytest.mark.parametrize("config", FOOTPRINT_FREE)
def test09_eval_u8(variant_llvm_ad_rgb, files, config):
    """8-bit storage decoded per lookup agrees with float storage (decoded
    at load), in eval_3, eval_1 and mean."""
    ref = mi.load_dict(texture(config, filename=files["carrot"], format="variant"))
    u8 = mi.load_dict(texture(config, filename=files["carrot"], format="uint8"))
    si = interactions([texel_centre(ref, *GREEN)])
    np.testing.assert_allclose(_f(ref.eval_3(si)), _f(u8.eval_3(si)), atol=2e-3)
    np.testing.assert_allclose(_f(ref.eval_1(si)), _f(u8.eval_1(si)), atol=2e-3)
    assert abs(_scalar(ref.mean()) - _scalar(u8.mean())) < 2e-3


@pytest.mark.parametrize("config", FOOTPRINT_FREE)
def test10_u8_unsupported_in_spectral(variant_llvm_ad_spectral, files, config):
    """8-bit storage cannot hold spectral upsampling coefficients."""
    with pytest.raises(RuntimeError, match='format="uint8" is not supported in spectral'):
        mi.load_dict(texture(config, filename=files["carrot"], format="uint8"))


@pytest.mark.parametrize("config", FOOTPRINT_FREE)
def test11_u8_small_bitmap(variant_llvm_ad_rgb, tmp_path, config):
    """A 1x1 8-bit sRGB image (bitmap pads it to 2x2 for bilinear
    interpolation) gives a positive value in every channel."""
    bmp = mi.Bitmap(np.array([[[200, 100, 50]]], dtype=np.uint8))
    bmp.set_srgb_gamma(True)
    path = str(tmp_path / "out.png")
    bmp.write(path)
    tex = mi.load_dict(texture(config, filename=path, format="uint8"))
    assert np.all(_f(tex.eval_3(interactions([[0.5, 0.5]]))) > 0)


# ---------------------------------------------- src/core/tests/test_parser.py
PLUGINS = ["bitmap", "ellipse_bitmap"]


@pytest.mark.parametrize("config", FOOTPRINT_FREE)
def test12_uv_offset_scale_upgrade(variant_scalar_rgb, files, config):
    """A version 1.x scene's uscale / vscale / uoffset / voffset become one
    to_uv transform, scale(2, 4) @ translate(0.5, -0.25), which the loaded
    texture then applies."""
    plugin, filter_type = config.split(":")
    body = f"""
            <float name="uscale" value="2.0"/>
            <float name="vscale" value="4.0"/>
            <float name="uoffset" value="0.5"/>
            <float name="voffset" value="-0.25"/>
            <string name="filename" value="{files['noise_8x8']}"/>
            <string name="filter_type" value="{filter_type}"/>"""
    xml = f'<scene version="1.9.0"><texture type="{plugin}">{body}</texture></scene>'
    tex_xml = f'<texture type="{plugin}" version="1.9.0">{body}</texture>'  # loads the texture
    parser_config = mi.parser.ParserConfig("scalar_rgb")
    state = mi.parser.parse_string(parser_config, xml)
    mi.parser.transform_upgrade(parser_config, state)
    props = state.nodes[1].props
    for old in ("uoffset", "voffset", "uscale", "vscale"):
        assert old not in props
    expected = mi.Transform4d().scale([2.0, 4.0, 1.0]) @ mi.Transform4d().translate([0.5, -0.25, 0.0])
    assert dr.allclose(props["to_uv"].matrix, expected.matrix)

    tex = mi.load_string(tex_xml)
    same = mi.load_dict(texture(bitmap_twin(config), filename=files["noise_8x8"],
                                to_uv=mi.ScalarTransform4f(np.array(expected.matrix).tolist())))
    si = mi.SurfaceInteraction3f()
    for u, v in np.random.default_rng(4).random((5, 2)):
        si.uv = mi.Point2f(float(u), float(v))
        np.testing.assert_allclose(_f(tex.eval(si)), _f(same.eval(si)), atol=1e-6)


@pytest.mark.parametrize("plugin", PLUGINS)
def test13_relocate_texture_files(variant_scalar_rgb, tmp_path, plugin):
    """transform_relocate copies a texture's file into textures/ and points
    the scene at the copy; a missing file is left as it is."""
    source = tmp_path / "source"
    source.mkdir()
    wood = source / "wood.jpg"
    wood.write_text("fake texture content")
    out = tmp_path / "output"
    out.mkdir()
    config = mi.parser.ParserConfig("scalar_rgb")
    state = mi.parser.parse_string(config, f"""<scene version="3.0.0">
        <texture type="{plugin}" name="wood_tex"><string name="filename" value="{wood}"/></texture>
        <texture type="{plugin}" name="missing_tex">
            <string name="filename" value="/nonexistent/path/texture.jpg"/></texture>
    </scene>""")
    mi.parser.transform_upgrade(config, state)
    mi.parser.transform_resolve(config, state)
    mi.parser.transform_relocate(config, state, mi.filesystem.path(str(out)))
    assert (out / "textures" / "wood.jpg").read_text() == "fake texture content"
    names = sorted(n.props["filename"] for n in state.nodes if "filename" in n.props)
    assert names == ["/nonexistent/path/texture.jpg", "textures/wood.jpg"]


def _unique_copy(files, folder, name):
    folder.mkdir()
    data = mi.Bitmap(files["carrot"])
    data.write(str(folder / name))


@pytest.mark.parametrize("plugin", PLUGINS)
def test14_resource_path_in_xml(variant_scalar_rgb, files, tmp_path, plugin):
    """A file name relative to no search path fails ("No such file or
    directory"); a <path> at the root makes it found. (Mitsuba's file
    resolver keeps the folder afterwards: names here are unique.)"""
    name = f"image_file_14_{plugin}.png"
    _unique_copy(files, tmp_path / "data", name)
    scene = tmp_path / "scene.xml"
    config = mi.parser.ParserConfig("scalar_rgb")
    scene.write_text(f"""<scene version="3.0.0">
        <texture type="{plugin}" id="tex"><string name="filename" value="{name}"/></texture>
    </scene>""")
    state = mi.parser.parse_file(config, str(scene))
    mi.parser.transform_all(config, state)
    with pytest.raises(RuntimeError, match="No such file or directory"):
        mi.parser.instantiate(config, state)
    scene.write_text(f"""<scene version="3.0.0"><path value="data"/>
        <texture type="{plugin}" id="tex"><string name="filename" value="{name}"/></texture>
    </scene>""")
    state = mi.parser.parse_file(config, str(scene))
    assert state.nodes[1].props.plugin_name() == plugin
    mi.parser.transform_all(config, state)
    loaded = mi.parser.instantiate(config, state)
    assert loaded is not None


@pytest.mark.parametrize("plugin", PLUGINS)
def test15_resource_path_in_dict(variant_scalar_rgb, files, tmp_path, plugin):
    """The same with a dictionary's ``resources`` entries, one and two."""
    name = f"image_file_15_{plugin}.png"
    _unique_copy(files, tmp_path / "data", name)
    other = f"other_image_15_{plugin}.png"
    _unique_copy(files, tmp_path / "data2", other)
    with pytest.raises(RuntimeError, match="No such file or directory"):
        mi.load_dict({"type": "scene", "tex": {"type": plugin, "filename": name}})
    assert mi.load_dict({"type": "scene",
                         "resource_path": {"type": "resources", "path": str(tmp_path / "data")},
                         "tex": {"type": plugin, "filename": name}}) is not None
    assert mi.load_dict({"type": "scene",
                         "path1": {"type": "resources", "path": str(tmp_path / "data")},
                         "path2": {"type": "resources", "path": str(tmp_path / "data2")},
                         "tex1": {"type": plugin, "filename": name},
                         "tex2": {"type": plugin, "filename": other}}) is not None


# ------------------------------------------ src/integrators/tests/test_aov.py
@pytest.mark.parametrize("config", FOOTPRINT_FREE)
def test16_aov_normalmap(variant_llvm_ad_rgb, config):
    """A 1x1 normal map seen by an orthographic camera: the sh_normal AOV
    is its normal in every pixel."""
    n = dr.normalize(mi.Float([0.0, 0.5, 1.0]))
    T = mi.ScalarTransform4f
    scene = mi.load_dict({
        "type": "scene",
        "sensor": {"type": "orthographic",
                   "to_world": T().look_at(origin=(0, 0, 1), target=(0, 0, -1), up=(0, 1, 0)),
                   "sampler": {"type": "independent"},
                   "film": {"type": "hdrfilm", "width": 32, "height": 32,
                            "rfilter": {"type": "box"}}},
        "emitter": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "plane": {"type": "rectangle",
                  "to_world": T().scale([10.0, 10.0, 1.0]).translate([0, 0, -1]),
                  "material": {"type": "normalmap",
                               # A normal map stores (n + 1) / 2.
                               "normalmap": texture(config, data=mi.TensorXf([[(n + 1) * 0.5]]),
                                                    raw=True),
                               "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb",
                                                                          "value": 0.4}}}},
    })
    aov = mi.load_dict({"type": "aov", "aovs": "nn:sh_normal",
                        "my_image": {"type": "path", "max_depth": 6}})
    image = aov.render(scene, seed=0, spp=4)
    assert dr.allclose(image[:, :, 3:6].array, dr.tile(n, image.shape[0] * image.shape[1]))


# -------------------------------------- src/integrators/tests/test_ptracer.py
@pytest.fixture(params=["variant_scalar_rgb", "variant_llvm_ad_rgb", "variant_scalar_spectral"])
def ptracer_variant(request):
    return request.getfixturevalue(request.param)


def ptracer_scene(tex, hide_emitters=False, crop_window=None):
    """Mitsuba's ptracer test scene with a textured area emitter (8x8 film)."""
    T = mi.ScalarTransform4f
    film = {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}
    if crop_window:
        (film["crop_offset_x"], film["crop_offset_y"]), (film["crop_width"],
                                                          film["crop_height"]) = crop_window
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ptracer", "rr_depth": 9, "max_depth": 4,
                       "hide_emitters": hide_emitters},
        "sensor": {"type": "perspective",
                   "to_world": T().look_at(origin=(2, 0, 0), target=(0, 0, 0), up=(0, 1, 0)),
                   "sampler": {"type": "independent"}, "film": film},
        "emitter": {"type": "rectangle",
                    "to_world": T().look_at(origin=(0, 0, 0), target=(1, 0, 0), up=(0, 1, 0)),
                    "area_emitter": {"type": "area", "radiance": tex}},
    })
    return scene, scene.integrator()


@pytest.mark.parametrize("config", RENDERED)
def test17_ptracer_textured_area(ptracer_variant, files, config):
    """The particle tracer renders a textured area emitter: at least a fifth
    of the pixels are lit."""
    scene, integrator = ptracer_scene(texture(config, filename=files["flower"]))
    assert isinstance(integrator, mi.AdjointIntegrator)
    image = _f(integrator.render(scene, seed=0, spp=2, develop=True))
    assert np.count_nonzero(image > 0) >= 0.2 * image.size


@pytest.mark.parametrize("config", RENDERED)
def test18_ptracer_hide_emitters(ptracer_variant, files, config):
    """With hide_emitters the directly seen textured emitter is black."""
    scene, integrator = ptracer_scene(texture(config, filename=files["flower"]),
                                      hide_emitters=True)
    assert np.all(_f(integrator.render(scene, seed=0, spp=4, develop=True)) == 0)


@pytest.mark.parametrize("config", RENDERED)
def test19_ptracer_crop_film(ptracer_variant, files, config):
    """Cropping the image, a crop window set through traverse and one set at
    load trace the same rays: the same pixels, noise included."""
    offset, size = (2, 3), (6, 4)
    tex = texture(config, filename=files["flower"])
    scene, integrator = ptracer_scene(tex)
    full = _f(integrator.render(scene, seed=0, spp=4, develop=True))
    cropped = full[offset[1]:offset[1] + size[1], offset[0]:offset[0] + size[0]]
    params = mi.traverse(scene.sensors()[0])
    params["film.crop_size"] = size
    params["film.crop_offset"] = offset
    params.update()
    runtime = _f(integrator.render(scene, seed=0, spp=4, develop=True))
    scene, integrator = ptracer_scene(tex, crop_window=(offset, size))
    loaded = _f(integrator.render(scene, seed=0, spp=4, develop=True))
    np.testing.assert_allclose(cropped, runtime, atol=1e-4)
    np.testing.assert_allclose(runtime, loaded, atol=1e-4)


# ---------------------------------------------- src/render/tests/test_freeze.py
FROZEN_BSDFS = ["diffuse", "mask", "bumpmap", "normalmap", "blendbsdf"]


def frozen_bsdf(bsdf, config, files):
    """test_freeze's BSDFs that hold bitmap textures, with ``config``'s."""
    tex = lambda name, **kw: texture(config, filename=files[name], **kw)
    return {
        "diffuse": {"type": "diffuse", "reflectance": tex("wood")},
        "mask": {"type": "mask",
                 "material": {"type": "twosided",
                              "bsdf": {"type": "diffuse", "reflectance": tex("wood")}},
                 "opacity": tex("leaf_mask")},
        "bumpmap": {"type": "bumpmap", "arbitrary": tex("bumpmap", raw=True),
                    "bsdf": {"type": "roughplastic"}},
        "normalmap": {"type": "normalmap", "normalmap": tex("normalmap", raw=True),
                      "bsdf": {"type": "roughplastic"}},
        "blendbsdf": {"type": "blendbsdf", "weight": tex("noise_01"),
                      "bsdf_0": {"type": "conductor"},
                      "bsdf_1": {"type": "roughplastic", "diffuse_reflectance": 0.1}},
    }[bsdf]


def cornell_box(**replace):
    scene = mi.cornell_box()
    scene["sensor"]["film"]["width"] = scene["sensor"]["film"]["height"] = 16
    scene.update(replace)
    return mi.load_dict(scene, parallel=True)


def assert_frozen_render(scene, auto_opaque, n=5):
    """Five frozen renders equal the plain ones; two recordings (the second
    once the literals turned opaque)."""
    def render(scene):
        return mi.render(scene, spp=1)

    frozen = dr.freeze(render, auto_opaque=auto_opaque)
    for _ in range(n):
        result = frozen(scene)   # (frozen first, as Mitsuba's test: the order
        assert dr.allclose(render(scene), result)  # decides the recordings)
    assert frozen.n_recordings == 2


@pytest.mark.parametrize("auto_opaque", [False, True])
@pytest.mark.parametrize("bsdf", FROZEN_BSDFS)
@pytest.mark.parametrize("config", RENDERED)
@pytest.mark.usefixtures("no_gc")
def test20_freeze_bsdf(variant_llvm_ad_rgb, files, config, bsdf, auto_opaque):
    """A Cornell box whose white BSDF is textured renders the same frozen
    (a second scene is loaded first, as in Mitsuba's test)."""
    cornell_box(white=frozen_bsdf(bsdf, config, files))
    assert_frozen_render(cornell_box(white=frozen_bsdf(bsdf, config, files)), auto_opaque)


def _surface(uv):
    si = mi.SurfaceInteraction3f()
    si.t = 0.1
    si.dp_du = mi.Vector3f(0.5514372, 0.84608955, 0.41559092)
    si.dp_dv = mi.Vector3f(0.14551054, 0.54917541, 0.39286475)
    si.p = mi.Point3f(0, 0, 0)
    si.n = mi.Vector3f(0, 0, 1)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.wi = mi.Vector3f(0, 0, 1)
    si.uv = uv
    return si


def isolated(check):
    """Run ``check()``; fail with its formatted traceback only. A BSDF or
    emitter alive outside any scene makes every later frozen render fail
    validate() (bitmap's too), and a failed test's traceback keeps its
    frames' objects alive: the check's objects live in its own frame,
    which this drops."""
    try:
        check()
        return
    except Exception as e:
        failure = "".join(traceback.format_exception(e))
    pytest.fail(failure, pytrace=False)


@pytest.mark.parametrize("auto_opaque", [False, True])
@pytest.mark.parametrize("bsdf", FROZEN_BSDFS)
@pytest.mark.parametrize("config", FOOTPRINT_FREE)
@pytest.mark.usefixtures("no_gc")
def test21_freeze_bsdf_eval(variant_llvm_ad_rgb, files, config, bsdf, auto_opaque):
    """A textured BSDF evaluated inside a frozen function, as outside."""
    def evaluate(bsdf, uv):
        return bsdf.eval(mi.BSDFContext(), _surface(uv), mi.Vector3f(0, 0, 1), active=True)

    assert_frozen_eval(evaluate, lambda: mi.load_dict(frozen_bsdf(bsdf, config, files)),
                       auto_opaque)


def assert_frozen_eval(evaluate, load, auto_opaque):
    """``evaluate(load(), uv)`` frozen equals it unfrozen on five calls,
    with at most two recordings."""
    def check():
        frozen = dr.freeze(evaluate, auto_opaque=auto_opaque)
        obj = load()
        n = 5
        for _ in range(n):
            uv = dr.full(mi.Point2f, 0.5, n + 2)
            assert dr.allclose(frozen(obj, uv), evaluate(obj, uv))
        assert 0 < frozen.n_recordings <= 2

    isolated(check)


def projector(config, files):
    return {"type": "projector",
            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=[0, -1, 0],
                                                       up=[0, 0, 1]),
            "fov": 45, "irradiance": texture(config, filename=files["flower"])}


@pytest.mark.parametrize("auto_opaque", [False, True])
@pytest.mark.parametrize("config", RENDERED)
@pytest.mark.usefixtures("no_gc")
def test22_freeze_projector(variant_llvm_ad_rgb, files, config, auto_opaque):
    """A Cornell box lit by a projector of a texture renders the same frozen."""
    assert_frozen_render(cornell_box(emitter=projector(config, files)), auto_opaque)


@pytest.mark.parametrize("auto_opaque", [False, True])
@pytest.mark.parametrize("config", FOOTPRINT_FREE)
@pytest.mark.usefixtures("no_gc")
def test23_freeze_projector_eval(variant_llvm_ad_rgb, files, config, auto_opaque):
    """The projector evaluated inside a frozen function, as outside."""
    def evaluate(emitter, uv):
        return emitter.eval(_surface(uv), True)

    assert_frozen_eval(evaluate, lambda: mi.load_dict(projector(config, files)), auto_opaque)
