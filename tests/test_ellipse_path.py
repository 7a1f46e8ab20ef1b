"""ellipse_path: same estimator as Mitsuba's path, partials at
primary hits, offset independence, gating, specular chains, AOVs.

Most checks read what a texture *sees*: ``ep_probe`` is an emissive texture
whose value is (du, dv, 1) of ``si.duv_dx`` (or ``duv_dy``), so a 1-spp render
through pixel centres is an image of the partials, and dividing by the third
channel removes any path throughput (Fresnel, IOR scaling)."""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_ellipse
from probes import register_probe
from mi_ellipse.bench.integrator_bench import checker as _checker  # RGB, 0/1



def T():
    """An identity transform of the active variant."""
    return mi.ScalarTransform4f()


# ---------------------------------------------------------------- helpers
def _probe_init(self, props):
    self.which = props.get("which", "x")
    self.states = []       # JIT states of si.duv_dx seen while tracing


def _probe_eval(self, si):
    if dr.is_jit_v(mi.Float):
        self.states.append(si.duv_dx.x.state)
    d = si.duv_dx if self.which == "x" else si.duv_dy
    if not dr.is_jit_v(mi.Float):
        # scalar ImageBlocks warn on negative values: encode signs apart
        d = mi.Vector2f(abs(d.x), abs(d.y))
    return mi.Color3f(d.x, d.y, 1.0)


def _probe_footprint_info(self, si, active=True):
    return (dr.norm(si.duv_dx), dr.norm(si.duv_dy), mi.Float(3.0), mi.Float(7.0))


def _register_probe():
    """Register ``ep_probe`` for the active variant (a test texture)."""
    register_probe("ep_probe", _probe_eval, init=_probe_init,
                   footprint_info=_probe_footprint_info)


@pytest.fixture
def llvm(variant_llvm_ad_rgb):
    _register_probe()


@pytest.fixture
def scalar(variant_scalar_rgb):
    _register_probe()


def _sensor(to_world, res, kind="perspective", fov=50.0, spp=1, near_clip=0.01):
    s = {"type": kind, "to_world": to_world, "near_clip": near_clip,
         "sampler": {"type": "independent", "sample_count": spp},
         "film": {"type": "hdrfilm", "width": res[0], "height": res[1],
                  "rfilter": {"type": "box"}, "pixel_format": "rgb"}}
    if kind == "perspective":
        s["fov"] = fov
    return s


def _probe_plane(to_world, which="x", needs=True):
    return {"type": "rectangle", "to_world": to_world,
            "emitter": {"type": "area", "radiance": {"type": "ep_probe", "which": which,
                                                     "needs_footprint": needs}},
            "bsdf": {"type": "diffuse", "reflectance": 0.0}}


def _render(scene, spp=1, seed=0):
    return np.array(mi.render(scene, spp=spp, seed=seed), dtype=np.float64)


def _partials(img):
    """(du, dv) per pixel from a probe image, and where the probe was seen."""
    seen = img[..., 2] > 1e-6
    w = np.where(seen, img[..., 2], 1.0)
    return img[..., :2] / w[..., None], seen


