"""Strata meet the user's settings: what ``ellipse_path`` hands textures when
spp = nx x ny strata are sampled and ``spp_exponent``, ``jitter``, ``rough``
or ``max_depth`` is given, and how ``kernel=film`` lookups clamp and choose
a level for non-square strata.

Each expected value is written out from the documented rule and the camera
geometry, never from the integrator's own output:

* the strata of the docstring (closest to square, nx >= ny: 2 = 2x1, 3 = 3x1,
  4 = 2x2, 8 = 4x2, 32 = 8x4) as a table;
* sample positions and per-pixel uv partials from Mitsuba's sensor rays
  intersected with the scene (an orthographic camera over a plane: the
  screen -> uv map is affine, so three rays give it exactly);
* chains through a flat mirror traced with Mitsuba's BSDF (``_trace_uv``);
* the camera approximation after rough bounces written out in numpy;
* the level of ``kernel=film`` lookups from ``ellipse_bitmap``'s documented
  rule (clamp at max_eccentricity x max(nx/ny, sqrt(nx ny)), level where half
  the clamped minor singular value covers max_minor_texels x level_texels,
  up to a level coarser where the clamp widened it).

In ``scalar_rgb`` the probe texture is called once per sample and records
what it is handed; in ``llvm_ad_rgb`` it returns it, averaged per pixel by a
box film.
"""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_ellipse import film_kernel as fk
from lookup_utils import footprint_info
from probes import register_probe
from test_ellipse_path import T, _sensor, _trace_uv

# The docstring's strata: spp -> (nx, ny).
STRATA = {1: (1, 1), 2: (2, 1), 3: (3, 1), 4: (2, 2), 8: (4, 2), 32: (8, 4)}
RES = (3, 2)          # scalar renders: 6 pixels
NEAR = 1e-3           # the orthographic camera's near clip
CAM_Z = 10.0          # the camera plane (looking down -z)


# ---------------------------------------------------------------- probes
def _record_init(self, props):
    self.records = []   # one row per eval (scalar variants: one per call)
    self.kernels = []   # what set_film_kernel was handed


def _record_eval(self, si):
    w = si.to_world(si.wi)
    self.records.append([float(v) for v in (
        si.t, *si.uv, *si.duv_dx, *si.duv_dy, *si.p, *si.n, *w, *si.dp_du, *si.dp_dv)])
    return mi.Color3f(0.0)


def _record_set_kernel(self, kernel):
    self.kernels.append(kernel)


# Columns of a record.
T_, UV, DX, DY, P, N, WI, DPDU, DPDV = (0, slice(1, 3), slice(3, 5), slice(5, 7), slice(7, 10),
                                        slice(10, 13), slice(13, 16), slice(16, 19),
                                        slice(19, 22))


def _moments_eval(self, si):
    # Per-pixel means of these are the second moments of the sample uv.
    return mi.Color3f(si.uv.x * si.uv.x, si.uv.y * si.uv.y, si.uv.x * si.uv.y)


def _moments_footprint_info(self, si, active=True):
    # The four partials, through the footprint AOVs.
    return si.duv_dx.x, si.duv_dx.y, si.duv_dy.x, si.duv_dy.y


@pytest.fixture
def scalar(variant_scalar_rgb):
    register_probe("ss_record", _record_eval, init=_record_init,
                   set_film_kernel=_record_set_kernel)


@pytest.fixture
def llvm(variant_llvm_ad_rgb):
    register_probe("ss_moments", _moments_eval, footprint_info=_moments_footprint_info)


# ---------------------------------------------------------------- scenes
def _camera():
    look = T().look_at(origin=[0, 0, CAM_Z], target=[0, 0, 0], up=[0, 1, 0])
    return look @ T().scale([2.5, 2.5, 1])


def _emitter(tex):
    return {"type": "area", "radiance": tex}


def _plane_scene(integrator, spp, res=RES, tex="ss_record", scale=20.0, aovs=False):
    """An orthographic camera over a plane turned 30 deg about z and tilted
    60 deg: every partial is non-zero and the map affine."""
    integ = dict(type="ellipse_path", **integrator)
    if aovs:
        integ["footprint_aovs"] = True
    tex = {"type": tex} if isinstance(tex, str) else tex
    return mi.load_dict({
        "type": "scene", "integrator": integ,
        "sensor": _sensor(_camera(), res, "orthographic", spp=spp, near_clip=NEAR),
        "plane": {"type": "rectangle",
                  "to_world": T().rotate([0, 0, 1], 30).rotate([1, 0, 0], 60).scale(scale),
                  "emitter": _emitter(tex), "bsdf": {"type": "diffuse", "reflectance": 0.0}}})


