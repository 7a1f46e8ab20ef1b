"""The film-matched kernel (``ellipse_bitmap`` ``kernel=film``).

Oracles, each independent of the lookup code:
* the kernel itself: the splat identity sum_j f(s_j) k(y - s_j) = C f(y)
  checked with the rfilter's own ``eval`` on a dense grid;
* the lookup at level 0: the bilinear texture integrated over the kernel's
  support by dense sub-samples through the same linear map, the kernel
  evaluated from the tables' unblurred row (numpy, no Dr.Jit);
* renders (orthographic camera over a plane, an affine map): the exact box
  integral of each pixel for every spp 1..16 with a box film, and the
  converged gaussian-film render at 1 spp.
"""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_ellipse import film_kernel as fk
from mi_ellipse import filters
from lookup_utils import evaluate, footprint_info, surface_interactions
from oracles import wrap_index

H, W = 40, 56
FILTERS = ("box", "tent", "gaussian", "lanczos")


def _rfilter(name):
    return mi.load_dict({"type": name})


# --------------------------------------------------------------- the kernel
@pytest.mark.parametrize("name", ["tent", "gaussian", "mitchell", "catmullrom", "lanczos"])
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test01_splat_identity(variant_scalar_rgb, name, n):
    """The film splats samples on the stratum-centre lattice with f; with the
    kernel k in front, every pixel sees C f: checked pointwise against the
    rfilter's own eval (not the solver's tabulation) on a dense grid."""
    rf = _rfilter(name)
    x, y = fk.film_kernel(rf, n, 1).tables
    table = x
    u_grid = -table.extent + np.arange(table.size) * table.step
    k = lambda u: np.interp(u, u_grid, table.values[0], left=0.0, right=0.0)
    radius_u = rf.radius() * n
    # The stratum centres of the pixel and its neighbours, in strata from
    # the pixel centre: (i + 1/2) - n/2 + n p.
    m = math.ceil(rf.radius()) + 2
    lattice = np.array([i + 0.5 - n / 2 + n * p for p in range(-m, m + 1) for i in range(n)])
    f = lambda u: np.array([rf.eval(float(v) / n) for v in np.atleast_1d(u)])
    fj = f(lattice)
    ys = np.linspace(-radius_u - 1, radius_u + 1, 1201)
    total = sum(w * k(ys - s) for s, w in zip(lattice, fj))
    dense = np.linspace(-radius_u, radius_u, 20001)
    C = fj.sum() / (f(dense).sum() * (dense[1] - dense[0]))
    target = C * f(ys)
    rel = np.sqrt(np.mean((total - target) ** 2) / np.mean(target ** 2))
    assert rel <= max(2 * table.error, 2e-3) and table.error <= 0.03, (rel, table.error)
    # Unit integral; the kernel of the tent at odd n is the stratum's tent.
    assert abs(np.sum(table.values[0]) * table.step - 1.0) < 1e-3
    if name == "tent" and n % 2:
        assert np.max(np.abs(k(ys) - np.maximum(1 - np.abs(ys), 0))) < 2e-3


def test02_box_film_is_the_stratum_box(variant_scalar_rgb):
    kx, ky = fk.film_kernel(_rfilter("box"), 4, 2).tables
    for t in (kx, ky):
        u = -t.extent + np.arange(t.size) * t.step
        inside = np.abs(u) < 0.5 - 1e-6
        outside = np.abs(u) > 0.5 + 1e-6
        assert np.all(t.values[0][inside] == 1.0) and np.all(t.values[0][outside] == 0.0)
        assert t.negative_mass == 0.0


def test03_gaussian_kernel_shape(variant_scalar_rgb):
    """The shape of the gaussian film's 1-spp kernel:
    k(0) ~ 1, k(0.5) ~ 0.54, zero at 1 px, lobes ~ -0.07 near 1.3 px."""
    t = fk.film_kernel(_rfilter("gaussian"), 1, 1).tables[0]
    k = lambda s: float(t.eval(np.array([s]))[0])
    assert abs(k(0.0) - 1.0) < 0.03
    assert 0.5 < k(0.5) < 0.6
    assert abs(k(1.0)) < 0.02
    assert -0.1 < k(1.3) < -0.05
    assert 0.05 < t.negative_mass < 0.12