def _reference_partials(scene, res):
    """``si.compute_uv_partials`` on the sensor's ray differentials at the
    pixel centres: (duv_dx, duv_dy, valid); in scalar variants one ray at a
    time."""
    sensor = scene.sensors()[0]
    W, H = res
    if not dr.is_jit_v(mi.Float):
        out = np.zeros((2, H, W, 2))
        valid = np.zeros((H, W), bool)
        for j in range(H):
            for i in range(W):
                ray, _ = sensor.sample_ray_differential(
                    0.0, 0.0, mi.Point2f((i + 0.5) / W, (j + 0.5) / H), mi.Point2f(0.5))
                si = scene.ray_intersect(ray)
                if si.is_valid():
                    si.compute_uv_partials(ray)
                    out[0, j, i] = si.duv_dx.x, si.duv_dx.y
                    out[1, j, i] = si.duv_dy.x, si.duv_dy.y
                    valid[j, i] = True
        return out[0], out[1], valid
    j, i = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    pos = mi.Point2f(mi.Float(((i + 0.5) / W).ravel()), mi.Float(((j + 0.5) / H).ravel()))
    ray, _ = sensor.sample_ray_differential(0.0, 0.0, pos, mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    si.compute_uv_partials(ray)
    out = [np.stack([np.array(v.x).reshape(H, W), np.array(v.y).reshape(H, W)], -1)
           for v in (si.duv_dx, si.duv_dy)]
    return out[0], out[1], np.array(si.is_valid()).reshape(H, W)


def _rel(a, b, mask):
    return np.abs(a - b)[mask].max() / np.abs(b[mask]).max()


def _tilted_scene(which, integrator, res=(32, 24), tilt=60.0, kind="perspective", spp=1,
                  near_clip=1e-5, distance=4.0):
    cam = T().look_at(origin=[0, 0, distance], target=[0, 0, 0], up=[0, 1, 0])
    if kind == "orthographic":
        cam = cam @ T().scale([2.5, 2.5, 1])
    return mi.load_dict({
        "type": "scene",
        "integrator": dict(type="ellipse_path", **integrator),
        "sensor": _sensor(cam, res, kind, spp=spp, near_clip=near_clip),
        "plane": _probe_plane(T().rotate([1, 0, 0], tilt).scale(3), which)})


# ---------------------------------------------------------------- set-up
def test01_defaults_and_validation(llvm):
    integ = mi.load_dict({"type": "ellipse_path"})
    assert integ.max_depth == 0xFFFFFFFF and integ.rr_depth == 5
    assert not integ.hide_emitters
    assert integ.offset == pytest.approx(0.3) and integ.jitter is None
    assert integ.spp_exponent == 0.0 and integ.rough == "glossy"
    assert integ.aov_names() == []
    assert "EllipsePathIntegrator" in str(integ)
    with pytest.raises(Exception, match='must be one of: "auto", "on", or "off"'):
        mi.load_dict({"type": "ellipse_path", "differentials": "maybe"})
    with pytest.raises(Exception, match="offset"):
        mi.load_dict({"type": "ellipse_path", "offset": -1.0})
    with pytest.raises(Exception, match="rr_depth"):
        mi.load_dict({"type": "ellipse_path", "rr_depth": 0})
    with pytest.raises(Exception, match='"none", "glossy", or "camera"'):
        mi.load_dict({"type": "ellipse_path", "rough": "pbrt"})
    # loads from XML too
    scene = mi.load_string('<scene version="3.0.0"><integrator type="ellipse_path">'
                           '<integer name="max_depth" value="3"/></integrator></scene>')
    assert scene.integrator().max_depth == 3


# ------------------------------------------------ the estimator of `path`
def _cornell(integrator, res=(24, 18), extra=True):
    d = mi.cornell_box()
    d["integrator"] = integrator
    d["sensor"]["film"]["width"], d["sensor"]["film"]["height"] = res
    d["sensor"]["film"]["rfilter"] = {"type": "box"}
    if extra:
        # Delta lobes, IOR scaling in Russian roulette, a textured bitmap.
        d["glass"] = {"type": "sphere", "center": [-0.4, -0.6, 0.2], "radius": 0.35,
                      "bsdf": {"type": "dielectric"}}
        d["mirror"] = {"type": "sphere", "center": [0.45, -0.7, -0.3], "radius": 0.3,
                       "bsdf": {"type": "conductor", "material": "none"}}
        checks = np.kron((np.indices((4, 4)).sum(0) % 2), np.ones((4, 4)))[..., None]
        d["floor"]["bsdf"] = {"type": "diffuse", "reflectance": {
            "type": "bitmap", "bitmap": mi.Bitmap(checks.astype(np.float32) * 0.8 + 0.1)}}
    return mi.load_dict(d)


def _moments(scene, runs, spp, seed):
    imgs = np.stack([_render(scene, spp=spp, seed=seed + k) for k in range(runs)])
    return imgs.mean(0), imgs.var(0, ddof=1) / runs


@pytest.mark.parametrize("params", [{}, {"max_depth": 3}, {"hide_emitters": True},
                                    {"rr_depth": 2, "differentials": "on", "jitter": True}])
def test02_statistically_equal_to_path(llvm, params):
    # (With differentials the default samples stratum centres, a fixed grid:
    # the estimator is the same with jittered positions.)
    path_params = {k: v for k, v in params.items() if k not in ("differentials", "jitter")}
    runs, spp = 16, 128
    # independent seeds (equal seeds give equal images, see test03)
    m_ref, v_ref = _moments(_cornell(dict(type="path", **path_params)), runs, spp, 100)
    m, v = _moments(_cornell(dict(type="ellipse_path", **params)), runs, spp, 200)
    sigma = np.sqrt(v + v_ref)
    ok = sigma > 0
    z = np.abs(m - m_ref)[ok] / sigma[ok]
    # per pixel within 3 sigma, apart from the few a normal tail allows
    assert np.mean(z > 3) < 0.02, np.mean(z > 3)
    # and the image means agree within 3 sigma of their own noise
    sigma_mean = np.sqrt((v + v_ref).sum()) / m.size
    assert abs(m.mean() - m_ref.mean()) < 3 * sigma_mean
    # and the test can see a real difference: 4 % more light would fail
    assert abs(1.04 * m.mean() - m_ref.mean()) > 3 * sigma_mean


def test03_scalar_estimator_close_to_path(scalar):
    """scalar_rgb runs the same code per sample (masks do not hold there, so
    it is tested apart): a small Cornell box, loose tolerance."""
    # (hidden emitters: the light, a fraction of one pixel, is too noisy here)
    a = _render(_cornell({"type": "path", "hide_emitters": True}, res=(6, 4), extra=False),
                spp=64, seed=1)
    for mode in ("auto", "on"):
        b = _render(_cornell({"type": "ellipse_path", "differentials": mode,
                              "hide_emitters": True}, res=(6, 4), extra=False), spp=64, seed=2)
        assert abs(b.mean() / a.mean() - 1) < 0.1, (b.mean(), a.mean())


def test04_same_samples_as_path_without_footprints(llvm):
    """Without footprint textures the C++ loop runs `path`'s estimator on the
    same sampler dimensions: equal seeds give equal images (to rounding)."""
    a = _render(_cornell({"type": "path"}), spp=8, seed=3)
    b = _render(_cornell({"type": "ellipse_path"}), spp=8, seed=3)
    c = _render(_cornell({"type": "ellipse_path", "differentials": "on", "jitter": True}),
                spp=8, seed=3)
    for x in (b, c):
        rel = np.abs(x - a) / np.maximum(np.abs(a), 1e-2)
        assert np.mean(rel > 1e-3) < 0.01


@pytest.mark.parametrize("hide", [False, True])
def test04b_one_vertex_path_equals_path(llvm, hide):
    """max_depth = 1 is traced without a loop (ellipse_path's own branch):
    the same image as `path`'s at equal seeds, with and without traced
    differentials (jittered as `path` samples)."""
    a = _render(_cornell({"type": "path", "max_depth": 1, "hide_emitters": hide}), spp=8, seed=3)
    assert (a.max() > 0) != hide  # the light is seen only when not hidden
    for mode in ("auto", "on"):
        b = _render(_cornell({"type": "ellipse_path", "max_depth": 1, "hide_emitters": hide,
                              "differentials": mode, "jitter": True}), spp=8, seed=3)
        np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-6)


