"""Differentiable filtering: gradients of ellipse_bitmap lookups
with respect to its texels, through the Dr.Jit-built pyramid, in reverse and
forward mode, against the brute-force EWA weights and central finite
differences (the filters are linear in the texels, so both are exact up to
float32 rounding)."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_ellipse.pyramid import Pyramid, pack_levels_jit
from mi_ellipse.bench.selftest import surface_interactions
from test_ewa import brute_force_weights, random_footprints

FOOTPRINT_FILTERS = ["ewa", "trilinear", "anisotropic"]
WRAPS = ["repeat", "mirror", "clamp"]


def _texture(data, filter_type="ewa", **kw):
    """An ellipse_bitmap whose ``data`` is tracked by AD, set up the way
    Mitsuba's optimisation tutorials do it (traverse, enable_grad, update)."""
    kw.setdefault("radius", 0.5)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data),
                        "filter_type": filter_type, **kw})
    params = mi.traverse(tex)
    dr.enable_grad(params["data"])
    params.update()
    return tex, params


def _si(uv, jac):
    return surface_interactions(np.asarray(uv, np.float32), np.asarray(jac, np.float32))


def _loss(tex, si, coef):
    """sum_k coef[k] . value_k: one scalar from many lookups and channels."""
    v = tex.eval(si)
    c = [mi.Float(coef[:, i]) for i in range(3)]
    return dr.sum(v.x * c[0] + v.y * c[1] + v.z * c[2])


def _reverse_gradient(tex, params, si, coef):
    loss = _loss(tex, si, coef)
    # Keep the graph data -> pyramid: the default flags free it after one
    # backward pass (an optimisation loop rebuilds it with params.update()).
    dr.backward(loss, flags=dr.ADFlag.ClearVertices)
    grad = dr.grad(params["data"]).numpy().copy()
    dr.clear_grad(params["data"])
    return grad


def _loss_at(tex, params, data, si, coef):
    params["data"] = mi.TensorXf(data)
    params.update()
    with dr.suspend_grad():
        return float(_loss(tex, si, coef).numpy()[0])


def _central_differences(tex, params, data, si, coef, eps=0.25):
    """d loss / d texel by central differences on every texel. The lookups
    are linear in the texels: f(x + h) - f(x - h) over 2h is exact up to
    rounding."""
    fd = np.zeros_like(data)
    for idx in np.ndindex(*data.shape):
        plus, minus = data.copy(), data.copy()
        plus[idx] += eps
        minus[idx] -= eps
        fd[idx] = (_loss_at(tex, params, plus, si, coef) -
                   _loss_at(tex, params, minus, si, coef)) / (2 * eps)
    return fd


def _footprints(rng, n, shape, scale=(0.08, 0.5)):
    """Random uv and Jacobians with minor radii of about one to a few
    texels on a small texture, so that several levels are blended."""
    h, w = shape
    uv = rng.uniform(-0.5, 1.5, (n, 2))
    jac = rng.normal(0, 1, (n, 4)) * np.exp(rng.uniform(*np.log(scale), (n, 1)))
    jac *= np.array([1 / w, 1 / h, 1 / w, 1 / h]) * 10
    return uv, jac


@pytest.mark.parametrize("shape", [(8, 8), (7, 5), (1, 9), (13, 3), (1, 1), (37, 53)])
@pytest.mark.parametrize("channels", [1, 3])
def test01_jit_pyramid_is_the_numpy_pyramid(variant_llvm_ad_rgb, shape, channels):
    """The Dr.Jit build packs the same buffer as numpy, bit for bit."""
    rng = np.random.default_rng(shape[0] * 7 + shape[1])
    texels = rng.uniform(-1, 3, shape + (channels,)).astype(np.float32)
    flat = pack_levels_jit(mi.TensorXf(texels).array, shape[1], shape[0], channels)
    assert np.array_equal(flat.numpy(), Pyramid(texels).flat)
    # And the plugin uses it (its levels are read back from it).
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(texels)})
    assert tex.pyramid.flat_jit is not None
    for a, b in zip(tex.pyramid.levels, Pyramid(texels).levels):
        assert np.array_equal(a, b)


