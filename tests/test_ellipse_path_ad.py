"""Inverse rendering through ``mi.render`` with ``ellipse_path``:
path replay as Mitsuba's ``prb``, on the samples of ``render()``.

Gradients are checked against central finite differences of the same
renders: ``mi.render`` renders the gradient pass with ``seed_grad``, so the
finite differences render with that seed. With strata (no random pixel
positions) and emissive textures every image here is linear in the texels
and in a diffuse reflectance, so the two agree to float32 rounding."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

SEED, SEED_GRAD = 3, 9


def T():
    return mi.ScalarTransform4f()


def _texels(seed=3, shape=(16, 16, 3)):
    return np.random.default_rng(seed).uniform(0.1, 0.9, shape).astype(np.float32)


def _texture(filter_type):
    """A 16x16 RGB texture repeated 8 times: ``bitmap`` is Mitsuba's own."""
    d = {"type": "bitmap" if filter_type == "bitmap" else "ellipse_bitmap",
         "data": mi.TensorXf(_texels()), "to_uv": T().scale([8, 8, 1])}
    if filter_type != "bitmap":
        d["filter_type"] = filter_type
    return d


def _film(res, rfilter="box"):
    return {"type": "hdrfilm", "width": res[0], "height": res[1], "pixel_format": "rgb",
            "rfilter": {"type": rfilter}}


def _plane(filter_type, res=(16, 12), rfilter="box", **integrator):
    """The horizon plane of scenes/plane.xml, small: an emissive textured
    plane seen directly (max_depth 1)."""
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ellipse_path", "max_depth": 1, **integrator},
        "sensor": {"type": "perspective", "fov": 45, "fov_axis": "x",
                   "to_world": T().look_at(origin=[0, 1, 0], target=[0, -0.15, -5],
                                           up=[0, 1, 0]),
                   "film": _film(res, rfilter)},
        "plane": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(20),
                  "emitter": {"type": "area", "radiance": _texture(filter_type)}}})


def _mirror(filter_type, res=(16, 12)):
    """The textured emissive floor seen in a tilted mirror (max_depth 3)."""
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ellipse_path", "max_depth": 3},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, 1, 3], target=[0, 1, 0], up=[0, 1, 0]),
                   "film": _film(res)},
        "mirror": {"type": "rectangle", "to_world": T().translate([0, 1, 0]).rotate([1, 0, 0], 30),
                   "bsdf": {"type": "conductor"}},
        "plane": {"type": "rectangle",
                  "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(20),
                  "emitter": {"type": "area", "radiance": _texture(filter_type)}}})


def _room(filter_type="ewa", res=(12, 9)):
    """A textured area light over a diffuse floor (``rgb`` reflectance) and a
    textured diffuse wall: next-event estimation, BSDF sampling, MIS."""
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ellipse_path", "max_depth": 3},
        "sensor": {"type": "perspective", "fov": 50,
                   "to_world": T().look_at(origin=[0, 1.5, 4], target=[0, 0.3, 0], up=[0, 1, 0]),
                   "film": _film(res)},
        "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(2),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.5}}},
        "wall": {"type": "rectangle", "to_world": T().translate([0, 1, -2]).scale(2),
                 "bsdf": {"type": "diffuse", "reflectance": _texture(filter_type)}},
        "light": {"type": "rectangle",
                  "to_world": T().translate([0, 3, 0]).rotate([1, 0, 0], 90).scale(1.5),
                  "emitter": {"type": "area", "radiance": _texture(filter_type)}}})


def _weights(scene, seed=1, aovs=True):
    """Random image-space weights: the loss is sum(weights * image). With
    ``aovs=False`` the AOV channels weigh 0: their values (hundreds of texels
    a lookup) are splatted by a gaussian film with atomic adds whose order
    varies between renders, and their float32 rounding would swamp a
    finite difference of the radiance."""
    film = scene.sensors()[0].film()
    w, h = film.crop_size()
    base = film.base_channels_count()
    c = base + len(scene.integrator().aov_names())
    wts = np.random.default_rng(seed).normal(size=(h, w, c)).astype(np.float32)
    if not aovs:
        wts[..., base:] = 0.0
    return mi.TensorXf(wts)


def _loss(image, weights):
    return dr.sum(image * weights, axis=None)


def _reverse(scene, key, weights, spp):
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    image = mi.render(scene, params, spp=spp, seed=SEED, seed_grad=SEED_GRAD)
    dr.backward(_loss(image, weights))
    grad = np.array(dr.grad(params[key])).copy()
    _untrack(params, key)
    return params, grad