@pytest.mark.parametrize("spp,expected", [(1, (1, 1)), (2, (2, 1)), (3, (3, 1)), (4, (2, 2)),
                                          (8, (4, 2)), (12, (4, 3)), (32, (8, 4)),
                                          (128, (16, 8)), (7, (7, 1)), (64, (8, 8))])
def test04_strata_factorisation(spp, expected):
    assert fk.strata(spp) == expected


# ------------------------------------------------------- the lookup, level 0
def _texture(data, wrap="repeat", **kw):
    return mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data),
                         "raw": True, "filter_type": "ewa", "wrap_mode": wrap,
                         "max_minor_texels": 1e4, **kw})


def _bilinear(data, x, y, wrap):
    """Bilinear interpolant at continuous texel coordinates (centres at
    integers), written plainly."""
    h, w = data.shape[:2]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    g = lambda i, j: data[wrap_index(j, h, wrap), wrap_index(i, w, wrap)]
    return ((1 - fx) * (1 - fy) * g(x0, y0) + fx * (1 - fy) * g(x0 + 1, y0)
            + (1 - fx) * fy * g(x0, y0 + 1) + fx * fy * g(x0 + 1, y0 + 1))


def kernel_grid(jac, w, h, kernel, least, per_texel):
    """Sub-samples of the kernel's support: a grid of screen offsets
    (strata), at least ``least`` a stratum and ``per_texel`` a texel of a
    ``w`` x ``h`` level along each axis. Returns their unblurred kernel
    weights and their offsets mapped to the level's texels by ``jac``."""
    kx, ky = kernel.tables
    J = np.array([[jac[0] * w, jac[2] * w], [jac[1] * h, jac[3] * h]])
    per = int(max(least, per_texel * np.abs(J).sum(0).max()))
    sx = (np.arange(-kx.support * per, kx.support * per) + 0.5) / per
    sy = (np.arange(-ky.support * per, ky.support * per) + 0.5) / per
    SX, SY = np.meshgrid(sx, sy)
    wts = kx.eval(SX.ravel()) * ky.eval(SY.ravel())
    return wts, J @ np.stack([SX.ravel(), SY.ravel()])


def oracle(data, uv, jac, kernel, wrap):
    """The bilinear texture integrated over the kernel: sub-samples on a
    dense grid of screen offsets (strata; at most 1/6 texel apart), mapped
    by the same linear map, weighted by the unblurred kernel."""
    h, w = data.shape[:2]
    wts, pts = kernel_grid(jac, w, h, kernel, 48, 6)
    x = uv[0] * w - 0.5 + pts[0]
    y = uv[1] * h - 0.5 + pts[1]
    vals = _bilinear(data.astype(np.float64), x, y, wrap)
    return (wts[:, None] * vals).sum(0) / wts.sum()


def random_jacobians(rng, n, min_minor, max_major, max_ecc=8.0):
    """``n`` random Jacobians (uv per stratum; a random scale times normal
    entries) whose singular values in level-0 texels lie in [min_minor,
    max_major] with at most ``max_ecc`` between them, drawn in batches (a
    narrow range accepts few: one at a time, 8 x 10^5 SVDs took 10 s)."""
    out = []
    while sum(len(o) for o in out) < n:
        J = rng.normal(0, 1, (4096, 4)) * np.exp(rng.uniform(np.log(0.02), np.log(0.3), (4096, 1)))
        M = np.stack([np.stack([J[:, 0] * W, J[:, 2] * W], -1),
                      np.stack([J[:, 1] * H, J[:, 3] * H], -1)], -2)
        s = np.linalg.svd(M, compute_uv=False)
        ok = (s[:, 1] >= min_minor) & (s[:, 0] <= max_major) & (s[:, 0] <= max_ecc * s[:, 1])
        out.append(J[ok])
    return np.concatenate(out)[:n].astype(np.float32)