@pytest.mark.parametrize("wrap_mode", WRAPS)
def test02_ewa_gradient_is_the_kernel_weights(variant_llvm_ad_rgb, wrap_mode):
    """d lookup / d texel = w_i / sum w of the brute-force EWA (level 0, no
    clamping), per channel, for every texel of the texture."""
    H, W = 37, 53
    rng = np.random.default_rng(21)
    data = rng.random((H, W, 3)).astype(np.float32)
    tex, params = _texture(data, wrap_mode=wrap_mode, max_eccentricity=1e4,
                           max_minor_texels=1e4)
    uv, jac = random_footprints(rng, 6)
    worst = 0.0
    for u, j in zip(uv, jac):
        expected = brute_force_weights((H, W), u, j, wrap_mode)
        for channel in range(3):
            coef = np.zeros((1, 3))
            coef[0, channel] = 1.0
            grad = _reverse_gradient(tex, params, _si([u], [j]), coef)
            assert np.all(grad[..., [c for c in range(3) if c != channel]] == 0)
            worst = max(worst, np.max(np.abs(grad[..., channel] - expected)))
    assert worst <= 1e-6


@pytest.mark.parametrize("filter_type", FOOTPRINT_FILTERS)
@pytest.mark.parametrize("wrap_mode", WRAPS)
def test03_reverse_gradient_matches_finite_differences(variant_llvm_ad_rgb, filter_type,
                                                       wrap_mode):
    """Central differences on every texel of a small odd-sized texture,
    through all pyramid levels (many lookups summed, random weights)."""
    H, W = 7, 6
    rng = np.random.default_rng(3 * FOOTPRINT_FILTERS.index(filter_type) + WRAPS.index(wrap_mode))
    data = rng.random((H, W, 3)).astype(np.float32)
    tex, params = _texture(data, filter_type, wrap_mode=wrap_mode)
    uv, jac = _footprints(rng, 16, (H, W), scale=(0.1, 1.5))
    si, coef = _si(uv, jac), rng.uniform(-1, 1, (16, 3))
    grad = _reverse_gradient(tex, params, si, coef)
    fd = _central_differences(tex, params, data, si, coef)
    assert np.max(np.abs(grad - fd)) <= 1e-3 * np.max(np.abs(fd))
    # A normalised filter: each lookup's weights sum to one per channel.
    np.testing.assert_allclose(grad.sum((0, 1)), coef.sum(0), atol=1e-5)


@pytest.mark.parametrize("filter_type", FOOTPRINT_FILTERS + ["bilinear"])
def test04_forward_mode_matches_reverse_mode(variant_llvm_ad_rgb, filter_type):
    """A tangent on the texels gives d value = <gradient, tangent>, and a
    linear filter's value is <gradient, texels> itself."""
    H, W = 11, 9
    rng = np.random.default_rng(5)
    data = rng.random((H, W, 3)).astype(np.float32)
    tex, params = _texture(data, filter_type, wrap_mode="mirror")
    uv, jac = _footprints(rng, 8, (H, W))
    coef = np.array([[1.0, 0.0, 0.0]])
    for k in range(len(uv)):
        si = _si(uv[k:k + 1], jac[k:k + 1])
        grad = _reverse_gradient(tex, params, si, coef)[..., 0]
        with dr.suspend_grad():
            value = float(_loss(tex, si, coef).numpy()[0])
        np.testing.assert_allclose((grad * data[..., 0]).sum(), value, atol=1e-5)
        # Forward mode consumes the graph data -> pyramid: set the tangent,
        # evaluate, propagate; then rebuild the graph for the next lookup.
        tangent = rng.normal(0, 1, data.shape).astype(np.float32)
        dr.set_grad(params["data"], mi.TensorXf(tangent))
        d_loss = float(dr.forward_to(_loss(tex, si, coef)).numpy()[0])
        np.testing.assert_allclose(d_loss, (grad * tangent[..., 0]).sum(), atol=1e-5)
        params["data"] = mi.TensorXf(data + 0.0)
        dr.enable_grad(params["data"])
        params.update()


