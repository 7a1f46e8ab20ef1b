"""The elliptical filter against independent oracles: a brute-force
numpy convolution, a level-colour pyramid, and invariances."""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from lookup_utils import evaluate, footprint_info
from oracles import jacobian, wrap_index
from mi_ellipse.bench.selftest import documented_bound

H, W = 37, 53  # odd, non-power-of-two


def brute_force_weights(shape, uv, jac, wrap, alpha=2.0, reconstruction=1.0, radius=0.5):
    """EWA at level 0 written plainly: the normalised weights w_i / sum w on
    the (wrapped) texels of a (h, w) texture. Every texel of a generous box
    gets the truncated Gaussian of q = d^T S^-1 d with S = M M^T + rec I,
    where M maps the pixel circle (radius) to texels; texel (i, j) is centred
    at uv ((i + 1/2) / W, (j + 1/2) / H). This is also what d lookup / d texel
    must be (the filter is linear in the texels)."""
    h, w = shape
    M = radius * np.array([[jac[0] * w, jac[2] * w], [jac[1] * h, jac[3] * h]])
    S = M @ M.T + reconstruction * np.eye(2)
    S_inv = np.linalg.inv(S)
    centre = np.array([uv[0] * w - 0.5, uv[1] * h - 0.5])
    ext = np.sqrt(np.diag(S)) + 2
    xs = np.arange(int(centre[0] - ext[0]) - 1, int(centre[0] + ext[0]) + 3)
    ys = np.arange(int(centre[1] - ext[1]) - 1, int(centre[1] + ext[1]) + 3)
    X, Y = np.meshgrid(xs, ys)
    d = np.stack([X - centre[0], Y - centre[1]], -1)
    q = np.einsum("...i,ij,...j->...", d, S_inv, d)
    wgt = np.where(q < 1, np.exp(-alpha * q) - np.exp(-alpha), 0.0)

    out = np.zeros(shape)
    np.add.at(out, (wrap_index(Y, h, wrap), wrap_index(X, w, wrap)), wgt / wgt.sum())
    return out


def brute_force(data, uv, jac, wrap, alpha=2.0, reconstruction=1.0, radius=0.5):
    """The brute-force EWA lookup: the weights above applied to ``data``."""
    weights = brute_force_weights(data.shape[:2], uv, jac, wrap, alpha, reconstruction, radius)
    return np.einsum("hw,hwc->c", weights, data.astype(np.float64))


def random_footprints(rng, n, min_minor=1.0, max_major=30.0, radius=0.5):
    """Random (uv, J) whose ellipse (level-0 texels) has minor >= min_minor."""
    uv, jac = [], []
    while len(uv) < n:
        J = rng.normal(0, 1, 4) * np.exp(rng.uniform(np.log(0.03), np.log(0.5)))
        M = radius * np.array([[J[0] * W, J[2] * W], [J[1] * H, J[3] * H]])
        s = np.linalg.svd(M, compute_uv=False)
        if s[1] >= min_minor and s[0] <= max_major:
            uv.append(rng.uniform(-1.5, 2.5, 2))
            jac.append(J)
    return np.array(uv), np.array(jac)


@pytest.mark.parametrize("wrap_mode", ["repeat", "mirror", "clamp"])
@pytest.mark.parametrize("reconstruction", [0.0, 1.0])
def test01_matches_brute_force_convolution(variants_rgb, wrap_mode, reconstruction):
    """No clamping, no coarser level: agreement <= 1e-4 on >= 500 lookups
    (llvm; 120 in scalar_rgb, where Python runs per texel)."""
    rng = np.random.default_rng(11)
    data = rng.random((H, W, 3)).astype(np.float32)
    n = 500 if dr.is_jit_v(mi.Float) else 120
    uv, jac = random_footprints(rng, n)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data),
                        "wrap_mode": wrap_mode, "max_eccentricity": 1e4, "radius": 0.5,
                        "max_minor_texels": 1e4, "reconstruction": reconstruction})
    got = evaluate(tex, uv, jac)
    ref = np.array([brute_force(data, u, j, wrap_mode, reconstruction=reconstruction)
                    for u, j in zip(uv, jac)])
    assert np.max(np.abs(got - ref)) <= 1e-4
    # The same lookups through eval_3 and eval_1 are filtered identically.
    np.testing.assert_allclose(evaluate(tex, uv[:50], jac[:50], "eval_3"), got[:50], atol=1e-6)
    lum = got[:50] @ np.array([0.212671, 0.715160, 0.072169])
    np.testing.assert_allclose(evaluate(tex, uv[:50], jac[:50], "eval_1")[:, 0], lum, atol=1e-5)


