"""Independent numpy oracles of the documented lookups.

Written plainly from the documentation (README, ellipse_bitmap's docstring),
never from the library: float64, dense matrices, explicit loops where they
read better. Nothing here imports mi_ellipse.

Conventions (Mitsuba's ``bitmap``): texel (i, j) of a w x h level is centred
at uv ((i + 1/2) / w, (j + 1/2) / h); row j grows with v. A Jacobian ``jac``
is (du/dx, dv/dx, du/dy, dv/dy) per pixel step.
"""
import math

import numpy as np


# ------------------------------------------------------------------ pyramid
def level_shapes(h, w):
    """(h, w) of every level: halving rounded up, down to 1 x 1."""
    shapes = [(h, w)]
    while shapes[-1] != (1, 1):
        h, w = shapes[-1]
        shapes.append((-(-h // 2), -(-w // 2)))
    return shapes


def _overlap_matrix(n_fine, n_coarse):
    """A[i, j]: the fraction of coarse texel i's interval covered by fine
    texel j (coarse texel i spans [i, i + 1) * n_fine / n_coarse fine texels)."""
    s = n_fine / n_coarse
    lo = np.arange(n_coarse, dtype=np.float64)[:, None] * s
    j = np.arange(n_fine, dtype=np.float64)[None, :]
    return np.clip(np.minimum(lo + s, j + 1) - np.maximum(lo, j), 0.0, None) / s


def pyramid(texels):
    """Every level of the exact fractional box pyramid of (h, w, c) texels:
    each coarse texel is the area average of the finer texels it covers."""
    levels = [np.asarray(texels, np.float64)]
    for h, w in level_shapes(*texels.shape[:2])[1:]:
        fine = levels[-1]
        ay, ax = _overlap_matrix(fine.shape[0], h), _overlap_matrix(fine.shape[1], w)
        levels.append(np.einsum("yY,YXc,xX->yxc", ay, fine, ax))
    return levels


# -------------------------------------------------------------------- wraps
def wrap_index(i, n, mode):
    """Integer texel index ``i`` wrapped into [0, n)."""
    i = np.asarray(i)
    if mode == "repeat":
        return np.mod(i, n)
    if mode == "clamp":
        return np.clip(i, 0, n - 1)
    i = np.mod(i, 2 * n)
    return np.where(i < n, i, 2 * n - 1 - i)


def bilinear(level, uv, mode):
    """Bilinear interpolation of a (h, w, c) level at uv."""
    h, w = level.shape[:2]
    x, y = uv[0] * w - 0.5, uv[1] * h - 0.5
    x0, y0 = math.floor(x), math.floor(y)
    fx, fy = x - x0, y - y0
    out = 0.0
    for dx, wx in ((0, 1 - fx), (1, fx)):
        for dy, wy in ((0, 1 - fy), (1, fy)):
            out = out + wx * wy * level[wrap_index(y0 + dy, h, mode), wrap_index(x0 + dx, w, mode)]
    return out


def bilinear_gradient(level, uv, mode):
    """d/du, d/dv of the bilinear interpolant of a (h, w) one-channel level."""
    h, w = level.shape[:2]
    x, y = uv[0] * w - 0.5, uv[1] * h - 0.5
    x0, y0 = math.floor(x), math.floor(y)
    fx, fy = x - x0, y - y0

    def f(dx, dy):
        return float(level[wrap_index(y0 + dy, h, mode), wrap_index(x0 + dx, w, mode)].ravel()[0])

    ddx = (1 - fy) * (f(1, 0) - f(0, 0)) + fy * (f(1, 1) - f(0, 1))
    ddy = (1 - fx) * (f(0, 1) - f(0, 0)) + fx * (f(1, 1) - f(1, 0))
    return np.array([ddx * w, ddy * h])


# ----------------------------------------------------------------- ellipses
def jacobian(major, minor, angle, width, height, radius):
    """J whose footprint (``radius`` pixels mapped to level-0 texels of a
    width x height texture) has these semi-axes, major axis at ``angle``:
    M = R(angle) diag(major, minor) / radius, J = M's columns per uv unit.
    Numbers give (4,), arrays (broadcast) (..., 4); float64."""
    c, s = np.cos(angle), np.sin(angle)
    major, minor = np.asarray(major, np.float64), np.asarray(minor, np.float64)
    return np.stack(np.broadcast_arrays(c * major / radius / width, s * major / radius / height,
                                        -s * minor / radius / width, c * minor / radius / height),
                    -1)


def footprint_axes(jac, width, height, radius):
    """(major, minor, unit major direction) in level-0 texels: the SVD of
    M = radius [J's columns in texels]."""
    M = radius * np.array([[jac[0] * width, jac[2] * width],
                           [jac[1] * height, jac[3] * height]], np.float64)
    U, sv, _ = np.linalg.svd(M)
    return sv[0], sv[1], U[:, 0]


def level_of(x):
    """Fractional level at which ``x`` level-0 texels shrink to one."""
    return math.log2(max(x, 1.0))


def trilinear(levels, uv, lvl, mode):
    """The two bilinear lookups around fractional level ``lvl``, blended."""
    lvl = min(max(lvl, 0.0), len(levels) - 1.0)
    l0 = int(math.floor(lvl))
    t = lvl - l0
    v0 = bilinear(levels[l0], uv, mode)
    if t == 0:
        return v0
    return v0 + t * (bilinear(levels[min(l0 + 1, len(levels) - 1)], uv, mode) - v0)


def anisotropic(levels, uv, jac, mode, radius=0.5, max_ecc=8.0):
    """The documented GPU scheme: minor clamped to major / max_ecc; level
    where the minor *diameter* is one texel; major / minor taps (rounded up,
    at most max_ecc) at equal spacing over the whole major axis, i.e. at
    offsets (2 (k + 1/2) / n - 1) times the major semi-axis; their mean.
    Returns (value, number of taps)."""
    h0, w0 = levels[0].shape[:2]
    major, minor, d = footprint_axes(jac, w0, h0, radius)
    minor = max(minor, major / max_ecc)
    n = int(min(max(math.ceil(major / minor - 1e-3), 1), max_ecc))
    lvl = level_of(2.0 * minor)
    axis = np.array([major * d[0] / w0, major * d[1] / h0])
    taps = [trilinear(levels, np.asarray(uv) + axis * (2 * (k + 0.5) / n - 1), lvl, mode)
            for k in range(n)]
    return np.mean(taps, axis=0), n


def trilinear_lookup(levels, uv, jac, mode, radius=0.5):
    """Trilinear filter: level where the major *diameter* is one texel."""
    h0, w0 = levels[0].shape[:2]
    major = footprint_axes(jac, w0, h0, radius)[0]
    return trilinear(levels, uv, level_of(2.0 * major), mode)


def ewa_weights(shape, shape0, uv, E0, mode, alpha, reconstruction):
    """Normalised EWA weights on a (h, w) level of a level-0 texture of
    shape0: the ellipse with semi-axis columns E0 (level-0 texels) scaled to
    level texels, plus ``reconstruction`` level texel^2 of isotropic
    variance, truncated Gaussian exp(-alpha q) - exp(-alpha) on q < 1.
    Returns (weights (h, w), whether the ellipse fits in the level)."""
    h, w = shape
    E = np.diag([w / shape0[1], h / shape0[0]]) @ E0
    S = E @ E.T + reconstruction * np.eye(2)
    fits = math.sqrt(S[0, 0]) <= w and math.sqrt(S[1, 1]) <= h
    S_inv = np.linalg.inv(S)
    cx, cy = uv[0] * w - 0.5, uv[1] * h - 0.5
    ex, ey = math.sqrt(S[0, 0]) + 2, math.sqrt(S[1, 1]) + 2
    xs = np.arange(math.floor(cx - ex), math.ceil(cx + ex) + 1)
    ys = np.arange(math.floor(cy - ey), math.ceil(cy + ey) + 1)
    X, Y = np.meshgrid(xs, ys)
    dx, dy = X - cx, Y - cy
    q = S_inv[0, 0] * dx * dx + 2 * S_inv[0, 1] * dx * dy + S_inv[1, 1] * dy * dy
    wgt = np.where(q < 1, np.exp(-alpha * q) - math.exp(-alpha), 0.0)
    out = np.zeros(shape)
    np.add.at(out, (wrap_index(Y, h, mode), wrap_index(X, w, mode)), wgt / wgt.sum())
    return out, fits


def ewa(levels, uv, jac, mode, radius=0.8, max_ecc=8.0, max_minor=1.0, alpha=2.0,
        reconstruction=1.0):
    """The documented EWA lookup on any level: minor clamped to major /
    max_ecc, level log2(minor / max_minor) (clamped), the two levels around
    it convolved with their own weights and blended linearly. Footprints
    must be larger than a texel and below the top level (no fallbacks here).
    Returns (value, level, whether both ellipses fit in their level)."""
    h0, w0 = levels[0].shape[:2]
    major, minor, d = footprint_axes(jac, w0, h0, radius)
    minor = max(minor, major / max_ecc)
    assert major >= 1.0
    E0 = np.column_stack([major * d, minor * np.array([-d[1], d[0]])])
    lvl = min(level_of(minor / max_minor), len(levels) - 1.0)
    l0 = int(math.floor(lvl))
    assert l0 < len(levels) - 1
    t = lvl - l0
    out, fits = [], True
    for lv in (l0, l0 + 1):
        wgt, ok = ewa_weights(levels[lv].shape[:2], (h0, w0), uv, E0, mode, alpha,
                              reconstruction)
        out.append(np.einsum("hw,hwc->c", wgt, levels[lv]))
        fits &= ok
    return out[0] + t * (out[1] - out[0]), lvl, fits


# ---------------------------------------------------------------- spectral
def srgb_model_eval(coeff, wavelengths):
    """Mitsuba's sRGB model spectrum of coefficients (c0, c1, c2) at
    ``wavelengths`` (nm): the sigmoid of the quadratic c0 l^2 + c1 l + c2."""
    lam = np.asarray(wavelengths, np.float64)
    x = (coeff[0] * lam + coeff[1]) * lam + coeff[2]
    return 0.5 + 0.5 * x / np.sqrt(1.0 + x * x)