def test05_mean_and_repeated_updates(variant_llvm_ad_rgb):
    """mean() is differentiable (luminance weights / texel count), and every
    params.update() is seen (not only the first)."""
    data = np.random.default_rng(2).random((4, 5, 3)).astype(np.float32)
    tex, params = _texture(data)
    dr.backward(tex.mean())
    lum = np.array([0.212671, 0.715160, 0.072169])
    np.testing.assert_allclose(dr.grad(params["data"]).numpy(),
                               np.broadcast_to(lum / 20, (4, 5, 3)), rtol=1e-5)
    for value in (0.5, 0.25):
        params["data"] = mi.TensorXf(np.full((4, 5, 3), value, np.float32))
        params.update()
        np.testing.assert_allclose(tex.mean().numpy(), value, rtol=1e-6)


def test06_adam_recovers_texels_from_filtered_lookups(variant_llvm_ad_rgb):
    """mi.ad.Adam on params['data'], the tutorials' loop, drives filtered
    lookups of a flat start towards those of a target texture."""
    H, W = 8, 8
    rng = np.random.default_rng(4)
    target = rng.random((H, W, 3)).astype(np.float32)
    ref_tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(target),
                            "radius": 0.5})
    uv, jac = _footprints(rng, 256, (H, W), scale=(0.05, 0.2))
    si = _si(uv, jac)
    ref = ref_tex.eval(si)
    tex, params = _texture(np.full((H, W, 3), 0.5, np.float32))
    opt = mi.ad.Adam(lr=0.05)
    opt["data"] = params["data"]
    params.update(opt)
    losses = []
    for _ in range(30):
        loss = dr.mean(dr.square(tex.eval(si) - ref), axis=None)
        dr.backward(loss)
        opt.step()
        params.update(opt)
        losses.append(float(loss.numpy()[0]))
    assert losses[-1] < 0.1 * losses[0]


@pytest.mark.parametrize("integrator", ["prb", "direct_projective"])
def test07_mitsuba_ad_integrators_differentiate_through_it(variant_llvm_ad_rgb, integrator):
    """mi.render with a C++ AD integrator calling the Python texture inside
    its loops (Dr.Jit once miscompiled this for EWA). They give textures no
    footprint, so every filter is the bilinear lookup, gradients included."""
    data = np.random.default_rng(0).random((16, 16, 3)).astype(np.float32)
    grads = {}
    for ft in ("bilinear", "ewa", "trilinear", "anisotropic"):
        scene = mi.load_dict({
            "type": "scene", "integrator": {"type": integrator, "max_depth": 2},
            "sensor": {"type": "perspective", "fov": 45,
                       "to_world": mi.ScalarTransform4f().look_at(
                           origin=[0, 1, 0], target=[0, -0.15, -5], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 16, "height": 12},
                       "sampler": {"type": "independent", "sample_count": 1}},
            "plane": {"type": "rectangle",
                      "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(10),
                      "emitter": {"type": "area", "radiance": {
                          "type": "ellipse_bitmap", "data": mi.TensorXf(data),
                          "filter_type": ft}}}})
        params = mi.traverse(scene)
        key = "plane.emitter.radiance.data"
        dr.enable_grad(params[key])
        params.update()
        image = mi.render(scene, params, spp=1, seed=3)
        dr.backward(dr.mean(image, axis=None))
        grads[ft] = dr.grad(params[key]).numpy()
    assert np.count_nonzero(grads["bilinear"]) > 50
    for ft in ("ewa", "trilinear", "anisotropic"):
        np.testing.assert_allclose(grads[ft], grads["bilinear"], atol=1e-7, err_msg=ft)


@pytest.mark.parametrize("filter_type,kernel", [("ewa", "gaussian"), ("trilinear", None),
                                                ("anisotropic", None), ("bilinear", None)])