@pytest.mark.parametrize("alpha", [0.5, 6.0])
def test02_alpha_and_radius_follow_the_oracle(variant_llvm_ad_rgb, alpha):
    rng = np.random.default_rng(5)
    data = rng.random((H, W, 1)).astype(np.float32)
    uv, jac = random_footprints(rng, 200, radius=1.3)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data), "alpha": alpha,
                        "radius": 1.3, "max_eccentricity": 1e4, "max_minor_texels": 1e4})
    ref = np.array([brute_force(data, u, j, "repeat", alpha=alpha, radius=1.3)
                    for u, j in zip(uv, jac)])
    assert np.max(np.abs(evaluate(tex, uv, jac) - ref)) <= 1e-4


def level_colour_texture(size=64, **settings):
    """A pyramid whose level l is the constant l (OpenImageIO's
    texture-filtersize idea): a lookup's value is the level it used.
    ``settings`` (ellipse_bitmap parameters) replace the defaults below."""
    settings = dict(dict(max_eccentricity=64.0, max_minor_texels=2.0, radius=0.5), **settings)
    tex = mi.load_dict({"type": "ellipse_bitmap",
                        "data": mi.TensorXf(np.zeros((size, size, 1), np.float32)), **settings})
    levels = [np.full(lv.shape, float(i), np.float32) for i, lv in enumerate(tex.pyramid.levels)]
    tex.set_levels(levels)
    return tex


def test03_level_depends_only_on_minor_radius(variants_rgb):
    """For every rotation and eccentricity 1..64 the level is
    log2(minor / max_minor_texels), blended (so the value equals it)."""
    tex = level_colour_texture()
    rng = np.random.default_rng(2)
    minors = [2.0, 3.0, 5.5, 8.0, 13.0] if dr.is_jit_v(mi.Float) else [3.0, 8.0]
    eccs = [1.0, 1.5, 4.0, 16.0, 64.0] if dr.is_jit_v(mi.Float) else [1.0, 16.0]
    angles = np.linspace(0, 2 * np.pi, 13 if dr.is_jit_v(mi.Float) else 3)
    for minor in minors:
        expected = np.clip(np.log2(minor / 2.0), 0, tex.pyramid.level_count - 1)
        cases = [(ecc, a) for ecc in eccs for a in angles]
        jac = np.array([jacobian(minor * ecc, minor, a, 64, 64, 0.5) for ecc, a in cases])
        uv = rng.uniform(0, 1, (len(cases), 2))
        out = evaluate(tex, uv, jac)[:, 0]
        np.testing.assert_allclose(out, expected, atol=2e-4, err_msg=f"minor={minor}")
        level = footprint_info(tex, uv, jac)[2]
        np.testing.assert_allclose(level, expected, atol=2e-4)


def test04_eccentricity_clamp_enlarges_minor(variant_llvm_ad_rgb):
    """Above max_eccentricity the minor becomes major / max_eccentricity."""
    tex_clamped = level_colour_texture(max_eccentricity=4.0)
    jac = np.array([jacobian(40.0, 1.0, a, 64, 64, 0.5) for a in np.linspace(0, 3, 7)])
    uv = np.full((7, 2), 0.4)
    expected = np.log2((40.0 / 4.0) / 2.0)
    np.testing.assert_allclose(evaluate(tex_clamped, uv, jac)[:, 0], expected, atol=2e-4)


def test05_trilinear_and_anisotropic_levels(variant_llvm_ad_rgb):
    """trilinear: level where the major diameter is one texel; anisotropic:
    where the clamped minor diameter is one texel."""
    uv = np.full((4, 2), 0.37)
    jac = np.array([jacobian(12.0, 3.0, a, 64, 64, 0.5) for a in (0.0, 0.5, 1.5, 2.5)])
    for ft, expected in [("trilinear", np.log2(24.0)), ("anisotropic", np.log2(6.0))]:
        tex = level_colour_texture(filter_type=ft, max_eccentricity=8.0)
        np.testing.assert_allclose(evaluate(tex, uv, jac)[:, 0], expected, atol=2e-4, err_msg=ft)


