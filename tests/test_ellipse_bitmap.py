"""ellipse_bitmap as a drop-in for Mitsuba's bitmap: loading,
parity of nearest/bilinear with bitmap, the pyramid, and every error path."""
import zlib

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_ellipse
from lookup_utils import evaluate
from mi_ellipse.pyramid import build_levels, level_sizes

WRAPS = ["repeat", "mirror", "clamp"]


def _f(x):
    """A Python float from a scalar or a width-1 JIT value."""
    return float(np.mean(np.array(x)))


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    """A 1000x600 8-bit sRGB PNG, a 1000x600 1-channel float EXR, small
    odd-sized 3- and 1-channel EXRs (1x7, 7x1)."""
    d = tmp_path_factory.mktemp("img")
    rng = np.random.default_rng(7)
    PF = mi.Bitmap.PixelFormat
    mi.set_variant("scalar_rgb")
    paths = {}
    paths["png_rgb"] = str(d / "rgb.png")
    mi.Bitmap((rng.random((600, 1000, 3)) * 255).astype(np.uint8), PF.RGB).write(paths["png_rgb"])
    paths["exr_y"] = str(d / "y.exr")
    mi.Bitmap((rng.random((600, 1000, 1)) * 2).astype(np.float32), PF.Y).write(paths["exr_y"])
    paths["exr_1x7"] = str(d / "rgb_1x7.exr")
    mi.Bitmap(rng.random((7, 1, 3)).astype(np.float32), PF.RGB).write(paths["exr_1x7"])
    paths["exr_7x1"] = str(d / "y_7x1.exr")
    mi.Bitmap(rng.random((1, 7, 1)).astype(np.float32), PF.Y).write(paths["exr_7x1"])
    return paths


def _assert_parity(a, b, what=""):
    """|a - b| <= 4 float32 ulp of max(|a|, 1): <= 4.8e-7 for values in
    [0, 1], <= 9.6e-7 below 2 (the README's claim; scripts/parity.py
    measures <= 3 ulp). The two differ only in how the corners are blended
    (bitmap: the sum of w c; we: the first corner plus weighted
    differences). Weights off by 2e-6 fail."""
    ulp = np.spacing(np.maximum(np.abs(a), 1.0).astype(np.float32)).astype(np.float64)
    err = np.abs(a - b)
    assert np.all(err <= 4 * ulp), (what, err.max(), (err / ulp).max())


def _pair(**kw):
    a = mi.load_dict(dict(type="bitmap", **kw))
    b = mi.load_dict(dict(type="ellipse_bitmap", **kw))
    return a, b


def test01_loads_from_xml_and_dict(variants_rgb, images):
    xml = f"""<scene version="3.0.0">
        <shape type="rectangle">
            <bsdf type="diffuse">
                <texture type="ellipse_bitmap" name="reflectance">
                    <string name="filename" value="{images['png_rgb']}"/>
                    <string name="filter_type" value="bilinear"/>
                    <float name="radius" value="0.7"/>
                </texture>
            </bsdf>
        </shape>
    </scene>"""
    scene = mi.load_string(xml)
    assert "EllipseBitmap" in str(scene.shapes()[0].bsdf())
    tex = mi.load_dict({"type": "ellipse_bitmap", "filename": images["exr_y"]})
    assert tex.filter_type == "ewa" and tex.needs_footprint
    assert list(tex.resolution()) == [1000, 600]


def test02_register_is_idempotent_and_follows_variant(images):
    mi.set_variant("scalar_rgb")
    assert mi_ellipse.register() == "scalar_rgb"
    assert mi_ellipse.register() == "scalar_rgb"
    t1 = mi.load_dict({"type": "ellipse_bitmap", "filename": images["exr_1x7"]})
    mi.set_variant("llvm_ad_rgb")
    mi_ellipse.register()
    t2 = mi.load_dict({"type": "ellipse_bitmap", "filename": images["exr_1x7"]})
    assert t1.variant_name() == "scalar_rgb" and t2.variant_name() == "llvm_ad_rgb"


