"""Hard cases stay numerically stable.

Adversarial and property-based lookups of ``ellipse_bitmap`` with hand-made
surface interactions, in ``llvm_ad_rgb`` (thousands of lanes per call) and
``scalar_rgb`` (a few, Python runs per lookup there); adversarial scenes; bad
parameters. Run alone with ``pytest -m stability``; ``python -m
mi_ellipse.bench.selftest`` runs a compact version without pytest.

What every lookup must satisfy (the class docstring; checked by
:func:`mi_ellipse.bench.selftest.check_lookups`): finite; inside the per-channel
[min, max] of the texels (all five filters are convex combinations; 4 ulp of
slack for the float32 blend; ``kernel=film`` kernels with negative lobes may
leave it by their negative mass times the range); exactly the texel value on
a constant texture; at most the documented number of texels visited
(``footprint_info``'s count; film kernels: ``selftest.film_loop_bound``);
NaN/inf uv -> the texture's mean; for the footprint filters a NaN or all-zero
Jacobian -> the bilinear lookup, an infinite one or finite entries near
FLT_MAX -> the mean.
"""
import itertools
import math
import time

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from mi_ellipse.bench.selftest import (FILM_FILTERS, NEAR_OVERFLOW, SPECIAL_VALUES, TEXTURES,
                                 adversarial_lookups, check_lookups, documented_bound, evaluate,
                                 film_loop_bound, film_overshoot, film_texture, loop_bound,
                                 near_overflow_jacobians)
from lookup_utils import footprint_info as lookup_footprint_info
from oracles import jacobian

pytestmark = pytest.mark.stability

FILTERS = ["nearest", "bilinear", "trilinear", "anisotropic", "ewa"]
FOOTPRINT = ["trilinear", "anisotropic", "ewa"]
WRAPS = ["repeat", "mirror", "clamp"]


def T(*args):
    """mi.ScalarTransform4f of the active variant (looked up when called)."""
    return mi.ScalarTransform4f(*args)

# Tally over the module, printed at its end (``pytest -s`` shows it).
_TALLY = {"lookups": 0, "ewa_counts": []}


@pytest.fixture(scope="module", autouse=True)
def _report():
    yield
    c = np.concatenate(_TALLY["ewa_counts"] + [np.zeros(0)])
    c = c if c.size else np.zeros(1)
    print(f"\nstability: {_TALLY['lookups']} checked lookups; EWA lookups that ran the "
          f"loop: worst {c.max():.0f} texels, mean {c.mean():.1f}")


def _tex(data, **kw):
    # The suite's Jacobians (oracles.jacobian) are made for a footprint radius of 0.5.
    kw.setdefault("radius", 0.5)
    return mi.load_dict(dict(type="ellipse_bitmap", data=mi.TensorXf(np.asarray(data, np.float32)),
                             **kw))


def _check(tex, data, uv, jac, method=None, **twin_kw):
    """check_lookups with the bilinear twin; asserts no failure; returns counts."""
    data = np.asarray(data, np.float32)
    method = method or ("eval" if data.shape[2] == 3 else "eval_1")
    twin = None
    if tex.filter_type in FOOTPRINT:
        twin = _tex(data, filter_type="bilinear", wrap_mode=tex.wrap_mode, **twin_kw)
    failures, counts = check_lookups(tex, data, uv, jac, twin, method)
    assert not failures, "\n".join(failures[:8])
    _TALLY["lookups"] += len(uv)
    if tex.filter_type == "ewa":
        _TALLY["ewa_counts"].append(counts[counts > 4])
    return counts


@pytest.fixture(scope="module")
def random_rgb():
    return np.random.default_rng(6).random((37, 53, 3)).astype(np.float32)


# ===================================================== lookup level, llvm
@pytest.mark.parametrize("wrap_mode", WRAPS)
@pytest.mark.parametrize("filter_type", FILTERS)
def test01_special_jacobian_entries(variant_llvm_ad_rgb, random_rgb, filter_type, wrap_mode):
    """Every combination of 0, +-denormal, +-1e-30, +-1e30, +-inf, NaN and two
    ordinary values in the four Jacobian entries (38416 lanes): rank-1 and
    one-zero-column Jacobians are among them."""
    values = list(SPECIAL_VALUES) + [0.05, -0.003]
    jac = np.array(list(itertools.product(values, repeat=4)), np.float32)
    uv = np.random.default_rng(1).uniform(-1.5, 2.5, (len(jac), 2)).astype(np.float32)
    tex = _tex(random_rgb, filter_type=filter_type, wrap_mode=wrap_mode)
    _check(tex, random_rgb, uv, jac)


@pytest.mark.parametrize("filter_type", FOOTPRINT)
def test02_degenerate_branches_are_the_documented_ones(variant_llvm_ad_rgb, random_rgb,
                                                       filter_type):
    """Besides check_lookups' exact branch checks: magnification (EWA major
    radius < 1 texel, trilinear major diameter < 1 texel) is the bilinear
    lookup; 1e30 entries (finite, but covering everything) give the mean."""
    rng = np.random.default_rng(2)
    n = 4000
    uv = rng.uniform(-1, 2, (n, 2)).astype(np.float32)
    tex = _tex(random_rgb, filter_type=filter_type)
    bil = _tex(random_rgb, filter_type="bilinear")
    mean = tex.pyramid.levels[-1].reshape(-1)
    if filter_type != "anisotropic":
        major = 0.49 if filter_type == "trilinear" else 0.99
        theta = rng.uniform(0, np.pi, n)
        small = jacobian(major, rng.uniform(0, major, n), theta, 53, 37, 0.5).astype(np.float32)
        np.testing.assert_array_equal(evaluate(tex, uv, small), evaluate(bil, uv, small))
    for big in ([1e30, 0, 0, 1e30], [0, -1e30, 1e30, 0], [1e30, 1e30, 1e30, 1e30]):
        jac = np.tile(np.array(big, np.float32), (n, 1))
        out = evaluate(tex, uv, jac)
        np.testing.assert_allclose(out, np.tile(mean, (n, 1)), rtol=0, atol=1e-6)


