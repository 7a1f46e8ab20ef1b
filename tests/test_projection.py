"""Projection mappings: uv and analytic Jacobians against numerical
differentiation of a plain numpy statement of each projection."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest



def numpy_projection(kind, p):
    """The documented conventions, written plainly (float64)."""
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    if kind == "planar":
        return np.stack([x, y], -1)
    u = 0.5 + np.arctan2(y, x) / (2 * np.pi)
    if kind == "cylinder":
        return np.stack([u, z], -1)
    return np.stack([u, np.arctan2(np.hypot(x, y), z) / np.pi], -1)


def _angle_diff(a, b):
    """u difference modulo the seam (u wraps at 0 / 1)."""
    d = a - b
    return d - np.round(d)


def texture(kind, transform=None):
    d = {"type": "ellipse_bitmap", "projection": kind,
         "data": mi.TensorXf(np.random.default_rng(0).random((16, 32, 3)).astype(np.float32))}
    if transform is not None:
        d["projection_transform"] = transform
    return mi.load_dict(d)


def interaction(p, dp_dx, dp_dy):
    """A SurfaceInteraction whose rebuilt position partials are dp_dx, dp_dy
    (dp_du = x, dp_dv = y, so duv_dx = dp_dx.xy only covers the tangent
    plane z = const; use an arbitrary frame to cover every direction)."""
    n = p.shape[0]
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.p = mi.Point3f(*p.T)
    # Tangent frame (a, b) spanning dp_dx, dp_dy: dp_du = dp_dx, dp_dv = dp_dy.
    si.dp_du = mi.Vector3f(*dp_dx.T)
    si.dp_dv = mi.Vector3f(*dp_dy.T)
    si.duv_dx = mi.Vector2f(np.ones(n), np.zeros(n))
    si.duv_dy = mi.Vector2f(np.zeros(n), np.ones(n))
    return si


@pytest.mark.parametrize("kind", ["planar", "cylinder", "spherical"])
def test01_uv_and_jacobian_match_numerical_differentiation(variant_llvm_ad_rgb, kind):
    rng = np.random.default_rng(1)
    n = 2000
    # Smooth parts: away from the axis / poles.
    p = rng.uniform(-2, 2, (n, 3))
    p = p[np.hypot(p[:, 0], p[:, 1]) > 0.3][:500]
    dp_dx, dp_dy = rng.normal(0, 1, p.shape), rng.normal(0, 1, p.shape)
    transform = mi.ScalarTransform4f().translate([0.3, -0.2, 0.1]).rotate([1, 2, 0.5], 35).scale(1.7)
    tex = texture(kind, transform)
    inv = np.linalg.inv(np.array(transform.matrix, dtype=np.float64))
    uv, duv_dx, duv_dy = tex.parametrisation(interaction(p, dp_dx, dp_dy))
    uv = np.stack([np.array(uv.x), np.array(uv.y)], 1)
    jx = np.stack([np.array(duv_dx.x), np.array(duv_dx.y)], 1)
    jy = np.stack([np.array(duv_dy.x), np.array(duv_dy.y)], 1)

    def local(q):
        return q @ inv[:3, :3].T + inv[:3, 3]

    ref_uv = numpy_projection(kind, local(p))
    du = _angle_diff(uv[:, 0], ref_uv[:, 0]) if kind != "planar" else uv[:, 0] - ref_uv[:, 0]
    assert np.max(np.abs(du)) < 1e-5 and np.max(np.abs(uv[:, 1] - ref_uv[:, 1])) < 1e-5
    h = 1e-5
    for d, j in ((dp_dx, jx), (dp_dy, jy)):
        plus, minus = numpy_projection(kind, local(p + h * d)), numpy_projection(kind, local(p - h * d))
        fd = (plus - minus) / (2 * h)
        if kind != "planar":
            fd[:, 0] = _angle_diff(plus[:, 0], minus[:, 0]) / (2 * h)
        rel = np.linalg.norm(j - fd, axis=1) / np.maximum(np.linalg.norm(fd, axis=1), 1e-3)
        assert np.max(rel) < 1e-4, np.max(rel)


@pytest.mark.parametrize("kind", ["cylinder", "spherical"])
def test02_seam_has_a_continuous_jacobian(variant_llvm_ad_rgb, kind):
    """Either side of u = 0 / 1 (atan2 = +-pi): u jumps, the Jacobian doesn't."""
    eps = 1e-4
    p = np.array([[-1.0, eps, 0.2], [-1.0, -eps, 0.2]])
    d = np.array([[0.1, 0.3, 0.2], [0.1, 0.3, 0.2]])
    uv, jx, _ = texture(kind).parametrisation(interaction(p, d, d))
    u = np.array(uv.x)
    assert u[0] > 0.99 and u[1] < 0.01
    np.testing.assert_allclose(np.array(jx.x)[0], np.array(jx.x)[1], rtol=1e-3)
    np.testing.assert_allclose(np.array(jx.y)[0], np.array(jx.y)[1], rtol=1e-3)


