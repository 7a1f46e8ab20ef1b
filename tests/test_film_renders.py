"""Renders with film-matched kernels against closed-form film integrals:
an orthographic camera over a textured emissive plane, where the
pixel -> uv map is affine, so the film's reference is an integral of the
bilinear texture computed here in numpy (dense sub-samples), not a render.
"""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_ellipse.film_kernel import strata
from probes import register_probe

RES = (16, 12)
TEX = 96           # texels across the plane [-1, 1]^2; the view is 1 wide: 3 texels a pixel


def _scene(rfilter, data, spp, **tex):
    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ellipse_path", "max_depth": 1},
        "sensor": {"type": "orthographic",
                   "to_world": T().look_at(origin=[0.03, 0.02, 2], target=[0.03, 0.02, 0],
                                           up=[0, 1, 0]) @ T().scale([0.5, 0.5, 1]),
                   "sampler": {"type": "independent", "sample_count": spp},
                   "film": {"type": "hdrfilm", "width": RES[0], "height": RES[1],
                            "pixel_format": "rgb", "rfilter": {"type": rfilter}}},
        "plane": {"type": "rectangle",
                  "emitter": {"type": "area", "radiance": {
                      "type": "ellipse_bitmap", "data": mi.TensorXf(data), "raw": True,
                      "filter_type": "ewa", "max_minor_texels": 1e4, **tex}}}})


def _uv_map(scene):
    """The affine film -> uv map, from three of the sensor's own rays
    (film position in pixels -> uv)."""
    sensor = scene.sensors()[0]
    pts = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)]
    uvs = []
    for x, y in pts:
        ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(x, y), mi.Point2f(0.5))
        si = scene.ray_intersect(ray)
        uvs.append(np.array([si.uv.x[0], si.uv.y[0]], np.float64))
    o = uvs[0]
    ax = (uvs[1] - o) / RES[0]
    ay = (uvs[2] - o) / RES[1]
    return lambda px, py: o[:, None] + np.outer(ax, px) + np.outer(ay, py)


def _bilinear(data, uv):
    h, w = data.shape[:2]
    x, y = uv[0] * w - 0.5, uv[1] * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    g = lambda i, j: data[np.mod(j, h), np.mod(i, w)]
    return ((1 - fx) * (1 - fy) * g(x0, y0) + fx * (1 - fy) * g(x0 + 1, y0)
            + (1 - fx) * fy * g(x0, y0 + 1) + fx * fy * g(x0 + 1, y0 + 1))


def _film_reference(scene, data, weight, radius, sub=24):
    """Each pixel: the bilinear texture weighted by weight(dx) weight(dy)
    over the filter's support around the pixel centre (sub-samples per
    pixel and axis), normalised."""
    uv_of = _uv_map(scene)
    offs = (np.arange(-radius * sub, radius * sub) + 0.5) / sub
    wx = weight(offs)
    out = np.zeros((RES[1], RES[0], data.shape[2]))
    OX, OY = np.meshgrid(offs, offs)
    W = (wx[None, :] * wx[:, None]).ravel()
    for j in range(RES[1]):
        for i in range(RES[0]):
            vals = _bilinear(data, uv_of(i + 0.5 + OX.ravel(), j + 0.5 + OY.ravel()))
            out[j, i] = (W[:, None] * vals).sum(0) / W.sum()
    return out


def _data(seed=3):
    return np.random.default_rng(seed).random((TEX, TEX, 1)).astype(np.float32)


@pytest.fixture(scope="module")
def box_reference():
    mi.set_variant("llvm_ad_rgb")
    import mi_ellipse
    mi_ellipse.register()
    data = _data()
    scene = _scene("box", data, 1)
    return data, _film_reference(scene, data, lambda d: (np.abs(d) < 0.5) * 1.0, 0.5, sub=48)


@pytest.mark.parametrize("spp", list(range(1, 17)))
def test01_box_film_tiles_every_spp(variant_llvm_ad_rgb, box_reference, spp):
    """Box film: for every spp in 1..16 the render (nx x ny strata, each
    footprint its stratum, the stratum's box kernel) equals the exact box
    integral of each pixel."""
    data, ref = box_reference
    img = np.array(mi.render(_scene("box", data, spp), spp=spp), np.float64)[..., :1]
    err = np.max(np.abs(img - ref))
    assert err <= 1e-3, (spp, strata(spp), err)


def test02_box_film_point_samples_would_fail(variant_llvm_ad_rgb, box_reference):
    """The tolerance means something: a bilinear render at 4 spp (stratum
    centres, no filtering) misses the box integral by far more."""
    data, ref = box_reference
    img = np.array(mi.render(_scene("box", data, 4, filter_type="bilinear"), spp=4),
                   np.float64)[..., :1]
    assert np.max(np.abs(img - ref)) > 2e-2


