"""Helpers for tests: evaluate a texture at many (uv, J) in any variant."""
import drjit as dr
import mitsuba as mi
import numpy as np


def evaluate(tex, uv, jac=None, method="eval"):
    """Evaluate ``tex.<method>`` at uv (N, 2) with Jacobians jac (N, 4) =
    (du/dx, dv/dx, du/dy, dv/dy). Returns a numpy array (N, channels)."""
    uv = np.asarray(uv, dtype=np.float32)
    n = uv.shape[0]
    jac = np.zeros((n, 4), np.float32) if jac is None else np.asarray(jac, np.float32)
    fn = getattr(tex, method)
    if dr.is_jit_v(mi.Float):
        si = dr.zeros(mi.SurfaceInteraction3f, n)
        si.uv = mi.Point2f(uv[:, 0], uv[:, 1])
        si.duv_dx = mi.Vector2f(jac[:, 0], jac[:, 1])
        si.duv_dy = mi.Vector2f(jac[:, 2], jac[:, 3])
        out = np.array(fn(si))
        return out.T if out.ndim == 2 else out[:, None]
    rows = []
    for i in range(n):
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.uv = mi.Point2f(*[float(v) for v in uv[i]])
        si.duv_dx = mi.Vector2f(float(jac[i, 0]), float(jac[i, 1]))
        si.duv_dy = mi.Vector2f(float(jac[i, 2]), float(jac[i, 3]))
        rows.append(np.atleast_1d(np.array(fn(si), dtype=np.float64)))
    return np.array(rows)


def footprint_info(tex, uv, jac):
    """(major, minor, level, count) arrays of ``tex.footprint_info``."""
    uv = np.asarray(uv, dtype=np.float32)
    jac = np.asarray(jac, np.float32)
    if dr.is_jit_v(mi.Float):
        si = dr.zeros(mi.SurfaceInteraction3f, uv.shape[0])
        si.uv = mi.Point2f(uv[:, 0], uv[:, 1])
        si.duv_dx = mi.Vector2f(jac[:, 0], jac[:, 1])
        si.duv_dy = mi.Vector2f(jac[:, 2], jac[:, 3])
        return tuple(np.array(v) for v in tex.footprint_info(si))
    out = []
    for i in range(uv.shape[0]):
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.uv = mi.Point2f(*[float(v) for v in uv[i]])
        si.duv_dx = mi.Vector2f(float(jac[i, 0]), float(jac[i, 1]))
        si.duv_dy = mi.Vector2f(float(jac[i, 2]), float(jac[i, 3]))
        out.append([float(v) for v in tex.footprint_info(si)])
    return tuple(np.array(out).T)
