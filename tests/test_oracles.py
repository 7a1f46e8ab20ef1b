"""Lookups against independent numpy oracles: anisotropic and
trilinear taps, EWA on coarse pyramid levels, eval_1_grad, spectral
upsampling, to_uv changed through mi.traverse.

Every oracle is in ``oracles.py`` (plain numpy, written from the docs). Each
test is meant to fail for a specific plausible bug (named in its docstring);
``scripts/mutations.py`` checks that it does."""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_ellipse
import oracles
from lookup_utils import evaluate, footprint_info

WRAPS = ["repeat", "mirror", "clamp"]
H, W = 27, 45  # odd, non-square: a swapped width/height or a dropped row shows


def _jit():
    return dr.is_jit_v(mi.Float)


def _texture(data, **kw):
    return mi.load_dict(dict(type="ellipse_bitmap", data=mi.TensorXf(data), **kw))


@pytest.fixture
def variant_scalar_spectral():
    mi.set_variant("scalar_spectral")
    mi_ellipse.register()
    return "scalar_spectral"


# ---------------------------------------------------- anisotropic, trilinear
def _tap_cases(rng, n_uv):
    """Footprints at eccentricities between and beyond the clamp (8),
    several orientations and minor radii (levels 0 to ~2.6). Ratios stay
    away from whole numbers, where the tap count steps."""
    cases = []
    for ecc in (1.0, 1.6, 2.5, 3.3, 5.7, 7.5, 12.0):
        for angle in np.linspace(0.1, math.pi - 0.1, 7):
            for minor in (0.7, 1.6, 3.1):
                cases.append(oracles.jacobian(minor * ecc, minor, angle, W, H, 0.5))
    jac = np.array(cases)
    if n_uv < len(jac):
        jac = jac[rng.choice(len(jac), n_uv, replace=False)]
    uv = rng.uniform(-0.5, 1.5, (len(jac), 2))
    return uv, jac


@pytest.mark.parametrize("wrap_mode", WRAPS)
def test01_anisotropic_taps_match_the_oracle(variants_rgb, wrap_mode):
    """Tap positions (spread over the whole major axis), count (major / minor
    rounded up, at most max_eccentricity) and equal weights, each tap a
    trilinear lookup at the minor diameter's level, on a random texture:
    values within 2e-5 and the tap count exactly (footprint_info reports 8
    texels per tap). Spreading the taps over half the axis or halving their
    number moves the values by ~0.1."""
    rng = np.random.default_rng(101)
    data = rng.random((H, W, 3)).astype(np.float32)
    tex = _texture(data, filter_type="anisotropic", wrap_mode=wrap_mode)
    levels = oracles.pyramid(data)
    uv, jac = _tap_cases(rng, 147 if _jit() else 24)
    got = evaluate(tex, uv, jac)
    want, taps = zip(*[oracles.anisotropic(levels, u, j, wrap_mode) for u, j in zip(uv, jac)])
    assert np.abs(got - np.array(want)).max() <= 2e-5
    if _jit():
        assert set(taps) >= {1, 2, 3, 4, 6, 8}  # the cases reach every regime
    count = footprint_info(tex, uv, jac)[3]
    np.testing.assert_array_equal(count, 8 * np.array(taps))


@pytest.mark.parametrize("wrap_mode", WRAPS)
def test02_trilinear_matches_the_oracle(variants_rgb, wrap_mode):
    """One trilinear lookup at the level where the major diameter is one
    texel, the two bilinear levels blended: within 2e-5."""
    rng = np.random.default_rng(102)
    data = rng.random((H, W, 3)).astype(np.float32)
    tex = _texture(data, filter_type="trilinear", wrap_mode=wrap_mode)
    levels = oracles.pyramid(data)
    uv, jac = _tap_cases(rng, 147 if _jit() else 24)
    got = evaluate(tex, uv, jac)
    want = np.array([oracles.trilinear_lookup(levels, u, j, wrap_mode) for u, j in zip(uv, jac)])
    assert np.abs(got - want).max() <= 2e-5


# ------------------------------------------------------ EWA on coarse levels
def _coarse_footprints(rng, levels, n, **kw):
    """Random footprints whose EWA level lies in [0.3, levels - 2.5) (coarse
    levels, both blended levels below the top) and whose ellipses fit in
    their levels (where the library's documented shrink of an ellipse wider
    than its level is a no-op)."""
    h0, w0 = levels[0].shape[:2]
    uv, jac, lvls = [], [], []
    while len(uv) < n:
        minor = math.exp(rng.uniform(math.log(1.3), math.log(10.0)))
        major = minor * math.exp(rng.uniform(0.0, math.log(12.0)))
        J = oracles.jacobian(major, minor, rng.uniform(0, math.pi), w0, h0, 0.8)
        u = rng.uniform(-1.5, 2.5, 2)
        value, lvl, fits = oracles.ewa(levels, u, J, kw["wrap_mode"])
        if fits and 0.3 <= lvl < len(levels) - 2.5:
            uv.append(u)
            jac.append(J)
            lvls.append(lvl)
    return np.array(uv), np.array(jac), np.array(lvls)