def test04c_one_vertex_path_scalar(scalar):
    """The same in scalar_rgb (Python control flow per sample), through
    Mitsuba's render loop (its own sample positions differ from those of
    ellipse_path's differential loop in scalar variants)."""
    a = _render(_cornell({"type": "path", "max_depth": 1}, extra=False), spp=2, seed=1)
    b = _render(_cornell({"type": "ellipse_path", "max_depth": 1}, extra=False), spp=2, seed=1)
    assert a.max() > 0
    np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-6)


# ------------------------------------------------ partials at primary hits
@pytest.mark.parametrize("spp,exponent", [(1, 0.0), (4, 0.0), (4, 0.5)])
def test05_primary_partials_equal_compute_uv_partials(llvm, spp, exponent):
    """offset = 1 is compute_uv_partials on the sensor's one-pixel
    differentials, times the documented spp^-spp_exponent (with a negligible
    near clip: see test05)."""
    res = (32, 24)
    integ = {"offset": 1.0, "jitter": False, "spp_exponent": exponent}
    scale = spp ** -exponent
    for which in "xy":
        scene = _tilted_scene(which, integ, res, spp=spp)
        got, seen = _partials(_render(scene, spp=spp))
        ref_x, ref_y, valid = _reference_partials(scene, res)
        ref = (ref_x if which == "x" else ref_y) * scale
        assert valid.sum() > 200 and np.array_equal(seen, valid)
        assert _rel(got, ref, valid) < 1e-5


