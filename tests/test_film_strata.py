"""The film-matched kernel beyond square strata and level 0: the y axis's
kernel, reach and support for non-square strata, the coarser pyramid levels
and their blend, and how each axis's kernel is chosen.

Oracles, each independent of the code under test:
* the kernel's construction: the splat identity sum_j f(s_j) k(y - s_j) =
  C f(y) and the film's second moment, both computed here with the
  rfilter's own ``eval`` over the stratum-centre lattice written out
  plainly;
* lookups at level 0: the brute-force oracle of tests/test_film_kernel.py
  (the bilinear texture integrated over the kernel, dense sub-samples);
* lookups on coarser levels: the same oracle on the whole level-0 texture
  (the true answer), and a level's texels as boxes integrated over the
  kernel (what the coarse levels are documented to do);
* the level blend: a pyramid whose level l is the constant l (OpenImageIO's
  texture-filtersize idea), so the lookup's value is the blend weight.
"""
import math

import mitsuba as mi
import numpy as np
import pytest

from mi_ellipse import film_kernel as fk
from mi_ellipse import filters
from lookup_utils import evaluate, footprint_info
from test_film_kernel import _oracle_errors, _texture, kernel_grid, oracle

SMOOTH = ("gaussian", "tent", "mitchell", "lanczos")
# Non-square strata per film whose y kernel is longer than its x kernel (in
# strata), so that reading y's reach from x's rows cuts y's kernel short.
NON_SQUARE = {"gaussian": (4, 2), "tent": (3, 2), "mitchell": (4, 2), "lanczos": (4, 2)}


def _rfilter(name):
    return mi.load_dict({"type": name})


def _openblas_threads():
    """numpy's OpenBLAS get/set of its thread count, or None. The kernels'
    least-squares solves are small (at most ~2600 x 256): on a loaded
    machine OpenBLAS's threads wait on each other, and one solve took
    0.94 s with two threads against 0.02 s with one."""
    import ctypes
    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if "openblas" in line.lower()}
        for path in paths:
            lib = ctypes.CDLL(path)
            for prefix in ("scipy_openblas_", "openblas_"):
                for suffix in ("64_", ""):
                    get = getattr(lib, f"{prefix}get_num_threads{suffix}", None)
                    put = getattr(lib, f"{prefix}set_num_threads{suffix}", None)
                    if get is not None and put is not None:
                        return get, put
    except OSError:
        pass
    return None


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """This module's kernel builds with one OpenBLAS thread (restored after:
    the results do not depend on it, the time does)."""
    threads = _openblas_threads()
    if threads is None:
        yield
        return
    get, put = threads
    before = get()
    put(1)
    yield
    put(before)


def _feval(rf, x):
    """The rfilter's own eval (pixels), vectorised through Dr.Jit."""
    x = np.asarray(x, np.float64)
    return np.array(rf.eval(mi.Float(x.ravel())), np.float64).reshape(x.shape)


def _tolerance(n):
    """The documented tolerance of the splat identity: 1e-2 up to 4 strata
    an axis, 1e-3 above."""
    return 1e-2 if n <= 4 else 1e-3


def _lattice(rf, n):
    """Stratum centres of a pixel and its neighbours (strata from the
    pixel's centre: i + 1/2 - n/2 + n p) where the film weighs them, and
    those weights f(s / n)."""
    m = math.ceil(rf.radius()) + 2
    s = np.array([i + 0.5 - n / 2 + n * p for p in range(-m, m + 1) for i in range(n)])
    w = _feval(rf, s / n)
    return s[w != 0.0], w[w != 0.0]


def _splat(rf, n, kernel, y):
    """sum_j f(s_j) k(y - s_j) over the lattice for n strata."""
    s, w = _lattice(rf, n)
    return sum(wj * kernel(y - sj) for sj, wj in zip(s, w))


