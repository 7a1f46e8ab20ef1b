"""Numerical-stability self-test of ``ellipse_bitmap``.

A compact, randomised version of ``tests/test_stability.py`` that needs no
test framework, so any installation can check itself::

    python -m mi_ellipse.bench.selftest [--lookups N] [--seed S] [--variant V] [--json]

It evaluates every filter type, and ``ewa`` with film kernels
(``kernel=film``, :data:`FILM_FILTERS`), on adversarial textures (1x1, 1x7,
7x1, 3x5, 4097x3, negative/HDR, constant, one 1e6 texel in a dark field) at
adversarial lookups (Jacobian entries 0, +-denormal, +-1e-30, +-1e30, finite
ones near FLT_MAX mixed with tiny ones, +-inf, NaN, rank-1, one column zero,
eccentricity up to 1e6, rotated thin ellipses, ellipses far larger than the
texture; uv at +-1e7, NaN/inf, on texel edges and wrap seams) and checks what
the class docstring promises:

* every value finite and inside the per-channel [min, max] of the texels (all
  five filters are convex combinations of texels; a film kernel with negative
  lobes may leave it by its negative mass, :func:`film_overshoot`);
* a constant texture gives exactly its value;
* the loop visits at most the documented number of texels
  (:func:`documented_bound`; film kernels :func:`film_loop_bound`);
* the degenerate branches: NaN or all-zero Jacobian -> the bilinear lookup,
  infinite Jacobian, or finite entries from 1e36 on -> the texture's mean,
  NaN/inf uv -> the mean.

:func:`run` returns the summary (``cases``, ``failures``, ``worst_loop``,
``mean_loop``, ...); :func:`main` prints it and returns 1 on any failure.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..pyramid import LUMINANCE

__all__ = ["SPECIAL_VALUES", "NEAR_OVERFLOW", "TINY_VALUES", "TEXTURES", "FILM_FILTERS",
           "adversarial_lookups", "near_overflow_jacobians", "documented_bound", "film_loop_bound",
           "film_overshoot", "loop_bound", "film_texture",
           "evaluate", "footprint_counts", "check_lookups", "run", "main"]

FILTERS = ("nearest", "bilinear", "trilinear", "anisotropic", "ewa")
WRAPS = ("repeat", "mirror", "clamp")
#: Jacobian entries that break texture filters elsewhere.
SPECIAL_VALUES = (0.0, 1e-45, -1e-45, 1e-40, -1e-40, 1e-30, -1e-30, 1e30, -1e30,
                  math.inf, -math.inf, math.nan)
_FLT_MAX = float(np.finfo(np.float32).max)
#: Finite Jacobian entries whose footprint products overflow float32 (a 3e38
#: entry once gave NaN for every anisotropic lookup of a 1x1 texture).
NEAR_OVERFLOW = (1e38, -1e38, 3e38, -3e38, _FLT_MAX, -_FLT_MAX)
#: Entries mixed with them (an eccentricity beyond 1e68).
TINY_VALUES = (0.0, 1e-45, -1e-40, 1e-30, -1e-30, 1e-8)

_F32_EPS = float(np.finfo(np.float32).eps)


# ------------------------------------------------------------ textures
def _bright_texel(rng):
    t = np.zeros((9, 11, 3), np.float32)
    t[4, 5] = 1e6
    return t


#: name -> rng -> (height, width, channels) float32 texels.
TEXTURES: Dict[str, Callable[[np.random.Generator], np.ndarray]] = {
    "1x1": lambda rng: np.full((1, 1, 3), 0.625, np.float32),
    "1x7": lambda rng: rng.random((7, 1, 3)).astype(np.float32),
    "7x1": lambda rng: rng.random((1, 7, 1)).astype(np.float32),
    "3x5": lambda rng: rng.random((5, 3, 3)).astype(np.float32),
    "4097x3": lambda rng: rng.random((3, 4097, 1)).astype(np.float32),
    "hdr": lambda rng: (rng.standard_normal((24, 40, 3)) * 10.0
                        ** rng.uniform(-3, 4, (24, 40, 1))).astype(np.float32),
    "constant": lambda rng: np.full((6, 10, 1), 0.3, np.float32),
    "bright": _bright_texel,
}


# -------------------------------------------------------------- lookups
def adversarial_lookups(rng: np.random.Generator, n: int, width: int, height: int):
    """``n`` adversarial (uv, J) pairs for a ``width`` x ``height`` texture.

    Returns float32 arrays uv (n, 2) and J (n, 4) = (du/dx, dv/dx, du/dy,
    dv/dy), a mixture of: random footprints from 1e-8 to 1e3 uv per pixel,
    rank-1 and one-zero-column Jacobians, rotated ellipses of eccentricity up
    to 1e6, entries drawn from :data:`SPECIAL_VALUES`, finite entries near
    FLT_MAX (:data:`NEAR_OVERFLOW`) mixed with tiny and ordinary ones; uv
    uniform over a few periods, exactly on texel edges and wrap seams, at
    +-1e7 and beyond, and a few NaN/inf."""
    res = np.array([width, height], np.float64)
    kind = rng.integers(0, 7, n)
    scale = 10.0 ** rng.uniform(-8, 3, (n, 1))
    a = rng.standard_normal((n, 2)) * scale
    b = rng.standard_normal((n, 2)) * scale
    b = np.where((kind == 1)[:, None], a * rng.uniform(-3, 3, (n, 1)), b)   # rank 1
    b = np.where((kind == 2)[:, None], 0.0, b)                              # zero column
    # Thin ellipse: rotation by theta of diag(s, s / ecc) (texel units).
    theta = rng.uniform(0, 2 * np.pi, n)
    ecc = 10.0 ** rng.uniform(0, 6, n)
    s = 10.0 ** rng.uniform(-1, 3, n)
    c, si = np.cos(theta), np.sin(theta)
    thin_a = np.stack([c * s, si * s], 1) / res
    thin_b = np.stack([-si * s / ecc, c * s / ecc], 1) / res
    a = np.where((kind == 3)[:, None], thin_a, a)
    b = np.where((kind == 3)[:, None], thin_b, b)
    jac = np.concatenate([a, b], 1)
    special = np.array(SPECIAL_VALUES)[rng.integers(0, len(SPECIAL_VALUES), (n, 4))]
    pick = (kind == 4)[:, None] & (rng.random((n, 4)) < 0.5)
    jac = np.where(pick, special, jac)
    jac = np.where((kind == 5)[:, None], jac * 1e4, jac)        # far larger than the texture
    # Near overflow: each entry near FLT_MAX (1/2), tiny (1/4) or as drawn.
    big = np.array(NEAR_OVERFLOW)[rng.integers(0, len(NEAR_OVERFLOW), (n, 4))]
    tiny = np.array(TINY_VALUES)[rng.integers(0, len(TINY_VALUES), (n, 4))]
    mix = rng.random((n, 4))
    near = np.where(mix < 0.5, big, np.where(mix < 0.75, tiny, jac))
    jac = np.where((kind == 6)[:, None], near, jac)

    uv = rng.uniform(-2, 3, (n, 2))
    ukind = rng.integers(0, 8, n)
    edges = rng.integers(-2 * max(width, height), 3 * max(width, height), (n, 2)) / res
    uv = np.where((ukind == 1)[:, None], edges, uv)              # texel edges
    seams = np.array([0.0, 1.0, -0.0, np.nextafter(np.float32(1), np.float32(0)),
                      np.nextafter(np.float32(0), np.float32(-1)), 2.0, -1.0])
    uv = np.where((ukind == 2)[:, None], seams[rng.integers(0, len(seams), (n, 2))], uv)
    far = np.array([1e7, -1e7, 2.0 ** 23, 1e30, -3e38, 123456.75])
    uv = np.where((ukind == 3)[:, None], far[rng.integers(0, len(far), (n, 2))], uv)
    bad = np.array([np.nan, np.inf, -np.inf])
    mask = (ukind == 4)[:, None] & (rng.random((n, 2)) < 0.3)
    uv = np.where(mask, bad[rng.integers(0, 3, (n, 2))], uv)
    return uv.astype(np.float32), jac.astype(np.float32)


def near_overflow_jacobians() -> np.ndarray:
    """Every combination of :data:`NEAR_OVERFLOW` and :data:`TINY_VALUES` in
    the four Jacobian entries with at least one entry near FLT_MAX, (N, 4)
    float32: rank-1, diagonal, one column near overflow and the other tiny."""
    import itertools
    values = NEAR_OVERFLOW + TINY_VALUES
    jac = np.array(list(itertools.product(values, repeat=4)), np.float64)
    return jac[(np.abs(jac) >= 1e38).any(1)].astype(np.float32)


# ----------------------------------------------------------- evaluation
def _jit():
    import drjit as dr
    import mitsuba as mi
    return dr.is_jit_v(mi.Float)


def surface_interactions(uv, jac, i=None):
    """Interactions at uv (N, 2) with partials J (N, 4) = (du/dx, dv/dx,
    du/dy, dv/dy): all N at once, or lookup ``i`` alone (scalar variants)."""
    import drjit as dr
    import mitsuba as mi
    if i is None:
        si = dr.zeros(mi.SurfaceInteraction3f, uv.shape[0])
        si.uv = mi.Point2f(uv[:, 0], uv[:, 1])
        si.duv_dx = mi.Vector2f(jac[:, 0], jac[:, 1])
        si.duv_dy = mi.Vector2f(jac[:, 2], jac[:, 3])
        return si
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.uv = mi.Point2f(float(uv[i, 0]), float(uv[i, 1]))
    si.duv_dx = mi.Vector2f(float(jac[i, 0]), float(jac[i, 1]))
    si.duv_dy = mi.Vector2f(float(jac[i, 2]), float(jac[i, 3]))
    return si


def evaluate(tex, uv, jac, method: str = "eval") -> np.ndarray:
    """``tex.<method>`` at uv (N, 2), J (N, 4): (N, channels) float64. In
    scalar variants one Python call per lookup."""
    fn = getattr(tex, method)
    if _jit():
        out = np.array(fn(surface_interactions(uv, jac)), dtype=np.float64)
        return out.T if out.ndim == 2 else out[:, None]
    return np.array([np.atleast_1d(np.array(fn(surface_interactions(uv, jac, i)), dtype=np.float64))
                     for i in range(uv.shape[0])])


def footprint_counts(tex, uv, jac) -> np.ndarray:
    """Texels the lookup visited (``footprint_info``'s fourth value), (N,)."""
    if _jit():
        return np.array(tex.footprint_info(surface_interactions(uv, jac))[3], dtype=np.float64)
    return np.array([float(tex.footprint_info(surface_interactions(uv, jac, i))[3])
                     for i in range(uv.shape[0])])


def documented_bound(tex) -> float:
    """Most texels one lookup may visit, from the class docstring: EWA
    ``2 pi (2 m + sqrt(rec) + 1) (2 e m + sqrt(rec) + 1)`` (two levels),
    anisotropic 8 per tap and at most ``max_eccentricity`` taps, trilinear 8,
    bilinear 4, nearest 1."""
    s = tex.settings
    m, e, rec = s["max_minor_texels"], s["max_eccentricity"], s["reconstruction"]
    return {"nearest": 1.0, "bilinear": 4.0, "trilinear": 8.0,
            "anisotropic": 8.0 * math.ceil(e),
            "ewa": 2 * math.pi * (2 * m + math.sqrt(rec) + 1)
            * (2 * e * m + math.sqrt(rec) + 1)}[tex.filter_type]


#: Mitsuba reconstruction filters whose film kernels (``kernel=film``) are tried.
FILM_FILTERS = ("box", "tent", "gaussian", "mitchell", "catmullrom", "lanczos")


def film_overshoot(kernel) -> float:
    """How far a ``kernel=film`` lookup may leave the texels' [min, max], as
    a multiple of max - min: the 2-D kernel's negative mass relative to its
    integral. A lookup is sum w_i T_i / sum w_i, so it exceeds max by at most
    sum_{w_i < 0} |w_i| (max - min) / sum w_i. For the separable kx ky with
    per-axis negative masses nx, ny (``AxisTable.negative_mass``, relative to
    each axis's integral) the negative part is kx+ ky- + kx- ky+, which gives
    nx + ny + 2 nx ny; (1 + nx)(1 + ny) - 1 leaves out one nx ny. The
    tables' blur by the texels' reconstruction only lowers it."""
    nx, ny = (t.negative_mass for t in kernel.tables)
    return nx + ny + 2.0 * nx * ny


def _inflation(tex) -> float:
    """Largest factor by which a level's texels are smaller than on a
    power-of-two pyramid (sizes halve rounded up), over the levels and axes
    that have not shrunk to one texel (those the lookups clamp)."""
    w0, h0 = tex.pyramid.sizes[0]
    rho = 1.0
    for level, (w, h) in enumerate(tex.pyramid.sizes):
        for n, n0 in ((w, w0), (h, h0)):
            if n0 >= 2 ** level:
                rho = max(rho, n * 2 ** level / n0)
    return rho


def film_loop_bound(tex) -> float:
    """Most texels a ``kernel=film`` lookup may visit (the class docstring
    states the same bound). Per level, the kernel's support
    is a parallelogram: the strata box [-rx, rx] x [-ry, ry] mapped by the
    clamped Jacobian J' (singular values s1 <= E s2, E = max_eccentricity x
    the kernel's eccentricity_scale), with r = support + sqrt(6) blur and the blur at most
    sqrt(1/6) / s2 strata, so r <= support + 1 / s2. Its spans hold at most
    area + 2 (ex + ey) + 1 texels, area = 4 rx ry s1 s2 <= 4 E (s2 Sx + 1)
    (s2 Sy + 1) and ex, ey <= E (s2 (Sx + Sy) + 2). The finer level has s2 <
    4 m, the coarser s2 < 2 m (m = max_minor_texels: the level is where half
    of s2, the minor radius of a stratum, covers m texels); texels smaller
    than on a power-of-two pyramid by rho scale s1, s2 by up to rho."""
    kernel = tex.film_kernel
    s = tex.settings
    m, rho = s["max_minor_texels"], _inflation(tex)
    e = s["max_eccentricity"] * kernel.eccentricity_scale
    sx, sy = (t.support for t in kernel.tables)
    total = 0.0
    for s2 in (4.0 * m, 2.0 * m):
        area = 4.0 * rho * rho * e * (s2 * sx + 1.0) * (s2 * sy + 1.0)
        extents = 2.0 * rho * e * (s2 * (sx + sy) + 2.0)
        total += area + 2.0 * extents + 1.0
    return total


def loop_bound(tex) -> float:
    """:func:`documented_bound`, or :func:`film_loop_bound` for an ``ewa``
    texture with a film kernel set."""
    if tex.filter_type == "ewa" and getattr(tex, "film_kernel", None) is not None:
        return film_loop_bound(tex)
    return documented_bound(tex)


def film_texture(data: np.ndarray, name: str, strata: Tuple[int, int] = (1, 1), **kw):
    """An ``ewa`` ``ellipse_bitmap`` of ``data`` (``kw``: more parameters)
    using the film kernel of Mitsuba's ``name`` reconstruction filter for
    ``strata`` = (nx, ny) strata, set as ``ellipse_path`` sets it for a
    render."""
    import mitsuba as mi
    from ..film_kernel import film_kernel
    tex = mi.load_dict(dict(type="ellipse_bitmap", data=mi.TensorXf(data), filter_type="ewa",
                            **kw))
    tex.set_film_kernel(film_kernel(mi.load_dict({"type": name}), *strata))
    return tex


def _twin(tex, data, wrap_mode, **kw):
    """A bilinear ellipse_bitmap on the same texels (the degenerate branch)."""
    import mitsuba as mi
    return mi.load_dict(dict(type="ellipse_bitmap", data=mi.TensorXf(data),
                             filter_type="bilinear", wrap_mode=wrap_mode, **kw))


def check_lookups(tex, data: np.ndarray, uv: np.ndarray, jac: np.ndarray,
                  bilinear=None, method: str = "eval") -> Tuple[List[str], np.ndarray]:
    """Check ``tex`` at (uv, J) against the docstring's promises.

    ``bilinear`` is the same texture with ``filter_type=bilinear`` (the
    branch for undefined footprints); without it that branch is not checked.
    Returns (failure messages, texels visited per lookup)."""
    failures: List[str] = []
    out = evaluate(tex, uv, jac, method)
    counts = footprint_counts(tex, uv, jac)
    channels = data.shape[2]
    flat = data.reshape(-1, channels).astype(np.float64)
    if method == "eval_1" and channels == 3:
        flat = flat @ LUMINANCE[:, None]
    lo, hi = flat.min(0), flat.max(0)
    ft = tex.filter_type

    def fail(what, mask):
        i = int(np.flatnonzero(mask)[0])
        failures.append(f"{ft}/{tex.wrap_mode} {data.shape[1]}x{data.shape[0]}: {what} "
                        f"({int(mask.sum())} of {mask.size}; e.g. uv={uv[i].tolist()}, "
                        f"J={jac[i].tolist()}, value={out[i].tolist()})")

    finite = np.isfinite(out).all(1)
    if not finite.all():
        fail("non-finite value", ~finite)
    # Convex filters: in range, up to float32 rounding of the blend; a film
    # kernel with negative lobes by at most its negative mass times the range.
    tol = 4 * _F32_EPS * np.maximum(np.abs(lo), np.abs(hi))
    kernel = getattr(tex, "film_kernel", None) if ft == "ewa" else None
    if kernel is not None:
        tol = tol + film_overshoot(kernel) * (hi - lo)
    outside = ((out < lo - tol) | (out > hi + tol)).any(1) & finite
    if outside.any():
        fail(f"value outside the texels' range [{lo.tolist()}, {hi.tolist()}]", outside)
    if np.all(lo == hi):
        off = (out != lo).any(1) & finite
        if off.any():
            fail(f"constant texture {lo.tolist()} not reproduced exactly", off)
    bound = loop_bound(tex)
    over = ~(counts <= bound)
    if over.any():
        fail(f"{counts.max():g} texels visited > documented bound {bound:.0f}", over)

    # Degenerate branches (docstring): mean for non-finite uv; for the
    # footprint filters bilinear for NaN/zero J, mean for infinite J.
    uv_bad = ~np.isfinite(uv).all(1)
    mean = tex.pyramid.mean()
    if method == "eval_1" and channels == 3:
        mean = np.array([evaluate(tex, np.full((1, 2), np.nan, np.float32),
                                  np.zeros((1, 4), np.float32), method)[0, 0]])
    if uv_bad.any():
        wrong = uv_bad & (out != mean).any(1)
        if wrong.any():
            fail("NaN/inf uv did not give the texture's mean", wrong)
    if ft in ("trilinear", "anisotropic", "ewa"):
        j_nan = np.isnan(jac).any(1)
        j_inf = ~j_nan & np.isinf(jac).any(1)
        j_zero = (jac == 0).all(1)
        wrong = ~uv_bad & j_inf & (out != mean).any(1)
        if wrong.any():
            fail("infinite Jacobian did not give the texture's mean", wrong)
        # Finite entries from 1e36 on: a footprint beyond any pyramid's top
        # level (even after a 1e-3 to_uv and the eccentricity clamp), whose
        # float32 arithmetic may overflow: the mean as well.
        j_far = ~j_nan & ~j_inf & (np.abs(jac) >= 1e36).any(1)
        wrong = ~uv_bad & j_far & (out != mean).any(1)
        if wrong.any():
            fail("near-overflow Jacobian did not give the texture's mean", wrong)
        if bilinear is not None:
            sel = ~uv_bad & (j_nan | j_zero)
            if sel.any():
                ref = evaluate(bilinear, uv[sel], jac[sel], method)
                wrong = np.zeros_like(sel)
                wrong[sel] = (out[sel] != ref).any(1)
                if wrong.any():
                    fail("NaN/zero Jacobian did not give the bilinear lookup", wrong)
    return failures, counts


# ------------------------------------------------------------------ run
def _load_errors(data) -> List[str]:
    """Bad parameters and NaN texels must fail at load, naming the problem."""
    import mitsuba as mi
    failures = []
    cases = [(dict(radius=-1.0), ("radius", "> 0")),
             (dict(max_eccentricity=0.5), ("max_eccentricity", ">= 1")),
             (dict(max_minor_texels=0.0), ("max_minor_texels", "> 0")),
             (dict(alpha=math.nan), ("alpha", "finite")),
             (dict(reconstruction=math.nan), ("reconstruction", "finite")),
             (dict(filter_type="cubic"), ("filter_type", "ewa")),
             (dict(filename="/nonexistent/x.exr"), ("filename", "No such file or directory"))]
    for kw, words in cases:
        d = dict(type="ellipse_bitmap", **kw)
        if "filename" not in kw:
            d["data"] = mi.TensorXf(data)
        try:
            mi.load_dict(d)
            failures.append(f"load with {kw} did not fail")
        except Exception as e:                      # noqa: BLE001 - we inspect it
            if not all(w in str(e) for w in words):
                failures.append(f"load with {kw}: message {str(e)!r} lacks {words}")
    bad = np.array(data, np.float32)
    bad.flat[0] = np.nan
    try:
        mi.load_dict(dict(type="ellipse_bitmap", data=mi.TensorXf(bad)))
        failures.append("a NaN texel was not rejected at load")
    except Exception as e:                          # noqa: BLE001
        if "NaN" not in str(e):
            failures.append(f"NaN texel: message {str(e)!r} does not name NaN")
    return failures


_FILM_STRATA = ((1, 1), (2, 1), (2, 2), (4, 2), (3, 3))


def run(lookups: int = 24000, seed: int = 0, variant: Optional[str] = None,
        filters: Sequence[str] = FILTERS, textures: Optional[Sequence[str]] = None,
        film_filters: Sequence[str] = FILM_FILTERS) -> Dict[str, object]:
    """Run the self-test; returns a summary dict.

    ``lookups`` is spread over every (texture, filter) pair, cycling through
    the wrap modes, plus one ``kernel=film`` configuration per texture
    (cycling through ``film_filters`` and strata). Keys: ``variant``,
    ``cases`` (lookups tried), ``configurations``, ``failures`` (count),
    ``failure_messages`` (first 20), ``worst_loop`` / ``mean_loop`` (texels
    visited by EWA lookups that ran the loop: worst and mean), ``loop_bound``
    (documented EWA bound at the default settings), ``film_worst_loop`` and
    ``film_loop_bound`` (the film kernels': worst count, largest
    :func:`film_loop_bound` of the configurations), ``seconds``."""
    import mitsuba as mi
    import mi_ellipse

    if variant is not None:
        mi.set_variant(variant)
    elif mi.variant() is None:
        mi.set_variant("llvm_ad_rgb")
    mi_ellipse.register()
    t0 = time.time()
    rng = np.random.default_rng(seed)
    names = list(textures) if textures is not None else list(TEXTURES)
    per = max(16, lookups // max(1, len(names) * len(filters)))
    failures: List[str] = []
    ewa_counts: List[np.ndarray] = []
    film_worst, film_bound = 0.0, 0.0
    cases = configs = 0
    bound = None
    for ti, name in enumerate(names):
        data = TEXTURES[name](rng)
        method = "eval" if data.shape[2] == 3 else "eval_1"
        runs = [(ft, None) for ft in filters]
        if film_filters:
            runs.append(("ewa", (film_filters[ti % len(film_filters)],
                                 _FILM_STRATA[ti % len(_FILM_STRATA)])))
        for fi, (ft, film) in enumerate(runs):
            wrap = WRAPS[(ti + fi) % len(WRAPS)]
            if film is None:
                tex = mi.load_dict(dict(type="ellipse_bitmap", data=mi.TensorXf(data),
                                        filter_type=ft, wrap_mode=wrap))
            else:
                tex = film_texture(data, film[0], film[1], wrap_mode=wrap)
            twin = _twin(tex, data, wrap) if ft in ("trilinear", "anisotropic", "ewa") else None
            uv, jac = adversarial_lookups(rng, per, data.shape[1], data.shape[0])
            f, counts = check_lookups(tex, data, uv, jac, twin, method)
            failures += f
            cases += per
            configs += 1
            if film is not None:
                film_worst = max(film_worst, float(counts.max()))
                film_bound = max(film_bound, film_loop_bound(tex))
            elif ft == "ewa":
                bound = documented_bound(tex)
                ewa_counts.append(counts[counts > 4])    # 4 = bilinear, 1 = mean
    failures += _load_errors(TEXTURES["3x5"](rng))
    loops = np.concatenate(ewa_counts) if ewa_counts else np.zeros(0)
    return {
        "variant": mi.variant(),
        "cases": cases,
        "configurations": configs,
        "failures": len(failures),
        "failure_messages": failures[:20],
        "worst_loop": float(loops.max()) if loops.size else 0.0,
        "mean_loop": float(loops.mean()) if loops.size else 0.0,
        "loop_bound": float(bound) if bound is not None else None,
        "film_worst_loop": film_worst,
        "film_loop_bound": film_bound,
        "seconds": round(time.time() - t0, 2),
    }


def _format(summary: Dict[str, object]) -> str:
    lines = [f"mi-ellipse selftest ({summary['variant']}): {summary['cases']} lookups in "
             f"{summary['configurations']} texture/filter configurations, "
             f"{summary['failures']} failures, {summary['seconds']} s",
             f"  EWA loop: worst {summary['worst_loop']:.0f} texels, mean "
             f"{summary['mean_loop']:.1f} (documented bound {summary['loop_bound']:.0f})",
             f"  film kernels: worst {summary['film_worst_loop']:.0f} texels (derived bound "
             f"{summary['film_loop_bound']:.0f})"]
    lines += [f"  FAIL {m}" for m in summary["failure_messages"]]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mi-ellipse selftest", description=__doc__.split("\n\n")[0])
    p.add_argument("--lookups", type=int, default=24000,
                   help="randomised lookups in all (default: 24000; scalar variants: use few)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variant", default=None, help="Mitsuba variant (default: llvm_ad_rgb)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Print the self-test summary; exit status 1 if anything failed."""
    args = build_parser().parse_args(argv)
    summary = run(lookups=args.lookups, seed=args.seed, variant=args.variant)
    print(json.dumps(summary, indent=2) if args.json else _format(summary))
    return 1 if summary["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
