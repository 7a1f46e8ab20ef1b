"""Textured emitters and projectors importance-sampled as Mitsuba's bitmap
(mi_ellipse.emitter_sampling): pdf_position, sample_position and
sample_spectrum against bitmap's, the density against a numpy oracle and a
histogram, and renders (ptracer, direct) against the same scenes with bitmap.

Every comparison is on a 7x5 (non-square, non-power-of-two) texture of
contrast ~50:1, so that uniform sampling fails each test by far."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_ellipse
from mi_ellipse.pyramid import LUMINANCE

W, H = 7, 5
FILTERS = ["nearest", "bilinear", "ewa"]
WRAPS = ["repeat", "mirror", "clamp"]
VARIANTS = ["scalar_rgb", "llvm_ad_rgb", "scalar_spectral", "llvm_ad_spectral"]


def _texels(channels, seed=3):
    rng = np.random.default_rng(seed)
    return (rng.random((H, W, channels)) ** 3 * 0.98 + 0.02).astype(np.float32)


def _pair(channels=3, filter_type="bilinear", wrap_mode="repeat", texels=None, **kw):
    """(bitmap, ellipse_bitmap) on the same texels; ``bitmap`` gets
    ``bilinear`` for our filtered modes (their level-0 reconstruction)."""
    x = _texels(channels) if texels is None else texels
    ft = "nearest" if filter_type == "nearest" else "bilinear"
    # A fresh mi.Bitmap for each: bitmap converts a Bitmap it is given in
    # place in spectral variants (to sRGB-model coefficients).
    a = mi.load_dict(dict(type="bitmap", bitmap=mi.Bitmap(x), filter_type=ft,
                          wrap_mode=wrap_mode, **kw))
    b = mi.load_dict(dict(type="ellipse_bitmap", bitmap=mi.Bitmap(x), filter_type=filter_type,
                          wrap_mode=wrap_mode, **kw))
    return a, b


def _set_variant(variant):
    if variant not in mi.variants():
        pytest.skip(f"variant {variant} is not available")
    mi.set_variant(variant)
    mi_ellipse.register()


def _pdf(tex, u, v):
    """tex.pdf_position at the points (u, v), float64 (N,)."""
    u, v = np.asarray(u, np.float32).ravel(), np.asarray(v, np.float32).ravel()
    if dr.is_jit_v(mi.Float):
        return np.array(tex.pdf_position(mi.Point2f(u, v)), dtype=np.float64)
    return np.array([tex.pdf_position(mi.Point2f(float(a), float(b))) for a, b in zip(u, v)])


def _sample(tex, s):
    """tex.sample_position of the samples s (N, 2): uv (N, 2), pdf (N,)."""
    s = np.asarray(s, np.float32)
    if dr.is_jit_v(mi.Float):
        uv, pdf = tex.sample_position(mi.Point2f(s[:, 0], s[:, 1]))
        return np.array(uv, dtype=np.float64).T, np.array(pdf, dtype=np.float64)
    out = [tex.sample_position(mi.Point2f(float(a), float(b))) for a, b in s]
    return (np.array([[p[0][0], p[0][1]] for p in out]), np.array([p[1] for p in out]))


def _grid(n_per_texel):
    """Midpoints of cells of 1/(2 n) texel, aligned to half texels: the
    reconstruction is bilinear (or constant) inside each, so the midpoint
    rule integrates it exactly. Returns (u, v) of shape (2 n H, 2 n W)."""
    nu, nv = 2 * n_per_texel * W, 2 * n_per_texel * H
    return np.meshgrid((np.arange(nu) + 0.5) / nu, (np.arange(nv) + 0.5) / nv)


def _oracle_pdf(texels, bilinear, wrap_mode, u, v):
    """numpy density: bitmap's texel weights (value or luminance), the
    texel's (nearest) or the bilinear interpolant of them, normalised."""
    w = texels[:, :, 0] if texels.shape[2] == 1 else texels.astype(np.float64) @ LUMINANCE
    w = w / w.sum() * (W * H)

    def wrap(i, n):
        if wrap_mode == "clamp":
            return np.clip(i, 0, n - 1)
        if wrap_mode == "repeat":
            return np.mod(i, n)
        m = np.mod(i, 2 * n)
        return np.where(m < n, m, 2 * n - 1 - m)

    if not bilinear:
        return w[wrap(np.floor(v * H).astype(int), H), wrap(np.floor(u * W).astype(int), W)]
    x, y = u * W - 0.5, v * H - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    t = lambda dx, dy: w[wrap(y0 + dy, H), wrap(x0 + dx, W)]
    return ((1 - fy) * ((1 - fx) * t(0, 0) + fx * t(1, 0))
            + fy * ((1 - fx) * t(0, 1) + fx * t(1, 1)))