MIRROR_TILT = 20.0


def _mirror_scene(integrator, spp, bsdf, res=RES):
    """The orthographic camera looks at a mirror tilted 20 deg; the probe
    plane, out of the camera's view, faces it from y = -6."""
    return mi.load_dict({
        "type": "scene", "integrator": dict(type="ellipse_path", **integrator),
        "sensor": _sensor(_camera(), res, "orthographic", spp=spp, near_clip=NEAR),
        "mirror": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], MIRROR_TILT).scale(10),
                   "bsdf": bsdf},
        "probe": {"type": "rectangle",
                  "to_world": T().translate([0, -6, 6]).rotate([1, 0, 0], -90).scale(10),
                  "emitter": _emitter({"type": "ss_record"}),
                  "bsdf": {"type": "diffuse", "reflectance": 0.0}}})


def _probe(scene):
    tex, = [n for n in mi.traverse(scene).hierarchy if hasattr(n, "records")]
    return tex


def _records(scene, spp, seed=0):
    """Render; the probe's records of ray hits (emitter samples drawn by
    next-event estimation are evaluated with t = 0 and left out)."""
    tex = _probe(scene)
    tex.records.clear()
    tex.kernels.clear()
    mi.render(scene, spp=spp, seed=seed)
    r = np.array(tex.records, np.float64).reshape(-1, 22)
    return r[r[:, T_] > 0], list(tex.kernels)


# ------------------------------------------------- camera geometry oracles
def _uv_at(scene, pos):
    """uv where the sensor's ray through screen position ``pos`` (pixels)
    first hits the scene, one ray at a time (any variant)."""
    W, H = scene.sensors()[0].film().crop_size()
    out = []
    for x, y in np.atleast_2d(pos):
        ray, _ = scene.sensors()[0].sample_ray(0.0, 0.0, mi.Point2f(float(x) / W, float(y) / H),
                                               mi.Point2f(0.5))
        si = scene.ray_intersect(ray)
        assert np.all(np.ravel(si.is_valid()))
        out.append([float(np.ravel(si.uv.x)[0]), float(np.ravel(si.uv.y)[0])])
    return np.array(out)


def _affine_map(scene):
    """(uv at screen (0, 0), d uv / d x, d uv / d y) per pixel of the plane
    scene: three sensor rays, far apart (the map is affine)."""
    W, H = scene.sensors()[0].film().crop_size()
    uv0, ux, uy = _uv_at(scene, [[0.0, 0.0], [W, 0.0], [0.0, H]])
    return uv0, (ux - uv0) / W, (uy - uv0) / H


def _screen_of(uv, affine):
    uv0, jx, jy = affine
    return np.linalg.solve(np.stack([jx, jy], -1), (uv - uv0).T).T


