"""Film-matched footprint kernels: the per-sample texture kernel that makes a
film's own accumulation converge to its reference.

A film with reconstruction filter ``f`` turns samples at positions ``s`` into
pixels ``P(p) = sum_s f(s - p) L(s) / sum_s f(s - p)``; the converged image is
``(f * L)(p) / int f``. When every sample of a render lies on one lattice (the
centres of ``n`` strata per pixel and axis, as ``ellipse_path`` places them),
a texture looked up with a kernel ``k`` gives ``L(s) = (k * T)(s)``, and the
pixel becomes the texture against ``sum_j f(s_j) k(y - s_j)``. That equals
the film's own ``f`` (up to its constant weight sum) for every texture when,
per axis,

    K(w) D(w) = C F(w),   D(w) = sum_j f(s_j) exp(-i w s_j),   C = D(0) / F(0),

``F``, ``K`` the Fourier transforms of ``f``, ``k``, and ``D`` that of the
filter sampled on the lattice. For a box film (each sample lands in its own
pixel only) the solution is the stratum's box; for the tent at one sample per
pixel it is the tent itself; for Mitsuba's default ``gaussian`` it is a
cardinal-like kernel (about 1 in the passband, 0.5 at the pixel Nyquist rate,
zero near one pixel, small negative lobes beyond).

:func:`lattice_kernel` solves this numerically from any filter's ``eval``:
the least-squares kernel (piecewise linear on TABLE_STEPS nodes a stratum,
lightly smoothed, its second moment held to that of C F / D: the film's
response to smooth textures exact) of the splat identity on a fine grid of y, among supports
of 1/2 to MAX_SUPPORT strata the shortest whose identity holds to
:data:`IDENTITY_TOLERANCE` (an FFT of K = C F / D was tried first: for even
``n`` D vanishes at the lattice's Nyquist rate, and the regularised kernels
missed the identity by 5-25%). :class:`AxisTable`
tabulates it in *stratum units* (the integrator scales the uv partials by the
stratum size) for a range of blurs by a triangle: a texel's weight is the kernel
blurred by the texel's own reconstruction (its tent, or its box extent on
coarser levels) projected onto the screen axis, so that a box kernel's edge
is integrated over each texel instead of point-sampled.

Pure numpy: the tables are built once per (filter, strata), LOOKUP_STEPS
samples a stratum, and uploaded by :mod:`mi_ellipse.filters`.
"""
from __future__ import annotations

import math
from typing import Callable, Tuple

import numpy as np