def test06_default_jitter(llvm):
    """With differentials: stratum centres by default (pixel centres at 1
    spp), jittered when jitter=true."""
    res = (16, 12)
    centred = _render(_tilted_scene("y", {"jitter": False}, res, spp=4), spp=4)
    default1 = _render(_tilted_scene("y", {}, res), spp=1, seed=5)
    default4 = _render(_tilted_scene("y", {}, res, spp=4), spp=4, seed=5)
    forced = _render(_tilted_scene("y", {"jitter": True}, res), spp=1, seed=5)
    seen = centred[..., 2] > 0
    assert np.allclose(default1[seen], centred[seen], rtol=1e-6, atol=0)
    assert not np.allclose(default4[seen], centred[seen], rtol=1e-3, atol=0)
    assert not np.allclose(forced[seen], centred[seen], rtol=1e-3, atol=0)


@pytest.mark.parametrize("spp", [2, 3, 4, 6, 8])
def test06b_every_spp_uses_strata(llvm, spp):
    """Every sample count samples the centres of nx x ny strata
    (deterministic: the seed changes nothing on this emissive scene)."""
    res = (16, 12)
    scene = _tilted_scene("y", {}, res, spp=spp)
    a, b = _render(scene, spp=spp, seed=5), _render(scene, spp=spp, seed=9)
    seen = a[..., 2] > 0
    assert np.allclose(a[seen], b[seen], rtol=1e-6, atol=0)
    jittered = _tilted_scene("y", {"jitter": True}, res, spp=spp)
    c, d = _render(jittered, spp=spp, seed=5), _render(jittered, spp=spp, seed=9)
    assert not np.allclose(c[seen], d[seen], rtol=1e-3, atol=0)


def test07_near_clip_origin(llvm):
    """Mitsuba starts camera rays on the near-clip plane but keeps o_x = o, so
    compute_uv_partials is off by about near_clip / distance; the integrator
    offsets from the lens and matches finite differences of the camera rays."""
    res = (24, 16)
    scene = _tilted_scene("x", {"offset": 1.0, "jitter": False}, res, tilt=40.0,
                          near_clip=0.05, distance=1.0)
    got, seen = _partials(_render(scene))
    ref_x, _, valid = _reference_partials(scene, res)
    # x: along the tilt axis the map is affine, so a +-1 pixel difference is exact
    fd = _fd_partials(scene, res, [], 1.0)[0]
    both = seen & np.all(np.isfinite(fd), -1)
    assert both.sum() > 100
    assert _rel(got, fd, both) < 1e-4
    assert _rel(ref_x, fd, both) > 1e-2               # compute_uv_partials' bias