def _stratum_centres(res, spp):
    """Screen positions of sample k of every pixel, pixel by pixel (row by
    row), k = 0..spp-1 at the centre of stratum (k mod nx, k div nx)."""
    nx, ny = STRATA[spp]
    W, H = res
    out = []
    for j in range(H):
        for i in range(W):
            for k in range(spp):
                out.append([i + (k % nx + 0.5) / nx, j + (k // nx + 0.5) / ny])
    return np.array(out)


def _by_pixel(screen, W):
    """Stable order of the records by pixel (a record's pixel from its screen
    position): within a pixel the samples keep their order k."""
    pix = np.floor(screen + 1e-9).astype(int)
    return np.argsort(pix[:, 1] * W + pix[:, 0], kind="stable")


def _footprint_scale(spp, exponent):
    """The documented footprint scale per screen axis: the stratum's (1/nx,
    1/ny) unless spp_exponent is given, then spp^-spp_exponent on both."""
    nx, ny = STRATA[spp]
    if exponent is None:
        return 1.0 / nx, 1.0 / ny
    return spp ** -exponent, spp ** -exponent


def _settings(exponent, **kw):
    return dict(kw, **({} if exponent is None else {"spp_exponent": exponent}))


def _rel(got, want):
    return np.abs(got - want).max() / np.abs(want).max()


# ------------------------------------------------ positions and footprints
@pytest.mark.parametrize("spp", [1, 2, 3, 4, 8, 32])
@pytest.mark.parametrize("exponent", [None, 0.0, 0.5, 1.0])
def test01_strata_with_and_without_spp_exponent(scalar, spp, exponent):
    """Default jitter: sample k of a pixel goes through the centre of
    stratum (k mod nx, k div nx) whether or not spp_exponent is given; its
    footprint is its stratum's (the pixel's partials / nx, / ny) without
    spp_exponent and the pixel's times spp^-spp_exponent with it (even 0:
    full-pixel footprints), and the box film's kernel for the nx x ny strata
    is reported for the render, then withdrawn. Measured: positions 4e-6 px
    off, footprints 6e-7 relative (bounds 1e-4). A user's spp_exponent
    replaced by the strata's footprints gives 0.29 at 8 spp / exponent 0.5
    and 7 at 32 spp / exponent 1; an explicit 0 taken for the default 0.75;
    stratum columns placed with ny positions 4.3 px off at 3 spp; the
    strata's axes swapped 0.67 to 2."""
    scene = _plane_scene(_settings(exponent), spp)
    rec, kernels = _records(scene, spp)
    nx, ny = STRATA[spp]
    assert rec.shape[0] == RES[0] * RES[1] * spp
    affine = _affine_map(scene)
    screen = _screen_of(rec[:, UV], affine)
    order = _by_pixel(screen, RES[0])
    rec, screen = rec[order], screen[order]
    assert np.abs(screen - _stratum_centres(RES, spp)).max() < 1e-4
    sx, sy = _footprint_scale(spp, exponent)
    _, jx, jy = affine
    assert _rel(rec[:, DX], np.broadcast_to(jx * sx, rec[:, DX].shape)) < 1e-4
    assert _rel(rec[:, DY], np.broadcast_to(jy * sy, rec[:, DY].shape)) < 1e-4
    assert len(kernels) == 2 and kernels[-1] is None
    assert kernels[0].strata == (nx, ny) and kernels[0].is_box


@pytest.mark.parametrize("spp", [3, 8])
@pytest.mark.parametrize("exponent", [None, 0.5])
@pytest.mark.parametrize("jitter", [False, True, "off"])
def test02_jitter_given(scalar, spp, exponent, jitter):
    """jitter=false: every sample at the pixel centre; jitter=true: jittered
    in the pixel (other positions for another seed); both with the pixel's
    footprint times spp^-spp_exponent (0 when not given) on both axes and no
    film kernel reported. differentials=off: positions jittered as in
    ``path``, zero partials, no kernel. Measured: pixel centres 3e-6 px off,
    footprints 6e-7 relative (bounds 1e-4); another seed moves the jittered
    samples by 0.03 uv or more (bound 1e-3); spp^+spp_exponent (a sign
    slip) would be 7x off at 8 spp."""
    settings = ({"differentials": "off"} if jitter == "off"
                else _settings(exponent, jitter=jitter))
    scene = _plane_scene(settings, spp)
    rec, kernels = _records(scene, spp, seed=1)
    assert rec.shape[0] == RES[0] * RES[1] * spp
    affine = _affine_map(scene)
    screen = _screen_of(rec[:, UV], affine)
    order = _by_pixel(screen, RES[0])
    rec, screen = rec[order], screen[order]
    pixel = np.floor(screen)
    # each pixel holds spp samples
    counts = np.unique(pixel[:, 1] * RES[0] + pixel[:, 0], return_counts=True)[1]
    assert np.all(counts == spp)
    local = screen - pixel
    centres = _stratum_centres(RES, spp) - np.floor(_stratum_centres(RES, spp))
    if jitter is False:
        assert np.abs(local - 0.5).max() < 1e-4
    else:
        assert np.abs(local - centres).max(-1).min() > 1e-4   # no sample at a centre
        again, _ = _records(scene, spp, seed=2)
        assert np.abs(np.sort(again[:, UV], 0) - np.sort(rec[:, UV], 0)).max() > 1e-3
    assert all(k is None for k in kernels)
    if jitter == "off":
        assert np.all(rec[:, DX.start:DY.stop] == 0)
        return
    s = spp ** -(exponent or 0.0)
    _, jx, jy = affine
    assert _rel(rec[:, DX], np.broadcast_to(jx * s, rec[:, DX].shape)) < 1e-4
    assert _rel(rec[:, DY], np.broadcast_to(jy * s, rec[:, DY].shape)) < 1e-4


@pytest.mark.parametrize("max_depth", [1, 2, -1])
@pytest.mark.parametrize("spp,exponent", [(8, None), (3, None), (8, 0.5), (2, 1.0)])
def test03_max_depth(scalar, max_depth, spp, exponent):
    """max_depth 1 (its own branch, no loop) and longer paths: a plane seen
    directly gets the strata rule at every depth limit; a plane seen only
    in a flat mirror is reached from max_depth 2 on (1 renders directly
    visible emitters only), each sample at its stratum centre's mirrored
    point, with the virtual image's footprint scaled as a direct one.
    Oracles: sensor rays (direct), Mitsuba's mirror BSDF traced at the
    stratum centres and +-1 px (the chain is affine). Measured: positions
    3e-6 px (direct) and 6e-8 uv (mirror), footprints 6e-7 relative direct
    and 1.5e-5 through the mirror (its float32 differences); bounds 1e-4,
    1e-5 uv. The one-vertex branch with the pixel's footprint is 1.8-3 off
    at max_depth 1, the strata replacing spp_exponent 0.29."""
    settings = _settings(exponent, max_depth=max_depth)
    sx, sy = _footprint_scale(spp, exponent)
    # Seen directly.
    scene = _plane_scene(settings, spp)
    rec, _ = _records(scene, spp)
    affine = _affine_map(scene)
    screen = _screen_of(rec[:, UV], affine)
    order = _by_pixel(screen, RES[0])
    assert np.abs(screen[order] - _stratum_centres(RES, spp)).max() < 1e-4
    _, jx, jy = affine
    assert _rel(rec[:, DX], np.broadcast_to(jx * sx, rec[:, DX].shape)) < 1e-4
    assert _rel(rec[:, DY], np.broadcast_to(jy * sy, rec[:, DY].shape)) < 1e-4
    # Seen in a mirror.
    scene = _mirror_scene(settings, spp, {"type": "conductor", "material": "none"})
    rec, _ = _records(scene, spp)
    if max_depth == 1:
        assert rec.shape[0] == 0
        return
    assert rec.shape[0] == RES[0] * RES[1] * spp
    W, H = RES
    chain = lambda pos: np.array([_trace_uv(scene, mi.Point2f(x / W, y / H), ["DeltaReflection"])
                                  for x, y in pos])
    centres = _stratum_centres(RES, spp)
    want = chain(centres)
    assert np.all(np.isfinite(want))
    # (compared as sets: uv sorted on both sides)
    got = rec[:, UV]
    order = np.lexsort(np.round(got, 6).T[::-1])
    assert np.abs(got[order] - want[np.lexsort(np.round(want, 6).T[::-1])]).max() < 1e-5
    one = np.array([[1.5, 0.5]])
    jx = (chain(one + [1, 0]) - chain(one - [1, 0]))[0] / 2
    jy = (chain(one + [0, 1]) - chain(one - [0, 1]))[0] / 2
    assert np.abs(jx).max() > 1e-3 and np.abs(jy).max() > 1e-3
    assert _rel(rec[:, DX], np.broadcast_to(jx * sx, rec[:, DX].shape)) < 1e-4
    assert _rel(rec[:, DY], np.broadcast_to(jy * sy, rec[:, DY].shape)) < 1e-4


def _camera_gram(rec, pixel_width):
    """The Gram matrix J J^T (uv space) of the camera approximation at each
    recorded hit after a rough mirror bounce: a parallel beam of the camera's
    pixel width from the sample's camera ray origin to the point (pbrt-v4,
    as documented: the footprint the point would have if the camera saw it
    directly), projected along its direction onto the tangent plane, uv by
    least squares on dp_du, dp_dv. J J^T does not depend on which
    orthonormal pair of beam axes spans the footprint."""
    p, n, w = rec[:, P], rec[:, N], rec[:, WI]
    # The sample's mirror point, and its camera ray's origin above it.
    t = MIRROR_TILT * math.pi / 180
    m_n = np.array([0.0, -math.sin(t), math.cos(t)])
    s = -(p @ m_n) / (w @ m_n)
    m = p + s[:, None] * w
    o = np.stack([m[:, 0], m[:, 1], np.full(len(m), CAM_Z - NEAR)], -1)
    d = p - o
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    out = []
    for di, ni, du, dv in zip(d, n, rec[:, DPDU], rec[:, DPDV]):
        e1 = np.cross(di, [0.3, 0.5, 0.8])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(di, e1)
        A = np.stack([du, dv], -1)
        cols = [np.linalg.lstsq(A, pixel_width * (e - di * (ni @ e) / (ni @ di)), rcond=None)[0]
                for e in (e1, e2)]
        J = np.stack(cols, -1)
        out.append(J @ J.T)
    return np.array(out)


@pytest.mark.parametrize("bsdf,rough", [("glossy", "none"), ("glossy", "glossy"),
                                        ("glossy", "camera"), ("diffuse", "glossy"),
                                        ("diffuse", "camera")])
@pytest.mark.parametrize("spp,exponent", [(8, None), (8, 0.5), (3, None)])
def test04_rough(scalar, bsdf, rough, spp, exponent):
    """After a rough bounce: zero partials with rough=none and with
    rough=glossy after a diffuse bounce; the camera approximation scaled as
    the primary footprints (its two axes by 1/nx and 1/ny, or both by
    spp^-spp_exponent) with rough=camera and with rough=glossy after a
    glossy one. The approximation's axes are any orthonormal pair across the
    beam, so the check is on J diag(nx, ny) (J diag(nx, ny))^T (strata) or
    spp^(2 spp_exponent) J J^T, which equal the approximation's Gram matrix
    for every such pair. Measured: 1.4e-4 relative (bound 1e-3; float32 in
    the integrator's beam). Camera footprints not scaled by the strata are
    7-15 off, the strata replacing spp_exponent 1.0, the strata's axes
    swapped 8."""
    refl = ({"type": "roughconductor", "material": "none", "alpha": 0.05} if bsdf == "glossy"
            else {"type": "diffuse", "reflectance": 0.5})
    scene = _mirror_scene(_settings(exponent, max_depth=3, rough=rough), spp, refl)
    rec, _ = _records(scene, spp)
    assert rec.shape[0] >= (RES[0] * RES[1] * spp) // (1 if bsdf == "glossy" else 8)
    if rough == "none" or (rough == "glossy" and bsdf == "diffuse"):
        assert np.all(rec[:, DX.start:DY.stop] == 0)
        return
    ray, _ = scene.sensors()[0].sample_ray_differential(0.0, 0.0, mi.Point2f(0.5), mi.Point2f(0.5))
    pixel_width = float(dr.norm(ray.o_x - ray.o))
    sx, sy = _footprint_scale(spp, exponent)
    J = np.stack([rec[:, DX] / sx, rec[:, DY] / sy], -1)
    gram = J @ np.swapaxes(J, 1, 2)
    want = _camera_gram(rec, pixel_width)
    err = np.abs(gram - want).max((1, 2)) / np.abs(want).max((1, 2))
    assert np.abs(want).max() > 1e-8
    assert err.max() < 1e-3, err.max()


# ------------------------------------------------------- the JIT wavefront
@pytest.mark.parametrize("spp", [2, 8, 32])
@pytest.mark.parametrize("settings", [{}, {"spp_exponent": 0.5}, {"jitter": False}])
def test05_jit_wavefront(llvm, spp, settings):
    """The same rules in llvm_ad_rgb, one wavefront for all samples: per
    pixel (box film) the mean of u^2, v^2, uv over the samples is that over
    the stratum centres (the pixel centre's with jitter=false), and the
    footprint AOVs (here the four partials) are the pixel's times the
    documented scale. Oracle: sensor rays at the stratum centres. Measured
    1.7e-7 (moments, bound 2e-6), 3e-7 relative (partials, bound 1e-4). The
    pixel centres' moments differ from the strata's by 3.8e-4 at 2 spp (so
    the bound sees the spread), stratum columns placed with ny by 0.056;
    the strata replacing spp_exponent puts the partials 0.41 off at 8 spp."""
    res = (4, 3)
    scene = _plane_scene(settings, spp, res, tex="ss_moments", scale=8.0, aovs=True)
    img = np.array(mi.render(scene, spp=spp), np.float64)
    W, H = res
    pos = (_stratum_centres(res, spp) if settings.get("jitter", True)
           else np.repeat(_stratum_centres(res, 1), spp, 0))
    sensor = scene.sensors()[0]
    ray, _ = sensor.sample_ray(0.0, 0.0, mi.Point2f(mi.Float(pos[:, 0] / W),
                                                    mi.Float(pos[:, 1] / H)), mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    assert np.all(np.array(si.is_valid()))
    u, v = np.array(si.uv.x, np.float64), np.array(si.uv.y, np.float64)
    moments = np.stack([u * u, v * v, u * v], -1).reshape(H, W, spp, 3).mean(2)
    assert np.abs(img[..., :3] - moments).max() < 2e-6
    # (and the samples' spread is seen: the pixel centres' moments differ)
    centre = _uv_at(scene, _stratum_centres(res, 1))
    centre = np.stack([centre[:, 0] ** 2, centre[:, 1] ** 2, centre[:, 0] * centre[:, 1]], -1)
    spread = np.abs(centre.reshape(H, W, 3) - moments).max()
    assert (spread < 1e-12) if settings.get("jitter", True) is False else (spread > 1e-4)
    _, jx, jy = _affine_map(scene)
    e = settings.get("spp_exponent")
    sx, sy = _footprint_scale(spp, e) if settings.get("jitter", True) else (1.0, 1.0)
    want = np.concatenate([jx * sx, jy * sy])
    got = img[..., 3:7].reshape(-1, 4)
    assert _rel(got, np.broadcast_to(want, got.shape)) < 1e-4


# ------------------------------------------- the clamp and level at strata
def _rotation(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _documented_level(major, minor, strata, max_ecc, max_minor, level_texels):
    """ellipse_bitmap's kernel=film level for the stratum's semi-axes
    (level-0 texels): the clamp at max_ecc x max(nx/ny, sqrt(nx ny)), half
    the clamped minor axis against max_minor x level_texels, up to a level
    coarser (log2 c, c <= 2) where the clamp widened it by c."""
    nx, ny = strata
    scale = max(nx / ny, math.sqrt(nx * ny))
    clamped = np.maximum(minor, major / (max_ecc * scale))
    widen = np.clip(clamped / minor, 1.0, 2.0)
    return np.log2(np.maximum(0.5 * clamped * widen / (max_minor * level_texels), 1.0))


def _min_rule_level(major, minor, strata, max_ecc, max_minor, level_texels):
    # The same with min(nx/ny, sqrt(nx ny)) (what the cases must tell apart).
    nx, ny = strata
    return _documented_level(major, minor, (1, 1), max_ecc * min(nx / ny, math.sqrt(nx * ny)),
                             max_minor, level_texels)


@pytest.mark.parametrize("strata", [(4, 2), (8, 4), (3, 1)])
@pytest.mark.parametrize("film", ["box", "gaussian"])
@pytest.mark.parametrize("max_ecc", [8.0, 4.0])
def test06_clamp_and_level_at_strata(variant_llvm_ad_rgb, strata, film, max_ecc):
    """kernel=film lookups at nx x ny strata where the eccentricity clamp
    binds: footprint_info's level is the documented rule's, for stratum
    Jacobians of given semi-axes turned at random (screen and texture
    side). The cases are chosen where max(nx/ny, sqrt(nx ny)) and the min
    of the two clamp differently: the two rules' levels are 0.5 to 1.5
    apart in every case. Measured 1e-6 levels off (bound 1e-3); with the min
    the lookups are 0.7 to 2.4 levels off."""
    n = 512
    tex = mi.load_dict({"type": "ellipse_bitmap", "raw": True, "max_eccentricity": max_ecc,
                        "max_minor_texels": 1.0,
                        "data": mi.TensorXf(np.random.default_rng(5).random((n, n, 1))
                                            .astype(np.float32))})
    tex.set_film_kernel(fk.film_kernel(mi.load_dict({"type": film}), *strata))
    level_texels = 1.0 if film == "box" else fk.SMOOTH_LEVEL_TEXELS
    nx, ny = strata
    hi, lo = max(nx / ny, math.sqrt(nx * ny)), min(nx / ny, math.sqrt(nx * ny))
    # Eccentricities: above both clamps (x 4 and x 2 the larger), between
    # them, just below the larger; minor radii of 2 to 6 texels.
    ecc = np.array([4 * max_ecc * hi, 0.5 * max_ecc * (hi + lo), 0.9 * max_ecc * hi,
                    2 * max_ecc * hi])
    minor = np.array([2.0, 3.0, 6.0, 4.0])
    major = ecc * minor
    rng = np.random.default_rng(7)
    jac, uv = [], []
    for s1, s2 in zip(major, minor):
        turn_uv, turn_screen = rng.uniform(0, math.pi, 2)
        M = _rotation(turn_uv) @ np.diag([s1, s2]) @ _rotation(turn_screen)
        jac.append([M[0, 0] / n, M[1, 0] / n, M[0, 1] / n, M[1, 1] / n])
        uv.append(rng.uniform(0.2, 0.8, 2))
    got_major, got_minor, level, _ = footprint_info(tex, np.array(uv), np.array(jac))
    np.testing.assert_allclose(got_major, major, rtol=1e-4)
    np.testing.assert_allclose(got_minor, minor, rtol=1e-4)
    want = _documented_level(major, minor, strata, max_ecc, 1.0, level_texels)
    assert np.abs(level - want).max() < 1e-3, (level, want)
    other = _min_rule_level(major, minor, strata, max_ecc, 1.0, level_texels)
    assert np.abs(other - want).min() > 0.3, (other, want)


@pytest.mark.parametrize("spp,exponent", [(8, None), (3, None), (8, 0.5)])
def test07_level_through_the_integrator(llvm, spp, exponent):
    """ellipse_path at spp = nx x ny strata hands an ellipse_bitmap
    (kernel=film) its stratum's Jacobian (or the pixel's times
    spp^-spp_exponent) and the nx x ny box kernel: the footprint AOVs are
    the Jacobian's semi-axes in texels and the documented level of it.
    Orthographic camera over a plane whose to_uv stretches u 120x: the
    clamp binds. Oracle: sensor rays for the per-pixel Jacobian, the rule
    written out. Measured: radii 6e-7 relative (bound 1e-4), levels 1.2e-6
    (bound 1e-3). The min(nx/ny, sqrt spp) clamp is 0.5-0.8 levels off; the
    strata replacing spp_exponent puts the radii 0.18 and the level 0.28
    off, the one-vertex branch with the pixel's footprint the radii 1.2-2.4."""
    n, res, rep = 256, (4, 3), np.array([120.0, 1.0])
    data = np.random.default_rng(2).random((n, n, 1)).astype(np.float32)
    tex = {"type": "ellipse_bitmap", "data": mi.TensorXf(data), "raw": True,
           "max_eccentricity": 8.0, "max_minor_texels": 1.0,
           "to_uv": T().scale([rep[0], rep[1], 1])}
    scene = mi.load_dict({
        "type": "scene",
        "integrator": dict(type="ellipse_path", footprint_aovs=True, max_depth=1,
                           **_settings(exponent)),
        "sensor": _sensor(_camera(), res, "orthographic", spp=spp, near_clip=NEAR),
        "plane": {"type": "rectangle", "to_world": T().rotate([0, 0, 1], 20).scale(12),
                  "emitter": _emitter(tex), "bsdf": {"type": "diffuse", "reflectance": 0.0}}})
    img = np.array(mi.render(scene, spp=spp), np.float64)
    _, jx, jy = _affine_map(scene)
    sx, sy = _footprint_scale(spp, exponent)
    J = np.stack([jx * sx, jy * sy], -1) * (rep * n)[:, None]
    axes = np.linalg.svd(J, compute_uv=False)
    aov = img[..., 3:7].reshape(-1, 4)
    assert _rel(aov[:, :2], np.broadcast_to(axes, (aov.shape[0], 2))) < 1e-4
    major, minor = axes
    nx, ny = STRATA[spp]
    assert major / minor > 8.0 * max(nx / ny, math.sqrt(nx * ny))  # the clamp binds
    want = _documented_level(major, minor, (nx, ny), 8.0, 1.0, 1.0)
    assert np.abs(aov[:, 2] - want).max() < 1e-3, (aov[:, 2], want)
    assert abs(_min_rule_level(major, minor, (nx, ny), 8.0, 1.0, 1.0) - want) > 0.3