#: Resolution of the kernel's solve, in nodes per stratum (the kernel is
#: piecewise linear between them).
TABLE_STEPS = 64
#: Resolution of the lookup tables, in samples per stratum: the lookups read
#: the nearest sample, one gather a texel and axis instead of two for a
#: linear interpolation (measured at 1024x768, 1 spp, plane, gaussian film:
#: the render 392 -> 308 ms; at 64 samples per stratum the nearest sample
#: left the 1-spp render 2.2e-3 off the film's closed form, 1.5e-3 with
#: interpolation, tests/test_film_renders.py asks 2e-3).
LOOKUP_STEPS = 256
#: Rows of the blur family: sigma = BLUR_MAX (r / (BLUR_ROWS - 1))^2 strata,
#: fine where a box kernel's edge needs it (small blurs). Up to BLUR_MAX a
#: texel may be larger than the stratum (the blurred kernel then tends to
#: the texel's tent: bilinear interpolation); beyond, lookups magnify.
#: A lookup reads the row nearest to its blur: with 33 rows (13-20% apart
#: in sigma where texels are about a stratum wide) that was the main error
#: there. Level-0 oracle, 2 x 2 strata, texels 1-4 strata wide along the
#: screen axes, median / max (gaussian film): 9.2e-3 / 3.2e-2 with 33 rows,
#: 2.7e-3 / 9.5e-3 with 129 (tests/test_film_kernel.py::test13).
#: mi-ellipse bench, gaussian film, texture-only RMSE, 33 -> 129 rows, every
#: spp 1-64 lower on every scene: 1 spp zone plate 0.00297 -> 0.00213,
#: mirror 0.00330 -> 0.00297, plane 0.00547 -> 0.00517, tunnel 0.00432 ->
#: 0.00412; 2-32 spp 3-58% lower; box film unchanged (closed form). At
#: 1024x768 (tunnel, gaussian film, interleaved in one process) 129 rows
#: took 0.96x the time of 33 (65: 0.93x, but 3.2e-3 / 1.8e-2 on the oracle);
#: each kernel's packed table is 12.7 MB (3.2 MB with 33).
BLUR_ROWS = 129
BLUR_MAX = 4.0
#: The level of a kernel without a box's edge (every film but ``box``) is
#: chosen for this many texels on a stratum's minor radius per
#: ``max_minor_texels``: such a kernel passes little above the pixel's
#: Nyquist rate (the gaussian film's 1-spp kernel: 0.08 at 0.75 cycles per
#: pixel) and needs fewer texels. Measured (``mi-ellipse bench``, gaussian
#: film, 1 spp, texture-only RMSE, 1 / 0.7 / 0.5): plane 0.0055 / 0.0055 /
#: 0.0057, zone plate 0.0030 / 0.0030 / 0.0063, tunnel 0.0038 / 0.0044 /
#: 0.0052, mirror 0.0031 / 0.0034 / 0.0043, for 0.6x (0.7) and 0.4x (0.5)
#: the time at 256x192; 2 to 4 spp changed by at most 3e-4.
SMOOTH_LEVEL_TEXELS = 0.7
#: A blurred row's reach (AxisTable.reach, where the loop's support ends):
#: where the row, and its derivative times the row's blur (the covariance
#: term's scale), fall below this fraction of the row's largest magnitude,
#: short of the triangle's edge support + sqrt(6) sigma. Measured
#: (mi-ellipse bench at 1-4 spp; 1024x768, gaussian film, against path +
#: bitmap): 1e-3 left every RMSE unchanged to 1e-4 and took the plane 1.65x
#: -> 1.62x, the tunnel 2.53x -> 2.47x, the mirror 2.00x -> 1.92x; 3e-3
#: gave 1.53x / 2.22x / 1.82x but raised the zone plate's, the tunnel's and
#: the mirror's texture-only RMSE by 5-10% (0.0030 -> 0.0033, 0.0044 ->
#: 0.0046, 0.0033 -> 0.0035); 1e-2 2.19x on the tunnel for +23% on the
#: zone plate.
REACH_TOLERANCE = 1e-3
#: The loop's support is the square of the two axes' reaches less its
#: corners, |s_x / r_x +- s_y / r_y| <= FilmKernel.corner, the smallest
#: corner (1 to 2, in steps of 1/20) that leaves out at most this fraction
#: of the unblurred kernel's absolute mass (blurred rows leave out less).
#: Both axes' kernels are in their tails there. The gaussian film's corner
#: at 1 spp is 1.25 (1e-3: 1.4, 18% of the square's area; 2e-3: 1.3; 5e-3:
#: 1.2); lanczos 1.35, mitchell 1.45, tent 1.65. Measured, 1e-3 against no
#: cut: every bench RMSE within +-1.3%, the tunnel (1024x768, gaussian film,
#: interleaved in one process) 5% faster; 3e-3 against 1e-3: every
#: texture-only RMSE within +-2% (1-64 spp, gaussian film), 4.4% faster.
#: The box keeps its square (its corners weigh fully).
CORNER_TOLERANCE = 3e-3


def blur_row(sigma):
    """The row of the blur family nearest to ``sigma`` (float, numpy or
    Dr.Jit; not clamped)."""
    return (sigma * (1.0 / BLUR_MAX)) ** 0.5 * (BLUR_ROWS - 1)