@pytest.mark.parametrize("wrap_mode", WRAPS)
@pytest.mark.parametrize("filter_type", FILTERS)
@pytest.mark.parametrize("channels", [1, 3])
def test01_pdf_position_matches_bitmap(variants_rgb, channels, filter_type, wrap_mode):
    """On a grid over [-0.25, 1.25]^2 (the wrap modes outside [0, 1]) and at
    random points."""
    a, b = _pair(channels, filter_type, wrap_mode)
    u, v = np.meshgrid(np.linspace(-0.25, 1.25, 31), np.linspace(-0.25, 1.25, 23))
    rng = np.random.default_rng(1)
    u = np.concatenate([u.ravel(), rng.random(200)])
    v = np.concatenate([v.ravel(), rng.random(200)])
    pa, pb = _pdf(a, u, v), _pdf(b, u, v)
    assert pa.std() > 0.3 * pa.mean()  # the test has power against uniform sampling
    np.testing.assert_allclose(pb, pa, rtol=1e-5)


@pytest.mark.parametrize("wrap_mode", WRAPS)
@pytest.mark.parametrize("filter_type", FILTERS)
@pytest.mark.parametrize("channels", [1, 3])
def test02_sample_position_matches_bitmap(variants_rgb, channels, filter_type, wrap_mode):
    """The same samples land at the same uv with the same pdf."""
    a, b = _pair(channels, filter_type, wrap_mode)
    s = np.random.default_rng(2).random((300, 2))
    (uva, pa), (uvb, pb) = _sample(a, s), _sample(b, s)
    np.testing.assert_allclose(uvb, uva, atol=1e-6)
    np.testing.assert_allclose(pb, pa, rtol=1e-5)
    assert np.all((uvb >= 0) & (uvb <= 1))


def test03_to_uv_is_not_applied_as_bitmap(variant_llvm_ad_rgb):
    """bitmap samples the stored texels in the shape's uv and ignores
    ``to_uv`` there (its eval applies it): so do we."""
    to_uv = mi.ScalarTransform4f().translate([0.3, 0.1, 0]).rotate([0, 0, 1], 30).scale([2, 1.5, 1])
    a, b = _pair(3, "ewa", "repeat", to_uv=to_uv)
    _, plain = _pair(3, "ewa", "repeat")
    s = np.random.default_rng(4).random((300, 2))
    (uva, pa), (uvb, pb), (uvp, pp) = _sample(a, s), _sample(b, s), _sample(plain, s)
    np.testing.assert_allclose(uvb, uva, atol=1e-6)
    np.testing.assert_allclose(pb, pa, rtol=1e-5)
    np.testing.assert_allclose(uvb, uvp, atol=0)
    u, v = np.meshgrid(np.linspace(0, 1, 29), np.linspace(0, 1, 17))
    np.testing.assert_allclose(_pdf(b, u, v), _pdf(a, u, v), rtol=1e-5)