def _identity_error(rf, n, kernel, support):
    """Relative RMS error of the splat identity against C f(y), C = sum_j
    f(s_j) / int f (strata), on a grid of y covering every nonzero value."""
    R = rf.radius() * n
    y = np.arange(-(R + support + 2.0), R + support + 2.0, 1.0 / 128)
    splat = _splat(rf, n, kernel, y)
    x = np.linspace(-rf.radius(), rf.radius(), 40001)
    integral = np.sum(_feval(rf, x)) * (x[1] - x[0]) * n
    target = _lattice(rf, n)[1].sum() / integral * _feval(rf, y / n)
    return math.sqrt(np.sum((splat - target) ** 2) / np.sum(target ** 2))


def _moment_gap(rf, n, kernel, support):
    """Second moment (strata^2) of the splatted kernel less the film's own."""
    R = rf.radius() * n
    y = np.arange(-(R + support + 2.0), R + support + 2.0, 1.0 / 512)
    splat = _splat(rf, n, kernel, y)
    x = np.linspace(-R, R, 20001)
    fx = _feval(rf, x / n)
    return np.sum(splat * y * y) / np.sum(splat) - np.sum(fx * x * x) / np.sum(fx)


def _table_kernel(table):
    return lambda s: table.eval(s)


_CANDIDATES: dict = {}


def _candidate_errors(name, n, upto):
    """Per support 1/2, 1, ..., ``upto`` strata: the identity error
    (computed here) of the least-squares kernel of that support (fk._solve:
    the candidates the choice is made among)."""
    errors = _CANDIDATES.setdefault((name, n), {})
    rf = _rfilter(name)
    g = fk._filter_in_strata(lambda x: _feval(rf, x), rf.radius(), n)
    for support in np.arange(0.5, upto + 1e-9, 0.5):
        if float(support) not in errors:
            u, k, _ = fk._solve(g, rf.radius() * n, fk.lattice_offset(n), float(support))
            errors[float(support)] = _identity_error(
                rf, n, lambda s: np.interp(s, u, k, left=0.0, right=0.0), float(support))
    return {s: e for s, e in errors.items() if s <= upto}


def _check_support_rule(name, n, table):
    """The table's support is the shortest whose identity error is under
    the tolerance for n (the longest where none is); the errors computed
    here agree with the solver's to ~5%, hence the 10% band."""
    tol = _tolerance(n)
    errors = _candidate_errors(name, n, table.support)
    shorter = [s for s in errors if s < table.support]
    assert all(errors[s] > 0.9 * tol for s in shorter), (name, n, table.support, errors)
    if table.support < fk.MAX_SUPPORT:
        assert errors[table.support] <= 1.1 * tol, (name, n, table.support, errors)
    else:   # (none meets it: the longest)
        assert errors[table.support] > 0.9 * tol, (name, n, errors)


# ------------------------------------------------------ the kernel itself
@pytest.mark.parametrize("n", range(1, 9))
def test01_lattice_offset(n):
    """The stratum centres of a pixel, (i + 1/2) / n - 1/2 pixels, lie on
    the integers plus lattice_offset(n) in strata: 0 for odd n, 1/2 for
    even n."""
    centres = np.array([i + 0.5 - n / 2 for i in range(n)])
    offsets = np.mod(centres, 1.0)
    assert np.allclose(offsets, offsets[0])
    assert fk.lattice_offset(n) == pytest.approx(offsets[0])
    assert fk.lattice_offset(n) == (0.0 if n % 2 else 0.5)


@pytest.mark.parametrize("name", SMOOTH)
@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 8])
def test02_support_is_the_shortest_under_the_tolerance(variant_llvm_ad_rgb, name, n):
    """The kernel's support for n strata an axis is the shortest (of 1/2 to
    MAX_SUPPORT strata) whose splat-identity error, computed here over the
    lattice with the rfilter's own eval, is under 1e-2 up to 4 strata and
    1e-3 above (the longest where none is), and the kernel the tables hold
    meets it too. Measured at 4 strata: gaussian, mitchell, lanczos 1.5
    strata (identity error 5.0e-3, 5.2e-3, 4.3e-3, the next shorter ones
    0.10-0.12); solved to 1e-3 there, they take 2.5, 4 and 2.5."""
    rf = _rfilter(name)
    table = fk.film_kernel(rf, n, 1).tables[0]
    _check_support_rule(name, n, table)
    err = _identity_error(rf, n, _table_kernel(table), table.support)
    if table.support < fk.MAX_SUPPORT:
        assert err <= 1.1 * _tolerance(n), err
    assert err == pytest.approx(table.error, rel=0.15, abs=2e-4)