def test08_primary_partials_scalar_and_cpp_loop(scalar):
    """scalar_rgb, through mi.render and through sample() as Mitsuba's C++
    loop calls it (differentials scaled by 1/sqrt(spp))."""
    res = (8, 6)
    scene = _tilted_scene("y", {"offset": 1.0}, res)
    got, seen = _partials(_render(scene))
    _, ref_y, valid = _reference_partials(scene, res)
    assert np.array_equal(seen, valid) and valid.sum() > 10
    assert _rel(got, np.abs(ref_y), valid) < 1e-5
    # sample() with the C++ loop's convention
    integ = scene.integrator()
    sampler = mi.load_dict({"type": "independent", "sample_count": 16})
    sampler.seed(0)
    sensor = scene.sensors()[0]
    ray, _ = sensor.sample_ray_differential(0.0, 0.0, mi.Point2f(0.55, 0.45), mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    si.compute_uv_partials(ray)
    ray.scale_differential(0.25)
    L, valid_ray, _ = integ.sample(scene, sampler, ray)
    assert valid_ray
    assert abs(L[1] - abs(si.duv_dy.y)) < 1e-5 * abs(si.duv_dy.y)


@pytest.mark.parametrize("tilt,kind", [(0.0, "perspective"), (60.0, "orthographic")])
def test09_offset_independent_where_affine(llvm, tilt, kind):
    """A plane parallel to the image plane, or any plane under an orthographic
    camera: the projection helper gives the same Jacobian for every offset."""
    res = (24, 16)
    for which in "xy":
        imgs = {off: _partials(_render(_tilted_scene(which, {"offset": off}, res, tilt, kind)))
                for off in (0.0, 0.3, 1.0)}
        base, seen = imgs[1.0]
        assert seen.sum() > 100
        for off in (0.0, 0.3):
            assert _rel(imgs[off][0], base, seen) < 1e-4


def test10_offset_secant_on_tilted_plane(llvm):
    """Under perspective the offset rays are the exact camera rays: on a plane
    the secant over s pixels is J0 / (1 + s r), so 1/J is linear in s and the
    analytic limit (offset 0) is its extrapolation."""
    res = (24, 16)
    J = {off: _partials(_render(_tilted_scene("y", {"offset": off}, res, 70.0)))
         for off in (0.0, 0.3, 1.0)}
    seen = J[1.0][1]
    inv = {off: 1.0 / J[off][0][..., 1][seen] for off in J}
    j0 = 1.0 / (inv[0.3] - 0.3 * (inv[1.0] - inv[0.3]) / 0.7)
    got = J[0.0][0][..., 1][seen]
    assert np.abs(j0 - got).max() / np.abs(got).max() < 1e-4
    # and the offset matters here (the plane is far from parallel)
    assert np.abs(J[1.0][0][..., 1][seen] - got).max() / np.abs(got).max() > 1e-2


# ---------------------------------------------------------------- gating
def _gate_scene(needs, mode, tex="ep_probe"):
    refl = ({"type": "ep_probe", "needs_footprint": needs} if tex == "ep_probe"
            else {"type": "bitmap", "bitmap": mi.Bitmap(np.full((4, 4, 3), 0.5, np.float32))})
    # nested a few levels deep (twosided -> blendbsdf -> diffuse)
    bsdf = {"type": "twosided", "bsdf": {"type": "blendbsdf", "weight": 0.5,
                                         "a": {"type": "diffuse", "reflectance": refl},
                                         "b": {"type": "diffuse"}}}
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ellipse_path", "differentials": mode},
        "sensor": _sensor(T().look_at(origin=[0, -2, 3], target=[0, 0, 0], up=[0, 0, 1]),
                          (8, 6)),
        "plane": {"type": "rectangle", "bsdf": bsdf},
        "light": {"type": "constant"}})


@pytest.mark.parametrize("needs,mode,traced", [
    (False, "auto", False), (True, "auto", True), (True, "off", False), (False, "on", True)])
def test11_gating(llvm, needs, mode, traced):
    """Observable: the JIT state of si.duv_dx the texture sees while the
    kernel is traced. Without differentials it is the literal 0 of
    compute_surface_interaction: nothing of them is in the kernel."""
    scene = _gate_scene(needs, mode)
    assert scene.integrator().traces_differentials(scene) == traced
    probe, = [n for n in mi.traverse(scene).hierarchy if hasattr(n, "states")]
    probe.states.clear()
    mi.render(scene, spp=1)
    assert probe.states
    literal = [s == dr.VarState.Literal for s in probe.states]
    assert all(literal) != traced
    assert any(literal) != traced


def test12_gate_walks_the_scene_graph(llvm):
    from mi_ellipse.path.scene import footprint_textures
    scene = _gate_scene(True, "auto")
    found = footprint_textures(scene)
    assert len(found) == 1
    tex, shapes = found[0]
    assert tex.needs_footprint and len(shapes) == 1
    assert footprint_textures(_gate_scene(False, "auto")) == []
    assert footprint_textures(_gate_scene(False, "auto", tex="bitmap")) == []
    # a BSDF shared by two shapes: both are found (mi.traverse keeps one)
    scene = mi.load_dict({
        "type": "scene",
        "shared": {"type": "diffuse", "reflectance": {"type": "ep_probe"}},
        "a": {"type": "rectangle", "bsdf": {"type": "ref", "id": "shared"}},
        "b": {"type": "sphere", "bsdf": {"type": "ref", "id": "shared"}}})
    (tex, shapes), = footprint_textures(scene)
    assert len(shapes) == 2