def _untrack(params, key):
    """Stop tracking ``key`` and rebuild what derives from it (a pyramid
    left tracked would attach every later scene's emitter calls: Mitsuba
    dispatches over all loaded emitters)."""
    dr.disable_grad(params[key])
    params.set_dirty(key)
    params.update()


def _finite_difference(scene, params, key, index, weights, spp, eps=1e-2):
    base = np.array(params[key]).copy()
    kind = type(params[key])
    losses = []
    for s in (1.0, -1.0):
        value = base.copy()
        value.reshape(-1)[index] += s * eps
        params[key] = kind(value)
        params.update()
        with dr.suspend_grad():
            image = mi.render(scene, spp=spp, seed=SEED_GRAD)
        # (float64: the AOV channels make the loss large, and a float32 sum
        # would cancel the difference away.)
        losses.append(float(np.sum(np.array(image, np.float64) * np.array(weights))))
    params[key] = kind(base)
    params.update()
    return (losses[0] - losses[1]) / (2 * eps)


def _check_gradient(scene, key, spp=1, count=4, rtol=2e-3, aov_weights=True):
    weights = _weights(scene, aovs=aov_weights)
    params, grad = _reverse(scene, key, weights, spp)
    flat = grad.reshape(-1)
    assert np.all(np.isfinite(flat))
    scale = np.abs(flat).max()
    assert scale > 1e-2, "gradient is (nearly) zero"
    # The largest entries, and a small one (a zero where the FD is not).
    picks = list(np.argsort(-np.abs(flat))[:count]) + [int(np.argsort(np.abs(flat))[len(flat) // 2])]
    worst = 0.0
    for i in picks:
        fd = _finite_difference(scene, params, key, int(i), weights, spp)
        worst = max(worst, abs(fd - flat[i]) / scale)
    assert worst < rtol, f"largest |AD - FD| / max|AD| = {worst:.2e}"
    return worst


# ------------------------------------------------------------------ primal
@pytest.mark.parametrize("spp", [1, 4])
@pytest.mark.parametrize("filter_type", ["ewa", "bilinear", "bitmap"])
@pytest.mark.parametrize("make", [_plane, _mirror])
def test01_gradient_pass_renders_the_primal_image(variant_llvm_ad_rgb, make, filter_type, spp):
    """The differential phases replay the samples of ``render()``: their
    primal image is render()'s for the same seed (strata, footprints, the
    film kernel, specular chains; ``bilinear`` and ``bitmap`` take the
    gated path without differentials, Mitsuba's C++ render loop)."""
    scene = make(filter_type)
    integ = scene.integrator()
    assert integ.traces_differentials(scene) == (filter_type == "ewa")
    image = np.array(mi.render(scene, spp=spp, seed=SEED))
    replayed = np.array(integ._render_ad(scene, 0, SEED, spp, dr.ADMode.Primal,
                                         primal_image=True))
    assert image.max() > 0.05
    assert np.abs(replayed - image).max() <= 1e-6


def test02_primal_with_attached_parameters_and_aovs(variant_llvm_ad_rgb):
    """mi.render with gradient-tracked texels gives the same image, AOVs
    included, as without."""
    scene = _plane("ewa", rfilter="gaussian", footprint_aovs=True)
    plain = np.array(mi.render(scene, spp=4, seed=SEED))
    params = mi.traverse(scene)
    dr.enable_grad(params["plane.emitter.radiance.data"])
    params.update()
    attached = mi.render(scene, params, spp=4, seed=SEED)
    assert dr.grad_enabled(attached)
    assert plain.shape[-1] == 3 + 4
    replayed = scene.integrator()._render_ad(scene, 0, SEED, 4, dr.ADMode.Primal,
                                             primal_image=True)
    for image in (np.array(attached), np.array(replayed)):
        assert np.abs(image[..., :3] - plain[..., :3]).max() <= 1e-6
        # (The texel-count AOV reaches ~13: the gaussian film's atomic
        # accumulation order moves its last bits.)
        np.testing.assert_allclose(image[..., 3:], plain[..., 3:], rtol=1e-5, atol=1e-6)
    _untrack(params, "plane.emitter.radiance.data")


# --------------------------------------------------------------- gradients
@pytest.mark.parametrize("filter_type", ["ewa", "trilinear", "anisotropic", "bilinear", "bitmap"])
@pytest.mark.parametrize("make", [_plane, _mirror])
def test03_texel_gradients_against_finite_differences(variant_llvm_ad_rgb, make, filter_type):
    """Directly seen (max_depth 1) and through a mirror (max_depth 3)."""
    _check_gradient(make(filter_type), "plane.emitter.radiance.data")


def test04_gradients_with_a_gaussian_film_strata_and_aovs(variant_llvm_ad_rgb):
    """4 spp on 2x2 strata, the gaussian film's kernel (splatted into the
    neighbours), footprint AOVs in the image (their weights are ignored)."""
    scene = _plane("ewa", rfilter="gaussian", footprint_aovs=True)
    _check_gradient(scene, "plane.emitter.radiance.data", spp=4, aov_weights=False)


@pytest.mark.parametrize("key", ["floor.bsdf.reflectance.value", "wall.bsdf.reflectance.data"])
def test05_bsdf_and_emitter_gradients(variant_llvm_ad_rgb, key):
    """A diffuse reflectance value and an EWA-textured diffuse wall."""
    _check_gradient(_room(), key, spp=4, count=3)


def test05b_textured_light_gradient(variant_llvm_ad_rgb):
    """The textured light, reached by next-event estimation and BSDF
    sampling. Its texture samples the light's surface by brightness (as
    ``bitmap``), so a finite difference of one texel moves every emitter
    sample and measures noise; scaling all texels leaves that distribution
    as it is. The check is the directional derivative along the texels
    themselves: sum(grad * data) against central differences of
    data * (1 +- eps)."""
    key = "light.emitter.radiance.data"
    scene = _room()
    weights = _weights(scene)
    params, grad = _reverse(scene, key, weights, 4)
    base = np.array(params[key]).copy()
    kind = type(params[key])
    ad = float(np.sum(grad * base))
    losses = []
    for s in (1.0, -1.0):
        params[key] = kind(base * (1.0 + s * 1e-2))
        params.update()
        with dr.suspend_grad():
            image = mi.render(scene, spp=4, seed=SEED_GRAD)
        losses.append(float(np.sum(np.array(image, np.float64) * np.array(weights))))
    params[key] = kind(base)
    params.update()
    fd = (losses[0] - losses[1]) / (2e-2)
    assert abs(ad) > 1e-2
    assert ad == pytest.approx(fd, rel=2e-3)


@pytest.mark.parametrize("make", [_plane, _mirror])
def test06_forward_equals_reverse(variant_llvm_ad_rgb, make):
    key = "plane.emitter.radiance.data"
    scene = make("ewa")
    weights = _weights(scene)
    _, grad = _reverse(scene, key, weights, 1)
    tangent = np.random.default_rng(5).normal(size=grad.shape).astype(np.float32)
    scene = make("ewa")   # a fresh graph from the texels to the pyramid
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    dr.set_grad(params[key], mi.TensorXf(tangent))
    params.update()
    dr.enqueue(dr.ADMode.Forward, params[key])
    dr.traverse(dr.ADMode.Forward, dr.ADFlag.ClearEdges)
    image = mi.render(scene, params, spp=1, seed=SEED, seed_grad=SEED_GRAD)
    forward = float(np.sum(np.array(dr.forward_to(image)) * np.array(weights)))
    _untrack(params, key)
    reverse = float(np.sum(grad * tangent))
    assert abs(reverse) > 1.0
    assert forward == pytest.approx(reverse, rel=1e-4)


# ------------------------------------------------------------------ errors
def test07_not_differentiable_is_an_error(variant_llvm_ad_rgb):
    """A parameter the replay cannot reach (a delta BSDF's value, sampled
    detached as in prb) is an error, not a silent zero gradient."""
    scene = _mirror("ewa")
    params = mi.traverse(scene)
    key = "mirror.bsdf.specular_reflectance.value"
    dr.enable_grad(params[key])
    params.update()
    image = mi.render(scene, params, spp=1, seed=SEED)
    with pytest.raises(RuntimeError, match="does not depend on any parameter being"):
        dr.backward(dr.sum(image, axis=None))


def test08_variant_without_ad_is_an_error(variant_scalar_rgb):
    scene = _plane("bilinear", res=(2, 2))
    with pytest.raises(RuntimeError, match="no automatic differentiation"):
        scene.integrator().render_backward(scene, None, mi.TensorXf(np.zeros((2, 2, 3))))
    with pytest.raises(RuntimeError, match="no automatic differentiation"):
        scene.integrator().render_forward(scene, None)