@pytest.mark.parametrize("name", ["gaussian", "tent", "mitchell", "lanczos", "catmullrom"])
@pytest.mark.parametrize("strata", [(4, 2), (3, 1), (8, 4), (3, 2), (5, 4)])
def test03_each_axis_has_the_kernel_of_its_strata(variant_llvm_ad_rgb, name, strata):
    """For nx x ny strata the x tables hold the kernel for nx strata and the
    y tables the one for ny, each checked against its own lattice: its
    support by the rule of test02, its splat identity under the tolerance
    for its n (unless no support meets it), the splatted kernel's second
    moment the film's to 1e-3 strata^2 (measured 8e-5 at most). The packed
    table the lookups read has the y rows from ``y_offset`` and their
    reaches from BLUR_ROWS; past a row's reach it stays under
    REACH_TOLERANCE of its peak; each blurred row's variance is the
    kernel's plus the blur's (to 5e-4 strata^2, measured 3e-5)."""
    rf = _rfilter(name)
    kernel = fk.film_kernel(rf, *strata)
    for table, n in zip(kernel.tables, strata):
        kern = _table_kernel(table)
        assert abs(_moment_gap(rf, n, kern, table.support)) <= 1e-3
        if table.support < fk.MAX_SUPPORT:
            assert _identity_error(rf, n, kern, table.support) <= 1.1 * _tolerance(n)
        _check_support_rule(name, n, table)
    kx, ky = kernel.tables
    # The layout: (value, derivative) pairs, x rows then y rows.
    pairs = kernel.packed.view(np.float32).reshape(-1, 2)
    assert kernel.y_offset == kx.values.size
    assert len(pairs) == kx.values.size + ky.values.size
    assert np.array_equal(pairs[kernel.y_offset:, 0], ky.values.ravel())
    assert np.array_equal(pairs[kernel.y_offset:, 1], ky.derivatives.ravel())
    assert np.array_equal(pairs[:kernel.y_offset, 0], kx.values.ravel())
    assert np.array_equal(kernel.reach[fk.BLUR_ROWS:], ky.reach)
    assert np.array_equal(kernel.reach[:fk.BLUR_ROWS], kx.reach)
    for t in (kx, ky):
        u = t.positions
        for r in range(0, fk.BLUR_ROWS, 16):
            row = t.values[r].astype(np.float64)
            beyond = np.abs(u) > t.reach[r] + 1e-6
            assert np.all(np.abs(row[beyond]) <= fk.REACH_TOLERANCE * np.abs(row).max())
            assert t.reach[r] <= t.support + math.sqrt(6.0) * t.blurs[r] + 2 * t.step
            var = np.sum(row * u * u) / np.sum(row)
            var0 = np.sum(t.values[0] * u * u) / np.sum(t.values[0])
            assert var == pytest.approx(var0 + t.blurs[r] ** 2, abs=5e-4)


# --------------------------------------------- lookups, non-square strata
@pytest.mark.parametrize("name", SMOOTH)
def test04_non_square_strata_match_the_oracle(variant_llvm_ad_rgb, name):
    """Level 0, random rotations and eccentricities, 3 to 12 texels a
    stratum, strata whose x and y kernels differ (gaussian, mitchell,
    lanczos 4 x 2: 1.5 / 2.5-3.5 strata; tent 3 x 2: 1 / 4): the lookup
    agrees with the oracle for the same strata to 2e-3 at most (measured
    3.9e-4 to 7.1e-4). With the y axis's reach read from the x rows its
    kernel is cut short: 4.8e-3 (lanczos) to 5.0e-2 (tent); with the y
    rows read from the x axis's, 0.46 to 4.2."""
    err = _oracle_errors(23, name, "repeat", 3.0, 12.0, n=24, strata=NON_SQUARE[name])
    assert np.max(err) <= 2e-3, (np.max(err), np.median(err))