@pytest.mark.parametrize("kind", ["cylinder", "spherical"])
def test03_axis_and_poles_are_safe(variant_llvm_ad_rgb, kind):
    """On the axis the angle is undefined: finite uv, a huge (not NaN)
    footprint, and the lookup is the texture's mean."""
    tex = texture(kind)
    p = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, -1.0], [1e-9, 0.0, 1.0], [0.0, 0.0, 0.0]])
    d = np.array([[0.01, 0.0, 0.0]] * 4)
    si = interaction(p, d, d[:, [1, 0, 2]])
    uv, jx, jy = tex.parametrisation(si)
    for v in (uv.x, uv.y, jx.x, jx.y, jy.x, jy.y):
        assert np.all(np.isfinite(np.array(v)))
    out = np.array(tex.eval(si)).T
    assert np.all(np.isfinite(out))
    mean = tex.texels.reshape(-1, 3).mean(0)
    np.testing.assert_allclose(out[:3], np.tile(mean, (3, 1)), atol=1e-5)


def test04_planar_projection_equals_uv_of_a_plane(variant_llvm_ad_rgb):
    """A planar projection aligned with a rectangle's own uv gives the same
    filtered lookups as projection='uv' (uv = (x + 1) / 2 on [-1, 1]^2)."""
    rng = np.random.default_rng(2)
    n = 300
    xy = rng.uniform(-1, 1, (n, 2))
    J = rng.normal(0, 0.02, (n, 4))
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.p = mi.Point3f(xy[:, 0], xy[:, 1], 0.0)
    si.uv = mi.Point2f((xy[:, 0] + 1) / 2, (xy[:, 1] + 1) / 2)
    si.dp_du, si.dp_dv = mi.Vector3f(2, 0, 0), mi.Vector3f(0, 2, 0)
    si.duv_dx = mi.Vector2f(J[:, 0], J[:, 1])
    si.duv_dy = mi.Vector2f(J[:, 2], J[:, 3])
    data = mi.TensorXf(rng.random((32, 32, 3)).astype(np.float32))
    a = mi.load_dict({"type": "ellipse_bitmap", "data": data})
    b = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(np.array(data)),
                      "projection": "planar",
                      "projection_transform": mi.ScalarTransform4f().translate([-1, -1, 0]).scale([2, 2, 1])})
    np.testing.assert_allclose(np.array(a.eval(si)), np.array(b.eval(si)), atol=2e-5)


def test05_render_jacobian_matches_offset_ray_hits(variant_llvm_ad_rgb):
    """On a smooth cylinder, the analytic Jacobian equals the finite
    difference of the projection at the hits of slightly offset rays."""
    scene = mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 30,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, -4, 0.3], target=[0, 0, 0.5],
                                                              up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 32}},
        "cyl": {"type": "cylinder", "radius": 1.0, "p0": [0, 0, 0], "p1": [0, 0, 1]}})
    tex = texture("cylinder")
    sensor = scene.sensors()[0]
    n = 32 * 32
    idx = dr.arange(mi.UInt32, n)
    pos = mi.Point2f((mi.Float(idx % 32) + 0.5) / 32, (mi.Float(idx // 32) + 0.5) / 32)
    ray, _ = sensor.sample_ray_differential(0.0, 0.5, pos, mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    # compute_uv_partials intersects rays one whole pixel away with the
    # tangent plane (a secant of the perspective map, ~1% off the derivative
    # here); shrink the offset to get the derivative, as ellipse_path's
    # `offset` does, then scale back to one pixel.
    # Central: offsets of +-k pixel.
    k = 0.02
    partials = []
    for s in (k, -k):
        small = mi.RayDifferential3f(ray)
        small.o_x, small.o_y = ray.o + s * (ray.o_x - ray.o), ray.o + s * (ray.o_y - ray.o)
        small.d_x = dr.normalize(ray.d + s * (ray.d_x - ray.d))
        small.d_y = dr.normalize(ray.d + s * (ray.d_y - ray.d))
        small.has_differentials = True
        si.compute_uv_partials(small)
        partials.append((mi.Vector2f(si.duv_dx), mi.Vector2f(si.duv_dy)))
    si.duv_dx = (partials[0][0] - partials[1][0]) / (2 * k)
    si.duv_dy = (partials[0][1] - partials[1][1]) / (2 * k)
    _, jx, _ = tex.parametrisation(si)
    valid = np.array(si.is_valid())
    # Central differences of rays offset by +-h of a pixel step in x.
    h = 0.05
    hits = []
    for s in (h, -h):
        r = mi.Ray3f(ray.o + s * (ray.o_x - ray.o), dr.normalize(ray.d + s * (ray.d_x - ray.d)))
        si2 = scene.ray_intersect(r)
        valid &= np.array(si2.is_valid())
        p = np.stack([np.array(si2.p.x), np.array(si2.p.y), np.array(si2.p.z)], 1)
        hits.append(numpy_projection("cylinder", p.astype(np.float64)))
    fd = np.stack([_angle_diff(hits[0][:, 0], hits[1][:, 0]), hits[0][:, 1] - hits[1][:, 1]], 1) / (2 * h)
    j = np.stack([np.array(jx.x), np.array(jx.y)], 1)
    # Keep the smooth front (not grazing the silhouette).
    n_dot = -np.array(dr.dot(si.n, ray.d))
    keep = valid & (n_dot > 0.5)
    assert keep.sum() > 100
    rel = np.linalg.norm(j[keep] - fd[keep], axis=1) / np.linalg.norm(fd[keep], axis=1)
    assert np.median(rel) < 1e-4 and np.max(rel) < 1e-3, (np.median(rel), np.max(rel))