@pytest.mark.parametrize("filter_type", ["ewa", "trilinear", "anisotropic", "bilinear", "nearest"])
def test06_constant_texture_is_exact_and_results_are_convex(variants_rgb, filter_type):
    rng = np.random.default_rng(4)
    n = 400 if dr.is_jit_v(mi.Float) else 40
    uv = rng.uniform(-2, 3, (n, 2))
    jac = rng.normal(0, 1, (n, 4)) * np.exp(rng.uniform(-7, 0, (n, 1)))
    const = mi.load_dict({"type": "ellipse_bitmap", "filter_type": filter_type,
                          "data": mi.TensorXf(np.full((H, W, 3), 0.3712, np.float32))})
    out = evaluate(const, uv, jac)
    assert np.all(out == np.float32(0.3712))
    data = rng.uniform(-2, 5, (H, W, 3)).astype(np.float32)
    tex = mi.load_dict({"type": "ellipse_bitmap", "filter_type": filter_type,
                        "data": mi.TensorXf(data), "wrap_mode": "mirror"})
    out = evaluate(tex, uv, jac)
    lo, hi = data.min((0, 1)), data.max((0, 1))
    assert np.all(out >= lo - 1e-5) and np.all(out <= hi + 1e-5)


def test07_linear_ramp_gives_value_at_centre(variant_llvm_ad_rgb):
    """Symmetric kernel on a ramp: the ramp's value at the centre, up to the
    asymmetry of the texel lattice inside the ellipse (a small fraction of a
    texel for these footprints)."""
    size = 256
    x = (np.arange(size) + 0.5) / size
    ramp = np.broadcast_to((0.2 + 0.5 * x[None, :] + 0.3 * x[:, None])[..., None],
                           (size, size, 1)).astype(np.float32)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(ramp.copy()),
                        "wrap_mode": "clamp", "max_minor_texels": 4.0})
    rng = np.random.default_rng(9)
    uv = rng.uniform(0.3, 0.7, (300, 2))
    jac = np.array([jacobian(rng.uniform(3, 20), rng.uniform(2, 3), rng.uniform(0, np.pi),
                             size, size, 0.5) for _ in range(300)])
    out = evaluate(tex, uv, jac)[:, 0]
    expected = 0.2 + 0.5 * uv[:, 0] + 0.3 * uv[:, 1]
    # 0.8 / 256 is the value change over one texel: allow 5% of a texel.
    assert np.max(np.abs(out - expected)) < 0.05 * 0.8 / size


def test08_rotation_invariance(variant_llvm_ad_rgb):
    """J and J R(90 deg) describe the same ellipse: same value. A 90 degree
    rotation of the ellipse about a texel centre of a rotationally symmetric
    texture: same value."""
    n = 64
    yy, xx = np.mgrid[0:n, 0:n] - 32.0  # centred on texel (32, 32)
    radial = np.cos(np.hypot(xx, yy) * 0.9)[..., None].astype(np.float32)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(radial),
                        "wrap_mode": "clamp", "max_minor_texels": 100.0})  # level 0
    uv = np.full((20, 2), 32.5 / n)
    rng = np.random.default_rng(1)
    jac = np.array([jacobian(rng.uniform(1, 16), rng.uniform(1, 2), rng.uniform(0, np.pi),
                             n, n, 0.5) for _ in range(20)])
    same = jac[:, [2, 3, 0, 1]] * np.array([1, 1, -1, -1])  # (dx, dy) -> (dy, -dx)
    value = evaluate(tex, uv, jac)
    np.testing.assert_allclose(value, evaluate(tex, uv, same), atol=1e-6)
    rot = np.stack([-jac[:, 1], jac[:, 0], -jac[:, 3], jac[:, 2]], 1)  # R(90) M
    np.testing.assert_allclose(value, evaluate(tex, uv, rot), atol=1e-5)


def test09_degenerate_footprints_are_documented_branches(variant_llvm_ad_rgb):
    rng = np.random.default_rng(8)
    data = rng.random((H, W, 3)).astype(np.float32)
    ewa = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data)})
    bil = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data), "filter_type": "bilinear"})
    uv = rng.uniform(0, 1, (6, 2))
    # Below one texel (magnification), zero and NaN Jacobians: bilinear.
    for jac in (np.full((6, 4), 1e-4), np.zeros((6, 4)), np.full((6, 4), np.nan)):
        np.testing.assert_allclose(evaluate(ewa, uv, jac), evaluate(bil, uv), atol=1e-6)
    # Infinite or far larger than the texture: the mean.
    for jac in (np.full((6, 4), np.inf), np.tile([1e6, 0, 0, 1e6], (6, 1))):
        np.testing.assert_allclose(evaluate(ewa, uv, jac), np.tile(data.mean((0, 1)), (6, 1)),
                                   atol=1e-5)