def _oracle_errors(seed, name, wrap, min_minor, max_major, n=24, strata=(1, 1),
                   aligned=False):
    """Per lookup, the largest channel error of ``n`` level-0 film-kernel
    lookups (kernel of ``name`` for ``strata``, 1 spp by default;
    white-noise texels; random Jacobians
    with minor and major singular values in [min_minor, max_major] level-0
    texels a stratum, or with ``aligned`` texel axes along the screen axes
    and per-axis scales in that range, or in the ranges ``aligned`` gives
    for x and y) against :func:`oracle`."""
    rng = np.random.default_rng(seed)
    data = rng.random((H, W, 3)).astype(np.float32)
    tex = _texture(data, wrap)
    kernel = fk.film_kernel(_rfilter(name), *strata)
    tex.set_film_kernel(kernel)
    if aligned:
        ranges = aligned if isinstance(aligned, tuple) else ((min_minor, max_major),) * 2
        a, b = (np.exp(rng.uniform(np.log(lo), np.log(hi), n)) for lo, hi in ranges)
        zero = np.zeros(n)
        jac = np.stack([a / W, zero, zero, b / H], axis=1).astype(np.float32)
    else:
        jac = random_jacobians(rng, n, min_minor, max_major)
    uv = rng.uniform(-0.5, 1.5, (n, 2)).astype(np.float32)
    got = evaluate(tex, uv, jac)
    want = np.array([oracle(data, uv[i], jac[i], kernel, wrap) for i in range(n)])
    return np.abs(got - want).max(1)


@pytest.mark.parametrize("name", FILTERS)
@pytest.mark.parametrize("wrap", ["repeat", "clamp"])
def test05_level0_matches_integrated_bilinear(variant_llvm_ad_rgb, name, wrap):
    """Level 0 (max_minor_texels large), eccentricity up to 8, minor axis
    of >= 4 texels per stratum: the lookup equals the bilinear texture
    integrated over the kernel to 1e-3 of the texture's range.

    The lookup weighs each texel by the kernel blurred with the screen-space
    covariance of the texel's tent: per axis its variance (the tables'
    rows) and, to first order, its covariance across the axes (cov kx'
    ky'). Without that cross term (measured, max error over 24 lookups, at
    4 texels per stratum: box 1.9e-3, gaussian 0.9e-3, lanczos 0.9e-3, and
    2.3e-3 with clamp wrap, where a lookup past a corner saw the most
    rotated texels; with it 0.8e-3, 0.4e-3, 0.3e-3 and 0.6e-3) this test
    had to allow 5e-3 for the box."""
    err = np.max(_oracle_errors(5, name, wrap, 4.0, 24.0))
    assert err <= 1e-3, err


def test06_without_a_kernel_is_gaussian_ewa(variant_llvm_ad_rgb):
    """kernel=film with no kernel reported (footprints set by hand) is the
    Gaussian EWA lookup, exactly as kernel=gaussian."""
    rng = np.random.default_rng(2)
    data = rng.random((H, W, 3)).astype(np.float32)
    jac = random_jacobians(rng, 30, 1.0, 20.0)
    uv = rng.uniform(0, 1, (30, 2)).astype(np.float32)
    a = evaluate(_texture(data), uv, jac)
    b = evaluate(_texture(data, kernel="gaussian"), uv, jac)
    assert np.array_equal(a, b)
    t = _texture(data, kernel="gaussian")
    t.set_film_kernel(fk.film_kernel(_rfilter("box")))
    assert t.film_kernel is None  # kernel=gaussian ignores what is reported


def test07_bad_kernel_is_a_load_error(variant_scalar_rgb):
    with pytest.raises(Exception, match=r"kernel.*film.*gaussian"):
        mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(np.ones((2, 2, 1))),
                      "kernel": "lanczos"})


def test08_scalar_matches_llvm(variant_scalar_rgb):
    """The same lookups in scalar_rgb (double, one Python call each) agree
    with the oracle too: the loop is not a JIT-only code path."""
    rng = np.random.default_rng(9)
    data = rng.random((12, 14, 1)).astype(np.float32)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data), "raw": True,
                        "max_minor_texels": 1e4})
    kernel = fk.film_kernel(_rfilter("gaussian"), 1, 1)
    tex.set_film_kernel(kernel)
    jac = np.array([[0.2, 0.05, -0.03, 0.25], [0.3, 0.0, 0.0, 0.18]], np.float32)
    uv = np.array([[0.3, 0.6], [0.71, 0.2]], np.float32)
    got = evaluate(tex, uv, jac)
    want = np.array([oracle(data, uv[i], jac[i], kernel, "repeat") for i in range(2)])
    assert np.max(np.abs(got - want)) <= 1e-3


