"""``kernel=film`` lookups under a projection (``projection`` planar,
cylinder, spherical, with a ``projection_transform`` and a ``to_uv``).

The footprint of such a lookup must be the projection's: the position
differentials rebuilt from the interaction (``dp_du``, ``dp_dv`` and the
integrator's ``duv_dx``/``duv_dy``) mapped through the projection, not the
shape's own uv partials. The oracle, numpy only: the projection of each
documented convention written out here, applied to the hit position moved by
dense sub-stratum screen offsets along the position differentials; the
bilinear texture sampled at those projected points and weighted by the film
kernel (its unblurred tables, as ``tests/test_film_kernel.py``'s oracle).
The interactions are built so that the shape's uv partials give a footprint
three times smaller and turned against the projection's: a lookup that read
them would see other texels. Renders (``ellipse_path``, an orthographic
camera over an emissive rectangle, projections unlike the rectangle's uv)
are checked against the film's converged image of the projected texture,
integrated the same way over the film's filter.
"""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_ellipse import film_kernel as fk
from oracles import wrap_index
from test_film_renders import _scene as film_scene
from test_projection import numpy_projection

H, W = 40, 56


def _bilinear(data, x, y):
    """Bilinear interpolant at continuous texel coordinates (centres at
    integers), repeat wrap."""
    h, w = data.shape[:2]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    g = lambda i, j: data[wrap_index(j, h, "repeat"), wrap_index(i, w, "repeat")]
    return ((1 - fx) * (1 - fy) * g(x0, y0) + fx * (1 - fy) * g(x0 + 1, y0)
            + (1 - fx) * fy * g(x0, y0 + 1) + fx * fy * g(x0 + 1, y0 + 1))


class Case:
    """A projection placed by ``placement`` (to_world of its local frame)
    with a ``to_uv`` transform: the map from world points to texel
    coordinates, in numpy."""

    def __init__(self, kind, placement, to_uv):
        self.kind, self.placement, self.to_uv = kind, placement, to_uv
        m = np.array(placement.matrix, dtype=np.float64)
        self.inv = np.linalg.inv(m)
        t = np.array(to_uv.matrix, dtype=np.float64)
        self.A = t[:2, :2]
        self.b = t[:2, 3]

    def texel(self, p):
        """Texel coordinates (..., 2) (centres at integers) of world p."""
        q = p @ self.inv[:3, :3].T + self.inv[:3, 3]
        uv = numpy_projection(self.kind, q) @ self.A.T + self.b
        return np.stack([uv[..., 0] * W - 0.5, uv[..., 1] * H - 0.5], -1)

    def jacobian(self, p, h=1e-6):
        """d texel / d world point (2, 3) by central differences (only to
        choose the inputs: the oracle integrates the projection itself)."""
        cols = [(self.texel(p + h * e) - self.texel(p - h * e)) / (2 * h) for e in np.eye(3)]
        return np.stack(cols, -1)


def cases():
    """The three projections, each placed and mapped to uv differently."""
    return {
        # A plane turned and scaled 3.5x, to_uv turned by 30 degrees and scaled.
        "planar": Case("planar",
                       mi.ScalarTransform4f().translate([0.4, -0.3, 0.2])
                       .rotate([1, 2, 0.5], 40).scale(3.5),
                       mi.ScalarTransform4f().rotate([0, 0, 1], 30).scale([1.5, 2.0, 1.0])),
        # A cylinder of radius 3, tilted; the texture repeated 8 times around it.
        "cylinder": Case("cylinder",
                         mi.ScalarTransform4f().rotate([1, 0, 0], 25).scale(3.0),
                         mi.ScalarTransform4f().translate([0.1, 0.2, 0]).scale([24.0, 8.0, 1.0])),
        # A sphere of radius 4; to_uv turned by 20 degrees and scaled.
        "spherical": Case("spherical",
                          mi.ScalarTransform4f().translate([0.5, 0, -0.2]).rotate([0, 1, 1], 60)
                          .scale(4.0),
                          mi.ScalarTransform4f().rotate([0, 0, 1], 20).scale([24.0, 12.0, 1.0])),
    }


def _local_points(kind, rng, n):
    """Hit points in the projection's local frame, on its surface, away
    from the angle's seam (atan2 = +-pi) and the poles."""
    phi = rng.uniform(-2.3, 2.3, n)
    if kind == "planar":
        return np.stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), np.zeros(n)], 1)
    if kind == "cylinder":
        return np.stack([np.cos(phi), np.sin(phi), rng.uniform(-1, 1, n)], 1)
    theta = rng.uniform(0.7, np.pi - 0.7, n)
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                     np.cos(theta)], 1)