def test03_thin_ellipse_full_turn(variant_llvm_ad_rgb, random_rgb):
    """An eccentricity-1e6 ellipse turned through 360 degrees in 0.05 degree
    steps: bounded, in range, continuous in the angle, and J and -J (the
    same ellipse) give bit-identical values."""
    n = 7200
    theta = np.linspace(0, 2 * np.pi, n, endpoint=False)
    jac = jacobian(40.0, 40e-6, theta, 53, 37, 0.5).astype(np.float32)
    uv = np.full((n, 2), [0.31, 0.62], np.float32)
    for ft in FOOTPRINT:
        for settings_ in ({}, {"max_eccentricity": 1e4, "max_minor_texels": 0.25}):
            tex = _tex(random_rgb, filter_type=ft, **settings_)
            _check(tex, random_rgb, uv, jac)
            out = evaluate(tex, uv, jac)
            np.testing.assert_array_equal(out, evaluate(tex, uv, -jac))
            step = np.abs(np.diff(np.concatenate([out, out[:1]]), axis=0)).max()
            assert step < 0.05, (ft, settings_, step)


@pytest.mark.parametrize("shape", [(256, 256), (360, 600)])
def test04_footprints_at_level_boundaries(variant_llvm_ad_rgb, shape):
    """Isotropic footprints whose minor radius is exactly max_minor_texels * 2^k,
    and 1e-5 relatively below/above: the level is k, values are continuous
    across the boundary (also into the 1x1 top level, which is the mean)."""
    h, w = shape
    data = np.random.default_rng(4).random((h, w, 1)).astype(np.float32)
    tex = _tex(data, filter_type="ewa")
    m, r = tex.settings["max_minor_texels"], tex.settings["radius"]
    top = tex.pyramid.level_count - 1
    uv = np.array([[0.37, 0.81]], np.float32)
    for k in range(0, top + 1):
        rho = m * 2.0 ** k * np.array([1 - 1e-5, 1.0, 1 + 1e-5])
        if rho[0] < 1:          # magnified: bilinear, no level boundary
            continue
        jac = np.stack([rho / (r * w), 0 * rho, 0 * rho, rho / (r * h)], 1).astype(np.float32)
        uvs = np.repeat(uv, 3, 0)
        _check(tex, data, uvs, jac)
        out = evaluate(tex, uvs, jac, "eval_1")[:, 0]
        level = lookup_footprint_info(tex, uvs, jac)[2]
        assert abs(level[1] - k) < 1e-4 and level[0] <= level[1] <= level[2], (k, level)
        assert np.ptp(out) < 1e-3, (k, out)
    # Beyond the top: exactly the mean.
    jac = np.array([[m * 2.0 ** (top + 3) / (r * w), 0, 0, m * 2.0 ** (top + 3) / (r * h)]],
                   np.float32)
    assert evaluate(tex, uv, jac, "eval_1")[0, 0] == tex.pyramid.levels[-1][0, 0, 0]


@pytest.mark.parametrize("wrap_mode", WRAPS)
@pytest.mark.parametrize("filter_type", FILTERS)
def test05_uv_extremes_edges_and_seams(variant_llvm_ad_rgb, random_rgb, filter_type, wrap_mode):
    """uv at +-1e7, 2^23, +-1e30, -3e38, NaN, +-inf; exactly on every texel edge
    of three periods and on the wrap seams. Far uv a whole number of periods
    away (1 for repeat, 2 for mirror) is uv = 0: exactly, and for anisotropic
    (taps at uv + offsets, rounded differently) to 1e-5; before, its taps
    collapsed onto the centre at uv = 1e7."""
    h, w, _ = random_rgb.shape
    rng = np.random.default_rng(5)
    far = [1e7, -1e7, 2.0 ** 23, 1e30, -1e30, -3e38, 123456.75, np.nan, np.inf, -np.inf,
           0.0, -0.0, 1.0, np.nextafter(np.float32(1), np.float32(0)), -1e-45]
    pts = np.array(list(itertools.product(far, far)))
    edges_u = np.arange(-w, 2 * w + 1) / w
    edges_v = np.arange(-h, 2 * h + 1) / h
    e = np.stack(np.meshgrid(edges_u, edges_v), -1).reshape(-1, 2)
    uv = np.concatenate([pts, e]).astype(np.float32)
    kinds = [np.zeros(4), [0.02, 0.001, -0.003, 0.03], [0.3, 0.1, 0.05, -0.2], [1e-4, 0, 0, 1e-4]]
    jac = np.array(kinds, np.float32)[rng.integers(0, len(kinds), len(uv))]
    tex = _tex(random_rgb, filter_type=filter_type, wrap_mode=wrap_mode)
    _check(tex, random_rgb, uv, jac)
    if wrap_mode != "clamp":
        j = np.tile(np.array(kinds[1], np.float32), (6, 1))
        p = 1 if wrap_mode == "repeat" else 2
        at = np.array([[1e7, -1e7], [2.0 ** 23, 0], [p, p], [-p, 2 * p], [0, -2 ** 24], [0, 0]],
                      np.float32)
        out = evaluate(tex, at, j)
        atol = 1e-5 if filter_type == "anisotropic" else 0
        np.testing.assert_allclose(out, np.tile(out[-1], (6, 1)), rtol=0, atol=atol)