@pytest.mark.parametrize("strata", [(2, 1), (4, 3)])
def test05_y_support_shrinks_only_levels_it_overflows(variant_llvm_ad_rgb, strata):
    """A level that has rounded its height up (the 8 x 3 level 3 of a 64 x 17
    texture: 2.125 rows' worth in 3) shrinks a footprint along y only where
    the footprint's y extent (from the y axis's support) overflows the
    level; a footprint that fits is looked up as on a level of exactly 1/8
    the rows (the 8 x 3 level 3 of a 64 x 24 texture). Both textures get the
    same level 3 and above (``set_levels``), and the same uv partials give
    the same footprint in level-3 texels, x its minor axis (the level, 3.05
    to 3.3, from the 64 texels across). Tent film, 2 x 1 and 4 x 3 strata:
    supports 4 (x, even strata) and 1 (y) strata. The two lookups agree to
    1e-5 (measured 0); with y's extent taken from the x axis's support (4x
    too long: it overflows, and level 3 of the 64 x 17 texture is shrunk
    to 0.71 along y) they differ by up to 0.054 and 0.064."""
    rng = np.random.default_rng(41)
    kernel = fk.film_kernel(_rfilter("tent"), *strata)
    kx, ky = kernel.tables
    assert kx.support >= 4.0 * ky.support
    shared = None

    def texture(height):
        nonlocal shared
        tex = _texture(np.zeros((height, 64, 1), np.float32), max_minor_texels=1.0)
        shapes = [lv.shape for lv in tex.pyramid.levels]
        assert shapes[3] == (3, 8, 1)
        if shared is None:
            shared = [rng.random(s).astype(np.float32) for s in shapes[3:]]
        tex.set_levels([rng.random(s).astype(np.float32) for s in shapes[:3]] + shared)
        tex.set_film_kernel(kernel)
        return tex

    a, b = texture(17), texture(24)
    n = 32
    level = rng.uniform(3.05, 3.3, n)
    ax = 2.0 * fk.SMOOTH_LEVEL_TEXELS * 2.0 ** level   # level-0 texels a stratum along x
    # y: longer than x (x stays the minor axis; 11.6 to 13.8), under 17
    # level-0 rows of the 17-row texture a stratum: y's extent, 1 stratum,
    # fits in its level's 3 rows.
    ay = rng.uniform(14.5, 16.5, n)
    jac = np.zeros((n, 4), np.float32)
    jac[:, 0], jac[:, 3] = ax / 64.0, ay / 17.0
    uv = rng.uniform(0, 1, (n, 2)).astype(np.float32)
    la, lb = footprint_info(a, uv, jac)[2], footprint_info(b, uv, jac)[2]
    assert np.allclose(la, level, atol=1e-3) and np.allclose(lb, level, atol=1e-3)
    va, vb = evaluate(a, uv, jac)[:, 0], evaluate(b, uv, jac)[:, 0]
    assert np.std(va) > 0.03                     # the lookups see the level's texels
    assert np.max(np.abs(va - vb)) <= 1e-5, np.max(np.abs(va - vb))


# ------------------------------------------------------ the coarser levels
def _smooth_texture(rng, size, kmax):
    """A periodic texture of random waves of 1 to kmax cycles across, in
    [0, 1]: detail that the coarser levels still hold."""
    y, x = np.mgrid[0:size, 0:size] / size
    out = np.zeros((size, size))
    for kx in range(-kmax, kmax + 1):
        for ky in range(0, kmax + 1):
            if (ky, kx) > (0, 0):   # (each wave once, no constant)
                out += rng.normal() * np.cos(2 * np.pi * (kx * x + ky * y) + rng.uniform(0, 6.3))
    return ((out - out.min()) / np.ptp(out))[..., None].astype(np.float32)