# ------------------------------------------------------- specular chains
def _cam():
    return T().look_at(origin=[0, -3, 3], target=[0, 0, 0], up=[0, 0, 1])


def _mirror_scene(which, integrator, mirror=True, res=(32, 24)):
    d = {"type": "scene",
         "integrator": dict(type="ellipse_path", **integrator),
         "sensor": _sensor(_cam() if mirror else T().scale([1, 1, -1]) @ _cam(), res, fov=40),
         # the probe, above the camera's view: seen only in the mirror
         "tex": _probe_plane(T().translate([0, 3, 3]).rotate([1, 0, 0], 90).scale(3), which)}
    if mirror:
        d["mirror"] = {"type": "rectangle", "to_world": T().scale(1.5),
                       "bsdf": {"type": "conductor", "material": "none"}}
    return mi.load_dict(d)


@pytest.mark.parametrize("offset,tol", [(0.0, 1e-4), (0.3, 2e-2)])
def test13_flat_mirror_gives_the_virtual_image_footprint(llvm, offset, tol):
    """A flat mirror: the texture seen in it gets the footprint of its
    virtual image, i.e. what the mirrored camera sees directly. Exact for
    offset 0; the default offset uses its secant at primary hits only."""
    for which in "xy":
        a, seen_a = _partials(_render(_mirror_scene(which, {"offset": offset})))
        b, seen_b = _partials(_render(_mirror_scene(which, {"offset": offset}, mirror=False)))
        assert seen_a.sum() > 300 and np.all(seen_b[seen_a])
        assert np.abs(a[seen_a]).max() > 1e-3      # a footprint after the bounce
        assert _rel(a, b, seen_a) < tol


def _trace_uv(scene, pos, kinds):
    """uv where a forced specular chain ends on an emitter (one entry of
    ``kinds`` per bounce: BSDF flag names joined by '|'), NaN if lost."""
    ray, _ = scene.sensors()[0].sample_ray(0.0, 0.0, pos, mi.Point2f(0.5))
    ray = mi.Ray3f(ray)
    ok = mi.Bool(True)
    for kind in kinds:
        si = scene.ray_intersect(ray, ok)
        ok &= si.is_valid()
        flags = 0
        for k in kind.split("|"):
            flags |= int(getattr(mi.BSDFFlags, k))
        ctx = mi.BSDFContext(mi.TransportMode.Radiance, flags)
        bs, w = si.bsdf(ray).sample(ctx, si, 0.5, mi.Point2f(0.5), ok)
        ok &= dr.max(w) > 0
        ray = si.spawn_ray(si.to_world(bs.wo))
    si = scene.ray_intersect(ray, ok)
    ok &= si.is_valid() & (si.shape.emitter() != None)  # noqa: E711
    u = dr.select(ok, si.uv.x, dr.nan)
    v = dr.select(ok, si.uv.y, dr.nan)
    return np.stack([np.array(u), np.array(v)], -1)


def _fd_partials(scene, res, kinds, h):
    """Central differences of the traced chain over +-h pixels."""
    W, H = res
    j, i = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    x, y = (i + 0.5).ravel(), (j + 0.5).ravel()
    def uv(dx, dy):
        return _trace_uv(scene, mi.Point2f(mi.Float((x + dx) / W), mi.Float((y + dy) / H)), kinds)
    fx = (uv(h, 0) - uv(-h, 0)) / (2 * h)
    fy = (uv(0, h) - uv(0, -h)) / (2 * h)
    return fx.reshape(H, W, 2), fy.reshape(H, W, 2)