def _rotation(a):
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def make_inputs(case, seed, n, minor=(3.0, 5.0), ecc=3.0):
    """n lookups: world points p, position differentials per stratum
    (dp_dx, dp_dy) whose image in texels is a random map of singular values
    in ``minor`` x up to ``ecc``, and the shape's own (tangent frame, uv
    partials) reproducing those differentials, with uv partials whose texel
    map is the projection's turned by 60-120 degrees and shrunk 3x."""
    rng = np.random.default_rng(seed)
    m = np.array(case.placement.matrix, dtype=np.float64)
    p = _local_points(case.kind, rng, n) @ m[:3, :3].T + m[:3, 3]
    out = dict(p=p, dp_dx=[], dp_dy=[], dp_du=[], dp_dv=[], duv_dx=[], duv_dy=[])
    for i in range(n):
        D = case.jacobian(p[i])                       # texels per world unit
        # Target texel map T = R(a) diag(s0, s1) R(b).
        s1 = rng.uniform(*minor)
        s0 = s1 * rng.uniform(1.0, ecc)
        T = _rotation(rng.uniform(0, np.pi)) @ np.diag([s0, s1]) @ _rotation(rng.uniform(0, np.pi))
        P = np.linalg.pinv(D) @ T                     # (3, 2): D P = T
        # Plus a move the projection does not see to first order (off the
        # projection's surface), as a real shape's tangent plane has.
        null = np.linalg.svd(D)[2][2]
        P += np.outer(null, rng.normal(0, 0.3, 2)) * np.linalg.norm(P, axis=0)
        # The shape's uv partials S (uv per stratum): in texels through
        # to_uv, the projection's map turned and shrunk.
        S_tex = _rotation(rng.uniform(np.pi / 3, 2 * np.pi / 3)) @ T / 3.0
        S = np.linalg.solve(np.diag([W, H]) @ case.A, S_tex)
        F = P @ np.linalg.inv(S)                      # (dp_du, dp_dv): F S = P
        for key, v in (("dp_dx", P[:, 0]), ("dp_dy", P[:, 1]), ("dp_du", F[:, 0]),
                       ("dp_dv", F[:, 1]), ("duv_dx", S[:, 0]), ("duv_dy", S[:, 1])):
            out[key].append(v)
    return {k: np.asarray(v) for k, v in out.items()}


def interactions(inp):
    n = inp["p"].shape[0]
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.p = mi.Point3f(*inp["p"].T)
    si.uv = mi.Point2f(np.full(n, 0.25), np.full(n, 0.75))  # the shape's: unused
    si.dp_du = mi.Vector3f(*inp["dp_du"].T)
    si.dp_dv = mi.Vector3f(*inp["dp_dv"].T)
    si.duv_dx = mi.Vector2f(*inp["duv_dx"].T)
    si.duv_dy = mi.Vector2f(*inp["duv_dy"].T)
    return si


def oracle(data, case, p, dp_dx, dp_dy, kernel, per_stratum=32):
    """The bilinear texture at the projection of p + sx dp_dx + sy dp_dy,
    (sx, sy) on a dense grid of stratum offsets over the kernel's support,
    weighted by the kernel. (32 offsets a stratum, at most half a texel
    apart here: 96 changed the errors of test01 by less than 3e-4.)"""
    kx, ky = kernel.tables
    sx = (np.arange(-kx.support * per_stratum, kx.support * per_stratum) + 0.5) / per_stratum
    sy = (np.arange(-ky.support * per_stratum, ky.support * per_stratum) + 0.5) / per_stratum
    SX, SY = (g.ravel() for g in np.meshgrid(sx, sy))
    wts = kx.eval(SX) * ky.eval(SY)
    keep = wts != 0.0
    SX, SY, wts = SX[keep], SY[keep], wts[keep]
    pts = p + SX[:, None] * dp_dx + SY[:, None] * dp_dy
    t = case.texel(pts)
    vals = _bilinear(data, t[:, 0], t[:, 1])
    return (wts[:, None] * vals).sum(0) / wts.sum()


_DATA = np.random.default_rng(7).random((H, W, 3)).astype(np.float32)


def texture(case):
    return mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(_DATA), "raw": True,
                         "filter_type": "ewa", "kernel": "film", "max_minor_texels": 1e4,
                         "projection": case.kind, "projection_transform": case.placement,
                         "to_uv": case.to_uv})


def lookup_errors(kind, name, strata, seed=3, n=24):
    case = cases()[kind]
    inp = make_inputs(case, seed, n)
    tex = texture(case)
    kernel = fk.film_kernel(mi.load_dict({"type": name}), *strata)
    tex.set_film_kernel(kernel)
    got = np.array(tex.eval(interactions(inp)), dtype=np.float64).T
    want = np.array([oracle(_DATA.astype(np.float64), case, inp["p"][i], inp["dp_dx"][i],
                            inp["dp_dy"][i], kernel) for i in range(n)])
    return np.abs(got - want).max(1)