def _level_sweep(name, steps=400):
    """One lookup at a fixed uv, its isotropic footprint growing from 2 to
    48 level-0 texels per stratum in ``steps`` geometric steps (four levels
    of the pyramid): (values, levels)."""
    rng = np.random.default_rng(11)
    data = rng.random((64, 64, 1)).astype(np.float32)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data), "raw": True})
    tex.set_film_kernel(fk.film_kernel(_rfilter(name), 1, 1))
    texels = np.geomspace(2.0, 48.0, steps)
    jac = np.zeros((steps, 4), np.float32)
    jac[:, 0], jac[:, 3] = texels / 64.0, texels / 64.0
    uv = np.tile(np.array([[0.37, 0.61]], np.float32), (steps, 1))
    _, _, level, _ = footprint_info(tex, uv, jac)
    return evaluate(tex, uv, jac)[:, 0], level


@pytest.mark.parametrize("name", ["box", "gaussian"])
def test09_levels_never_pop(variant_llvm_ad_rgb, name):
    """Across the pyramid's levels the film lookup changes continuously:
    the two levels are blended within a quarter level of their midpoint,
    one level elsewhere. A lookup that switched levels outright jumps by
    |v(l) - v(l + 1)| there. Measured, the largest change between
    neighbouring steps (0.7% in footprint size; median 2-3e-4), from level 0
    (box) or 0.5 (gaussian: its level is chosen for 0.7x the texels) up:
    blend width 1e-6 (a switch) 5.9e-2 (box) and 3.6e-2 (gaussian); 0.25
    (the default) 3.3e-3 and 5.1e-3 (the largest between levels 0 and 1,
    whose reconstructions differ most: tent and box); 1 (trilinear) 2.0e-3
    and 3.7e-3."""
    values, level = _level_sweep(name)
    assert level[0] < 1.0 and level[-1] > 4.0   # the sweep crosses four levels
    steps = np.abs(np.diff(values))
    assert np.max(steps) <= 8e-3, np.max(steps)


@pytest.mark.parametrize("name", ["gaussian", "lanczos"])
def test10_uv_gradient_matches_finite_differences(variant_llvm_ad_rgb, name):
    """Geometry gradients reach the film lookup through uv (as ``prb`` +
    ``bitmap`` has them): d value / d uv against central differences of the
    same lookups. The tables are read at their nearest sample when nothing
    is differentiated, whose derivative would be zero: with a gradient on
    uv the lookup interpolates them."""
    rng = np.random.default_rng(13)
    # Smooth content (bilinear upsampling of a coarse random image).
    coarse = rng.random((6, 7, 1))
    yy, xx = np.meshgrid(np.linspace(0, 5, H), np.linspace(0, 6, W), indexing="ij")
    data = np.stack([_bilinear(coarse, xx.ravel(), yy.ravel(), "clamp")[:, 0]
                     .reshape(H, W)], -1).astype(np.float32)
    tex = _texture(data, "repeat", max_minor_texels=1.0)
    tex.set_film_kernel(fk.film_kernel(_rfilter(name), 1, 1))
    n = 12
    jac = random_jacobians(rng, n, 2.0, 12.0, max_ecc=4.0)
    uv = rng.uniform(0.2, 0.8, (n, 2)).astype(np.float32)
    si = surface_interactions(uv, jac)
    dr.enable_grad(si.uv)
    value = tex.eval(si)
    dr.backward(value.x)
    grad = np.array(dr.grad(si.uv)).T                       # (n, 2), per uv unit
    # A quarter texel: the lookups without a gradient read the tables at
    # their nearest sample, a staircase on 1/256 stratum (1/80 texel here).
    h = np.array([0.25 / W, 0.25 / H], np.float32)
    fd = np.zeros((n, 2))
    for axis in range(2):
        step = np.zeros(2, np.float32)
        step[axis] = h[axis]
        hi = evaluate(tex, uv + step, jac)[:, 0]
        lo = evaluate(tex, uv - step, jac)[:, 0]
        fd[:, axis] = (hi - lo) / (2 * h[axis])
    assert np.max(np.abs(fd)) > 0.1                        # the content varies
    # Within 5% of the largest, but where a lookup sits within h of a kink
    # of the filter (a bilinear texel line, a texel crossing a support's
    # edge): there the difference quotient straddles two slopes.
    close = np.abs(grad - fd) <= 0.05 * np.max(np.abs(fd))
    assert np.mean(close) >= 0.9, (grad, fd)