@pytest.mark.parametrize("filter_type", FILTERS)
def test06_shearing_to_uv(variant_llvm_ad_rgb, random_rgb, filter_type):
    """A to_uv that shears by 40, or scales by 1e4 x 1e-3 and rotates:
    adversarial lookups stay bounded and in range, branches as documented."""
    rng = np.random.default_rng(7)
    shear = np.array([[1, 40, 0, 0.3], [0, 1, 0, -0.2], [0, 0, 1, 0], [0, 0, 0, 1]])
    squash = np.array(T().rotate([0, 0, 1], 33).scale([1e4, 1e-3, 1]).matrix)
    for m in (shear, squash):
        tex = _tex(random_rgb, filter_type=filter_type, to_uv=T(m.tolist()))
        uv, jac = adversarial_lookups(rng, 6000, 53, 37)
        _check(tex, random_rgb, uv, jac, to_uv=T(m.tolist()))


SHAPES = {"1x1": (1, 1), "1x33": (33, 1), "33x1": (1, 33), "3x5": (5, 3), "4097x3": (3, 4097)}


@pytest.mark.parametrize("filter_type", FILTERS)
@pytest.mark.parametrize("shape", list(SHAPES))
def test07_texture_shapes(variant_llvm_ad_rgb, shape, filter_type):
    """1x1, 1xN, Nx1, 3x5 and 4097x3 textures (W x H) under adversarial
    lookups (8000 per case); a 1x1 texture is its texel everywhere."""
    h, w = SHAPES[shape]
    rng = np.random.default_rng(h * 7 + w)
    data = rng.random((h, w, 3)).astype(np.float32)
    tex = _tex(data, filter_type=filter_type, wrap_mode=WRAPS[(h + w) % 3])
    uv, jac = adversarial_lookups(rng, 8000, w, h)
    _check(tex, data, uv, jac)
    if (h, w) == (1, 1):
        np.testing.assert_array_equal(evaluate(tex, uv, jac), np.tile(data[0, 0], (len(uv), 1)))


@pytest.mark.parametrize("value", [0.3, -2.5, 1e6, 0.0, 2e-38])
def test08_constant_textures_are_exact(variant_llvm_ad_rgb, value):
    """A constant texture (RGB and mono, 13x7: fractional levels) gives exactly
    its value under adversarial lookups, for every filter: the blends average
    differences to a reference texel, so no rounding creeps in. (A denormal
    constant, e.g. 3e-39, comes out as 0: the LLVM backend flushes denormals.)"""
    rng = np.random.default_rng(8)
    for channels, method in ((3, "eval"), (1, "eval_1"), (3, "eval_3")):
        data = np.full((7, 13, channels), value, np.float32)
        for ft in FILTERS:
            tex = _tex(data, filter_type=ft, wrap_mode=WRAPS[FILTERS.index(ft) % 3])
            uv, jac = adversarial_lookups(rng, 3000, 13, 7)
            _check(tex, data, uv, jac, method=method)


@pytest.mark.parametrize("filter_type", FILTERS)
def test09_bright_texel_negative_and_hdr(variant_llvm_ad_rgb, filter_type):
    """One 1e6 texel in a black field, and signed values over 7 decades: in
    range everywhere; far from the bright texel the dark field stays exactly 0."""
    rng = np.random.default_rng(9)
    bright = TEXTURES["bright"](rng)
    tex = _tex(bright, filter_type=filter_type)
    uv, jac = adversarial_lookups(rng, 8000, 11, 9)
    _check(tex, bright, uv, jac)
    # Small footprints around texel (1, 1): 4 texels from the bright one.
    n = 500
    uv = (np.array([1.5 / 11, 1.5 / 9]) + rng.uniform(-0.3, 0.3, (n, 2)) / [11, 9]).astype(np.float32)
    jac = jacobian(1.2, 1.0, rng.uniform(0, np.pi, n), 11, 9, 0.5).astype(np.float32)
    if filter_type != "anisotropic":      # its taps may reach further
        assert np.all(evaluate(tex, uv, jac) == 0.0)
    hdr = TEXTURES["hdr"](rng)
    assert hdr.min() < -1e3 and hdr.max() > 1e3
    for wrap_mode in WRAPS:
        tex = _tex(hdr, filter_type=filter_type, wrap_mode=wrap_mode)
        uv, jac = adversarial_lookups(rng, 5000, 40, 24)
        _check(tex, hdr, uv, jac)


BOUND_SETTINGS = [dict(), dict(max_minor_texels=3.0, max_eccentricity=16.0),
                  dict(max_minor_texels=0.25, reconstruction=0.0),
                  dict(reconstruction=4.0, max_eccentricity=2.0),
                  dict(alpha=1e-3, radius=2.0), dict(alpha=1e3, radius=0.01)]