@pytest.mark.parametrize("strata", [(1, 1), (4, 2)])
@pytest.mark.parametrize("name", ["box", "gaussian"])
@pytest.mark.parametrize("kind", ["planar", "cylinder", "spherical"])
def test01_film_lookup_integrates_the_projected_texture(variant_llvm_ad_rgb, kind, name, strata):
    """Level 0, footprints 3 to 15 texels a stratum (eccentricity up to 3,
    below every clamp), white-noise texels: the lookup equals the projected
    texture integrated over the film kernel to 1e-2 at most and 3e-3 at the
    median. Measured 4e-4 to 5.2e-3 at most (planar gaussian 1x1 to
    spherical gaussian 4x2, whose 3.5-strata support spans the sphere's
    curvature: against the projection linearised at the hit the same
    lookups are 1.1e-3 off), 1.5e-3 at the median at most. Fed the shape's
    uv partials the lookups are 0.17-0.29 off at most, 0.10-0.15 at the
    median; with ``to_uv`` left out of the footprint 0.12-0.45 / 0.06-0.26."""
    err = lookup_errors(kind, name, strata)
    assert np.max(err) <= 1e-2 and np.median(err) <= 3e-3, (np.max(err), np.median(err))


# ------------------------------------------------------------------ renders
RES = (16, 12)


def render_cases():
    """Projections of a plane z = 0 seen from above: a planar one turned by
    30 degrees whose uv run 2.9x as fast as the rectangle's own, and a
    cylinder whose axis runs along y 1.5 below the plane."""
    T = mi.ScalarTransform4f
    return {
        "planar": Case("planar", T().rotate([0, 0, 1], 30).scale(0.7),
                       T().scale([1.5, 1.5, 1.0])),
        "cylinder": Case("cylinder",
                         T().translate([0, 0, -1.5]).rotate([1, 0, 0], -90).scale(0.7),
                         T().translate([0.3, 0.1, 0]).scale([20.0, 1.5, 1.0])),
    }


def render_scene(case, rfilter, spp, **tex):
    """test_film_renders' orthographic view of its emissive plane, the
    texture projected as ``case``."""
    return film_scene(rfilter, _DATA, spp, projection=case.kind,
                      projection_transform=case.placement, to_uv=case.to_uv, **tex)


def film_reference(scene, case, rfilter, sub=16):
    """Each pixel: the bilinear texture at the projection of the plane's
    points, weighted by the film's filter around the pixel centre (dense
    sub-samples, the filter's own eval), normalised. The film -> plane map
    is affine (orthographic camera), read from three of the sensor's rays."""
    sensor = scene.sensors()[0]
    hits = []
    for x, y in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)):
        ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(x, y), mi.Point2f(0.5))
        p = scene.ray_intersect(ray).p
        hits.append(np.array([p.x[0], p.y[0], p.z[0]], np.float64))
    o, ax, ay = hits[0], (hits[1] - hits[0]) / RES[0], (hits[2] - hits[0]) / RES[1]
    rf = mi.load_dict({"type": rfilter})
    r = rf.radius()
    offs = (np.arange(-r * sub, r * sub) + 0.5) / sub
    w1 = np.array([rf.eval(float(v)) for v in offs])
    OX, OY = (g.ravel() for g in np.meshgrid(offs, offs))
    wts = np.outer(w1, w1).ravel()
    data = _DATA.astype(np.float64)
    out = np.zeros((RES[1], RES[0], 3))
    for j in range(RES[1]):
        for i in range(RES[0]):
            pts = o + np.outer(i + 0.5 + OX, ax) + np.outer(j + 0.5 + OY, ay)
            t = case.texel(pts)
            out[j, i] = (wts[:, None] * _bilinear(data, t[:, 0], t[:, 1])).sum(0) / wts.sum()
    return out


@pytest.mark.parametrize("kind, rfilter, spp", [("planar", "box", 1), ("planar", "box", 8),
                                                ("planar", "gaussian", 1),
                                                ("cylinder", "box", 1),
                                                ("cylinder", "gaussian", 1)])
def test02_render_converges_to_the_projected_film_integral(variant_llvm_ad_rgb, kind, rfilter,
                                                           spp):
    """ellipse_path at 1 spp (or 8 spp: 4 x 2 strata) with a projected
    kernel=film texture over a rectangle whose own uv differ from the
    projection's: the image equals the film's converged image of the
    projected texture (pixels away from the image's edge, where the film's
    filter is cut) to 1e-2. Measured 6.6e-4 (planar, gaussian film) to
    3.0e-3 (cylinder, box film) at most; fed the rectangle's uv partials
    0.055 (cylinder, gaussian film) to 0.22 (planar, box film), with
    ``to_uv`` left out of the footprint 0.043 to 0.31."""
    case = render_cases()[kind]
    scene = render_scene(case, rfilter, spp)
    ref = film_reference(scene, case, rfilter)
    img = np.array(mi.render(scene, spp=spp), np.float64)
    b = int(np.ceil(mi.load_dict({"type": rfilter}).radius()))
    err = np.abs(img - ref)[b:-b, b:-b]
    assert np.max(err) <= 1e-2, err.max()