@pytest.mark.parametrize("name, texels", [("box", 1.0), ("gaussian", fk.SMOOTH_LEVEL_TEXELS)])
def test11_level_choice(variant_llvm_ad_rgb, name, texels):
    """The film lookup's level (as documented in ``ellipse_bitmap``): where
    half the clamped minor singular value of a stratum covers
    ``max_minor_texels`` x the kernel's ``level_texels`` (1 for the box, 0.7
    for every other film), and up to one level coarser, log2 c, where the
    eccentricity clamp widened the minor axis by c."""
    data = np.random.default_rng(3).random((512, 512, 1)).astype(np.float32)
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data), "raw": True})
    tex.set_film_kernel(fk.film_kernel(_rfilter(name), 1, 1))
    # (major, minor) level-0 texels a stratum; the clamp is at 8.
    axes = np.array([[8.0, 8.0], [32.0, 8.0], [64.0, 4.0], [64.0, 8.0], [128.0, 4.0],
                     [512.0, 4.0]], np.float32)
    jac = np.zeros((len(axes), 4), np.float32)
    jac[:, 0], jac[:, 3] = axes[:, 0] / 512.0, axes[:, 1] / 512.0
    uv = np.tile(np.array([[0.37, 0.61]], np.float32), (len(axes), 1))
    _, _, level, _ = footprint_info(tex, uv, jac)
    minor = np.maximum(axes[:, 1], axes[:, 0] / 8.0)
    widen = np.clip(minor / axes[:, 1], 1.0, 2.0)
    expected = np.log2(0.5 * minor * widen / texels)
    assert np.allclose(level, expected, atol=1e-4), (level, expected)
    assert expected[4] - np.log2(0.5 * 16.0 / texels) == pytest.approx(1.0)  # a widened case


@pytest.mark.parametrize("name", [f for f in FILTERS if f != "box"])
def test12_large_texels_match_integrated_bilinear(variant_llvm_ad_rgb, name):
    """Texels 4 to 10 strata wide, random rotations, 48 lookups: a smooth
    kernel's lookup is the bilinear interpolant there (see
    filters._MAGNIFY_BLEND), off the bilinear texture integrated over the
    kernel by at most 5e-2, 2e-2 at the 90th percentile and 5e-3 at the
    median (measured 1.2-3.0e-2 / 0.7-1.0e-2 / 1.4-2.3e-3 over the five
    films; 24 lookups' medians ranged 1.0-3.2e-3 with the draw). The
    per-axis blurred kernel (what the lookup used up to texels 9.8 strata
    wide) is 8.2-9.8e-2 / 4.7-5.5e-2 / 2.0-2.2e-2 off."""
    err = _oracle_errors(9, name, "repeat", 0.1, 0.25, n=48)
    stats = (np.max(err), np.percentile(err, 90), np.median(err))
    assert stats[0] <= 5e-2 and stats[1] <= 2e-2 and stats[2] <= 5e-3, stats


@pytest.mark.parametrize("name", ["gaussian", "mitchell", "lanczos"])
def test13_blur_rows_resolve_texels_as_wide_as_strata(variant_llvm_ad_rgb, name):
    """2 x 2 strata, texel axes along the screen axes, texels 1 to 4 strata
    wide: the kernel blurred by the texel's tent along each axis is then
    exact but for the tables' resolution, and the lookup must agree with
    the integrated bilinear texture to 4e-3 at the median and 1.5e-2 at
    most (measured 2.6e-3 to 2.7e-3 and 9.5e-3). The lookup reads the blur
    row nearest to its texel's blur: with 33 rows (film_kernel.BLUR_ROWS, 13%
    to 20% apart in blur here) these lookups were 8.3e-3 to 9.2e-3 / 3.1e-2
    to 3.2e-2 off. (Rotated texels of this size are 1.6e-2 off at the median:
    the per-axis model's own error, see filters.Lookups.film_level.)"""
    err = _oracle_errors(17, name, "repeat", 0.25, 1.0, n=32, strata=(2, 2), aligned=True)
    assert np.median(err) <= 4e-3 and np.max(err) <= 1.5e-2, (np.median(err), np.max(err))