@pytest.mark.parametrize("case", ["sphere_mirror", "glass_sphere", "thin_sheet"])
def test14_specular_chains_match_finite_differences(llvm, case):
    """Curved mirrors (normal derivatives), refraction in and out of a glass
    sphere, and a thin dielectric sheet (straight through): the partials the
    texture sees equal finite differences of the traced chain."""
    res = (32, 24)
    cam = T().look_at(origin=[0, -4, 0.5], target=[0, 0, 0.5], up=[0, 0, 1])
    back = _probe_plane(T().translate([0, 3, 0.5]).rotate([1, 0, 0], 90).scale(6), "x")
    if case == "sphere_mirror":
        # camera looks down at a mirror ball; the probe plane is above it
        cam = T().look_at(origin=[0, -4, 2], target=[0, 0, 0], up=[0, 0, 1])
        obj = {"type": "sphere", "radius": 1.0, "bsdf": {"type": "conductor", "material": "none"}}
        back = _probe_plane(T().translate([0, 0, 4]).rotate([1, 0, 0], 180).scale(20), "x")
        kinds, h = ["DeltaReflection"], 0.02
    elif case == "glass_sphere":
        obj = {"type": "sphere", "center": [0, 0, 0.5], "radius": 1.0,
               "bsdf": {"type": "dielectric", "int_ior": 1.3}}
        kinds, h = ["DeltaTransmission", "DeltaTransmission"], 0.02
    else:
        obj = {"type": "rectangle", "to_world": T().translate([0, 0, 0.5])
               .rotate([1, 0, 0], 70).scale(3), "bsdf": {"type": "thindielectric"}}
        # thindielectric transmits as Null; small partials: a larger step
        kinds, h = ["DeltaTransmission|Null"], 0.1
    for which in "xy":
        back["emitter"]["radiance"]["which"] = which
        scene = mi.load_dict({"type": "scene",
                              "integrator": {"type": "ellipse_path", "offset": 0.0,
                                             "max_depth": 4},
                              "sensor": _sensor(cam, res, fov=40), "obj": obj, "back": back})
        got, seen = _partials(_render(scene))
        fd = _fd_partials(scene, res, kinds, h)[0 if which == "x" else 1]
        both = seen & np.all(np.isfinite(fd), -1)
        assert both.sum() > 60
        err = np.abs(got - fd).max(-1)[both] / np.abs(fd[both]).max()
        # a few pixels took another branch (Fresnel reflection) or sit at a
        # silhouette where the finite difference straddles an edge
        assert np.mean(err < 2e-3) > 0.9, np.mean(err < 2e-3)
        assert np.abs(got[both]).max() > 1e-3


@pytest.mark.parametrize("bsdf,rough,footprint", [
    ("glossy", "none", False), ("glossy", "glossy", True), ("glossy", "camera", True),
    ("diffuse", "glossy", False), ("diffuse", "camera", True)])
def test15_rough_bounces(llvm, bsdf, rough, footprint):
    """After a rough bounce: zero partials (none), the camera approximation
    (camera), or the approximation after glossy but not diffuse bounces
    (glossy, the default)."""
    refl = ({"type": "roughconductor", "material": "none", "alpha": 0.05} if bsdf == "glossy"
            else {"type": "diffuse"})
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ellipse_path", "rough": rough, "max_depth": 3},
        "sensor": _sensor(_cam(), (16, 12), fov=40),
        "tex": _probe_plane(T().translate([0, 3, 3]).rotate([1, 0, 0], 90).scale(3)),
        "mirror": {"type": "rectangle", "to_world": T().scale(1.5), "bsdf": refl}})
    got, seen = _partials(_render(scene, spp=4))
    assert seen.sum() > 50
    size = np.abs(got[seen]).max(-1)
    if footprint:
        # (emitter samples drawn by next-event estimation have no footprint
        # and are mixed into the pixel by MIS: most, not all, pixels see one)
        assert np.mean(size > 1e-4) > (0.8 if bsdf == "glossy" else 0.3), np.mean(size > 1e-4)
    else:
        assert size.max() < 1e-7


# ---------------------------------------------------------------- AOVs
def test16_footprint_aovs(llvm):
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ellipse_path", "footprint_aovs": True},
        "sensor": _sensor(_cam(), (16, 12), fov=40),
        "tex": _probe_plane(T().translate([0, 3, 3]).rotate([1, 0, 0], 90).scale(3)),
        "mirror": {"type": "rectangle", "to_world": T().scale(1.5),
                   "bsdf": {"type": "conductor", "material": "none"}}})
    assert scene.integrator().aov_names() == ["footprint_major", "footprint_minor",
                                              "footprint_level", "footprint_texels"]
    img = _render(scene)
    assert img.shape[-1] == 3 + 4
    seen = img[..., 2] > 0
    assert seen.sum() > 20
    # the probe's footprint_info: |duv_dx|, |duv_dy|, 3, 7, where it was looked up
    np.testing.assert_allclose(img[seen][:, 3], np.hypot(img[seen][:, 0], img[seen][:, 1]),
                               rtol=1e-5)
    assert np.all(img[seen][:, 5] == 3) and np.all(img[seen][:, 6] == 7)
    assert np.all(img[~seen][:, 3:] == 0)