#: Relative RMS error of the splat identity (sum_j f(s_j) k(y - s_j) against
#: C f(y), over y) that is good enough: the shortest kernel under it is used.
#: Measured on plane.xml, gaussian film, 1 spp (against the 4096-spp
#: reference): 1e-2 chooses a support of 2.5 px (RMSE 0.0094), 2e-2 one of 2 px
#: (RMSE 0.0101, 7% more, 36% fewer texels a lookup) which leaves an affine
#: render 3e-3 off the film's closed form (tests/test_film_renders.py asks
#: 2e-3): accuracy first.
IDENTITY_TOLERANCE = 1e-2
#: The same above FINE_STRATA strata an axis, where a lookup's other errors
#: have fallen below the identity's. The gaussian film's kernel for 8 strata
#: meets 1e-2 at a support of 1 stratum (4.0e-3) and 1e-3 at 1.5 (8.8e-4).
#: Measured (texture-only RMSE, gaussian film, against the bench's 16384-spp
#: references; 32 / 64 spp, 8 x 4 / 8 x 8 strata): tunnel 0.00075 / 0.00102
#: -> 0.00082 / 0.00084 (its 32 -> 64 step had risen by 1.36x), zone plate
#: 0.00035 / 0.00039 -> 0.00040 / 0.00039, mirror 0.00085 / 0.00086 ->
#: 0.00087 / 0.00086, plane 0.00118 / 0.00097 unchanged. Not for 4 strata or
#: fewer: 1e-3 there (the gaussian film's 4 x 4 kernel 1.5 -> 2 strata) took
#: the tunnel's 16 spp 0.00079 -> 0.00111, its 8 spp 0.00107 -> 0.00120.
FINE_IDENTITY_TOLERANCE = 1e-3
FINE_STRATA = 4
#: Longest kernel support (half-width in strata) tried: it bounds the loop.
#: At 3 the gaussian film's kernel for 2 strata an axis stopped at 1.1e-2
#: (its lattice misses the identity at its Nyquist rate; 3.5 gets 9.6e-3),
#: and 4 spp (2 x 2) was worse than 3 (3 x 1) on three bench scenes; at 4
#: (mi-ellipse bench, gaussian film, 4 spp texture-only RMSE) the tunnel went
#: 0.0032 -> 0.0019, the mirror 0.0028 -> 0.0020, the plane 0.0033 ->
#: 0.0027. Filters whose identity no support meets (the tent for even
#: strata) take the longest, so it is not larger.
MAX_SUPPORT = 4.0

_FINE = 64                        # identity test points per stratum
_SMOOTHNESS = 1e-3                # weight of the kernel's curvature penalty


def lattice_offset(n: int) -> float:
    """Offset (in strata) of the stratum-centre lattice from the pixel
    centre: 0 for odd ``n``, 1/2 for even ``n``."""
    return 0.0 if n % 2 else 0.5


def _filter_in_strata(f: Callable[[np.ndarray], np.ndarray], radius: float, n: int):
    """``f`` (pixel units, support ``radius``) as a function of stratum
    units, from one dense tabulation of ``f`` (its ``eval`` is called once)."""
    xs = np.linspace(-radius, radius, 8193)
    fs = np.asarray(f(xs), np.float64)
    if not np.all(np.isfinite(fs)):
        raise ValueError("film kernel: the reconstruction filter's eval() returned "
                         "NaN or infinite values")

    def g(u):
        return np.interp(np.asarray(u, np.float64) / n, xs, fs, left=0.0, right=0.0)
    return g