def test14_box_magnifies_with_the_strata_gauss_points(variant_llvm_ad_rgb):
    """Box film, texels 2.4 to 10 strata wide, random rotations: the lookup
    is the mean of the bilinear interpolant at the stratum's 5 x 5 Gauss
    points (filters._BOX_GAUSS), within 1e-4 of the box integral at the
    median and 2e-3 at most (measured 1.3e-5 and 7.8e-4). With 2 x 2 points
    it was 1.4e-4 / 7.7e-3 off (a texel's kink inside the stratum), with the
    per-axis closed form 2.3e-2 / 2.8e-1, with one bilinear point at the
    stratum's centre 2.4e-3 / 4.3e-2."""
    err = _oracle_errors(3, "box", "repeat", 0.1, 0.41, n=48)
    assert np.median(err) <= 1e-4 and np.max(err) <= 2e-3, (np.median(err), np.max(err))


@pytest.mark.parametrize("name", ["box", "gaussian", "lanczos"])
def test15_texels_long_along_one_axis_of_non_square_strata(variant_llvm_ad_rgb, name):
    """8 x 4 strata (32 spp), texels 16 to 100 strata long along x and 0.5
    to 3.3 along y: along x the texel blurs the kernel beyond the tables
    (film_kernel.BLUR_MAX), along y it does not. The lookup stretches the x
    axis to the tables (the box: its closed form, for any blur) and must
    agree with the integrated bilinear texture to 3e-3 at the median and
    3e-2 at most (measured 1.3e-3 / 1.5e-2 for the smooth kernels, 2.4e-6 /
    4.8e-3 for the box); the bilinear lookup these lanes took before, one
    point along y too, was 0.9-1.2e-2 / 0.23-0.25 off (the plane's near
    field at 32 spp)."""
    err = _oracle_errors(4, name, "repeat", 0, 0, n=48, strata=(8, 4),
                         aligned=((0.01, 0.06), (0.3, 2.0)))
    assert np.median(err) <= 3e-3 and np.max(err) <= 3e-2, (np.median(err), np.max(err))


@pytest.mark.parametrize("name", ["gaussian", "mitchell", "catmullrom", "lanczos"])
@pytest.mark.parametrize("n", [1, 2, 3, 4, 8])
def test16_splatted_kernel_keeps_the_films_variance(variant_scalar_rgb, name, n):
    """The film's splat of the kernel over n strata an axis, sum_j f(s_j)
    k(y - s_j), has the film's own second moment (to 1e-3 strata^2;
    measured 1e-4 at most): textures smooth on the strata's scale are then
    neither blurred nor sharpened against the film's reference. (The
    least-squares kernel without its moment row missed it by up to 0.043,
    the gaussian film at 3 strata: its 3-spp renders were worse than 2
    spp's.) Both moments by dense sums, from the rfilter's eval."""
    rf = _rfilter(name)
    kx = fk.film_kernel(rf, n, n).tables[0]
    R = rf.radius() * n
    lattice = np.arange(-math.ceil(R) - 2, math.ceil(R) + 3) + fk.lattice_offset(n)
    fj = np.array([rf.eval(float(s / n)) for s in lattice])
    y = np.arange(-R - 6.0, R + 6.0, 1 / 512.0)
    splat = sum(w * kx.eval(y - s) for s, w in zip(lattice, fj) if w != 0.0)
    x = np.linspace(-R, R, 20001)
    fx = np.array([rf.eval(float(v / n)) for v in x])
    diff = np.sum(splat * y * y) / np.sum(splat) - np.sum(fx * x * x) / np.sum(fx)
    assert abs(diff) <= 1e-3, diff


def test17_box_magnifies_turned_texels_earlier(variant_llvm_ad_rgb):
    """Box film, texels 1 to 2.4 strata wide, random rotations and shears:
    the more a texel's axes are turned from the screen's, the earlier the
    lookup takes the stratum's Gauss points (filters._BOX_MAGNIFY: from 0.7
    strata at 45 degrees), and it must agree with the box integral to 1.5e-3
    at the median and 3.5e-2 at most (measured 3.8e-4 / 2.1e-2). With the
    per-axis closed form up to 2.4 strata, turned or not, it was 6.1e-3 /
    6.3e-2 off; with 2 x 2 Gauss points 3.4e-3 / 2.1e-2."""
    err = _oracle_errors(21, "box", "repeat", 0.41, 1.0, n=64)
    assert np.max(err) <= 3.5e-2 and np.median(err) <= 1.5e-3, (np.max(err), np.median(err))