@pytest.mark.parametrize("wrap_mode", WRAPS)
@pytest.mark.parametrize("filter_type", ["nearest", "bilinear"])
@pytest.mark.parametrize("channels", [1, 3])
def test04_pdf_is_the_normalised_reconstruction(variants_rgb, channels, filter_type, wrap_mode):
    """The density integrates to 1 (exact midpoint quadrature) and is the
    numpy oracle's: the texel values (luminance for RGB) reconstructed as
    the texture reconstructs them (bilinear for every filter but nearest)."""
    x = _texels(channels)
    _, b = _pair(channels, filter_type, wrap_mode, texels=x)
    u, v = _grid(3)
    p = _pdf(b, u, v)
    assert abs(p.mean() - 1.0) < 1e-5
    # float32 CDF differences: ~1e-7 of a row's sum per texel, relative.
    np.testing.assert_allclose(p, _oracle_pdf(x, filter_type != "nearest", wrap_mode,
                                              u.ravel(), v.ravel()), rtol=2e-4)


@pytest.mark.parametrize("wrap_mode", ["repeat", "clamp"])
@pytest.mark.parametrize("filter_type", ["nearest", "ewa"])
@pytest.mark.parametrize("channels", [1, 3])
def test05_samples_follow_bitmaps_density(variant_llvm_ad_rgb, channels, filter_type, wrap_mode):
    """A histogram of 400k samples over half-texel cells against bitmap's
    density integrated over each cell: chi-square below dof + 6 sd (fixed
    seed; uniform sampling gives ~1e5)."""
    a, b = _pair(channels, filter_type, wrap_mode)
    n = 400_000
    uv, _ = _sample(b, np.random.default_rng(5).random((n, 2)))
    cu, cv = 2 * W, 2 * H
    counts, _, _ = np.histogram2d(uv[:, 1], uv[:, 0], bins=[cv, cu], range=[[0, 1], [0, 1]])
    u, v = _grid(4)  # 4 x 4 quadrature nodes per half-texel cell
    mass = _pdf(a, u, v).reshape(cv, 4, cu, 4).mean(axis=(1, 3)) / (cu * cv)
    assert abs(mass.sum() - 1) < 1e-5
    expected = n * mass
    chi2 = np.sum((counts - expected) ** 2 / expected)
    dof = cu * cv - 1
    assert chi2 < dof + 6 * np.sqrt(2 * dof), chi2


def _emitter_scene(tex, emitter="area", integrator="ptracer", width=24, height=16):
    T = mi.ScalarTransform4f
    scene = {
        "type": "scene",
        "integrator": {"type": integrator, "max_depth": 3} if integrator != "direct"
        else {"type": "direct"},
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at([0, -2.5, 2.0], [0, 0, 0], [0, 0, 1]),
                   "sampler": {"type": "independent"},
                   "film": {"type": "hdrfilm", "width": width, "height": height,
                            "rfilter": {"type": "box"}}},
        "floor": {"type": "rectangle", "to_world": T().scale(2), "bsdf": {"type": "diffuse"}},
    }
    if emitter == "area":
        # Facing the floor; the camera sees its back only.
        scene["light"] = {"type": "rectangle", "to_world": T().translate([0, 0.8, 0.6])
                          .rotate([1, 0, 0], 180).scale([0.7, 0.5, 1]),
                          "emitter": {"type": "area", "radiance": tex}}
    else:
        scene["light"] = {"type": "projector", "fov": 40, "irradiance": tex,
                          "to_world": T().look_at([0, 0.5, 2], [0, 0, 0], [0, 1, 0])}
    return mi.load_dict(scene)


def _tex_dict(tex_type, x, filter_type):
    ft = filter_type if tex_type == "ellipse_bitmap" else (
        "nearest" if filter_type == "nearest" else "bilinear")
    return {"type": tex_type, "bitmap": mi.Bitmap(x), "filter_type": ft}