def _identity_system(g, radius_u: float, c: float, support: float):
    """The splat identity as a linear system in the kernel's node values.

    The kernel is symmetric, piecewise linear on nodes ``i / TABLE_STEPS``
    (``|u| < support``; zero at ``support``); row y of ``A k`` is
    ``sum_j g(s_j) k(y - s_j)`` on a fine grid of y, ``b`` the target
    ``C g(y)`` with ``C = sum_j g(s_j) / int g``. Also returns the second
    moment (strata^2) a unit kernel needs for textures smooth on the
    strata's scale: K = C F / D to second order at w = 0, i.e. the filter's
    own second moment less that of its samples on the lattice (about 0 for
    filters smooth on the lattice, the gaussian from 2 strata an axis on;
    1/6 for the tent at odd strata, whose exact kernel is the stratum's
    tent)."""
    h = 1.0 / TABLE_STEPS
    m = int(round(support / h))
    lattice = np.arange(-math.ceil(radius_u) - 2, math.ceil(radius_u) + 3) + c
    weights = g(lattice)
    lattice, weights = lattice[weights != 0], weights[weights != 0]
    ys = np.arange(-(radius_u + support + 1.0), radius_u + support + 1.0 + 1e-9,
                   1.0 / _FINE)
    A = np.zeros((len(ys), m))
    for sj, wj in zip(lattice, weights):
        t = np.abs(ys - sj) / h
        i = np.floor(t).astype(np.int64)
        frac = t - i
        for idx, wt in ((i, 1.0 - frac), (i + 1, frac)):
            ok = idx < m
            np.add.at(A, (np.nonzero(ok)[0], idx[ok]), wj * wt[ok])
    fine = np.arange(-radius_u - 1.0, radius_u + 1.0, 1.0 / (4 * _FINE))
    g_fine = g(fine)
    C = float(np.sum(weights)) / (float(np.sum(g_fine)) / (4 * _FINE))
    m2 = float(np.sum(g_fine * fine ** 2) / np.sum(g_fine)
               - np.sum(weights * lattice ** 2) / np.sum(weights))
    return A, C * g(ys), m, m2


def _solve(g, radius_u: float, c: float, support: float):
    """Least-squares kernel of half-width ``support`` (strata), its second
    moment held to the one :func:`_identity_system` gives: returns (u, k,
    relative RMS error of the identity)."""
    A, b, m, m2 = _identity_system(g, radius_u, c, support)
    # A light second-difference penalty: where the identity leaves the
    # kernel free (frequencies the lattice cannot see) it stays smooth.
    second = np.zeros((m, m))
    for i in range(m):
        for o, v in ((-1, 1.0), (0, -2.0), (1, 1.0)):
            if abs(i + o) < m:
                second[i, abs(i + o)] += v
    rms_b = np.linalg.norm(b) / math.sqrt(len(b))
    penalty = _SMOOTHNESS * rms_b * math.sqrt(len(b) / m)
    # The second moment, sum k(u) (u^2 - m2) = 0 over the symmetric nodes,
    # as one row weighed far above the identity's: the least-squares kernel
    # alone missed it by up to 0.04 strata^2 (gaussian film, 3 strata: -0.042
    # at 2 strata' support), a blur or sharpening of every texture detail
    # the lattice resolves. Measured (mi-ellipse bench scenes, gaussian
    # film, texture-only RMSE, 1 / 2 / 3 spp): zone plate 0.00212 / 0.00122
    # / 0.00146 -> 0.00166 / 0.00104 / 0.00089, tunnel 0.00408 / 0.00299 /
    # 0.00294 -> 0.00334 / 0.00267 / 0.00237, plane 0.00516 / 0.00290 /
    # 0.00265 -> 0.00498 / 0.00264 / 0.00231, mirror 0.00295 / 0.00213 /
    # 0.00214 -> 0.00252 / 0.00186 / 0.00175; 4-64 spp within +-2%. The
    # supports chosen stay the same.
    h = 1.0 / TABLE_STEPS
    nodes = np.arange(m) * h
    moment = (nodes ** 2 - m2) * np.where(
        np.arange(m) == 0, 1.0, 2.0)
    moment *= 100.0 * np.linalg.norm(b) / np.linalg.norm(moment)
    k = np.linalg.lstsq(np.vstack([A, penalty * second, moment[None, :]]),
                        np.concatenate([b, np.zeros(m), [0.0]]), rcond=None)[0]
    err = float(np.sqrt(np.mean((A @ k - b) ** 2) / np.mean(b ** 2)))
    u = np.arange(-m, m + 1) * h
    k_full = np.concatenate([[0.0], k[:0:-1], k, [0.0]])  # k(+-support) = 0
    return u, k_full / (np.sum(k_full) * h), err