def test19_box_aligned_texels_keep_the_closed_form(variant_llvm_ad_rgb):
    """Box film, texels 0.7 to 2.4 strata wide with their axes along the
    screen's: the per-axis closed form is exact for them, so the lookup
    keeps it (filters._BOX_MAGNIFY: aligned texels magnify from 2.4 strata
    on) and must agree with the box integral to 5e-4 at most (measured
    5.1e-5). Magnified from 0.7 strata on, as turned texels are, these
    lookups were 1.0e-3 / 4.6e-3 off (median / max): Gauss points miss the
    kink of a texel in the stratum."""
    err = _oracle_errors(9, "box", "repeat", 0, 0, n=48,
                         aligned=((1 / 2.4, 1 / 0.7), (1 / 2.4, 1 / 0.7)))
    assert np.max(err) <= 5e-4, (np.max(err), np.median(err))


def test20_box_magnifies_long_footprints_point_by_point(variant_llvm_ad_rgb):
    """Box film, magnified lookups (texels at least 0.7 to 2.4 strata wide
    along both screen axes, by their turn) whose stratum reaches more than 1
    texel from its centre along a texel axis, eccentricity up to 8: their
    Gauss points do not fit the 4 x 4 texel block the other magnified
    lookups sum over, and each point is a bilinear lookup of its own. Within
    3e-3 of the box integral at the median and 1e-2 at most (measured
    1.3e-3 / 4.4e-3); 2 x 2 points were 1.6e-2 / 9.5e-2 off, the centre
    alone 1.3e-1 / 3.0e-1."""
    rng = np.random.default_rng(31)
    far = 0.5 * np.polynomial.legendre.leggauss(filters._BOX_GAUSS)[0].max()
    aligned_from, turned_from = filters._BOX_MAGNIFY
    jacs = []
    while len(jacs) < 48:
        m = rng.normal(0, 1, (2, 2)) * np.exp(rng.uniform(np.log(0.3), np.log(3.0)))
        s = np.linalg.svd(m, compute_uv=False)
        if s[0] / s[1] > 8.0:
            continue
        inv = np.linalg.inv(m)   # strata per texel
        blur = math.sqrt(min((inv[0] ** 2).sum(), (inv[1] ** 2).sum()) / 6.0)
        turn = min(1.0, max(2 * abs(inv[0, j] * inv[1, j]) / (inv[0, j] ** 2 + inv[1, j] ** 2)
                            for j in range(2)))
        magnifies = aligned_from + (turned_from - aligned_from) * turn < blur <= fk.BLUR_MAX
        if magnifies and far * np.abs(m).sum(1).max() > 1.0:
            jacs.append([m[0, 0] / W, m[1, 0] / H, m[0, 1] / W, m[1, 1] / H])
    jac = np.array(jacs, np.float32)
    data = rng.random((H, W, 3)).astype(np.float32)
    tex = _texture(data)
    kernel = fk.film_kernel(_rfilter("box"))
    tex.set_film_kernel(kernel)
    uv = rng.uniform(0, 1, (len(jac), 2)).astype(np.float32)
    want = np.array([oracle(data, uv[i], jac[i], kernel, "repeat") for i in range(len(jac))])
    err = np.abs(evaluate(tex, uv, jac) - want).max(1)
    assert np.median(err) <= 3e-3 and np.max(err) <= 1e-2, (np.median(err), np.max(err))


@pytest.mark.parametrize("name", ["gaussian", "mitchell", "lanczos"])
@pytest.mark.parametrize("strata", [(1, 1), (4, 4)])
def test18_aligned_texels_keep_the_kernel(variant_llvm_ad_rgb, name, strata):
    """Texels 2.5 to 6 strata wide with their axes along the screen's: the
    per-axis blurred kernel is exact for them (but for the tables), so a
    smooth kernel's lookup keeps it until texels 4 to 7 strata wide
    (filters._MAGNIFY_BLEND_ALIGNED) and must agree with the integrated
    bilinear texture to 1.3e-2 at most and 2e-3 at the median (measured
    1.0-1.1e-2 / 1.6-1.7e-3). Blended into the bilinear point from 2
    strata on, as turned texels are, these lookups were 1.5-2.0e-2 /
    2.2-3.2e-3 off."""
    err = _oracle_errors(7, name, "repeat", 0, 0, n=48, strata=strata,
                         aligned=((1 / 6.0, 1 / 2.5), (1 / 6.0, 1 / 2.5)))
    assert np.max(err) <= 1.3e-2 and np.median(err) <= 2e-3, (np.max(err), np.median(err))