@pytest.mark.parametrize("image", ["png_rgb", "exr_y", "exr_1x7", "exr_7x1"])
@pytest.mark.parametrize("filter_type", ["nearest", "bilinear"])
@pytest.mark.parametrize("wrap_mode", WRAPS)
def test03_parity_with_bitmap(variants_rgb, images, image, filter_type, wrap_mode):
    """1e4 random uv inside and far outside [0, 1] (2e3 in scalar variants,
    evaluated one at a time), with a rotating and scaling to_uv: the
    README's few ulp (see _assert_parity)."""
    # (crc32, not hash(): Python salts string hashes per process)
    rng = np.random.default_rng(zlib.crc32(f"{image} {filter_type} {wrap_mode}".encode()))
    to_uv = mi.ScalarTransform4f().rotate([0, 0, 1], 33).scale([2.5, 1.5, 1])
    kw = dict(filename=images[image], filter_type=filter_type, wrap_mode=wrap_mode, to_uv=to_uv)
    a, b = _pair(**kw)
    half = 5000 if dr.is_jit_v(mi.Float) else 1000
    uv = np.concatenate([rng.uniform(0, 1, (half, 2)), rng.uniform(-40, 40, (half, 2))])
    for method in ["eval", "eval_1"] + (["eval_3"] if "rgb" in image else []):
        va, vb = evaluate(a, uv, method=method), evaluate(b, uv, method=method)
        assert np.all(np.isfinite(vb))
        _assert_parity(va, vb, method)


def test04_parity_of_mean_and_tensor_input(variants_rgb):
    rng = np.random.default_rng(3)
    data = rng.random((13, 17, 3)).astype(np.float32)
    a = mi.load_dict({"type": "bitmap", "data": mi.TensorXf(data)})
    b = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data), "filter_type": "bilinear"})
    assert abs(_f(a.mean()) - _f(b.mean())) < 1e-5
    assert list(a.resolution()) == list(b.resolution()) == [17, 13]
    assert b.is_spatially_varying()
    uv = rng.uniform(-3, 3, (2000, 2))
    _assert_parity(evaluate(a, uv), evaluate(b, uv))


def _box_reference(fine, w, h):
    """Coarse texels as integrals of the piecewise-constant fine image over
    each coarse texel's rectangle, via an integral image (independent of the
    library's separable overlap matrices)."""
    H, W, C = fine.shape
    cum = np.zeros((H + 1, W + 1, C))
    cum[1:, 1:] = np.cumsum(np.cumsum(fine.astype(np.float64), 0), 1)

    def integral(x, y):  # integral over [0, x] x [0, y], x, y in fine texels
        x0, y0 = min(int(np.floor(x)), W - 1), min(int(np.floor(y)), H - 1)
        fx, fy = x - x0, y - y0
        c00, c10, c01, c11 = cum[y0, x0], cum[y0, x0 + 1], cum[y0 + 1, x0], cum[y0 + 1, x0 + 1]
        return (c00 * (1 - fx) * (1 - fy) + c10 * fx * (1 - fy)
                + c01 * (1 - fx) * fy + c11 * fx * fy)

    out = np.zeros((h, w, C))
    sx, sy = W / w, H / h
    for j in range(h):
        for i in range(w):
            x0, x1, y0, y1 = i * sx, (i + 1) * sx, j * sy, (j + 1) * sy
            s = integral(x1, y1) - integral(x0, y1) - integral(x1, y0) + integral(x0, y0)
            out[j, i] = s / (sx * sy)
    return out


@pytest.mark.parametrize("shape", [(8, 8), (7, 5), (1, 9), (6, 1), (13, 3), (1, 1)])
def test05_pyramid_is_exact_box_reduction(shape):
    rng = np.random.default_rng(shape[0] * 31 + shape[1])
    fine = rng.random(shape + (3,)).astype(np.float32)
    levels = build_levels(fine)
    H, W = shape
    assert [(lv.shape[1], lv.shape[0]) for lv in levels] == level_sizes(W, H)
    assert levels[-1].shape[:2] == (1, 1)
    assert np.array_equal(levels[0], fine)  # level 0 is never resampled
    for lower, upper in zip(levels[:-1], levels[1:]):
        h, w = upper.shape[:2]
        assert w == (lower.shape[1] + 1) // 2 and h == (lower.shape[0] + 1) // 2
        np.testing.assert_allclose(upper, _box_reference(lower, w, h), atol=1e-5)
    # The mean survives every level (no dropped or doubled rows/columns).
    np.testing.assert_allclose(levels[-1][0, 0], fine.mean((0, 1)), atol=1e-5)