@pytest.mark.parametrize("shape", [(64, 64), (45, 75)])
@pytest.mark.parametrize("wrap_mode", WRAPS)
def test03_ewa_on_coarse_levels_matches_the_oracle(variants_rgb, shape, wrap_mode):
    """EWA with its defaults (radius 0.8, eccentricity clamp 8, level from
    the minor radius, reconstruction 1 level texel^2) on levels 0.3 to ~4,
    against a numpy pyramid built independently and convolved by brute
    force: within 1e-4 on a random texture, square and non-square, every
    wrap. The reconstruction term counted in level-0 texels (1/4 texel^2 a
    level up) or a level off by one fails."""
    rng = np.random.default_rng(103 + shape[1])
    data = rng.random(shape + (3,)).astype(np.float32)
    tex = _texture(data, wrap_mode=wrap_mode)
    levels = oracles.pyramid(data)
    uv, jac, lvls = _coarse_footprints(rng, levels, 150 if _jit() else 12, wrap_mode=wrap_mode)
    got = evaluate(tex, uv, jac)
    want = np.array([oracles.ewa(levels, u, j, wrap_mode)[0] for u, j in zip(uv, jac)])
    assert lvls.max() > 2.0  # the test reaches well above level 1
    np.testing.assert_allclose(footprint_info(tex, uv, jac)[2], lvls, atol=1e-4)
    assert np.abs(got - want).max() <= 1e-4


# ------------------------------------------------------------- eval_1_grad
@pytest.mark.parametrize("case", ["non_square", "rotated"])
@pytest.mark.parametrize("filter_type", ["bilinear", "ewa"])
def test04_eval_1_grad_is_the_bilinear_gradient(variants_rgb, filter_type, case):
    """eval_1_grad (bumpmap's input) is the gradient in uv of the level-0
    bilinear interpolant, through to_uv, for every filter (documented):
    against central differences of the bilinear eval_1, the numpy oracle
    (chain rule) and Mitsuba's bitmap. A non-square texture with an
    anisotropic scale, and a rotating to_uv on a square one: swapping the
    two components, or width and height, fails. (A rotating to_uv on a
    non-square texture is checked against bitmap only: both differ from the
    derivative there, see test04b.)"""
    rng = np.random.default_rng(104)
    shape = (H, W) if case == "non_square" else (32, 32)
    data = rng.random(shape + (1,)).astype(np.float32)
    to_uv = (mi.ScalarTransform4f().translate([0.2, 0.1, 0]).scale([2.0, 0.7, 1])
             if case == "non_square" else
             mi.ScalarTransform4f().rotate([0, 0, 1], 25).scale([2.0, 0.7, 1]))
    tex = _texture(data, filter_type=filter_type, to_uv=to_uv)
    bil = _texture(data, filter_type="bilinear", to_uv=to_uv)
    ref = mi.load_dict({"type": "bitmap", "data": mi.TensorXf(data), "to_uv": to_uv})
    n = 200 if _jit() else 20
    uv = rng.uniform(-1, 2, (n, 2))
    got = evaluate(tex, uv, method="eval_1_grad")
    np.testing.assert_allclose(got, evaluate(ref, uv, method="eval_1_grad"), rtol=1e-4, atol=1e-3)
    # Oracle: the chain rule through to_uv's linear part.
    m = np.array(to_uv.matrix, np.float64)
    uv_t = uv @ m[:2, :2].T + m[:2, 3]
    want = np.array([m[:2, :2].T @ oracles.bilinear_gradient(data, p, "repeat") for p in uv_t])
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3)
    # Central differences of eval_1 where no kink (texel-centre line) is
    # within the step: the interpolant is bilinear there.
    h = 1e-4
    pos = uv_t * [shape[1], shape[0]] - 0.5
    smooth = np.all(np.abs(pos - np.round(pos)) > 0.05, axis=1)
    assert smooth.sum() > 0.6 * n
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        fd = (evaluate(bil, uv + e, method="eval_1") - evaluate(bil, uv - e, method="eval_1"))
        fd = fd[:, 0] / (2 * h)
        np.testing.assert_allclose(got[smooth, k], fd[smooth], rtol=2e-3, atol=2e-2)
    assert np.abs(got).max() > 10  # not trivially zero


def test04b_eval_1_grad_follows_bitmap_with_rotated_to_uv(variant_llvm_ad_rgb):
    """Non-square texture, rotating to_uv: eval_1_grad equals bitmap's (the
    documented promise). Both scale the texel-space gradient by (width,
    height) after to_uv's transpose instead of before, which is not the
    derivative of eval_1 when width != height and to_uv rotates; this test
    pins the parity."""
    rng = np.random.default_rng(114)
    data = rng.random((H, W, 1)).astype(np.float32)
    to_uv = mi.ScalarTransform4f().rotate([0, 0, 1], 25).scale([2.0, 0.7, 1])
    tex = _texture(data, filter_type="bilinear", to_uv=to_uv)
    ref = mi.load_dict({"type": "bitmap", "data": mi.TensorXf(data), "to_uv": to_uv})
    uv = rng.uniform(-1, 2, (200, 2))
    np.testing.assert_allclose(evaluate(tex, uv, method="eval_1_grad"),
                               evaluate(ref, uv, method="eval_1_grad"), rtol=1e-4, atol=1e-3)