@settings(max_examples=30, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(texture=st.sampled_from(["1x7", "7x1", "3x5", "4097x3", "hdr", "bright"]),
       filter_type=st.sampled_from(FILTERS), wrap_mode=st.sampled_from(WRAPS),
       params=st.sampled_from(BOUND_SETTINGS), seed=st.integers(0, 2 ** 31 - 1))
def test10_property_random_lookups(variant_llvm_ad_rgb, texture, filter_type, wrap_mode, params,
                                   seed):
    """Hypothesis picks texture, filter, wrap mode, filter settings and a seed
    for 3000 adversarial lookups; every promise holds for each."""
    rng = np.random.default_rng(seed)
    data = TEXTURES[texture](np.random.default_rng(0))
    tex = _tex(data, filter_type=filter_type, wrap_mode=wrap_mode, **params)
    uv, jac = adversarial_lookups(rng, 3000, data.shape[1], data.shape[0])
    _check(tex, data, uv, jac)


def test11_loop_bound_on_non_square_pyramids(variant_llvm_ad_rgb):
    """Textures whose levels reach one texel along one axis long before the
    other (4097x3, 1x4096, 1024x4) once visited up to 1.6 million texels per
    EWA lookup (the ellipse spanned hundreds of rows of a one-row level);
    now within the documented bound, and a 4097x3 lookup still averages the
    right part of the texture (a 1-D ramp gives its value at the centre)."""
    rng = np.random.default_rng(11)
    for h, w in ((3, 4097), (4096, 1), (4, 1024), (1025, 3)):
        data = rng.random((h, w, 1)).astype(np.float32)
        tex = _tex(data, filter_type="ewa")
        n = 6000
        uv = rng.uniform(-1, 2, (n, 2)).astype(np.float32)
        rho = 10.0 ** rng.uniform(0, 3.6, n)          # up to 4000 level-0 texels
        theta = rng.uniform(0, np.pi, n)
        jac = jacobian(rho, rho * rng.uniform(0.05, 1, n), theta, w, h, 0.5).astype(np.float32)
        counts = _check(tex, data, uv, jac)
        assert counts.max() <= documented_bound(tex)
    ramp = np.tile(np.linspace(0, 1, 4097, dtype=np.float32), (3, 1))[..., None]
    tex = _tex(ramp, filter_type="ewa", wrap_mode="clamp")
    uv = np.array([[0.5, 0.5], [0.3, 0.1]], np.float32)
    jac = jacobian(np.full(2, 300.0), np.full(2, 300.0), np.zeros(2), 4097, 3, 0.5)
    jac = jac.astype(np.float32)
    np.testing.assert_allclose(evaluate(tex, uv, jac, "eval_1")[:, 0], uv[:, 0], atol=2e-3)


# ==================================================== lookup level, scalar
@pytest.mark.parametrize("filter_type", FILTERS)
def test12_scalar_variant_hard_cases(variant_scalar_rgb, filter_type):
    """scalar_rgb runs Python per lookup, so a few: special Jacobians (where
    Python raised ZeroDivisionError and 'cannot convert float NaN to integer'
    before), NaN/inf/far uv, texel edges; on a 3x5 and a 4097x3 texture."""
    rng = np.random.default_rng(12)
    vals = [0.0, 1e-45, -1e-30, 1e30, np.inf, -np.inf, np.nan, 0.3]
    cols = np.array(list(itertools.product(vals, repeat=2)))
    jac = np.concatenate([cols, cols[::-1] * 0.5], 1).astype(np.float32)
    uvs = np.array([[0.3, 0.4], [np.nan, 0.5], [np.inf, 0], [1e7, -1e7], [1 / 3, 0.2]], np.float32)
    uv = uvs[np.arange(len(jac)) % len(uvs)]
    for shape, wrap in (((5, 3, 3), "repeat"), ((3, 4097, 1), "mirror")):
        data = rng.random(shape).astype(np.float32)
        tex = _tex(data, filter_type=filter_type, wrap_mode=wrap)
        _check(tex, data, uv, jac)
        u2, j2 = adversarial_lookups(rng, 40, shape[1], shape[0])
        _check(tex, data, u2, j2)
    const = np.full((5, 3, 3), -2.5, np.float32)
    _check(_tex(const, filter_type=filter_type), const, uv, jac)


# ======================================================= load-time errors
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("channels", [1, 3])
def test13_nan_texels_rejected_at_load(variant_llvm_ad_rgb, tmp_path, bad, channels):
    """NaN/inf texels are refused at load, from a tensor, a Bitmap, a file and
    through mi.traverse, with a message that names the problem."""
    data = np.random.default_rng(13).random((5, 7, channels)).astype(np.float32)
    data[2, 3, 0] = bad
    # mi.load_dict re-raises a plugin's ValueError as RuntimeError ending in it.
    with pytest.raises(RuntimeError, match=r"ValueError: ellipse_bitmap: the texture 'tensor "
                       r"7x5' contains 1 NaN or infinite values; texels must be finite"):
        _tex(data)
    pf = mi.Bitmap.PixelFormat.Y if channels == 1 else mi.Bitmap.PixelFormat.RGB
    with pytest.raises(RuntimeError, match="'bitmap' contains 1 NaN or infinite"):
        mi.load_dict({"type": "ellipse_bitmap", "bitmap": mi.Bitmap(data, pf)})
    path = str(tmp_path / "bad.exr")
    mi.Bitmap(data, pf).write(path)
    with pytest.raises(RuntimeError, match=r"'bad.exr' contains 1 NaN or infinite values"):
        mi.load_dict({"type": "ellipse_bitmap", "filename": path})
    tex = _tex(np.zeros((5, 7, channels), np.float32))
    params = mi.traverse(tex)
    params["data"] = mi.TensorXf(data)
    with pytest.raises(ValueError, match="'data' contains NaN or infinite values"):
        params.update()


BAD_PARAMETERS = [
    (dict(radius=-1.0), ["'radius'", "> 0 and <= 10000"]),
    (dict(radius=0.0), ["'radius'", "> 0"]),
    (dict(radius=float("nan")), ["'radius'", "must be finite"]),
    (dict(radius=float("inf")), ["'radius'", "must be finite"]),
    (dict(max_eccentricity=0.5), ["'max_eccentricity'", ">= 1 and <= 10000"]),
    (dict(max_eccentricity=float("nan")), ["'max_eccentricity'", "finite"]),
    (dict(max_anisotropy=0.99), ["'max_anisotropy'", ">= 1"]),
    (dict(max_minor_texels=0.0), ["'max_minor_texels'", "> 0 and <= 10000"]),
    (dict(max_minor_texels=-2.0), ["'max_minor_texels'", "> 0"]),
    (dict(max_minor_texels=float("nan")), ["'max_minor_texels'", "finite"]),
    (dict(alpha=float("nan")), ["'alpha'", "finite"]),
    (dict(alpha=0.0), ["'alpha'", ">= 0.001 and <= 1000"]),
    (dict(alpha=1e-9), ["'alpha'", ">= 0.001"]),
    (dict(reconstruction=float("nan")), ["'reconstruction'", "finite"]),
    (dict(reconstruction=-1.0), ["'reconstruction'", ">= 0 and <= 10000"]),
    (dict(alpha=float("inf")), ["'alpha'", "finite"]),
    (dict(format="half"), ['format "half"', '"float16"']),
    (dict(filter_type="cubic"), ['filter_type "cubic"', '"nearest"', '"ewa"']),
    (dict(filter_type="EWA"), ['filter_type "EWA"', 'must be one of']),
    (dict(wrap_mode="tile"), ['wrap_mode "tile"', '"repeat"', '"clamp"']),
    (dict(filename="/nonexistent/dir/missing.exr"), ["'filename'", "missing.exr",
                                                   "No such file or directory"]),
    (dict(to_uv="nan"), ["'to_uv'", "NaN or infinite"]),
]


@pytest.mark.parametrize("kw,words", BAD_PARAMETERS,
                         ids=[next(iter(k)) + "=" + str(next(iter(k.values())))[:12]
                              for k, _ in BAD_PARAMETERS])
def test14_bad_parameters_fail_at_load(variants_rgb, kw, words):
    """One clear error at load that names the parameter and the legal range
    (in scalar_rgb and llvm_ad_rgb)."""
    d = dict(type="ellipse_bitmap", **kw)
    if "to_uv" in kw:
        d["to_uv"] = T([[1, 0, 0, float("nan")], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    if "filename" not in kw:
        d["data"] = mi.TensorXf(np.zeros((2, 2, 1), np.float32))
    with pytest.raises(RuntimeError) as info:      # load_dict's wrapper of the ValueError
        mi.load_dict(d)
    msg = str(info.value).strip().splitlines()[-1]
    assert msg.startswith("ValueError: ellipse_bitmap:"), msg
    for w in words:
        assert w in msg, (w, msg)


def test15_bad_parameters_through_xml(variant_llvm_ad_rgb, tmp_path):
    """The same messages reach the user through an XML scene."""
    path = tmp_path / "t.exr"
    mi.Bitmap(np.ones((2, 2, 1), np.float32), mi.Bitmap.PixelFormat.Y).write(str(path))
    for prop, text in (('<float name="radius" value="-1"/>', "'radius' = -1.0 is out of range"),
                       ('<float name="max_eccentricity" value="nan"/>', "'max_eccentricity'"),
                       ('<string name="filter_type" value="box"/>', 'filter_type "box"')):
        xml = f"""<scene version="3.0.0"><shape type="rectangle"><bsdf type="diffuse">
            <texture type="ellipse_bitmap" name="reflectance">
              <string name="filename" value="{path}"/>{prop}</texture></bsdf></shape></scene>"""
        with pytest.raises(Exception, match=".") as info:
            mi.load_string(xml)
        assert text in str(info.value), str(info.value)


# ============================================================ scene level
def _plane_scene(tex, origin, target, size=1.0, fov=40.0, res=(32, 24), up=(0, 0, 1),
                 near_clip=1e-4):
    """An emissive square plane z = 0 of half-size ``size`` (uv over [0, 1]^2)
    whose radiance is ``tex``: a pixel shows the texture's value directly."""
    return mi.load_dict({
        "type": "scene",
        "plane": {"type": "rectangle", "to_world": T().scale([size, size, 1]),
                  "emitter": {"type": "area", "radiance": tex}},
        "sensor": {"type": "perspective", "fov": fov, "near_clip": near_clip,
                   "to_world": T().look_at(origin=list(origin), target=list(target), up=list(up)),
                   "film": {"type": "hdrfilm", "width": res[0], "height": res[1],
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}}})


def _trace(scene, tex, jitter=4):
    """Oracle-free lookups at the scene's hits: sensor ray differentials ->
    ray_intersect -> compute_uv_partials -> tex.eval. Returns (values (N, 3),
    texel counts (N,), incidence angles in degrees (N,)) of the valid hits."""
    sensor = scene.sensors()[0]
    w, h = sensor.film().crop_size()
    rng = np.random.default_rng(0)
    px = np.stack(np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5), -1).reshape(-1, 2)
    px = np.concatenate([px] + [px + rng.uniform(-0.5, 0.5, px.shape) for _ in range(jitter)])
    pos = mi.Point2f((px[:, 0] / w).astype(np.float32), (px[:, 1] / h).astype(np.float32))
    ray, _ = sensor.sample_ray_differential(0.0, 0.5, pos, mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    si.compute_uv_partials(ray)
    valid = si.is_valid()
    value = np.array(tex.eval(si, valid)).T
    count = np.array(tex.footprint_info(si, valid)[3])
    count = np.broadcast_to(count, (len(value),))     # a constant for nearest/bilinear
    cos = np.abs(np.array(dr.dot(si.n, ray.d)))
    ok = np.array(valid)
    angle = np.degrees(np.arccos(np.clip(cos[ok], 0, 1)))
    return value[ok], count[ok], angle


def _assert_scene(scene, tex, data, render=True, min_hits=1):
    """Traced lookups and (when ellipse_path exists) a 1-spp render: finite,
    in the texels' range (0 counts for pixels off the plane), bounded work."""
    lo = float(data.min())
    hi = float(data.max())
    tol = 4 * np.finfo(np.float32).eps * max(abs(lo), abs(hi))
    value, count, angle = _trace(scene, tex)
    assert len(value) >= min_hits
    assert np.isfinite(value).all()
    assert value.min(initial=lo) >= lo - tol and value.max(initial=hi) <= hi + tol, \
        (value.min(), value.max())
    assert count.max(initial=0) <= documented_bound(tex)
    _TALLY["lookups"] += len(value)
    if render:
        t0 = time.time()
        img = np.array(mi.render(scene, integrator=mi.load_dict(
            {"type": "ellipse_path", "max_depth": 1}), spp=1))
        assert time.time() - t0 < 120
        assert np.isfinite(img).all()
        assert img.min() >= min(lo, 0.0) - tol and img.max() <= hi * (1 + 1e-5) + tol
    return value, count, angle


@pytest.fixture(scope="module")
def checker():
    i = np.arange(64) // 4
    c = ((i[:, None] + i[None, :]) % 2).astype(np.float32) * 0.9 + 0.05
    return np.stack([c, 1 - c, np.full_like(c, 0.5)], -1)


@pytest.mark.parametrize("filter_type", ["bilinear", "trilinear", "anisotropic", "ewa"])
def test16_scene_grazing_angles_to_89_99(variant_llvm_ad_rgb, checker, filter_type):
    """A 1e5-wide plane seen from height 1 just below the horizon: incidence
    angles from ~89 degrees to beyond 89.99 (checked), 1e4 texture tiles."""
    tex = _tex(checker, filter_type=filter_type, to_uv=T().scale([1e4, 1e4, 1]))
    scene = _plane_scene(tex, (0, 0, 1), (0, 1, 1 - math.tan(math.radians(0.05))),
                         size=1e5, fov=2.0)
    _, _, angle = _assert_scene(scene, tex, checker, min_hits=100)
    assert angle.max() >= 89.99, angle.max()


@pytest.mark.parametrize("filter_type", FOOTPRINT)
def test17_scene_camera_on_plane_and_edge_on(variant_llvm_ad_rgb, checker, filter_type):
    """The camera exactly on the plane, 1e-7 above it, and the plane edge-on
    (and tilted by 1e-6 rad): finite and in range wherever something is hit."""
    tex = _tex(checker, filter_type=filter_type)
    views = [((0, 0, 0), (0, 1, -0.05)), ((0, 0, 0), (0, 1, 0.05)),
             ((0.1, 0.2, 1e-7), (0.1, 1, 1e-7)), ((0, -3, 0), (0, 0, 0)),
             ((0, -3, 3e-6), (0, 0, 0)), ((0.3, 0.2, 0), (0.3, 0.2, -1))]
    for origin, target in views:
        up = (0, 1, 0) if origin[:2] == target[:2] else (0, 0, 1)
        scene = _plane_scene(tex, origin, target, size=1.0, fov=60, up=up)
        _assert_scene(scene, tex, checker, min_hits=0)


@pytest.mark.parametrize("filter_type", FOOTPRINT)
def test18_scene_million_times_tiled(variant_llvm_ad_rgb, checker, filter_type):
    """A texture tiled 10^6 times (to_uv): from afar every pixel covers
    thousands of tiles (the texture's mean); from 3e-6 above, uv ~ 5e5 with
    footprints of a few texels (2^24 texel coordinates once hung the EWA
    loop; float32 uv there resolves 1/32 tile, i.e. 2 texels)."""
    tex = _tex(checker, filter_type=filter_type, to_uv=T().scale([1e6, 1e6, 1]))
    scene = _plane_scene(tex, (0, 0, 2), (0, 0, 0), up=(0, 1, 0))
    value, _, _ = _assert_scene(scene, tex, checker, min_hits=1000)
    if filter_type != "anisotropic":
        np.testing.assert_allclose(value, np.tile(checker.mean((0, 1)), (len(value), 1)),
                                   atol=1e-4)
    near = _plane_scene(tex, (0.01, 0.02, 3e-6), (0.01, 0.02, 0), up=(0, 1, 0), near_clip=1e-7)
    value, count, _ = _assert_scene(near, tex, checker, min_hits=1000)
    assert np.ptp(value[:, 0]) > 0.1          # texel detail survives at uv ~ 5e5


@pytest.mark.slow
def test19_scene_huge_8192_texture(variant_llvm_ad_rgb):
    """An 8192^2 texture: loads in bounded time (O(n^2) pyramid; the dense
    box-matrix product took 38 s at 2048^2 and would take ~40 min here) and
    renders a grazing view. Load takes ~7 s (mono) on 2 cores."""
    n = 8192
    i = (np.arange(n) // 64) % 2
    data = ((i[:, None] ^ i[None, :]).astype(np.float32) * 0.8 + 0.1)[..., None]
    t0 = time.time()
    tex = _tex(data, filter_type="ewa")
    load = time.time() - t0
    print(f"\n8192^2 mono ellipse_bitmap load: {load:.1f} s")
    assert load < 60, load
    scene = _plane_scene(tex, (0, -1, 0.05), (0, 1, 0), size=1.0, fov=60)
    _assert_scene(scene, tex, data, min_hits=100)


@pytest.mark.parametrize("filter_type", FILTERS)
def test20_scene_1x1_texture(variant_llvm_ad_rgb, filter_type):
    """A 1x1 texture under a grazing view: every lookup is its texel exactly."""
    data = np.array([[[0.2, 0.7, 1.5]]], np.float32)
    tex = _tex(data, filter_type=filter_type)
    scene = _plane_scene(tex, (0, -1, 0.05), (0, 1, 0), size=1.0, fov=60)
    value, _, _ = _assert_scene(scene, tex, data, min_hits=100)
    np.testing.assert_array_equal(value, np.tile(data[0, 0], (len(value), 1)))


def test21_scene_texel_counts_through_ellipse_path(variant_llvm_ad_rgb, checker):
    """ellipse_path's footprint_texels AOV (a diffuse grazing floor under a
    constant sky): every pixel's EWA work within the documented bound."""
    tex = _tex(checker, filter_type="ewa", kernel="gaussian", to_uv=T().scale([200, 200, 1]))
    scene = mi.load_dict({
        "type": "scene",
        "plane": {"type": "rectangle", "to_world": T().scale([1e3, 1e3, 1]),
                  "bsdf": {"type": "diffuse", "reflectance": tex}},
        "sky": {"type": "constant"},
        "sensor": {"type": "perspective", "fov": 50,
                   "to_world": T().look_at(origin=[0, 0, 0.5], target=[0, 10, 0.3], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 24},
                   "sampler": {"type": "independent", "sample_count": 1}}})
    integ = mi.load_dict({"type": "ellipse_path", "max_depth": 2, "footprint_aovs": True})
    img = np.array(mi.render(scene, integrator=integ, spp=1))
    assert img.shape[-1] == 7 and np.isfinite(img).all()
    texels = img[..., 6]
    assert texels.max() > 4 and texels.max() <= documented_bound(tex)


def test22_footprint_aovs_with_emissive_texture(variant_llvm_ad_rgb, checker):
    """The same AOVs when the texture is an area emitter's radiance (this
    once failed with a dr.while_loop state-size mismatch)."""
    tex = _tex(checker, filter_type="ewa")
    scene = _plane_scene(tex, (0, -1, 0.3), (0, 1, 0), size=1.0, fov=60, res=(16, 12))
    img = np.array(mi.render(scene, integrator=mi.load_dict(
        {"type": "ellipse_path", "max_depth": 1, "footprint_aovs": True}), spp=1))
    assert np.isfinite(img).all() and img[..., 6].max() <= documented_bound(tex)


# ================================================================ summary
def test23_selftest_summary(variant_llvm_ad_rgb):
    """mi_ellipse.bench.selftest (behind `mi-ellipse selftest`) runs clean and
    reports its numbers."""
    from mi_ellipse.bench import selftest
    s = selftest.run(lookups=4000, seed=3)
    assert s["failures"] == 0, s["failure_messages"]
    assert s["cases"] >= 4000 and s["configurations"] == len(TEXTURES) * 6   # 5 + kernel=film
    assert 0 < s["mean_loop"] <= s["worst_loop"] <= s["loop_bound"]
    assert 4 < s["film_worst_loop"] <= s["film_loop_bound"]
    text = selftest._format(s)
    assert "0 failures" in text and "worst" in text
    _TALLY["lookups"] += s["cases"]


# ================================================ near overflow, film kernels
_FILM_STRATA = [(1, 1), (2, 1), (2, 2), (4, 2), (3, 3)]


def test24_reported_nan_anisotropic_1x1_at_3e38(variant_llvm_ad_rgb):
    """The bug report: a 1x1 texture, filter_type=anisotropic, every
    Jacobian entry 3e38 (finite) gave NaN in 2000 of 2000 lanes. Cause: the
    ellipse was computed with M scaled by 1/max|entry|, and that reciprocal
    of 1.5e38 is a denormal, flushed to 0 on Dr.Jit's worker threads (arrays
    over 16 lanes): the ellipse became a point, the tap count 0/0. Now the
    texel, for 1 to 2000 lanes and either sign."""
    data = np.array([[[0.2, 0.7, 1.5]]], np.float32)
    tex = _tex(data, filter_type="anisotropic")
    for n in (1, 16, 17, 2000):
        uv = np.random.default_rng(n).uniform(-1, 2, (n, 2)).astype(np.float32)
        for v in (3e38, -3e38):
            out = evaluate(tex, uv, np.full((n, 4), v, np.float32))
            np.testing.assert_array_equal(out, np.tile(data[0, 0], (n, 1)))


@pytest.mark.parametrize("lanes", [4, 64])
def test25_ellipse_axes_near_overflow_and_denormal(variant_llvm_ad_rgb, lanes):
    """ellipse_axes at the depth of the bug, on the calling thread (4 lanes)
    and on worker threads (64; they flush denormals): 1e38 and 5e37 entries
    keep their semi-axes (float64 SVD, 1e-6 relative); a major axis beyond
    FLT_MAX (2 x 3e38) is the infinite footprint (huge, not valid), never an
    inf marked valid (anisotropic's tap count was inf / inf); denormal
    entries give finite axes or the invalid branch, never inf or NaN
    (1 / 1e-40 overflowed on the calling thread)."""
    from mi_ellipse.ellipse import ellipse_axes

    def axes(m):
        m = np.asarray(m, np.float32)
        col = lambda j: mi.Vector2f(np.full(lanes, m[0, j]), np.full(lanes, m[1, j]))
        e = ellipse_axes(col(0), col(1))
        return [np.array(v) for v in (e.major, e.minor, e.valid, e.huge)]

    for m in ([[1e38, 0], [0, 5e37]], [[1e38, -1e38], [5e37, 1e38]], [[3e38, 0], [0, 1e-30]]):
        major, minor, valid, huge = axes(m)
        want = np.linalg.svd(np.array(m, np.float64), compute_uv=False)
        assert valid.all() and not huge.any()
        np.testing.assert_allclose(major, want[0], rtol=1e-6)
        assert np.all(np.abs(minor - want[1]) <= 1e-6 * want[0])
    major, minor, valid, huge = axes([[3e38, 3e38], [3e38, 3e38]])
    assert huge.all() and not valid.any()
    for m in ([[1e-40, 0], [0, 1e-40]], [[1e-40, 1e-40], [1e-40, 1e-40]], [[1e-45, 0], [0, -1e-45]]):
        major, minor, valid, huge = axes(m)
        assert not huge.any()
        assert np.all(np.isfinite(major[valid]) & np.isfinite(minor[valid]))


@pytest.mark.parametrize("texture", list(TEXTURES))
def test26_near_overflow_jacobians_every_filter_and_size(variant_llvm_ad_rgb, texture):
    """Every combination of 1e38, 3e38, FLT_MAX (both signs) with tiny
    entries (0, denormals, 1e-30, 1e-8) in the four entries, at least one
    near overflow (19440 lanes; rank-1, diagonal, one column tiny), for every
    filter type and every kernel=film kernel, at random uv: finite, in
    range, and the texture's mean for the footprint filters (check_lookups);
    and 16-lane batches, which Dr.Jit runs on the calling thread (where
    denormals are kept)."""
    data = TEXTURES[texture](np.random.default_rng(0))
    rng = np.random.default_rng(26)
    jac = near_overflow_jacobians()
    uv = rng.uniform(-1, 2, (len(jac), 2)).astype(np.float32)
    few = rng.choice(len(jac), 16, replace=False)
    texes = [_tex(data, filter_type=ft, wrap_mode=WRAPS[i % 3]) for i, ft in enumerate(FILTERS)]
    texes += [film_texture(data, name, _FILM_STRATA[i % len(_FILM_STRATA)],
                           wrap_mode=WRAPS[i % 3]) for i, name in enumerate(FILM_FILTERS)]
    for tex in texes:
        _check(tex, data, uv, jac)
        _check(tex, data, uv[few], jac[few])


@pytest.mark.parametrize("name", FILM_FILTERS)
def test27_film_kernels_adversarial(variant_llvm_ad_rgb, name):
    """kernel=film with every Mitsuba rfilter's kernel, for several strata,
    on every adversarial texture (1x1 included) under adversarial lookups
    (extreme, NaN and infinite Jacobians, NaN/inf and far uv): finite;
    inside [min, max] widened by the kernel's negative mass times the range
    (selftest.film_overshoot: nx + ny + 2 nx ny of the per-axis negative
    masses; tent 4x2 allows 1.40, measured worst 0.28); a constant texture
    exactly; a 1x1 texture its texel everywhere; degenerate branches as for
    ewa; at most selftest.film_loop_bound texels (measured worst 3608 for
    tent 4x2, of 19458 allowed there on the 4097x3 texture)."""
    for ti, (tn, make) in enumerate(TEXTURES.items()):
        data = make(np.random.default_rng(ti))
        strata = _FILM_STRATA[ti % len(_FILM_STRATA)]
        rng = np.random.default_rng(27 + ti)
        tex = film_texture(data, name, strata, wrap_mode=WRAPS[ti % 3])
        assert tex.film_kernel is not None
        uv, jac = adversarial_lookups(rng, 3000, data.shape[1], data.shape[0])
        counts = _check(tex, data, uv, jac)
        assert counts.max() <= film_loop_bound(tex)
        if tn == "1x1":
            np.testing.assert_array_equal(evaluate(tex, uv, jac), np.tile(data[0, 0], (len(uv), 1)))


@pytest.mark.parametrize("name", ["box", "gaussian"])
def test27b_film_kernel_to_uv_overflow_is_the_mean(variant_llvm_ad_rgb, name):
    """Finite partials near FLT_MAX that a rotating, scaling ``to_uv``
    overflows are the infinite footprint, the texture's mean, for
    kernel=film as for kernel=gaussian: both classify the map with
    ellipse.texel_map. (inf - inf = NaN was suspected here, which
    would have been the undefined case, bilinear; the product is computed
    with FMAs and gives inf, in scalar_rgb too.)"""
    from mi_ellipse.bench.selftest import film_texture
    data = np.random.default_rng(3).random((8, 8, 3)).astype(np.float32)
    to_uv = mi.ScalarTransform4f().rotate([0, 0, 1], 45).scale([10, 10, 1])
    jac = np.tile(np.array([[3e38, 3e38, 3e38, -3e38]], np.float32), (4, 1))
    uv = np.random.default_rng(4).uniform(0, 1, (4, 2)).astype(np.float32)
    film = film_texture(data, name, wrap_mode="repeat", to_uv=to_uv, raw=True)
    gauss = mi.load_dict(dict(type="ellipse_bitmap", data=mi.TensorXf(data), raw=True,
                              filter_type="ewa", kernel="gaussian", to_uv=to_uv))
    mean = film.pyramid.levels[-1].reshape(-1)
    for tex in (film, gauss):
        np.testing.assert_allclose(evaluate(tex, uv, jac), np.tile(mean, (4, 1)), atol=1e-6)


def test28_film_range_check_has_teeth(variant_llvm_ad_rgb, monkeypatch):
    """The widened range is the kernel's: tent at 2x1 strata has per-axis
    negative masses 0.39 and 0, box none; tent's lookups of a step ring past
    [0, 1], within its tolerance, and are caught without it."""
    from mi_ellipse.bench import selftest
    from mi_ellipse.film_kernel import film_kernel

    tent = film_kernel(mi.load_dict({"type": "tent"}), 2, 1)
    box = film_kernel(mi.load_dict({"type": "box"}), 2, 1)
    nx, ny = (t.negative_mass for t in tent.tables)
    assert nx > 0.3 and ny == 0 and film_overshoot(tent) == pytest.approx(nx)
    assert film_overshoot(box) == 0
    # A step texture under the tent kernel rings past [0, 1].
    data = np.zeros((32, 32, 1), np.float32)
    data[:, 16:] = 1.0
    tex = film_texture(data, "tent", (2, 1), wrap_mode="clamp")
    n = 400
    uv = np.stack([np.linspace(0.3, 0.7, n), np.full(n, 0.5)], 1).astype(np.float32)
    jac = np.tile(np.array([3.0 / 32, 0, 0, 3.0 / 32], np.float32), (n, 1))
    out = evaluate(tex, uv, jac, "eval_1")[:, 0]
    over = max(-out.min(), out.max() - 1.0)
    assert 1e-3 < over <= film_overshoot(tent)
    failures, _ = check_lookups(tex, data, uv, jac, None, "eval_1")
    assert not failures
    monkeypatch.setattr(selftest, "film_overshoot", lambda kernel: 0.0)
    failures, _ = check_lookups(tex, data, uv, jac, None, "eval_1")
    assert failures and "outside the texels' range" in failures[0]