def test06_srgb_decoded_before_filtering(variant_llvm_ad_rgb, tmp_path):
    """8-bit sRGB is linearised before averaging: a 2x2 black/white
    checker's coarsest level is 0.5 (linear), not srgb_to_linear(0.5)."""
    img = np.zeros((2, 2, 3), np.uint8)
    img[0, 0] = img[1, 1] = 255
    path = str(tmp_path / "c.png")
    mi.Bitmap(img, mi.Bitmap.PixelFormat.RGB).write(path)
    tex = mi.load_dict({"type": "ellipse_bitmap", "filename": path})
    np.testing.assert_allclose(tex.pyramid.levels[-1][0, 0], 0.5, atol=1e-6)
    raw = mi.load_dict({"type": "ellipse_bitmap", "filename": path, "raw": True})
    np.testing.assert_allclose(raw.pyramid.levels[-1][0, 0], 0.5, atol=1e-6)
    img[0, 0] = img[1, 1] = 128
    mi.Bitmap(img, mi.Bitmap.PixelFormat.RGB).write(path)
    tex = mi.load_dict({"type": "ellipse_bitmap", "filename": path})
    lin = ((128 / 255 + 0.055) / 1.055) ** 2.4
    np.testing.assert_allclose(tex.pyramid.levels[-1][0, 0], lin / 2, atol=1e-5)


def test07_nonfinite_uv_gives_mean(variants_rgb):
    data = np.random.default_rng(1).random((5, 4, 3)).astype(np.float32)
    for ft in ["nearest", "bilinear", "trilinear", "anisotropic", "ewa"]:
        tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data), "filter_type": ft})
        uv = np.array([[np.nan, 0.5], [0.5, np.inf], [-np.inf, np.nan]])
        out = evaluate(tex, uv, np.full((3, 4), 0.1))
        np.testing.assert_allclose(out, np.tile(data.mean((0, 1)), (3, 1)), atol=1e-5)


def test08_parameters_changed_rebuilds_pyramid(variant_llvm_ad_rgb):
    data = np.zeros((8, 8, 3), np.float32)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data)})
    params = mi.traverse(tex)
    assert "data" in params and "to_uv" in params
    params["data"] = mi.TensorXf(np.full((4, 6, 3), 0.25, np.float32))
    params.update()
    assert list(tex.resolution()) == [6, 4]
    assert tex.pyramid.level_count == 4
    out = evaluate(tex, [[0.3, 0.3]], [[0.5, 0, 0, 0.5]])
    np.testing.assert_allclose(out, 0.25, atol=1e-6)
    np.testing.assert_allclose(_f(tex.mean()), 0.25, atol=1e-6)


def test10_bad_data_fails_at_load(variant_scalar_rgb, tmp_path):
    cases = [
        (dict(filename=str(tmp_path / "missing.png")), ["filename", "No such file or directory"]),
        (dict(data=mi.TensorXf(np.zeros((0, 4, 3), np.float32))), ["at least 1x1"]),
        (dict(data=mi.TensorXf(np.zeros((4, 4, 2), np.float32))), ["data", "shape", "1 or 3"]),
        (dict(data=mi.TensorXf(np.full((2, 2, 1), np.nan, np.float32))), ["NaN"]),
        (dict(), ["filename", "bitmap", "data"]),
    ]
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    cases.append((dict(filename=str(bad)), ["filename", "could not read"]))
    for kw, words in cases:
        with pytest.raises(Exception) as err:
            mi.load_dict(dict(type="ellipse_bitmap", **kw))
        for w in words:
            assert w in str(err.value), (w, str(err.value))


@pytest.mark.parametrize("bsdf", [
    {"type": "plastic", "diffuse_reflectance": "TEX"},
    {"type": "normalmap", "normalmap": "TEX_RAW", "bsdf": {"type": "diffuse"}},
    {"type": "blendbsdf", "weight": "TEX", "bsdf_0": {"type": "diffuse"},
     "bsdf_1": {"type": "conductor"}},
    {"type": "bumpmap", "bumpmap": "TEX_RAW", "bsdf": {"type": "diffuse"}},
    {"type": "mask", "opacity": "TEX", "bsdf": {"type": "diffuse"}},
])
def test11_cpp_plugins_call_every_method(variant_llvm_ad_rgb, bsdf):
    """C++ BSDFs call mean/eval_1/eval_3/eval_1_grad: a missing one crashes."""
    rng = np.random.default_rng(0)

    def tex(raw):
        return {"type": "ellipse_bitmap", "raw": raw, "filter_type": "bilinear",
                "data": mi.TensorXf(rng.random((8, 8, 3)).astype(np.float32))}

    def fill(d):
        return {k: (tex(v == "TEX_RAW") if v in ("TEX", "TEX_RAW") else
                    fill(v) if isinstance(v, dict) else v) for k, v in d.items()}

    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "path", "max_depth": 3},
        "sensor": {"type": "perspective", "to_world": mi.ScalarTransform4f().look_at(
            origin=[0, 0, 3], target=[0, 0, 0], up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": 16, "height": 16}},
        "shape": {"type": "rectangle", "bsdf": fill(bsdf)},
        "light": {"type": "constant"}})
    img = np.array(mi.render(scene, spp=2))
    assert np.all(np.isfinite(img)) and img.max() > 0