def _jacobians(rng, n, size, minor_lo, minor_hi, max_ecc):
    """n random uv Jacobians (rotated, sheared, eccentricity <= max_ecc)
    whose minor singular value is minor_lo to minor_hi level-0 texels a
    stratum on a size x size texture."""
    out = []
    while len(out) < n:
        m = rng.normal(0, 1, (2, 2))
        s = np.linalg.svd(m, compute_uv=False)
        if s[0] / s[1] <= max_ecc:
            m *= math.exp(rng.uniform(math.log(minor_lo), math.log(minor_hi))) / s[1] / size
            out.append([m[0, 0], m[1, 0], m[0, 1], m[1, 1]])
    return np.array(out, np.float32)


@pytest.mark.parametrize("name", SMOOTH)
def test06_coarse_levels_against_the_whole_texture(variant_llvm_ad_rgb, name):
    """Footprints 3 to 6 texels a stratum (levels 1.1 to 2.1 with
    max_minor_texels 1), a smooth texture (random waves of 1 cycle across
    64 texels), the strata of NON_SQUARE: the lookups against the level-0
    oracle of the whole texture, the true answer, within 2.4% RMS of the
    oracle's spread (measured 1.8% to 2.0%; coarse levels blurred with
    level 0's tent variance, 1/6 texel^2 instead of a box's 1/12, 2.9% to
    3.0%; with the weights unblurred on coarse levels, 2.9% to 4.3%)."""
    got, want, level = _coarse_lookups(name)
    assert np.min(level) >= 1.0
    rel = math.sqrt(np.mean((got - want) ** 2)) / np.std(want)
    assert rel <= 0.024, rel


def _coarse_lookups(name, seed=29, n=32, kmax=1, minor=(3.0, 6.0), strata=None):
    """(lookups, level-0 oracle, levels) of test06."""
    rng = np.random.default_rng(seed)
    size = 64
    data = _smooth_texture(rng, size, kmax)
    tex = _texture(data, max_minor_texels=1.0)
    kernel = fk.film_kernel(_rfilter(name), *(strata or NON_SQUARE[name]))
    tex.set_film_kernel(kernel)
    jac = _jacobians(rng, n, size, minor[0], minor[1], 2.0)
    uv = rng.uniform(0, 1, (n, 2)).astype(np.float32)
    got = evaluate(tex, uv, jac)[:, 0]
    want = np.array([oracle(data, uv[i], jac[i], kernel, "repeat")[0] for i in range(n)])
    return got, want, footprint_info(tex, uv, jac)[2]


def _box_oracle(level, uv, jac, kernel):
    """The kernel (unblurred tables) over a level whose texels are boxes
    (constant over their extent): dense sub-samples of the screen offsets,
    mapped to the level's texels by the same linear map, each taking the
    value of the texel it falls in."""
    h, w = level.shape[:2]
    wts, pts = kernel_grid(jac, w, h, kernel, 32, 12)
    i = np.floor(uv[0] * w + pts[0]).astype(np.int64) % w
    j = np.floor(uv[1] * h + pts[1]).astype(np.int64) % h
    return (wts[:, None] * level[j, i]).sum(0) / wts.sum()


@pytest.mark.parametrize("name", SMOOTH)
@pytest.mark.parametrize("lvl", [1, 2])
def test07_coarse_texels_weigh_as_boxes(variant_llvm_ad_rgb, name, lvl):
    """On a coarser level a texel averages its area, and the lookup weighs it
    by the kernel over its box (its variance 1/12 texel^2 along each screen
    axis): with white-noise texels on that level (``set_levels``) and
    footprints whose level is lvl + 0.05 to lvl + 0.35 (that level alone),
    random rotations, eccentricity up to 3, the strata of NON_SQUARE, the
    lookup agrees with the level's boxes integrated over the kernel to 8e-3
    at most and 2e-3 at the median (measured 2.4e-3 to 3.2e-3 / 5.4e-4 to
    9.4e-4). Blurred with level 0's tent variance (1/6) instead, 1.9e-2 to
    3.4e-2 / 4.9e-3 to 8.7e-3."""
    err = _box_level_errors(name, lvl, 32, 37 + lvl)
    assert np.max(err) <= 8e-3 and np.median(err) <= 2e-3, (np.max(err), np.median(err))


