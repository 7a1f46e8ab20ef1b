"""Projection mappings with analytic Jacobians: planar, cylinder, spherical.

Instead of the shape's (interpolated) uv, the texture coordinates come from
the hit position in the projection's local frame, ``p_l = T^-1 p``. Their
screen-space Jacobian is the chain rule ``d(uv)/dx = D proj(p_l) . T^-1 .
dp/dx``, where ``dp/dx = dp_du du/dx + dp_dv dv/dx`` is rebuilt from the
shape's ``dp_du``/``dp_dv`` and the integrator's ``duv_dx``/``duv_dy`` (the
position differential on the tangent plane, whatever the parametrisation).
This is exact for the projection (no differencing of interpolated uv across
facets) and costs a handful of flops.

Conventions (local frame): ``planar``: uv = (x, y). ``cylinder`` (axis z):
u = 1/2 + atan2(y, x) / 2 pi, v = z. ``spherical``: u as the cylinder, v =
theta / pi with theta the polar angle from +z. The angle's seam (u jumps from
1 to 0) has a continuous Jacobian since it comes from the derivative. On the
axis / at the poles the u-derivative is unbounded: there it is set to a huge
finite value, so the footprint covers the texture (the lookup returns its
mean), never NaN.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

PROJECTIONS = ("uv", "planar", "cylinder", "spherical")

_INV_2PI = 1.0 / (2.0 * math.pi)
_INV_PI = 1.0 / math.pi
_RHO2_MIN = 1e-12  # squared distance to the axis below which u is undefined
_HUGE = 1e20       # u-derivative there: finite, so to_uv's zeros don't make NaN


def position_partials(si, duv_dx, duv_dy):
    """(dp_dx, dp_dy) on the tangent plane from the uv partials."""
    dp_dx = dr.fma(si.dp_du, duv_dx.x, si.dp_dv * duv_dx.y)
    dp_dy = dr.fma(si.dp_du, duv_dy.x, si.dp_dv * duv_dy.y)
    return dp_dx, dp_dy


def project(kind: str, p, dp_dx, dp_dy):
    """uv and its partials for projection ``kind`` of local point ``p`` with
    local position differentials ``dp_dx``, ``dp_dy``."""
    if kind == "planar":
        return (mi.Point2f(p.x, p.y), mi.Vector2f(dp_dx.x, dp_dx.y),
                mi.Vector2f(dp_dy.x, dp_dy.y))

    rho2_raw = dr.fma(p.x, p.x, p.y * p.y)
    on_axis = rho2_raw < _RHO2_MIN
    rho2 = dr.maximum(rho2_raw, _RHO2_MIN)
    u = dr.fma(dr.atan2(p.y, p.x), _INV_2PI, 0.5)
    inv_rho2 = dr.rcp(rho2)

    def du(d):  # d/dt atan2(y, x) / 2 pi = (x dy - y dx) / (2 pi rho^2)
        # On the axis every angle is within reach: an (finite) huge footprint.
        return dr.select(on_axis, _HUGE,
                         dr.fma(p.x, d.y, -(p.y * d.x)) * (inv_rho2 * _INV_2PI))

    if kind == "cylinder":
        return mi.Point2f(u, p.z), mi.Vector2f(du(dp_dx), dp_dx.z), mi.Vector2f(du(dp_dy), dp_dy.z)

    # spherical: theta = atan2(rho, z); dtheta = (z drho - rho dz) / r^2
    rho = dr.sqrt(rho2)
    r2 = rho2 + p.z * p.z
    v = dr.atan2(rho, p.z) * _INV_PI
    k = dr.rcp(r2) * _INV_PI

    def dv(d):
        drho = dr.fma(p.x, d.x, p.y * d.y) / rho
        return dr.fma(p.z, drho, -(rho * d.z)) * k

    return mi.Point2f(u, v), mi.Vector2f(du(dp_dx), dv(dp_dx)), mi.Vector2f(du(dp_dy), dv(dp_dy))