def test10_loop_work_is_bounded(variant_llvm_ad_rgb):
    """Texels visited stay under the docstring's bound whatever the footprint."""
    rng = np.random.default_rng(3)
    data = rng.random((512, 512, 3)).astype(np.float32)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data)})
    n = 20000
    uv = rng.uniform(-5, 5, (n, 2))
    jac = rng.normal(0, 1, (n, 4)) * np.exp(rng.uniform(-12, 3, (n, 1)))
    count = footprint_info(tex, uv, jac)[3]
    bound = documented_bound(tex)
    assert count.max() <= bound, (count.max(), bound)
    assert np.all(np.isfinite(evaluate(tex, uv, jac)))


def test11_exp2_of_the_weights(variants_rgb):
    """The weights' exp2 (a short polynomial, not dr.exp2) against numpy:
    relative error <= 2e-7 on [-126, 126], and clamped to 2^-126 / 2^126
    outside (never 0, inf, NaN or a denormal, whatever alpha does to q)."""
    from mi_ellipse.filters import exp2_clamped

    ramp = np.geomspace(1e-7, 126, 10001)
    x = np.concatenate([-ramp, ramp, [0.0, -126.0, 126.0, -127.5, 127.5, -1e4, 1e4, -1e30, 1e30]])
    x = x.astype(np.float32)
    if dr.is_jit_v(mi.Float):
        got = np.array(exp2_clamped(mi.Float(x)), np.float64)
    else:
        got = np.array([exp2_clamped(float(v)) for v in x], np.float64)
    want = np.exp2(np.clip(x.astype(np.float64), -126.0, 126.0))
    rel = np.abs(got / want - 1)
    assert rel.max() <= 2e-7, (rel.max(), x[np.argmax(rel)])
    assert np.all(got[x < -126] == 2.0 ** -126) and np.all(got[x > 126] == 2.0 ** 126)


@pytest.mark.parametrize("wrap_mode", ["repeat", "mirror", "clamp"])
def test12_spans_along_rows_and_columns_agree(variant_llvm_ad_rgb, wrap_mode):
    """Ellipses longer in x are visited in rows, longer in y in columns: the
    same brute-force oracle holds for both, and a texture transposed with
    its footprints gives the transposed result."""
    rng = np.random.default_rng(11)
    data = rng.random((H, W, 3)).astype(np.float32)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data), "radius": 0.5,
                        "wrap_mode": wrap_mode, "max_eccentricity": 1e3,
                        "max_minor_texels": 1e3})
    tex_t = mi.load_dict({"type": "ellipse_bitmap", "radius": 0.5, "wrap_mode": wrap_mode,
                          "data": mi.TensorXf(np.ascontiguousarray(data.transpose(1, 0, 2))),
                          "max_eccentricity": 1e3, "max_minor_texels": 1e3})
    n = 200
    uv = rng.uniform(-0.5, 1.5, (n, 2))
    # Thin ellipses, half longer in x, half in y (major 12, minor 1.5 texels).
    ang = np.where(np.arange(n) % 2 == 0, 0.3, np.pi / 2 - 0.3) + rng.normal(0, 0.2, n)
    jac = np.array([jacobian(12.0, 1.5, a, W, H, 0.5) for a in ang])
    got = evaluate(tex, uv, jac)
    want = np.array([brute_force(data, u, j, wrap_mode, radius=0.5) for u, j in zip(uv, jac)])
    assert np.abs(got - want).max() <= 1e-4
    # Transposed: swap u/v and the Jacobian's rows (x and y trade places).
    got_t = evaluate(tex_t, uv[:, ::-1], jac[:, [1, 0, 3, 2]])
    assert np.abs(got_t - got).max() <= 1e-5