# ----------------------------------------------------------------- spectral
def test05_spectral_footprint_filter_upsamples_each_texel(variant_scalar_spectral):
    """scalar_spectral, EWA on level 0 and above: each texel of each level
    becomes an sRGB-model spectrum (coefficients of its linear RGB) before
    it is weighted, as Mitsuba's bitmap does; not the spectrum of the
    blended RGB (the sigmoid is non-linear, so the two differ here)."""
    rng = np.random.default_rng(105)
    data = (rng.random((16, 20, 3)) ** 2).astype(np.float32)  # saturated colours
    tex = _texture(data)
    levels = oracles.pyramid(data)
    coeffs = [np.array([[list(mi.srgb_model_fetch(mi.ScalarColor3f(*(float(c) for c in px))))
                         for px in row] for row in lv]) for lv in levels]
    uv, jac = [], []
    for minor, major, angle in ((1.2, 5.0, 0.3), (2.5, 9.0, 2.0), (4.5, 6.0, 1.1)):
        uv.append(rng.uniform(0, 1, 2))
        jac.append(oracles.jacobian(major, minor, angle, 20, 16, 0.8))
    wavelengths = [420.0, 510.0, 580.0, 650.0]
    for u, J in zip(uv, jac):
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.uv = mi.Point2f(*u)
        si.duv_dx = mi.Vector2f(J[0], J[1])
        si.duv_dy = mi.Vector2f(J[2], J[3])
        si.wavelengths = mi.Spectrum(wavelengths)
        got = np.array(tex.eval(si), np.float64)
        # The same EWA weights, applied to each texel's spectrum.
        spectra = [np.apply_along_axis(oracles.srgb_model_eval, -1, c, wavelengths)
                   for c in coeffs]
        want, lvl, fits = oracles.ewa(spectra, u, J, "repeat")
        assert fits
        np.testing.assert_allclose(got, want, atol=2e-5)
        # Upsampling the blended RGB instead is measurably different.
        rgb = oracles.ewa(levels, u, J, "repeat")[0]
        blended = oracles.srgb_model_eval(
            list(mi.srgb_model_fetch(mi.ScalarColor3f(*(float(c) for c in rgb)))), wavelengths)
        assert np.abs(blended - want).max() > 1e-3


# --------------------------------------------------------- to_uv, traverse
@pytest.mark.parametrize("filter_type", ["bilinear", "anisotropic", "ewa"])
def test06_to_uv_set_through_traverse_is_followed(variant_llvm_ad_rgb, filter_type):
    """to_uv changed through mi.traverse moves the lookup and its footprint:
    the value equals the identity texture's at T(uv) with Jacobian T J
    (closed form), and a texture loaded with that to_uv; eval_1_grad too."""
    rng = np.random.default_rng(106)
    data = rng.random((H, W, 3)).astype(np.float32)
    tex = _texture(data, filter_type=filter_type)
    plain = _texture(data, filter_type=filter_type)
    T = mi.ScalarTransform4f().translate([0.3, -0.2, 0]).rotate([0, 0, 1], 40).scale([1.7, 0.6, 1])
    loaded = _texture(data, filter_type=filter_type, to_uv=T)
    # (traverse exposes to_uv as a 3x3 transform, as bitmap does)
    T3 = mi.ScalarTransform3f().translate([0.3, -0.2]).rotate(40).scale([1.7, 0.6])
    uv = rng.uniform(-1, 2, (100, 2))
    jac = np.array([oracles.jacobian(rng.uniform(2, 10), rng.uniform(1, 2),
                                     rng.uniform(0, math.pi), W, H, 0.5) for _ in uv])
    before = evaluate(tex, uv, jac)
    params = mi.traverse(tex)
    params["to_uv"] = T3
    params.update()
    after = evaluate(tex, uv, jac)
    m = np.array(T.matrix, np.float64)
    A, b = m[:2, :2], m[:2, 3]
    jac_t = np.concatenate([jac[:, :2] @ A.T, jac[:, 2:] @ A.T], 1)
    want = evaluate(plain, uv @ A.T + b, jac_t)
    assert np.abs(after - before).max() > 0.05  # the change is visible
    np.testing.assert_allclose(after, want, atol=2e-5)
    np.testing.assert_allclose(after, evaluate(loaded, uv, jac), atol=1e-6)
    np.testing.assert_allclose(evaluate(tex, uv, method="eval_1_grad"),
                               evaluate(loaded, uv, method="eval_1_grad"), rtol=1e-5, atol=1e-4)