def _box_level_errors(name, lvl, n, seed):
    """Errors of n lookups of test07 against :func:`_box_oracle`."""
    rng = np.random.default_rng(seed)
    size = 64
    tex = _texture(np.zeros((size, size, 1), np.float32), max_minor_texels=1.0)
    levels = [rng.random(lv.shape).astype(np.float32) for lv in tex.pyramid.levels]
    tex.set_levels(levels)
    kernel = fk.film_kernel(_rfilter(name), *NON_SQUARE[name])
    tex.set_film_kernel(kernel)
    # The level is log2 of the minor radius over 0.7 texels.
    minor = 2.0 * fk.SMOOTH_LEVEL_TEXELS * 2.0 ** (lvl + np.array([0.05, 0.35]))
    jac = _jacobians(rng, n, size, minor[0], minor[1], 3.0)
    uv = rng.uniform(0, 1, (n, 2)).astype(np.float32)
    level = footprint_info(tex, uv, jac)[2]
    assert np.all((level > lvl) & (level < lvl + 0.375)), level
    got = evaluate(tex, uv, jac)[:, 0]
    want = np.array([_box_oracle(levels[lvl], uv[i], jac[i], kernel)[0] for i in range(n)])
    return np.abs(got - want)


@pytest.mark.parametrize("name, strata", [("gaussian", (1, 1)), ("lanczos", (4, 2)),
                                          ("tent", (3, 2))])
def test08_level_blend_is_centred_on_the_midpoint(variant_llvm_ad_rgb, name, strata):
    """A pyramid whose level l holds the constant l: a lookup's value is the
    coarser level's weight plus the finer level. The documented blend: the
    finer level alone up to _FILM_BLEND / 2 below the midpoint between two
    levels, the coarser alone from _FILM_BLEND / 2 above it, linear between
    (both weigh 1/2 at fractional level 0.5). A sweep of 400 footprints
    from level 1 to 4 (random rotations, eccentricity up to 2) against that
    rule at the level footprint_info reports, to 1e-4 (measured 0: the
    sums over a constant level are exact); with the blend shifted an
    eighth of a level off the midpoint, 0.5 off."""
    rng = np.random.default_rng(43)
    size = 64
    tex = _texture(np.zeros((size, size, 1), np.float32), max_minor_texels=1.0)
    tex.set_levels([np.full(lv.shape, float(i), np.float32)
                    for i, lv in enumerate(tex.pyramid.levels)])
    tex.set_film_kernel(fk.film_kernel(_rfilter(name), *strata))
    n = 400
    levels = np.linspace(1.0, 4.0, n)
    jac = []
    for target in levels:
        m = _jacobians(rng, 1, size, 1.0, 1.0, 2.0)[0].reshape(2, 2)
        jac.append(m.ravel() * 2.0 * fk.SMOOTH_LEVEL_TEXELS * 2.0 ** target)
    jac = np.array(jac, np.float32)
    uv = rng.uniform(0, 1, (n, 2)).astype(np.float32)
    level = footprint_info(tex, uv, jac)[2]
    assert np.allclose(level, levels, atol=1e-3)
    frac = level - np.floor(level)
    weight = np.clip((frac - 0.5) / filters._FILM_BLEND + 0.5, 0.0, 1.0)
    want = np.floor(level) + weight
    got = evaluate(tex, uv, jac)[:, 0]
    assert np.max(np.abs(got - want)) <= 1e-4, np.max(np.abs(got - want))
    mid = np.abs(frac - 0.5) < 0.01
    assert np.sum(mid) >= 3
    assert np.allclose(got[mid] - np.floor(level[mid]), 0.5, atol=0.05)


def test09_scalar_coarse_texels_weigh_as_boxes(variant_scalar_rgb):
    """test07 in scalar_rgb (one Python call a lookup, the level a Python
    int): 6 lookups on level 1, gaussian film, 4 x 2 strata, within 8e-3 of
    the level's boxes (measured 3.5e-3); with the variances of level 0 and
    the coarser levels swapped on this path, 2.4e-2."""
    err = _box_level_errors("gaussian", 1, 6, 53)
    assert np.max(err) <= 8e-3, err
