"""Helpers for tests: evaluate a texture at many (uv, J) in any variant
(mi_ellipse.bench.selftest's, with float32 inputs and an optional J)."""
import drjit as dr
import mitsuba as mi
import numpy as np

from mi_ellipse.bench import selftest
from mi_ellipse.bench.selftest import surface_interactions


def _inputs(uv, jac):
    uv = np.asarray(uv, dtype=np.float32)
    jac = np.zeros((uv.shape[0], 4), np.float32) if jac is None else np.asarray(jac, np.float32)
    return uv, jac


def evaluate(tex, uv, jac=None, method="eval"):
    """Evaluate ``tex.<method>`` at uv (N, 2) with Jacobians jac (N, 4) =
    (du/dx, dv/dx, du/dy, dv/dy). Returns a numpy array (N, channels)."""
    return selftest.evaluate(tex, *_inputs(uv, jac), method)


def footprint_info(tex, uv, jac):
    """(major, minor, level, count) arrays of ``tex.footprint_info``."""
    uv, jac = _inputs(uv, jac)
    if dr.is_jit_v(mi.Float):
        return tuple(np.array(v) for v in tex.footprint_info(surface_interactions(uv, jac)))
    return tuple(np.array([[float(v) for v in tex.footprint_info(surface_interactions(uv, jac, i))]
                           for i in range(uv.shape[0])]).T)