def lattice_kernel(f: Callable[[np.ndarray], np.ndarray], radius: float, n: int,
                   is_box: bool = False) -> Tuple[np.ndarray, np.ndarray, float, float]:
    """The per-sample kernel for the film filter ``f`` (vectorised, pixel
    units, support ``radius`` pixels) and ``n`` strata per pixel along the
    axis: the least-squares solution of the splat identity among kernels of
    half-width 1/2, 1, ..., MAX_SUPPORT strata, the shortest whose error is
    under :data:`IDENTITY_TOLERANCE` (:data:`FINE_IDENTITY_TOLERANCE` above
    :data:`FINE_STRATA` strata; else the longest).

    Returns ``(u, k, support, error)``: ``k`` at the stratum positions ``u``
    (step 1/TABLE_STEPS), unit integral; its half-width in strata; the
    relative RMS error of its splat identity."""
    if n < 1:
        raise ValueError(f"lattice_kernel(): n must be >= 1, got {n}")
    if is_box:
        # The film splats a sample into its own pixel only: the stratum box.
        return _box_kernel()
    g = _filter_in_strata(f, radius, n)
    best = None
    for support in np.arange(0.5, MAX_SUPPORT + 1e-9, 0.5):
        u, k, err = _solve(g, radius * n, lattice_offset(n), float(support))
        best = (u, k, float(support), err)
        if err <= (IDENTITY_TOLERANCE if n <= FINE_STRATA else FINE_IDENTITY_TOLERANCE):
            break
    return best


def _box_kernel():
    h = 1.0 / LOOKUP_STEPS   # on the tables' own grid: its edges stay sharp
    u = np.arange(-LOOKUP_STEPS, LOOKUP_STEPS + 1) * h
    k = np.where(np.abs(u) < 0.5, 1.0, np.where(np.abs(u) == 0.5, 0.5, 0.0))
    return u, k, 0.5, 0.0


def blurred(u: np.ndarray, k: np.ndarray, sigma: float, grid: np.ndarray) -> np.ndarray:
    """``k`` convolved with the unit-area triangle of std ``sigma`` (strata;
    half-width sqrt(6) sigma), evaluated on ``grid``: a texel's bilinear
    tent seen along one screen axis is such a triangle when the axis runs
    along a texel axis, and has its variance otherwise. By numerical
    convolution; for a box the lookups use the closed form instead
    (:meth:`mi_ellipse.filters.Lookups.film_level`)."""
    half = math.sqrt(6.0) * sigma
    h = u[1] - u[0]
    if half > h:
        m = int(math.ceil(half / h))
        x = np.arange(-m, m + 1) * h
        tri = np.maximum(1.0 - np.abs(x) / half, 0.0)
        tri /= tri.sum()
        pad = np.concatenate([np.zeros(m), k, np.zeros(m)])
        kb = np.convolve(pad, tri, mode="same")
        ub = np.concatenate([u[0] - h * np.arange(m, 0, -1), u, u[-1] + h * np.arange(1, m + 1)])
    else:
        kb, ub = k, u
    return np.interp(grid, ub, kb, left=0.0, right=0.0)


