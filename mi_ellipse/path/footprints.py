"""Ray differentials along a path and the pixel footprint at a hit: the
camera's differentials, their transfer to a surface and through specular
vertices, the uv partials handed to textures."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi


def _uv_partials(si, dp):
    """uv change for a position change ``dp`` in the tangent plane (least
    squares on ``dp_du``/``dp_dv``, as ``compute_uv_partials``); zero where the
    parametrisation is degenerate."""
    a00 = dr.dot(si.dp_du, si.dp_du)
    a01 = dr.dot(si.dp_du, si.dp_dv)
    a11 = dr.dot(si.dp_dv, si.dp_dv)
    inv_det = dr.rcp(dr.fma(a00, a11, -a01 * a01))
    inv_det = dr.select(dr.isfinite(inv_det), inv_det, 0.0)
    b0 = dr.dot(si.dp_du, dp)
    b1 = dr.dot(si.dp_dv, dp)
    duv = mi.Vector2f(dr.fma(a11, b0, -a01 * b1), dr.fma(a00, b1, -a01 * b0)) * inv_det
    return dr.select(dr.isfinite(duv.x) & dr.isfinite(duv.y), duv, mi.Vector2f(0.0))


def _transfer(n, D, tau, dO, dD, s):
    """Position change per pixel at a hit, on the tangent plane ``n``.

    The ray is ``O + tau D`` with derivatives ``dO``, ``dD`` per pixel. With
    ``s > 0``, the secant of mental ray's projection helper: the ray offset by
    ``s`` pixels, ``(O + s dO) + t (D + s dD)``, is intersected with the plane
    and the difference divided by ``s``; ``s = 0`` is the derivative (Igehy's
    transfer). Written without the cancellation of ``(q - p) / s``."""
    g = dr.dot(n, dO) + tau * dr.dot(n, dD)           # rate of plane distance
    inv = dr.rcp(dr.dot(n, D) + s * dr.dot(n, dD))
    return mi.Vector3f(dO + (tau - s * g * inv) * dD - D * (g * inv))


def _scatter_delta(d, dd, n, dn, wo, eta_rel, reflected, refracted):
    """Per-pixel change of the outgoing direction ``wo`` after a perfect
    reflection or refraction (Igehy 1999), for the incoming unit direction
    ``d`` with change ``dd``, shading normal ``n`` with change ``dn``;
    ``eta_rel`` = n_incident / n_transmitted. Pass-through otherwise."""
    flip = dr.select(dr.dot(d, n) > 0, -1.0, 1.0)      # face the incoming ray
    n, dn = mi.Vector3f(n) * flip, mi.Vector3f(dn) * flip
    c = -dr.dot(d, n)                                  # cos(theta_i) > 0
    dc = -(dr.dot(dd, n) + dr.dot(d, dn))
    d_refl = dd + 2.0 * (dc * n + c * dn)
    k = -dr.dot(wo, n)                                 # cos(theta_t) > 0
    k = dr.select(k > 1e-6, k, 1e-6)
    mu = eta_rel * c - k
    dmu = eta_rel * dc * (1.0 - eta_rel * c * dr.rcp(k))
    d_refr = eta_rel * dd + dmu * n + mu * dn
    return mi.Vector3f(dr.select(reflected, d_refl, dr.select(refracted, d_refr, dd)))


def _not(mask):
    """Logical not of a Dr.Jit mask or a Python bool (scalar variants)."""
    return not mask if isinstance(mask, bool) else ~mask


def _camera_partials(si, cam_o, cam_dd, cam_do, axis):
    """pbrt-v4's camera approximation of the footprint at ``si``: the ray from
    the camera origin to the point, with the per-pixel direction (and origin)
    change of the camera, transferred to the tangent plane."""
    v = si.p - cam_o
    dist = dr.norm(v)
    d = v * dr.rcp(dist)
    up = mi.Vector3f(0, 0, 1) if axis is None else axis
    e1 = dr.normalize(dr.cross(d, up))
    e1 = dr.select(dr.isfinite(e1.x), e1, mi.coordinate_system(d)[0])
    e2 = dr.cross(d, e1)
    out = []
    for e in (e1, e2):
        dp = _transfer(si.n, d, dist, e * cam_do, e * cam_dd, 0.0)
        out.append(_uv_partials(si, dp))
    return out



_DIFFERENTIALS = {}


def differentials_type():
    """The ``Differentials`` struct of the active variant."""
    variant = mi.variant()
    if variant not in _DIFFERENTIALS:
        class Differentials:
            """Ray differentials carried along a path, per one-pixel step: the
            ray is ``O + t D`` with ``|D| = scale`` (the image-plane
            parametrisation at the camera, 1 after a bounce)."""
            DRJIT_STRUCT = {
                "dO_x": mi.Vector3f,    # Origin change per pixel in x
                "dO_y": mi.Vector3f,    # ... in y
                "dD_x": mi.Vector3f,    # Direction change per pixel in x
                "dD_y": mi.Vector3f,    # ... in y
                "scale": mi.Float,      # |D|
                "lead": mi.Float,       # ray parameter from the family's origin to ray.o
                "ok": mi.Bool,          # Valid (no rough bounce yet)?
                "diffuse": mi.Bool,     # A diffuse bounce happened?
            }
        _DIFFERENTIALS[variant] = Differentials
    return _DIFFERENTIALS[variant]


class Footprints:
    """The integrator's footprint work (a part of ``EllipsePathIntegrator``)."""

    def _camera_differentials(self, ray, diff_scale):
        """Per-pixel differentials of a camera ray whose own are scaled
        by 1/diff_scale, directions parametrised on the image plane
        (axis . D = 1): for projective cameras D(x) is then linear in the
        pixel position, so offset rays are the exact camera rays."""
        axis = self._held.axis if self._held.axis is not None else mi.Vector3f(ray.d)
        d_x = dr.fma(ray.d_x - ray.d, diff_scale, ray.d)
        d_y = dr.fma(ray.d_y - ray.d, diff_scale, ray.d)
        k = dr.rcp(dr.dot(axis, ray.d))
        fp = differentials_type()()
        fp.dO_x = mi.Vector3f(ray.o_x - ray.o) * diff_scale
        fp.dO_y = mi.Vector3f(ray.o_y - ray.o) * diff_scale
        fp.dD_x = mi.Vector3f(d_x * dr.rcp(dr.dot(axis, d_x)) - ray.d * k)
        fp.dD_y = mi.Vector3f(d_y * dr.rcp(dr.dot(axis, d_y)) - ray.d * k)
        fp.scale = mi.Float(k)
        # Mitsuba's projective cameras start rays on the near-clip plane
        # but keep o_x = o: the lines through the lens (the pixel's true
        # neighbours) begin near_clip (in image-plane units) earlier.
        fp.lead = mi.Float(self._near_clip)
        fp.ok = mi.Bool(True)
        fp.diffuse = mi.Bool(False)
        return fp

    def _footprint_at(self, si, ray, fp, s, fp_scale, cam):
        """Set ``si.duv_dx``/``si.duv_dy`` from the ray footprint ``fp``
        (offset rays ``s`` pixels out, 0: the derivative), zero where
        there is none; ``cam``: the camera approximation for lanes whose
        footprint was lost (``rough``), None for none. Returns the unit
        ray direction, the position and the uv derivatives per pixel,
        and where the footprint is defined."""
        d_in = mi.Vector3f(ray.d)                         # Incoming unit direction
        D = d_in * fp.scale
        # Ray parameter from the geometry (si.t is relative to the
        # skipping ray after hidden emitters)
        tau = dr.fma(dr.dot(si.p - ray.o, d_in), dr.rcp(fp.scale), fp.lead)
        dp_x = _transfer(si.n, D, tau, fp.dO_x, fp.dD_x, 0.0)
        dp_y = _transfer(si.n, D, tau, fp.dO_y, fp.dD_y, 0.0)
        duv_x = _uv_partials(si, dp_x)
        duv_y = _uv_partials(si, dp_y)
        if self.offset > 0:
            tex_x = _uv_partials(si, _transfer(si.n, D, tau, fp.dO_x, fp.dD_x, s))
            tex_y = _uv_partials(si, _transfer(si.n, D, tau, fp.dO_y, fp.dD_y, s))
        else:
            tex_x, tex_y = duv_x, duv_y
        if cam is not None:
            # pbrt-v4: as if the camera saw the point directly.
            cam_x, cam_y = _camera_partials(si, *cam, self._held.axis)
            tex_x = dr.select(fp.ok, tex_x, cam_x)
            tex_y = dr.select(fp.ok, tex_y, cam_y)
            if self.rough == "glossy":
                fp_ok = _not(fp.diffuse) & si.is_valid()
            else:
                fp_ok = si.is_valid()
        else:
            fp_ok = fp.ok & si.is_valid()
        si.duv_dx = dr.select(fp_ok, tex_x * fp_scale[0], mi.Vector2f(0.0))
        si.duv_dy = dr.select(fp_ok, tex_y * fp_scale[1], mi.Vector2f(0.0))
        return d_in, dp_x, dp_y, duv_x, duv_y, fp_ok

    def _footprint_aovs(self, si, active, aov, aov_done, aov_pairs):
        """The footprint AOVs of the first footprint texture hit by the
        ``active`` lanes (those with a footprint)."""
        for tex, shape in aov_pairs:
            here = active & _not(aov_done) & (si.shape == mi.ShapePtr(shape))
            info = tex.footprint_info(si, here)
            aov = [dr.select(here, mi.Float(info[c]), aov[c]) for c in range(len(aov))]
            aov_done |= here
        return aov, aov_done