# ------------------------------------------- with the real ellipse_bitmap


def _flat_mirror_checker(filter_type, integrator, res=(48, 32)):
    """A checkerboard floor to the horizon and a flat mirror wall showing it."""
    tex = {"type": "ellipse_bitmap", "bitmap": mi.Bitmap(_checker()), "raw": True,
           "filter_type": filter_type,
           "to_uv": mi.ScalarTransform4f().scale([40, 40, 1])}
    return mi.load_dict({
        "type": "scene",
        "integrator": dict(max_depth=3, **integrator),
        "sensor": _sensor(T().look_at(origin=[0, -6, 1], target=[0, 0, 1.2], up=[0, 0, 1]),
                          res, fov=60),
        "floor": {"type": "rectangle", "to_world": T().scale(200),
                  "emitter": {"type": "area", "radiance": tex},
                  "bsdf": {"type": "diffuse", "reflectance": 0.0}},
        "mirror": {"type": "rectangle",
                   "to_world": T().translate([0, 2, 1.5]).rotate([1, 0, 0], 90).scale([3, 1.4, 1]),
                   "bsdf": {"type": "conductor", "material": "none"}}})


def test17_ewa_in_a_mirror_beats_bilinear_at_16spp(llvm):
    res = (48, 32)
    bilinear = _flat_mirror_checker("bilinear", {"type": "path"}, res)  # one scene, loaded once
    ref = _render(bilinear, spp=512, seed=9)
    # which pixels see the mirror
    sensor = bilinear.sensors()[0]
    W, H = res
    j, i = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    rays, _ = sensor.sample_ray(0.0, 0.0, mi.Point2f(mi.Float(((i + 0.5) / W).ravel()),
                                                     mi.Float(((j + 0.5) / H).ravel())),
                                mi.Point2f(0.5))
    si = bilinear.ray_intersect(rays)
    mirror = np.array(si.is_valid() & (si.shape.emitter() == None)).reshape(H, W)  # noqa: E711
    assert mirror.sum() > 150
    ewa = _render(_flat_mirror_checker("ewa", {"type": "ellipse_path"}, res), spp=1)
    bil = _render(bilinear, spp=16, seed=1)
    rmse = lambda x: math.sqrt(np.mean((x - ref)[mirror] ** 2))
    assert rmse(ewa) < rmse(bil), (rmse(ewa), rmse(bil))


def test18_footprint_aovs_of_ellipse_bitmap(llvm):
    """The AOVs come from the texture's footprint_info: its major/minor radii
    are the singular values of the Jacobian it was given (offset 1, negligible
    near clip: compute_uv_partials) times resolution, to_uv and radius."""
    res, n, rep, radius = (32, 24), 256, 8.0, 0.7
    tex = {"type": "ellipse_bitmap", "bitmap": mi.Bitmap(_checker(n)), "raw": True,
           "filter_type": "ewa", "kernel": "gaussian", "radius": radius,
           "to_uv": T().scale([rep, rep, 1])}
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ellipse_path", "footprint_aovs": True, "offset": 1.0},
        "sensor": _sensor(T().look_at(origin=[0, -4, 1.5], target=[0, 0, 0], up=[0, 0, 1]),
                          res, near_clip=1e-5),
        "floor": {"type": "rectangle", "to_world": T().scale(4),
                  "emitter": {"type": "area", "radiance": tex},
                  "bsdf": {"type": "diffuse", "reflectance": 0.0}}})
    img = _render(scene)
    ref_x, ref_y, valid = _reference_partials(scene, res)
    assert valid.sum() > 200
    J = np.stack([ref_x[valid], ref_y[valid]], -1) * rep * n * radius
    sv = np.linalg.svd(J, compute_uv=False)
    np.testing.assert_allclose(img[valid][:, 3], sv[:, 0], rtol=1e-3)
    np.testing.assert_allclose(img[valid][:, 4], sv[:, 1], rtol=1e-3)
    assert np.all(img[valid][:, 6] > 0) and np.all(img[~valid][:, 3:] == 0)