class AxisTable:
    """One axis of a film kernel, in stratum units, for the lookups:
    ``values[r, i]`` is the kernel blurred by a Gaussian of std
    ``blurs[r]`` at ``u = -extent + i * step``.

    ``support`` is the unblurred kernel's half-width; a blur of std sigma
    widens it to at most ``support + sqrt(6) sigma``, and ``reach[r]`` is
    where row ``r`` has fallen below REACH_TOLERANCE (the loop's bound)."""

    def __init__(self, u, k, support: float, is_box: bool, error: float):
        self.support = float(support)
        self.error = float(error)
        # Lookups evaluate a box's rows in closed form; for continuous
        # kernels they read the row nearest to their blur.
        self.is_box = bool(is_box)
        self.step = 1.0 / LOOKUP_STEPS
        self.blurs = BLUR_MAX * (np.arange(BLUR_ROWS) / (BLUR_ROWS - 1)) ** 2
        self.extent = math.ceil((support + math.sqrt(6.0) * BLUR_MAX) * LOOKUP_STEPS) / LOOKUP_STEPS
        grid = np.arange(-self.extent, self.extent + 0.5 * self.step, self.step)
        self.size = len(grid)
        # (The sample positions as the lookups index them.)
        self.positions = -self.extent + np.arange(self.size) * self.step
        rows = [blurred(u, k, sigma, grid) for sigma in self.blurs]
        # (Every row ends in zeros, so that a lookup clipped to the table's
        # ends reads 0 outside it: Lookups._kernel_pair needs no mask.)
        for row in rows:
            row[0] = row[-1] = 0.0
        self.values = np.asarray(rows, np.float32)
        # d/du of each row: the first-order term of a texel footprint's
        # screen-space covariance across the two axes (Lookups.film_level).
        # None for the box, whose lookups differentiate its closed form.
        self.derivatives = None if self.is_box else np.gradient(
            np.asarray(rows, np.float64), self.step, axis=1).astype(np.float32)
        if self.derivatives is not None:
            self.derivatives[:, [0, -1]] = 0.0
        # Per row, the half-width beyond which the row and its derivative
        # stay below REACH_TOLERANCE of their largest magnitude: the blurred
        # kernel's tails fall off long before the bound support + sqrt(6)
        # sigma (the triangle's edge), and the loop visits texels out to it.
        self.reach = np.asarray([self._reach(i) for i in range(BLUR_ROWS)], np.float32)
        h = u[1] - u[0]
        # Negative mass relative to the integral: how far a lookup may leave
        # the texels' [min, max] (as a film's own negative lobes do).
        self.negative_mass = float(-np.sum(np.minimum(k, 0.0)) * h / (np.sum(k) * h))

    def _reach(self, r):
        bound = min(self.support + math.sqrt(6.0) * self.blurs[r], self.extent)
        if self.is_box:
            return bound
        big = REACH_TOLERANCE * np.abs(self.values[r]).max()
        # (The derivative enters times the covariance, at most sigma_x
        # sigma_y: sigma |k'| against the kernel's own scale.)
        far = (np.abs(self.values[r]) > big) | (self.blurs[r] * np.abs(self.derivatives[r]) > big)
        return min(float(np.abs(self.positions[far]).max()) + self.step, bound)

    def eval(self, s, sigma=0.0):
        """The blurred kernel at ``s`` (numpy, for tests and oracles)."""
        r = min(int(round(float(blur_row(sigma)))), BLUR_ROWS - 1)
        return np.interp(s, self.positions, self.values[r], left=0.0, right=0.0)


_TABLES: dict = {}   # (filter key, radius, n, is_box) -> AxisTable
_KERNELS: dict = {}  # (filter key, radius, nx, ny, is_box) -> FilmKernel (and its uploads)