@pytest.mark.parametrize("emitter", ["area", "projector"])
@pytest.mark.parametrize("variant", VARIANTS)
def test06_ptracer_renders_textured_emitters_as_bitmap(variant, emitter):
    """ptracer (which calls sample_position and sample_spectrum) renders a
    textured area light or projector; same seed, same image as bitmap's
    (the same samples, the same weights) up to float rounding."""
    _set_variant(variant)
    x = _texels(3)
    spp = 2 if variant.startswith("scalar") else 8

    def render(tex_type):
        scene = _emitter_scene(_tex_dict(tex_type, x, "ewa"), emitter)
        return np.array(mi.render(scene, spp=spp, seed=3), dtype=np.float64)

    a, b = render("bitmap"), render("ellipse_bitmap")
    assert np.all(np.isfinite(b)) and a.mean() > 0
    assert abs(b.mean() / a.mean() - 1) < 1e-4
    np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-5 * a.max())


def test07_direct_variance_matches_bitmap(variant_llvm_ad_rgb):
    """direct, 16 spp, an area light with three bright texels on a dim
    ground: per-pixel variance over 8 seeds within 5% of bitmap's (uniform
    sampling: ~6x)."""
    x = np.full((H, W, 3), 0.01, np.float32)
    x[1, 5], x[3, 1], x[4, 3] = (1.0, 0.9, 0.8), (0.5, 0.7, 1.0), 0.3

    def variance(tex_type):
        scene = _emitter_scene(_tex_dict(tex_type, x, "ewa"), integrator="direct")
        imgs = np.stack([np.array(mi.render(scene, spp=16, seed=k), dtype=np.float64)
                         for k in range(8)])
        return imgs.mean(axis=0), imgs.var(axis=0, ddof=1).mean()

    (ma, va), (mb, vb) = variance("bitmap"), variance("ellipse_bitmap")
    assert ma.mean() > 0 and va > 0
    assert abs(mb.mean() / ma.mean() - 1) < 1e-3
    assert abs(vb / va - 1) < 0.05, vb / va


def test08_data_update_rebuilds_the_distribution(variants_rgb):
    """A texture already sampled and then given new ``data`` samples the new
    texels (as bitmap, which rebuilds its distribution then)."""
    x = _texels(3, seed=8)
    a, b = _pair(3, "bilinear", "repeat", texels=x)
    u, v = np.meshgrid(np.linspace(0, 1, 15), np.linspace(0, 1, 11))
    before = _pdf(b, u, v)
    np.testing.assert_allclose(before, _pdf(a, u, v), rtol=1e-5)
    y = np.ascontiguousarray(x[::-1, ::-1] ** 2)
    for tex in (a, b):
        params = mi.traverse(tex)
        params["data"] = mi.TensorXf(y)
        params.update()
    after = _pdf(b, u, v)
    assert np.abs(after / before - 1).max() > 0.5
    np.testing.assert_allclose(after, _pdf(a, u, v), rtol=1e-5)


@pytest.mark.parametrize("variant", VARIANTS)
def test09_sample_spectrum_and_pdf_spectrum_as_bitmap(variant):
    """sample_spectrum: spectral variants, wavelengths uniform over Mitsuba's
    CIE range weighted by value x range; RGB, the value itself. pdf_spectrum
    is not implemented by bitmap (Texture's base raises): neither by us."""
    _set_variant(variant)
    a, b = _pair(3, "ewa", "repeat")
    rng = np.random.default_rng(9)
    for k in range(4 if variant.startswith("scalar") else 1):
        n = 1 if variant.startswith("scalar") else 64
        uv, s = rng.random((n, 2)), rng.random((n, 4))
        si = dr.zeros(mi.SurfaceInteraction3f, n) if n > 1 else dr.zeros(mi.SurfaceInteraction3f)
        si.uv = (mi.Point2f(uv[:, 0], uv[:, 1]) if n > 1
                 else mi.Point2f(float(uv[0, 0]), float(uv[0, 1])))
        Wav = type(si.wavelengths)
        sample = Wav(*(s[:, i] if n > 1 else float(s[0, i]) for i in range(dr.size_v(Wav))))
        (wa, va), (wb, vb) = a.sample_spectrum(si, sample), b.sample_spectrum(si, sample)
        np.testing.assert_allclose(np.array(wb), np.array(wa), rtol=1e-6)
        np.testing.assert_allclose(np.array(vb), np.array(va), rtol=1e-5, atol=1e-7)
        assert np.all(np.array(vb) > 0)
    with pytest.raises(RuntimeError, match="not implemented"):
        a.pdf_spectrum(si)
    with pytest.raises(RuntimeError, match="pdf_spectrum.*not implemented"):
        b.pdf_spectrum(si)