@pytest.mark.parametrize("filter_type", ["ewa", "trilinear", "anisotropic"])
def test13_known_zero_jacobian_skips_the_filter(variant_llvm_ad_rgb, filter_type, monkeypatch):
    """A Jacobian traced as the literal zero (Mitsuba's emitters sample
    interactions without partials) is the documented bilinear lookup, and
    the filter is not traced at all; computed zeros give the same value."""
    from mi_ellipse import filters

    rng = np.random.default_rng(13)
    data = rng.random((H, W, 3)).astype(np.float32)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data),
                        "filter_type": filter_type})
    bil = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data),
                        "filter_type": "bilinear"})
    uv = rng.uniform(-1, 2, (64, 2)).astype(np.float32)
    si = dr.zeros(mi.SurfaceInteraction3f, 64)
    si.uv = mi.Point2f(uv[:, 0], uv[:, 1])
    traced = []
    for name in ("ewa", "trilinear", "anisotropic"):
        original = getattr(filters.Lookups, name)
        monkeypatch.setattr(filters.Lookups, name,
                            lambda self, *a, _f=original, _n=name: traced.append(_n) or _f(self, *a))
    literal = np.array(tex.eval(si))
    assert traced == []
    np.testing.assert_array_equal(literal, np.array(bil.eval(si)))
    # The same footprint as evaluated (not literal) zeros: the filter runs
    # and takes its own zero-Jacobian branch, with the same result.
    si.duv_dx = mi.Vector2f(dr.opaque(mi.Float, 0.0, 64))
    si.duv_dy = mi.Vector2f(si.duv_dx)
    computed = np.array(tex.eval(si))
    assert traced != []
    np.testing.assert_allclose(computed, literal, atol=1e-6)


@pytest.mark.parametrize("degrees", [0.0, 1e-4, 0.005, 0.3, 44.9, 45.0, 89.99, 90.0, 135.0, 179.997])
def test14_axes_of_nearly_aligned_ellipses(variants_rgb, degrees):
    """ellipse_axes against float64 numpy (SVD) for tilts down to 1e-4
    degrees and near 45 / 90 degrees: the direction of a 4:1 ellipse within
    1e-5 rad (the half-angle formula alone snapped tilts below ~0.01 degrees
    to 0 in float32), both radii within 1e-6 relative."""
    from mi_ellipse.ellipse import ellipse_axes

    phi = math.radians(degrees)
    R = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    for scale in (1e-3, 1.0, 1e4):
        M = R @ np.diag([4.0, 1.0]) * scale
        # Pixel axes turned by 0.6 rad: the same ellipse (the image of the
        # unit disc), but M's columns are no longer its axes.
        Q = np.array([[math.cos(0.6), -math.sin(0.6)], [math.sin(0.6), math.cos(0.6)]])
        Ms = M @ Q
        a = mi.Vector2f(float(Ms[0, 0]), float(Ms[1, 0]))
        b = mi.Vector2f(float(Ms[0, 1]), float(Ms[1, 1]))
        e = ellipse_axes(a, b)
        got = [float(np.array(v).ravel()[0]) for v in (e.major, e.minor, e.cos, e.sin)]
        assert abs(got[0] / (4 * scale) - 1) < 1e-6 and abs(got[1] / scale - 1) < 1e-6, got
        # The axis is a line: phi and phi + 180 degrees are the same.
        want = np.array([math.cos(phi), math.sin(phi)])
        err = min(np.abs(np.array(got[2:]) - want).max(), np.abs(np.array(got[2:]) + want).max())
        assert err < 1e-5, (degrees, scale, got[2:], want)


@pytest.mark.parametrize("alpha", [20.0, 20.5])
def test15_sharp_kernels_on_thin_spans(variant_llvm_ad_rgb, alpha):
    """At the largest alpha whose weights come from the product recurrence
    (20) and just above it (an exp2 per texel), with no reconstruction and
    minor radii down to 0.37 texel, every orientation: the oracle holds.
    (Thin tilted ellipses have spans of two texels with a half-length near
    0.5, where the recurrence's factors are largest.)"""
    rng = np.random.default_rng(15)
    data = rng.random((H, W, 1)).astype(np.float32)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data), "alpha": alpha,
                        "reconstruction": 0.0, "radius": 0.5, "max_eccentricity": 1e4,
                        "max_minor_texels": 1e4})
    uv, jac = [], []
    for angle in np.linspace(0, np.pi, 25):
        # (majors >= 1 texel: smaller footprints are magnified, bilinear)
        for minor, major in ((0.5, 1.2), (0.55, 6.0), (0.8, 20.0), (1.5, 3.0)) + ((0.37, 8.0),) * 8:
            uv.append(rng.uniform(0, 1, 2))
            jac.append(jacobian(major, minor, angle, W, H, 0.5))
    uv, jac = np.array(uv), np.array(jac)
    got = evaluate(tex, uv, jac)[:, 0]
    with np.errstate(invalid="ignore"):  # 0 / 0 where no texel centre is inside
        want = np.array([brute_force(data, u, j, "repeat", alpha=alpha, reconstruction=0.0)[0]
                         for u, j in zip(uv, jac)])
    ok = np.isfinite(want)  # (a tiny ellipse may hold no texel centre: no oracle value)
    assert ok.sum() > 200
    assert np.max(np.abs(got[ok] - want[ok])) <= 1e-4