def test08_uv_gradient_matches_finite_differences(variant_llvm_ad_rgb, filter_type, kernel):
    """Geometry gradients reach the lookups through uv, as ``prb`` +
    ``bitmap``'s do, with no gradient on the texels: d value / d uv
    against central differences of the same lookups (smooth periodic
    content; 1/100 texel each side). Through the symbolic conditionals of the
    footprint filters this derivative came out zero until the lookups
    took the select path wherever uv carries a gradient."""
    H, W = 40, 56
    rng = np.random.default_rng(17)
    y, x = np.meshgrid(np.arange(H) / H, np.arange(W) / W, indexing="ij")
    smooth = 0.5 + 0.2 * np.sin(2 * np.pi * (2 * x + y) + 1.0) + 0.2 * np.cos(2 * np.pi * 3 * y)
    data = np.repeat(smooth[..., None], 3, -1).astype(np.float32)
    kw = {"kernel": kernel} if kernel else {}
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data), "raw": True,
                        "filter_type": filter_type, **kw})
    n = 10
    uv = rng.uniform(0.2, 0.8, (n, 2)).astype(np.float32)
    jac = np.tile(np.array([[3.0 / W, 0.6 / H, -0.4 / W, 2.5 / H]], np.float32), (n, 1))
    si = _si(uv, jac)
    dr.enable_grad(si.uv)
    dr.backward(tex.eval(si).x)
    grad = np.array(dr.grad(si.uv)).T
    h = np.array([0.01 / W, 0.01 / H], np.float32)
    fd = np.zeros((n, 2))
    with dr.suspend_grad():
        for axis in range(2):
            step = np.zeros(2, np.float32)
            step[axis] = h[axis]
            hi = np.array(tex.eval(_si(uv + step, jac)).x)
            lo = np.array(tex.eval(_si(uv - step, jac)).x)
            fd[:, axis] = (hi - lo) / (2 * h[axis])
    assert np.max(np.abs(fd)) > 0.1
    # Within 5% of the largest, but where a lookup sits within h of a kink
    # of the filter (a bilinear texel line, a texel crossing a support's
    # edge): there the difference quotient straddles two slopes.
    close = np.abs(grad - fd) <= 0.05 * np.max(np.abs(fd))
    assert np.mean(close) >= 0.9, (grad, fd)


@pytest.mark.parametrize("rfilter,strata", [("box", (1, 1)), ("box", (2, 2)),
                                            ("gaussian", (1, 1)), ("gaussian", (4, 2))])
def test09_film_kernel_gradient_matches_finite_differences(variant_llvm_ad_rgb, rfilter,
                                                           strata):
    """The film-matched kernel (kernel=film, as ellipse_path reports it),
    reverse mode against central differences on every texel, with
    footprints from magnified to a few texels a stratum, four of them
    axis-aligned and long along one screen axis: the magnified branches
    (the box's Gauss points, a smooth kernel's bilinear blend; 6-8 of the
    24 lookups here) carry their gradients as the kernel sums do."""
    from mi_ellipse import film_kernel as fk
    H, W = 6, 7
    rng = np.random.default_rng(11 + strata[0])
    data = rng.random((H, W, 3)).astype(np.float32)
    tex, params = _texture(data, "ewa")
    tex.set_film_kernel(fk.film_kernel(mi.load_dict({"type": rfilter}), *strata))
    uv, jac = _footprints(rng, 24, (H, W), scale=(0.005, 1.5))
    jac[:4, 1:3] = 0.0                      # axis-aligned ...
    jac[:4, 0] *= 0.02                      # ... and long along one screen axis
    si, coef = _si(uv, jac), rng.uniform(-1, 1, (24, 3))
    grad = _reverse_gradient(tex, params, si, coef)
    fd = _central_differences(tex, params, data, si, coef)
    assert np.max(np.abs(grad - fd)) <= 1e-3 * np.max(np.abs(fd))
    np.testing.assert_allclose(grad.sum((0, 1)), coef.sum(0), atol=1e-4)