def test10_frozen_render_follows_data_updates(variant_llvm_ad_rgb):
    """dr.freeze finds the distribution (a direct attribute of the plugin):
    after a ``data`` update the frozen render equals a plain one. As with
    bitmap, the first render builds the distribution outside the frozen
    function (building it inside the recording fails for bitmap too)."""
    x = _texels(3, seed=10)
    scene = _emitter_scene(_tex_dict("ellipse_bitmap", x, "ewa"), integrator="direct")
    mi.render(scene, spp=4, seed=0)
    frozen = dr.freeze(lambda scene, seed: mi.render(scene, spp=4, seed=seed))
    frozen(scene, mi.UInt32(1))
    frozen(scene, mi.UInt32(2))
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("radiance.data"))
    params[key] = mi.TensorXf(np.ascontiguousarray(x[::-1] ** 3))
    params.update()
    a = np.array(frozen(scene, mi.UInt32(2)))
    b = np.array(mi.render(scene, spp=4, seed=2))
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("source", ["numpy", "device"])
def test11_jit_tables_are_mitsubas_discrete_distribution(variant_llvm_ad_rgb, source):
    """JIT variants keep DiscreteDistribution2D's tables as plain arrays
    (built from numpy while a call is traced, on the device otherwise): the
    same texel, probability and re-uniformised sample as Mitsuba's class,
    and the same texel probabilities."""
    from mi_ellipse import emitter_sampling as es
    x = _texels(1, seed=11)[:, :, 0] ** 2
    ref = mi.DiscreteDistribution2D(x)
    weights = x if source == "numpy" else mi.Float(x.ravel())
    tables = es.build_distribution(weights, W, H)
    assert isinstance(tables, tuple)
    s = np.random.default_rng(12).random((2000, 2)).astype(np.float32)
    s[:4] = [[0, 0], [1, 1], [0, 1], [1, 0]]
    s = mi.Point2f(s[:, 0], s[:, 1])
    (pa, qa, ra), (pb, qb, rb) = ref.sample(s), es._jit_pick(tables, W, H, s, True)
    np.testing.assert_array_equal(np.array(pb), np.array(pa))
    np.testing.assert_allclose(np.array(qb), np.array(qa), rtol=1e-6)
    np.testing.assert_allclose(np.array(rb), np.array(ra), atol=1e-5)
    i, j = np.meshgrid(np.arange(W), np.arange(H))
    i, j = mi.UInt32(i.ravel()), mi.UInt32(j.ravel())
    np.testing.assert_allclose(np.array(es._probability(tables, W, i, j, True)),
                               np.array(ref.pdf(mi.Point2u(i, j))), rtol=1e-6)


def test12_frozen_step_that_changes_data_samples_the_new_texels(variant_llvm_ad_rgb):
    """A frozen function that sets new ``data`` and renders (an optimisation
    step): the distribution is rebuilt on the device inside the replay, so
    each replay equals a plain render of the same texels."""
    x = _texels(3, seed=12)
    scene = _emitter_scene(_tex_dict("ellipse_bitmap", x, "ewa"), integrator="direct")
    mi.render(scene, spp=4, seed=0)
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("radiance.data"))

    def step(scene, data, seed):
        params[key] = data
        params.update()
        return mi.render(scene, spp=4, seed=seed)

    frozen = dr.freeze(step)
    means = []
    for k in range(4):
        data = mi.TensorXf(np.ascontiguousarray(x ** (1 + k)))
        a = np.array(frozen(scene, data, mi.UInt32(2)))
        b = np.array(mi.render(scene, spp=4, seed=2))
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)
        means.append(a.mean())
    assert frozen.n_recordings < 4          # replayed, not only recorded
    assert len(set(means)) == 4