@pytest.fixture(scope="module")
def film_references():
    mi.set_variant("llvm_ad_rgb")
    import mi_ellipse
    mi_ellipse.register()
    data, out = _data(7), {}
    for rfilter in ("gaussian", "tent"):
        rf = mi.load_dict({"type": rfilter})
        weight = lambda d: np.array([rf.eval(float(v)) for v in d])
        out[rfilter] = _film_reference(_scene(rfilter, data, 1), data, weight, rf.radius())
    return data, out


@pytest.mark.parametrize("rfilter,spp", [("gaussian", 1), ("tent", 1), ("gaussian", 2),
                                         ("gaussian", 4), ("tent", 3)])
def test03_film_kernel_converges_to_the_film(variant_llvm_ad_rgb, film_references,
                                             rfilter, spp):
    """Gaussian (and tent) film: one sample per pixel (or per stratum)
    through the film's kernel gives the film's converged image (random
    texels: content up to the texture's Nyquist rate); the Gaussian EWA
    kernel does not."""
    data, refs = film_references
    ref = refs[rfilter]
    rf = mi.load_dict({"type": rfilter})
    img = np.array(mi.render(_scene(rfilter, data, spp), spp=spp), np.float64)[..., :1]
    # Interior pixels: the film splats no samples from outside the image
    # (sample_border is off), so the edge pixels' filters are cut there.
    b = int(np.ceil(rf.radius()))
    inner = (slice(b, -b), slice(b, -b))
    err = np.max(np.abs(img - ref)[inner])
    assert err <= 2e-3, err
    gauss = np.array(mi.render(_scene(rfilter, data, spp, kernel="gaussian"), spp=spp),
                     np.float64)[..., :1]
    assert np.max(np.abs(gauss - ref)[inner]) > 5 * err


# ----------------------------------------------- strata: positions, footprints
def _register_probe():
    """``strata_probe``: a footprint texture that returns what it is given,
    (|du/dx|, |dv/dy|, u^2), per sample."""
    register_probe("strata_probe", lambda self, si: mi.Color3f(
        dr.abs(si.duv_dx.x), dr.abs(si.duv_dy.y), si.uv.x * si.uv.x))


@pytest.mark.parametrize("spp", [1, 2, 3, 4, 6, 8, 12])
@pytest.mark.parametrize("jitter", [None, False])
def test04_strata_positions_and_footprints(variant_llvm_ad_rgb, spp, jitter):
    """What each sample hands the texture, against the stratum geometry:
    spp = nx x ny strata; a pixel's mean |du/dx| is the pixel's du/dx / nx,
    its mean |dv/dy| dv/dy / ny, and its mean u^2 that of the stratum
    centres, u_c^2 + a^2 (nx^2 - 1) / (12 nx^2) (a = du/dx). jitter=false:
    pixel centres with full-pixel footprints at every spp."""
    _register_probe()
    T = mi.ScalarTransform4f
    integ = {"type": "ellipse_path", "max_depth": 1}
    if jitter is not None:
        integ["jitter"] = jitter
    scene = mi.load_dict({
        "type": "scene", "integrator": integ,
        "sensor": {"type": "orthographic",
                   "to_world": T().look_at(origin=[0.03, 0.02, 2], target=[0.03, 0.02, 0],
                                           up=[0, 1, 0]) @ T().scale([0.5, 0.5, 1]),
                   "sampler": {"type": "independent", "sample_count": spp},
                   "film": {"type": "hdrfilm", "width": RES[0], "height": RES[1],
                            "pixel_format": "rgb", "rfilter": {"type": "box"}}},
        "plane": {"type": "rectangle",
                  "emitter": {"type": "area", "radiance": {"type": "strata_probe"}}}})
    img = np.array(mi.render(scene, spp=spp), np.float64)
    uv_of = _uv_map(scene)
    px, py = np.meshgrid(np.arange(RES[0]) + 0.5, np.arange(RES[1]) + 0.5)
    uc = uv_of(px.ravel(), py.ravel())[0].reshape(RES[1], RES[0])
    a = abs(uv_of(np.array([1.0]), np.array([0.0]))[0, 0] - uv_of(np.array([0.0]),
                                                                   np.array([0.0]))[0, 0])
    b = abs(uv_of(np.array([0.0]), np.array([1.0]))[1, 0] - uv_of(np.array([0.0]),
                                                                   np.array([0.0]))[1, 0])
    nx, ny = strata(spp) if jitter is None else (1, 1)
    np.testing.assert_allclose(img[..., 0], a / nx, rtol=1e-4)
    np.testing.assert_allclose(img[..., 1], b / ny, rtol=1e-4)
    spread = a * a * (nx * nx - 1) / (12.0 * nx * nx)
    np.testing.assert_allclose(img[..., 2], uc * uc + spread, rtol=0, atol=2e-6)
    if nx > 1:  # the spread is seen: pixel centres would fail
        assert spread > 20 * 2e-6