def filter_function(rfilter) -> Callable[[np.ndarray], np.ndarray]:
    """A Mitsuba ``rfilter``'s ``eval`` as a vectorised numpy function."""
    import drjit as dr
    import mitsuba as mi

    def f(x):
        x = np.asarray(x, np.float64)
        if dr.is_jit_v(mi.Float):  # one vectorised call
            return np.array(rfilter.eval(mi.Float(x.ravel().astype(np.float32))),
                            np.float64).reshape(x.shape)
        return np.array([float(rfilter.eval(float(v))) for v in x.ravel()]).reshape(x.shape)
    return f


def axis_table(rfilter_eval: Callable[[float], float], radius: float, n: int,
               is_box: bool, key: str) -> AxisTable:
    """:class:`AxisTable` of a filter for ``n`` strata per pixel (cached by
    ``key``, which must identify the filter)."""
    k = (key, float(radius), int(n), bool(is_box))
    if k not in _TABLES:
        u, kern, support, err = lattice_kernel(rfilter_eval, radius, int(n), is_box)
        _TABLES[k] = AxisTable(u, kern, support, is_box, err)
    return _TABLES[k]


def strata(spp: int) -> Tuple[int, int]:
    """``spp = nx * ny`` with ``nx >= ny``, closest to square (a prime p:
    p x 1)."""
    if spp < 1:
        raise ValueError(f"strata(): spp must be >= 1, got {spp}")
    ny = math.isqrt(spp)
    while spp % ny:
        ny -= 1
    return spp // ny, ny


class FilmKernel:
    """The two axes of a film-matched kernel for ``nx`` x ``ny`` strata, as
    the lookups read it: ``tables`` (x, y), their rows as one ``packed``
    table and their reaches as ``reach`` (x rows first in both). ``name``
    says what it came from."""

    def __init__(self, x: AxisTable, y: AxisTable, name: str, strata=(1, 1)):
        self.tables = (x, y)
        self.strata = tuple(int(v) for v in strata)
        # The strata's own aspect (nx / ny >= 1) and what the lookups scale
        # max_eccentricity by: at least the aspect (a 2x1 stratum's footprint
        # is then clamped as the pixel's would be; with the plain clamp 2
        # and 3 spp were 3-4% worse than 1 spp on the plane), and sqrt(spp),
        # the strata's size against the pixel's (with the aspect alone 2x2
        # strata were clamped harder than 3x1 and 4 spp lost to 3 by 10% on
        # the plane's texture-only pixels; measured with both, 1, 2, 3, 4, 8,
        # 16 spp: 0.0109, 0.0062, 0.0052, 0.0043, 0.0042, 0.0039).
        self.aspect = max(self.strata) / min(self.strata)
        self.eccentricity_scale = max(self.aspect, math.sqrt(self.strata[0] * self.strata[1]))
        # Texels on a stratum's minor radius that the level is chosen for,
        # per max_minor_texels: 1 for the box (its edge needs them: at 0.5 the
        # zone plate's 1-spp box-film RMSE went 0.0007 -> 0.0191),
        # SMOOTH_LEVEL_TEXELS for every other film.
        self.is_box = x.is_box and y.is_box
        self.level_texels = 1.0 if self.is_box else SMOOTH_LEVEL_TEXELS
        self.name = name
        self.corner = _corner(x, y)
        # The rows of a continuous kernel as (value, derivative) float32
        # pairs in one 64-bit word each (x rows first, y rows from
        # ``y_offset``): a texel's weight and its covariance term along an
        # axis are one gather instead of two (measured at 1024x768, 1 spp,
        # gaussian film, tunnel: 356 -> 339 ms, path + bitmap 150 ms). The
        # box's lookups use its closed form, not its rows.
        if self.is_box:
            self.packed = np.zeros(0, np.uint64)
        else:
            pairs = [np.stack([t.values, t.derivatives], axis=-1).astype(np.float32)
                     for t in (x, y)]
            self.packed = np.concatenate([p.reshape(-1, 2) for p in pairs]).view(np.uint64).ravel()
        self.y_offset = x.values.size
        # Per blur row, x rows then y rows: where the loop's support ends.
        self.reach = np.concatenate([x.reach, y.reach]).astype(np.float32)
        self._jit_reach = None
        self._jit_packed = None

    def reach_buffer(self, float_type):
        """``reach`` as ``float_type`` (uploaded once per variant)."""
        if self._jit_reach is None or type(self._jit_reach) is not float_type:
            self._jit_reach = float_type(self.reach)
        return self._jit_reach

    def packed_buffer(self, uint64_type):
        """``packed`` as ``uint64_type`` (uploaded once per variant)."""
        if self._jit_packed is None or type(self._jit_packed) is not uint64_type:
            self._jit_packed = uint64_type(self.packed)
        return self._jit_packed

    def jit_arrays(self):
        """The uploaded tables (for dr.freeze, which must find them on a
        plugin of the scene; see ``ellipse_bitmap``). The box's lookups read
        none."""
        import mitsuba as mi
        if self.is_box:
            return ()
        return (self.reach_buffer(mi.Float), self.packed_buffer(mi.UInt64))

    def uploaded(self, float_type, uint64_type) -> bool:
        """Whether the lookups' tables are on the device already (a frozen
        function cannot upload them: Dr.Jit cannot record a copy from host
        memory)."""
        return self.is_box or (type(self._jit_reach) is float_type
                               and type(self._jit_packed) is uint64_type)

    def __repr__(self):
        x, y = self.tables
        return (f"FilmKernel[{self.name}, support={x.support:g} x {y.support:g} strata, "
                f"identity error={max(x.error, y.error):.1e}]")