@pytest.mark.parametrize("variant", ["scalar_spectral", "llvm_ad_spectral"])
def test12_spectral_variants_render_like_bitmap(variant, tmp_path):
    """From a file (bitmap takes a *tensor* as sRGB-model coefficients in
    spectral variants; a file is converted by both)."""
    mi.set_variant(variant)
    mi_ellipse.register()
    rng = np.random.default_rng(5)
    path = str(tmp_path / "s.exr")
    mi.Bitmap(rng.random((6, 5, 3)).astype(np.float32), mi.Bitmap.PixelFormat.RGB).write(path)

    def render(tex_type):
        scene = mi.load_dict({
            "type": "scene", "integrator": {"type": "path", "max_depth": 2},
            "sensor": {"type": "perspective", "fov": 30, "to_world": mi.ScalarTransform4f().look_at(
                origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                "sampler": {"type": "independent"},
                "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}},
            "shape": {"type": "rectangle", "emitter": {"type": "area", "radiance": {
                "type": tex_type, "filter_type": "bilinear", "filename": path}}}})
        return np.array(mi.render(scene, spp=16, seed=1))

    a, b = render("bitmap"), render("ellipse_bitmap")
    assert np.all(np.isfinite(b))
    np.testing.assert_allclose(a, b, atol=1e-3)


def test13_traced_lookups_are_reused_only_where_valid(variant_llvm_ad_rgb):
    """A second lookup at the same interaction in the same basic block reuses
    the first (a BSDF's eval_pdf_sample traces its texture once); one in
    another block (here a symbolic conditional) or of another kind
    (``footprint_info`` counts texels) does not. Checked inside a symbolic
    call, against the same lookups evaluated one by one."""
    import drjit as dr
    rng = np.random.default_rng(13)
    data = rng.random((9, 11, 3)).astype(np.float32)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data)})
    n = 64
    uv = rng.uniform(0, 1, (n, 2)).astype(np.float32)
    jac = rng.normal(0, 0.05, (n, 4)).astype(np.float32)

    def interaction():
        si = dr.zeros(mi.SurfaceInteraction3f, n)
        si.uv = mi.Point2f(uv[:, 0], uv[:, 1])
        si.duv_dx = mi.Vector2f(jac[:, 0], jac[:, 1])
        si.duv_dy = mi.Vector2f(jac[:, 2], jac[:, 3])
        return si

    ref = np.array(tex.eval(interaction()))
    ref_count = np.array(tex.footprint_info(interaction())[3])
    mask = uv[:, 0] > 0.5

    def body(u, v, dx, dy):
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.uv, si.duv_dx, si.duv_dy = mi.Point2f(u, v), dx, dy
        first = tex.eval(si)
        again = tex.eval(si)                       # same block: reused
        inner = dr.if_stmt((si.uv,), u > 0.5, lambda q: tex.eval(si) * 2.0,
                           lambda q: mi.Color3f(0.0))
        after = tex.eval(si)                       # after the conditional: a new block
        count = tex.footprint_info(si)[3]
        # A lookup made inside a conditional is not reused after it.
        inner_count = dr.if_stmt((si.uv,), u > 0.5, lambda q: tex.footprint_info(si)[3],
                                 lambda q: mi.Float(0.0))
        count_after = tex.footprint_info(si)[3]
        return first, again, inner, after, count, inner_count, count_after

    si = interaction()
    # (A mask as dr.switch's last argument would be taken as its active mask.)
    out = dr.switch(mi.UInt32(dr.opaque(mi.UInt32, 0, n)), [body], si.uv.x, si.uv.y,
                    si.duv_dx, si.duv_dy)
    first, again, inner, after, count, inner_count, count_after = (np.array(v) for v in out)
    for name, v in (("first", first), ("again", again), ("after", after)):
        assert np.abs(v - ref).max() <= 1e-6, (name, np.abs(v - ref).max())
    np.testing.assert_allclose(inner[:, mask], 2.0 * ref[:, mask], atol=1e-6)
    np.testing.assert_array_equal(count, ref_count)
    np.testing.assert_array_equal(count_after, ref_count)
    np.testing.assert_array_equal(inner_count[mask], ref_count[mask])
    assert ref_count.max() > 4       # (the footprints cover more than a bilinear lookup)