def _corner(x: AxisTable, y: AxisTable) -> float:
    """The smallest corner c (1 to 2) for which the kernel's unblurred
    product outside |s_x / r_x +- s_y / r_y| <= c holds at most
    CORNER_TOLERANCE of its absolute mass (2: the whole square)."""
    def axis(t):
        inside = np.abs(t.positions) <= t.reach[0]
        return t.values[0][inside].astype(np.float64), t.positions[inside] / t.reach[0]
    (kx, ux), (ky, uy) = axis(x), axis(y)
    mass = np.abs(np.outer(kx, ky))
    diamond = np.abs(ux)[:, None] + np.abs(uy)[None, :]
    total = mass.sum()
    for c in np.arange(1.0, 2.0, 0.05):
        if mass[diamond > c].sum() <= CORNER_TOLERANCE * total:
            return float(round(c, 2))
    return 2.0


def _kernel_key(rfilter, nx, ny):
    return (str(rfilter), float(rfilter.radius()), int(nx), int(ny),
            bool(rfilter.is_box_filter()))


def film_kernel_built(rfilter, nx: int = 1, ny: int = 1) -> bool:
    """Whether :func:`film_kernel` has this kernel already (building one
    evaluates the filter with Dr.Jit and reads it back, which a ``dr.freeze``
    recording cannot do). A box filter needs no build."""
    return bool(rfilter.is_box_filter()) or _kernel_key(rfilter, nx, ny) in _KERNELS


def film_kernel(rfilter, nx: int = 1, ny: int = 1) -> FilmKernel:
    """The :class:`FilmKernel` of a Mitsuba ``rfilter`` (anything with
    ``eval``, ``radius`` and ``is_box_filter``) for ``nx`` x ``ny`` strata."""
    key = str(rfilter)
    is_box = bool(rfilter.is_box_filter())
    # (Cached with its uploaded tables: the integrator asks once a render.)
    k = _kernel_key(rfilter, nx, ny)
    radius = k[1]
    if k not in _KERNELS:
        f = filter_function(rfilter)
        tx = axis_table(f, radius, nx, is_box, key)
        ty = axis_table(f, radius, ny, is_box, key)
        name = key.split("[")[0].strip() or "filter"
        _KERNELS[k] = FilmKernel(tx, ty, f"{name} {nx}x{ny}", (nx, ny))
    return _KERNELS[k]
