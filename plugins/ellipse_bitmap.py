"""The ``ellipse_bitmap`` texture plugin: Mitsuba's ``bitmap`` plus
mip-mapped filters driven by the pixel footprint (trilinear, anisotropic, EWA).
"""
from __future__ import annotations

import copy
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_ellipse import emitter_sampling
from mi_ellipse.ellipse import (ellipse_axes, footprint, known_zero, logical_not, texel_map,
                                uv_partials, with_stand_in)
from mi_ellipse.filters import FILTER_TYPES, WRAP_MODES, Lookups
from mi_ellipse.mipmap_exr import texture_levels
from mi_ellipse.projection import PROJECTIONS, position_partials, project
from mi_ellipse.pyramid import LUMINANCE, Pyramid, load_texels, pack_levels_jit
from mi_ellipse.registry import choice, per_variant

#: ``ewa``'s screen-space kernels: the one the integrator reports for its
#: film (``film``), or mental ray's Gaussian circle (``gaussian``).
KERNELS = ("film", "gaussian")
#: Filters that need ``si.duv_dx`` / ``si.duv_dy`` (integrators check this).
FOOTPRINT_FILTERS = ("trilinear", "anisotropic", "ewa")

# Defaults of the footprint parameters; see the class docstring for why.
DEFAULTS = dict(radius=0.8, max_eccentricity=8.0, max_minor_texels=1.0,
                alpha=2.0, reconstruction=1.0)
#: Filters that keep the GPU convention of a footprint one pixel wide, and
#: their default radius.
GPU_FILTERS = ("trilinear", "anisotropic")
GPU_RADIUS = 0.5
# Legal ranges: (lower bound, lower inclusive?, upper bound).
RANGES = dict(radius=(0.0, False, 1e4), max_eccentricity=(1.0, True, 1e4),
              max_minor_texels=(0.0, False, 1e4), alpha=(1e-3, True, 1e3),
              reconstruction=(0.0, True, 1e4))


def _float(props, key, name, prop_key=None, default=None):
    prop_key = prop_key or key
    value = props.get(prop_key, DEFAULTS[key] if default is None else default)
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: parameter '{prop_key}' must be a number, got {value!r}")
    lo, inclusive, hi = RANGES[key]
    ok = math.isfinite(value) and (value >= lo if inclusive else value > lo) and value <= hi
    if not ok:
        bound = f"{'>=' if inclusive else '>'} {lo:g} and <= {hi:g}"
        raise ValueError(f"{name}: parameter '{prop_key}' = {value} is out of range, "
                         f"it must be finite and {bound}")
    return value


def _to_uv_matrix(props):
    """3x3 affine uv transform from a 4x4 ``to_uv`` (as bitmap's ``extract``)."""
    if "to_uv" not in props:
        return np.eye(3)
    m4 = np.array(props["to_uv"].matrix, dtype=np.float64)
    m = np.array([[m4[0, 0], m4[0, 1], m4[0, 3]],
                  [m4[1, 0], m4[1, 1], m4[1, 3]],
                  [0.0, 0.0, 1.0]])
    if not np.all(np.isfinite(m)):
        raise ValueError("ellipse_bitmap: parameter 'to_uv' contains NaN or infinite values")
    return m


class _LookupCache:
    """The last lookup a texture traced (``EllipseBitmap._lookup``), out of
    sight of Dr.Jit's traversals: its variables are symbolic, and ``dr.freeze``
    evaluates the JIT arrays it finds on a plugin object."""
    __slots__ = ("entry",)

    def __init__(self):
        self.entry = None


def _to_srgb_coefficients(pyr, stored):
    """The pyramid's texels as sRGB-model coefficients, in place."""
    # Mitsuba's spectral bitmap stores sRGB-model coefficients per texel.
    flat = pyr.flat.reshape(-1, 4)
    for i in range(flat.shape[0]):
        c = mi.srgb_model_fetch(mi.ScalarColor3f(*[float(v) for v in flat[i, :3]]))
        flat[i, :3] = [c[0], c[1], c[2]]  # (a view: pyr.flat changes)
    if stored == "float16":
        # (bitmap keeps its coefficients in the stored precision too.)
        flat[:, :3] = flat[:, :3].astype(np.float16).astype(np.float32)


def _define_class():
    """Build the plugin class for the active variant (a Python plugin class is
    bound to the variant active when its ``class`` statement runs)."""

    spectral = mi.is_spectral
    mono = mi.is_monochromatic

    class EllipseBitmap(mi.Texture):
        r"""
        Elliptical projection bitmap texture (:monosp:`ellipse_bitmap`)
        ----------------------------------------------------------------

        .. pluginparameters::

         * - filename
           - |string|
           - Filename of the bitmap to be loaded (any format ``mi.Bitmap`` reads).
             A tiled, mip-mapped OpenEXR (``MIPMAP_LEVELS``, as ``maketx`` or
             ``mi-ellipse maketx`` write) brings its own pyramid levels.
         * - bitmap
           - :monosp:`Bitmap object`
           - Initialize with a Bitmap object instead of a file (Python only).
         * - data
           - |tensor|
           - Tensor of shape (height, width, 1 or 3) of linear values.
             |exposed|, |differentiable|
         * - filter_type
           - |string|
           - ``nearest`` and ``bilinear`` are Mitsuba's ``bitmap`` lookups,
             unfiltered and exact; ``trilinear`` (isotropic mip lookup at the
             level of the major axis), ``anisotropic`` (equal-weight trilinear
             taps along the major axis, as GPUs), ``ewa`` (elliptical weighted
             average, mental ray's elliptical projection filter).
             The last three need the pixel footprint ``si.duv_dx``/``si.duv_dy``
             (an integrator such as ``ellipse_path``). (Default: ``ewa``)
         * - wrap_mode
           - |string|
           - ``repeat``, ``mirror`` or ``clamp``, on every pyramid level. (Default: ``repeat``)
         * - raw
           - |bool|
           - Keep the stored values (no sRGB decoding), e.g. for normal maps.
             (Default: ``false``)
         * - to_uv
           - |transform|
           - Affine transform of the uv parametrisation, applied to ``si.uv``
             and (its linear part) to ``si.duv_dx``/``si.duv_dy``. |exposed|
         * - format
           - |string|
           - ``auto``, ``variant``, ``float16`` or ``uint8``: the precision
             Mitsuba's ``bitmap`` would store; texels are rounded to it so that
             lookups agree with ``bitmap``, then kept as float32. (Default: ``auto``)
         * - accel
           - |bool|
           - Accepted for compatibility with ``bitmap``; lookups are always
             software gathers from one flat buffer. (Default: ``true``)
         * - projection
           - |string|
           - Where uv come from: ``uv`` (the shape's), ``planar``, ``cylinder``
             or ``spherical`` projection of the hit position, with an analytic
             screen->texture Jacobian (see ``mi_ellipse.projection``; uv
             partials from the integrator are only used to rebuild the
             position differentials). (Default: ``uv``)
         * - projection_transform
           - |transform|
           - Places the projection (a ``to_world``-style transform of its
             local frame: plane z=0 with uv = (x, y); cylinder/sphere axis z,
             u the angle around it, v = z or the polar angle / pi).
             (Default: identity)
         * - kernel
           - |string|
           - ``ewa``'s screen-space kernel. ``film``: the kernel the
             integrator reports for its film and sample strata
             (:mod:`mi_ellipse.film_kernel`; ``ellipse_path`` does), with
             which the film's own accumulation converges to the film's
             reference: the stratum's box for a ``box`` film, a cardinal-like
             kernel (negative lobes of ~9% of its mass) for Mitsuba's default
             ``gaussian``, any rfilter through its ``eval``. Where none is
             reported (footprints set by hand, ``jitter=true``, Mitsuba's own
             render loop) it is ``gaussian``: mental ray's circle of
             ``radius`` pixels with ``alpha``, the seed's filter. ``radius``
             and ``alpha`` shape only the Gaussian. Measured
             (``mi-ellipse bench``, 1 spp, each film against its own
             16384-spp reference): on the plane, box film RMSE 0.0136 (film
             kernel) vs 0.0258 (gaussian), gaussian film 0.0092 vs 0.0233;
             bitmap bilinear + ``path`` needs more than 256 spp for the
             first, 115 and 44 for the second. ``film`` has the lower error
             on every bench scene and film, and suits every film (it is the
             film's); ``gaussian`` is mental ray's, and what a user who sets
             footprints by hand gets. (Default: ``film``)
         * - radius
           - |float|
           - Radius in pixels of the circle around the sampling location that
             is projected into texture space. Larger blurs, smaller aliases.
             mental ray's 0.5 fits its own pixel filter; against Mitsuba's box
             pixel (what supersampling converges to) 0.8 gave the lowest error
             on every scene of ``scenes/`` (plane: RMSE 0.026 vs 0.071 at 0.5;
             ``scripts/tune_defaults.py``), so it is ``ewa``'s default.
             ``trilinear``/``anisotropic`` keep the GPU convention, 0.5 (the
             footprint one pixel wide). (Default: 0.8 for ``ewa``, else 0.5)
         * - max_eccentricity
           - |float|
           - Largest major/minor ratio; above it the minor radius is enlarged
             (a coarser level, a bounded cost). Mitsuba 0.6's name
             ``max_anisotropy`` is accepted too. For ``anisotropic`` it is the
             largest number of taps. In [1, 1e4]. 16 lowered the plane's
             error by 6% for 36% more texels; 8 is the knee. (Default: 8)
         * - max_minor_texels
           - |float|
           - Pyramid level selection: level 0 unless the minor radius covers
             more than this many texels there; each level up halves it. The
             two neighbouring levels are blended (the finer one then has a
             minor radius of 1 to 2 times this). 2 lowered the plane's error by
             3% for twice the texels, 0.5 raised it by 18% for half: 1 is the
             knee (pbrt's choice too). With ``kernel=film`` the minor radius
             is half the clamped minor singular value of a stratum's
             Jacobian (a box film's kernel is that half-width); measured at 1
             spp against each film's reference, this halved or third'ed the
             error on the zoneplate and the tunnel (0.0164 -> 0.0069 and
             0.0244 -> 0.0082, box film) against the full stratum width.
             Every film but ``box`` (kernels without its edge) chooses its
             level for 0.7x the texels, and a lookup whose minor axis the
             eccentricity clamp widened by c goes up to a level coarser
             (log2 c): measured at 1024x768, gaussian film, against ``path``
             + ``bitmap``, the plane 2.72x -> 1.65x, the tunnel 3.26x ->
             2.53x, for at most 3e-4 more texture-only RMSE but the tunnel's
             (0.0038 -> 0.0044; ``mi_ellipse.film_kernel.SMOOTH_LEVEL_TEXELS``).
             (Default: 1)
         * - alpha
           - |float|
           - Falloff of the truncated Gaussian weight exp(-alpha q) - exp(-alpha),
             q the normalised squared radius. In [1e-3, 1e3]: below, the two
             exponentials cancel in float32 and every weight is zero.
             (Default: 2, as pbrt and Mitsuba 0.6)
         * - reconstruction
           - |float|
           - Isotropic variance (texel^2) added to the footprint ellipse
             (Heckbert's unified resampling filter, pbrt's "+1"): keeps
             magnified and thin footprints smooth. 0 is the literal filter.
             1 was best of {0.25, 0.5, 1, 1.5, 2, 3} on the plane. (Default: 1)

        The EWA lookup maps the footprint circle through the screen->texture
        Jacobian ``[duv_dx duv_dy]`` to an ellipse, clamps its eccentricity,
        picks the level from the minor radius and averages every texel whose
        centre is inside the ellipse, visiting only the spans of texels inside
        it, along rows or columns, whichever the ellipse is longer in (a thin
        ellipse near the horizon is a few long spans, not many short ones).
        The work per lookup is bounded: at most about
        pi (2 m + sqrt(rec) + 1) (2 e m + sqrt(rec) + 1) texels per level for
        ``max_minor_texels`` m and ``max_eccentricity`` e, two levels blended.

        With ``kernel=film`` a texel's weight is ``kx(s_x) ky(s_y)``, ``s``
        its offset from the sample in screen space (strata; the clamped
        Jacobian's inverse), each axis's kernel blurred by the texel's own
        reconstruction seen along that axis (the tent of the bilinear
        interpolant at level 0, the texel's box on coarser levels, which
        already average their area): a box kernel's edge is integrated over
        the texel, not point-sampled. That reconstruction seen in screen
        space also has a covariance across the two axes (rotated
        footprints), which enters to first order as ``cov kx'(s_x)
        ky'(s_y)``: it took the tunnel's 1-spp error with a box film from
        0.0083 to 0.0047 and the zone plate's texture-only error from 0.0035
        to 0.0007 (``mi-ellipse bench``). The support, a parallelogram of
        half-widths Rx, Ry (the kernel's, plus that blur; Rx = 2.5 + 0.4 for
        the gaussian film at 1 spp, 0.5 + 0.4 for a box; for a table kernel
        only out to where its blurred row has fallen below 1e-3 of its peak,
        ``mi_ellipse.film_kernel.REACH_TOLERANCE``) is visited by spans
        as above; ``max_eccentricity`` is scaled by a = max(nx / ny,
        sqrt(nx ny)) for nx x ny strata (a stratum's footprint is clamped as
        its pixel's would be, and finer strata may be thinner). The two
        levels are blended only within a quarter level of their midpoint,
        one level elsewhere (the finer one would weigh little and cost 4x:
        measured at 1024x768, 1 spp, on the plane, 480 -> 352 ms with the
        gaussian film, 57 -> 49 ms with the box, the bench's RMSE unchanged
        to 1e-4 but the tunnel's box film, 0.0080 -> 0.0084, at a blend
        width of 0.2 level; 0.25 is the default).
        Per level at most about 64 Rx Ry a e m^2 + 8 (Rx + Ry) a e m + 1
        texels: the level's minor singular value
        is below 4 m texels per stratum, the major one below 4 e a m
        (``mi_ellipse.bench.selftest.film_loop_bound``, with the slack of
        non-power-of-two pyramids, is what the stability suite checks).

        Degenerate cases, on purpose: footprints whose major radius is below
        one texel are magnified, a bilinear lookup at level 0. With a film
        kernel: a smooth kernel's lookup is blended into the bilinear one
        where the texels are 2 to 4 strata wide along both screen axes
        (there the bilinear interpolant is the closer to the kernel's
        integral, 1e-3 against 2e-2 at the median for texels 4-10 strata
        wide, turned), 4 to 7 strata for texels whose axes lie along the
        screen's (for which the per-axis kernel is exact); the box's is
        the mean of the bilinear interpolant at the stratum's 5 x 5 Gauss
        points (the box integral of a bilinear patch: 1.4e-5 at the median
        on the oracle for texels 2.4-10 strata wide, where the per-axis
        weights were 2.3e-2 off), from texels 2.4 strata wide if their axes
        lie along the screen's (the closed form is exact for those) and from
        0.7 strata if turned 45 degrees, linear in the turn. A texel longer than
        the kernel's tables along one screen axis only (non-square strata)
        is not magnified: a smooth kernel reads that axis stretched to its
        widest row, the box's closed form takes any length. A Jacobian with
        NaN or all zeros (no footprint, e.g. an integrator that does not fill
        it) also gives the bilinear lookup. An infinite footprint gives the
        texture's mean (the 1x1 top level), and so does a NaN or infinite uv
        (where ``bitmap`` returns NaN), so one bad lookup cannot poison a film.

        The pyramid is built at load in linear space with an exact fractional
        box filter (odd sizes keep every row and column), and rebuilt when
        ``data`` changes through ``mi.traverse``. A mip-mapped EXR's levels
        are used as they are when their sizes are ours (halving rounded up;
        ``mi-ellipse maketx`` writes such files), else the pyramid is built
        with a warning; a file with missing levels is an error. Ready-made
        levels are not differentiable (until ``data`` is set). In spectral variants each
        texel is upsampled with Mitsuba's sRGB model before being weighted,
        as ``bitmap`` does; coarse levels are upsampled from their linear RGB.

        Differentiable (JIT variants): the pyramid is built from ``data`` with
        Dr.Jit gathers and sums (identical to the numpy build, bit for bit),
        so every lookup, filtered ones included, has gradients with respect
        to the level-0 texels, in reverse and forward mode, as in Mitsuba's
        tutorials: ``dr.enable_grad(params['data'])`` (or ``mi.ad.Adam``),
        ``params.update()``, render, ``dr.backward``. The graph from
        ``data`` to the pyramid is consumed by one propagation (Dr.Jit's
        default flags), so call ``params.update()`` before the next one. The
        loops replay once in reverse mode (no stored trajectory; the filters
        are linear in the texels). ``tests/test_differentiable.py`` checks
        gradients against finite differences and the EWA kernel weights.
        Not differentiable: ready-made levels and spectral coefficients
        (``raw=false`` in spectral variants). Gradients with respect to uv or
        the footprint are not tested.

        Textured ``area`` emitters and ``projector``\ s are importance-sampled
        as with ``bitmap`` (``sample_position``, ``pdf_position``,
        ``sample_spectrum``; :mod:`mi_ellipse.emitter_sampling`): the same
        samples give the same positions and pdfs, in proportion to the
        level-0 texels (luminance for RGB) reconstructed as ``nearest`` or,
        for every other filter, ``bilinear``; ``to_uv`` is not applied there,
        as by ``bitmap``. The distribution is built on first use and rebuilt
        with the texels (on the device in JIT variants, also inside
        ``dr.freeze``); as with ``bitmap``, its first build cannot happen
        while ``dr.freeze`` records, so render once before freezing.

        Many textures: a texture's sizes, offsets and ``to_uv`` are opaque
        values (Dr.Jit call data), so every ``ellipse_bitmap`` of a scene
        traces the same code and Dr.Jit merges them into one callable; a
        second lookup at the same interaction in the same basic block (a
        BSDF's ``eval_pdf_sample``) reuses the first. ``dr.freeze`` of
        ``mi.render`` (and of a gradient step with ``ellipse_path``) records
        and replays: the lookups' arrays are attributes of the plugin, and a
        ``data`` change of the same shape rebuilds the pyramid on the device
        (host copies cannot be recorded; the texels' finiteness is then
        checked only outside a frozen function). Measured by ``mi-ellipse
        bench --texture-count`` (README, "Many textures, frozen renders").

        .. tab-set-code::

            .. code-block:: xml

                <texture type="ellipse_bitmap">
                    <string name="filename" value="checker.png"/>
                    <string name="filter_type" value="ewa"/>
                </texture>

            .. code-block:: python

                'type': 'ellipse_bitmap',
                'filename': 'checker.png',
                'filter_type': 'ewa'
        """

        def __init__(self, props):
            mi.Texture.__init__(self, props)
            name = "ellipse_bitmap"
            self.filter_type = choice(props, "filter_type", "ewa", FILTER_TYPES, name)
            self.wrap_mode = choice(props, "wrap_mode", "repeat", WRAP_MODES, name)
            self.raw = bool(props.get("raw", False))
            self.accel = bool(props.get("accel", True))
            if "max_anisotropy" in props and "max_eccentricity" in props:
                raise ValueError(f"{name}: give 'max_eccentricity' or its alias "
                                 f"'max_anisotropy', not both")
            alias = {"max_eccentricity": "max_anisotropy"} if "max_anisotropy" in props else {}
            gpu = self.filter_type in GPU_FILTERS
            self.settings = {k: _float(props, k, name, alias.get(k),
                                       GPU_RADIUS if (k == "radius" and gpu) else None)
                             for k in DEFAULTS}
            self.needs_footprint = self.filter_type in FOOTPRINT_FILTERS
            self.kernel = choice(props, "kernel", "film", KERNELS, name)
            self.film_kernel = None   # set by the integrator for a render (kernel=film)
            self._lookup_cache = _LookupCache()  # the last lookup traced (see _lookup)
            self._jit_kernel = ()      # the film kernel's tables (see set_film_kernel)
            texels, self.source = load_texels(props, name)
            # A mip-mapped EXR's own levels (mi_ellipse.mipmap_exr), else None.
            levels = texture_levels(self.source.path, texels, name,
                                    lambda m: mi.Log(mi.LogLevel.Warn, m), self.source.format) \
                if self.source.path is not None else None
            self.levels_from_file = levels is not None
            self.projection = choice(props, "projection", "uv", PROJECTIONS, name)
            if "projection_transform" in props:
                m = np.array(props["projection_transform"].matrix, dtype=np.float64)
                if not np.all(np.isfinite(m)) or abs(np.linalg.det(m[:3, :3])) < 1e-30:
                    raise ValueError(f"{name}: parameter 'projection_transform' must be a "
                                     f"finite, invertible transform")
            else:
                m = np.eye(4)
            self.projection_matrix = m
            local = mi.ScalarTransform4f(mi.ScalarMatrix4f(np.linalg.inv(m).tolist()))
            self._to_local = mi.Transform4f(local)
            if dr.is_jit_v(mi.Float):
                dr.make_opaque(self._to_local)  # (as _to_uv)
            self.to_uv_matrix = _to_uv_matrix(props)
            self._set_transform(self.to_uv_matrix)
            self._build(texels, levels)

        # ----------------------------------------------------------- set-up
        def _set_transform(self, m):
            self.to_uv = mi.ScalarTransform3f(mi.ScalarMatrix3f(m.tolist()))
            self._to_uv = mi.Transform3f(self.to_uv)
            if dr.is_jit_v(mi.Float):
                # Opaque, as the sizes (see Lookups): one callable for all
                # textures, whatever their transforms.
                dr.make_opaque(self._to_uv)

        def _build(self, texels, levels=None):
            self.texels = texels                      # level 0, linear
            # ``data`` is exposed through traverse. mi.SceneParameters keeps
            # this very object and writes into it: replace its contents,
            # never the object, or later updates would be lost.
            if not hasattr(self, "data"):
                self.data = mi.TensorXf(texels)
            elif levels is not None:
                mi.set_property(self.data, mi.TensorXf(texels))
            self.channels = texels.shape[2]
            self._coefficients = spectral and self.channels == 3 and not self.raw
            if dr.is_jit_v(mi.Float) and levels is None and not self._coefficients:
                # Built with Dr.Jit from ``data`` itself: lookups are
                # differentiable w.r.t. the texels (and the build is faster
                # than numpy's). Coefficients and ready-made levels are not.
                flat = pack_levels_jit(self.data.array, texels.shape[1], texels.shape[0],
                                       self.channels)
                self.pyramid = Pyramid(texels, flat_jit=flat)
            else:
                self.pyramid = Pyramid(texels, levels)
            if self._coefficients:
                _to_srgb_coefficients(self.pyramid, self.source.stored)
            self._mean = None   # (computed on first use: mean() is rarely called)
            self.lookups = Lookups(self.pyramid, self.wrap_mode, None, None)
            # The JIT arrays the lookups read, as attributes of the plugin
            # itself: dr.freeze finds a frozen function's inputs by
            # traversing the plugin objects of the scene, not helper objects.
            self._jit_arrays = self.lookups.jit_arrays()
            self._lookup_cache.entry = None
            self.apply_settings()
            self._texels_changed_for_sampling()

        def apply_settings(self):
            """Make the lookups follow ``self.settings`` (after changing it:
            the pyramid stays as it is)."""
            # reconstruction > 1/2 texel^2: no EWA ellipse can miss every texel centre.
            self.lookups.always_hits = self.settings["reconstruction"] > 0.5
            self.lookups.alpha = self.settings["alpha"]
            # Tunables as opaque JIT values: changing them does not recompile.
            s = self.settings
            if dr.is_jit_v(mi.Float):
                self._params = tuple(dr.opaque(mi.Float, s[k]) for k in DEFAULTS)
            else:
                self._params = tuple(s[k] for k in DEFAULTS)

        def _compute_mean(self, texels):
            if self.channels == 1:
                return float(np.mean(texels, dtype=np.float64))
            return float(np.mean(texels.reshape(-1, 3).astype(np.float64) @ LUMINANCE))

        def set_levels(self, levels):
            """Use ready-made pyramid ``levels`` (list of (h, w, C) arrays,
            level 0 first, sizes halving with rounding up down to 1x1)."""
            levels = [np.asarray(lv, np.float32).reshape(lv.shape[0], lv.shape[1], -1)
                      for lv in levels]
            self._build(levels[0], levels)

        # ---------------------------------------------------------- lookups
        def _lookup(self, si, active, decode, zero, count_texels=False, kind="rgb"):
            """Filtered value of ``decode(texel)`` at ``si``.

            Returns (value, ellipse or None, level, texels touched).

            In JIT variants a lookup is traced for all lanes of the
            surrounding call (``active`` is not applied: Dr.Jit masks a
            callable's loops and gathers by the lanes it is called for), and
            a second lookup at the same ``si`` in the same basic block reuses
            the first one's variables: a BSDF's ``eval_pdf_sample`` (``sample``
            and ``eval_pdf``, with different masks) then traces the filter
            once, not twice, and runs it once. The block is Dr.Jit's scope
            id, which changes where a symbolic loop, conditional or call
            ends: a variable made inside one is never reused after it (one
            made before it may be, inside it: that is valid code)."""
            if not dr.is_jit_v(mi.Float) or not dr.flag(dr.JitFlag.SymbolicScope):
                # (Evaluated lookups are not kept: the texels may change.)
                return self._lookup_traced(si, active, decode, zero, count_texels)
            backend = dr.backend_v(mi.Float)
            # footprint_info (count_texels) is the integrator's, called outside
            # any BSDF's callable with a mask that matters: it keeps its mask.
            mask = mi.Bool(active) if count_texels else mi.Bool(True)
            key = (kind, count_texels, tuple(dr.detail.collect_indices(si)),
                   mask.index if count_texels else None)
            cached = self._lookup_cache.entry
            if cached is not None and cached[0] == key and cached[1] == dr.detail.scope(backend):
                return cached[3]
            result = self._lookup_traced(si, mask, decode, zero, count_texels)
            # (si is kept: its variables stay alive, so their indices are not reused.)
            self._lookup_cache.entry = (key, dr.detail.scope(backend), (si, mask), result)
            return result

        def _lookup_traced(self, si, active, decode, zero, count_texels=False):
            lk = copy.copy(self.lookups)
            lk.decode, lk.zero, lk.count_texels = decode, zero, count_texels
            uv0, duv_dx, duv_dy = self.parametrisation(si)
            uv = self._to_uv @ uv0
            # NaN/inf uv: the texture's mean (documented), never NaN.
            finite = dr.isfinite(uv.x) & dr.isfinite(uv.y)
            uv = dr.select(finite, uv, mi.Point2f(0.5))
            good = active & finite
            bad = active & logical_not(finite)
            ft = self.filter_type
            e, level, count = None, 0.0, 4
            if ft == "nearest":
                value, count = lk.nearest(uv, good), 1
            elif ft == "bilinear" or known_zero(*uv_partials(si)):
                # (A Jacobian known to be zero, as for an emitter sampled in
                # next-event estimation, gives the documented bilinear lookup:
                # the filter is then not even traced.)
                value = lk.bilinear(uv, good)
            elif ft == "ewa" and self.kernel == "film" and self.film_kernel is not None:
                # The film's kernel: the Jacobian in level-0 texels per stratum,
                # undefined (NaN: bilinear) or infinite (the mean) as for EWA.
                a, b, undefined, infinite = texel_map(
                    duv_dx, duv_dy, self._to_uv, lk.w0, lk.h0)
                a = dr.select(undefined, mi.Vector2f(dr.nan),
                              dr.select(infinite, mi.Vector2f(dr.inf), a))
                value, level, count = lk.film(uv, a, b, self.film_kernel, self._params, good)
                if count_texels:  # footprint_info: the map's semi-axes
                    e = ellipse_axes(a, b)
            else:
                e_raw = footprint(duv_dx, duv_dy, self._to_uv, lk.w0, lk.h0, self._params[0])
                e = with_stand_in(e_raw)
                value, level, count = lk.footprint_filter(ft, uv, e, self._params, good)
                e = e_raw  # footprint_info reports the footprint as given
            value = dr.select(bad, lk.coarsest(bad), value)
            return value, e, level, count

        def parametrisation(self, si):
            """(uv, duv_dx, duv_dy): the shape's, or the projection's with
            its analytic Jacobian (mi_ellipse.projection)."""
            duv_dx, duv_dy = uv_partials(si)
            if self.projection == "uv":
                return si.uv, duv_dx, duv_dy
            dp_dx, dp_dy = position_partials(si, duv_dx, duv_dy)
            t = self._to_local
            return project(self.projection, t @ mi.Point3f(si.p),
                           t @ mi.Vector3f(dp_dx), t @ mi.Vector3f(dp_dy))

        def _decode_rgb(self):
            if self.channels == 1:
                return (lambda t: t), (lambda: mi.Float(0.0))
            # Texels are fetched as RGBA packets; only RGB is averaged.
            vec3 = mi.Vector3f if dr.is_jit_v(mi.Float) else dr.scalar.Array3f
            return (lambda t: vec3(t.x, t.y, t.z)), (lambda: vec3(0.0))

        def _value3(self, v):
            if self.channels == 1:
                return mi.Color3f(v)
            return mi.Color3f(v.x, v.y, v.z)

        def eval(self, si, active=True):
            if self._coefficients:
                wav = si.wavelengths
                decode = lambda t: mi.srgb_model_eval(mi.Vector3f(t.x, t.y, t.z), wav)
                zero = lambda: dr.zeros(mi.UnpolarizedSpectrum)
                value = self._lookup(si, active, decode, zero, kind="spectral")[0]
                return value
            value = self._lookup(si, active, *self._decode_rgb())[0]
            if self.channels == 1:
                return mi.UnpolarizedSpectrum(value)
            if mono:
                return mi.UnpolarizedSpectrum(mi.luminance(self._value3(value)))
            return self._value3(value)

        def eval_1(self, si, active=True):
            if self._coefficients:
                raise RuntimeError(
                    "eval_1(): the ellipse_bitmap texture was queried for a monochromatic "
                    "value, but it holds spectral coefficients (raw=false)")
            value = self._lookup(si, active, *self._decode_rgb())[0]
            if self.channels == 1:
                return value
            return mi.luminance(self._value3(value))

        def eval_3(self, si, active=True):
            if self.channels != 3:
                raise RuntimeError(
                    "eval_3(): the ellipse_bitmap texture was queried for an RGB value, "
                    "but it is monochromatic")
            if self._coefficients:
                raise RuntimeError(
                    "eval_3(): the ellipse_bitmap texture was queried for an RGB value, "
                    "but it holds spectral coefficients (raw=false)")
            return self._value3(self._lookup(si, active, *self._decode_rgb())[0])

        def eval_1_grad(self, si, active=True):
            # Gradient of the bilinear interpolant at level 0 (as bitmap);
            # used by bumpmap. Filtered modes use it too (an approximation).
            if self.filter_type == "nearest":
                return mi.Vector2f(0.0)
            lum = (lambda t: t) if self.channels == 1 else (
                lambda t: mi.luminance(mi.Color3f(t.x, t.y, t.z)))
            lk = copy.copy(self.lookups)
            lk.decode, lk.zero = lum, (lambda: mi.Float(0.0))
            uv = self._to_uv @ self.parametrisation(si)[0]
            finite = dr.isfinite(uv.x) & dr.isfinite(uv.y)
            uv = dr.select(finite, uv, mi.Point2f(0.5))
            w, h = lk.w0, lk.h0
            pos = mi.Point2f(dr.fma(uv.x, w, -0.5), dr.fma(uv.y, h, -0.5))
            pos_i = mi.Point2i(dr.floor(pos))
            x0, y0 = mi.Float(pos_i.x), mi.Float(pos_i.y)
            table = lk.level_table(0)
            f = [lk.fetch(x0 + bx, y0 + by, table, active & finite)
                 for bx, by in ((0, 0), (1, 0), (0, 1), (1, 1))]
            w1 = pos - mi.Point2f(pos_i)
            w0 = 1.0 - w1
            gx = dr.fma(w0.y, f[1] - f[0], w1.y * (f[3] - f[2]))
            gy = dr.fma(w0.x, f[2] - f[0], w1.x * (f[3] - f[1]))
            # Python floats: a numpy scalar times a symbolic array fails.
            m00, m01, m10, m11 = (float(v) for v in self.to_uv_matrix[:2, :2].ravel())
            return mi.Vector2f(w * (m00 * gx + m10 * gy), h * (m01 * gx + m11 * gy))

        def set_film_kernel(self, kernel):
            """Use ``kernel`` (a :class:`mi_ellipse.film_kernel.FilmKernel`,
            or None) for ``kernel=film`` lookups: integrators call it for
            the duration of a render, with the kernel of their film and
            strata."""
            self.film_kernel = kernel if self.kernel == "film" else None
            # Its tables on the plugin, for dr.freeze (see _build). Kept when
            # the integrator withdraws the kernel after a render, so that the
            # next frozen call finds them among its inputs.
            k = self.film_kernel
            if k is not None and dr.is_jit_v(mi.Float):
                self._jit_kernel = k.jit_arrays()

        def footprint_info(self, si, active=True):
            """(major radius, minor radius, level, texels touched) of the
            lookup at ``si``, radii in level-0 texels before clamping."""
            value, e, level, count = self._lookup(si, active, *self._decode_rgb(),
                                                  count_texels=True)
            if e is None:
                return mi.Float(0.0), mi.Float(0.0), mi.Float(0.0), mi.Float(count)
            return e.major, e.minor, mi.Float(level), mi.Float(count)

        def mean(self):
            if self._mean is None:
                self._mean = self._compute_mean(self.texels)
            mean = mi.Float(self._mean)
            if dr.is_jit_v(mi.Float) and dr.grad_enabled(self.lookups.buf):
                # The float64 mean's value, the top level's gradient (the
                # same linear function of the texels, up to rounding).
                top = self.lookups.offsets[-1]
                if self.channels == 1:
                    lum = dr.gather(mi.Float, self.lookups.buf, mi.UInt32(top))
                else:
                    t = dr.gather(mi.Vector4f, self.lookups.buf, mi.UInt32(top))
                    lum = mi.luminance(mi.Color3f(t.x, t.y, t.z))
                mean = mean + (lum - dr.detach(lum))
            return mean

        def max(self):
            return mi.Float(float(np.max(self.texels)))

        def resolution(self):
            return mi.ScalarVector2i(self.pyramid.width, self.pyramid.height)

        def is_spatially_varying(self):
            return True

        # ------------------------------------------------ emitter sampling
        # Textured area emitters and projectors sample uv as bitmap does
        # (mi_ellipse.emitter_sampling): level-0 texels, the bilinear
        # reconstruction for every filter but nearest, to_uv not applied.
        def _texels_changed_for_sampling(self):
            """Call when the texels change. As bitmap: the distribution is
            built on first use; once it exists, it is rebuilt here at once
            (in JIT variants on the device, from ``data``: also inside
            dr.freeze)."""
            built = getattr(self, "_emitter_distr", None) is not None
            self._emitter_distr = None
            if built:
                self._emitter_distribution()

        def _emitter_distribution(self):
            # Its JIT arrays as an attribute of the plugin: dr.freeze finds them.
            if self._emitter_distr is None:
                self._emitter_distr = emitter_sampling.distribution_of(self)
            return self._emitter_distr

        def _sampling_args(self):
            return (self._emitter_distribution(), self.pyramid.width, self.pyramid.height,
                    self.filter_type != "nearest", self.wrap_mode)

        def sample_position(self, sample, active=True):
            if not dr.is_jit_v(mi.Float) and not active:
                return mi.Point2f(0.0), mi.Float(0.0)
            return emitter_sampling.sample_position(*self._sampling_args(), sample, active)

        def pdf_position(self, p, active=True):
            if not dr.is_jit_v(mi.Float) and not active:
                return mi.Float(0.0)
            return emitter_sampling.pdf_position(*self._sampling_args(), p, active)

        def sample_spectrum(self, si, sample, active=True):
            if not dr.is_jit_v(mi.Float) and not active:
                return dr.zeros(type(si.wavelengths)), dr.zeros(mi.UnpolarizedSpectrum)
            return emitter_sampling.sample_spectrum(self, si, sample, active)

        def pdf_spectrum(self, si, active=True):
            # Neither bitmap nor Mitsuba's Texture base class implements it.
            raise RuntimeError("pdf_spectrum(): not implemented by ellipse_bitmap "
                               "(as by Mitsuba's bitmap)")

        # ------------------------------------------------------ traversal
        def traverse(self, callback):
            # The exposed objects are updated in place by mi.SceneParameters.
            callback.put("data", self.data, mi.ParamFlags.Differentiable)
            callback.put("to_uv", self.to_uv, mi.ParamFlags.NonDifferentiable)

        def parameters_changed(self, keys=[]):
            if not keys or "to_uv" in keys:
                self.to_uv_matrix = np.array(self.to_uv.matrix, dtype=np.float64)
                self._set_transform(self.to_uv_matrix)
            if (keys and "data" in keys) and self._rebuild_on_device():
                return
            if not keys or "data" in keys:
                data = np.array(self.data.numpy(), dtype=np.float32)
                if data.ndim == 2:
                    data = data[:, :, None]
                if data.ndim != 3 or data.shape[2] not in (1, 3) or min(data.shape[:2]) < 1:
                    raise ValueError(
                        f"parameters_changed(): ellipse_bitmap 'data' must have shape "
                        f"(height, width, 1 or 3), got {tuple(data.shape)}")
                if not np.all(np.isfinite(data)):
                    raise ValueError("parameters_changed(): ellipse_bitmap 'data' "
                                     "contains NaN or infinite values")
                self._build(data)

        def _rebuild_on_device(self, check=True):
            """The pyramid of new ``data`` of the same shape, rebuilt with
            Dr.Jit alone (no copy to or from the host), so that an
            optimisation step can be frozen (``dr.freeze`` cannot record host
            copies). The host copy of the texels and their mean follow on
            first use. Outside a frozen function the texels are checked to be
            finite, as by the full build (``check``; ``ellipse_path``'s
            reverse pass rebuilds texels checked by the update before it).
            Returns False where the full build
            is needed (another shape, scalar variants, ready-made levels,
            spectral coefficients)."""
            if not dr.is_jit_v(mi.Float) or self.levels_from_file or self._coefficients:
                return False
            shape = tuple(self.data.shape)
            shape = shape + (1,) if len(shape) == 2 else shape
            if shape != (self.pyramid.height, self.pyramid.width, self.channels):
                return False
            if check and not dr.flag(dr.JitFlag.FreezingScope) and \
                    not dr.all(dr.isfinite(self.data.array), axis=None):
                raise ValueError("parameters_changed(): ellipse_bitmap 'data' "
                                 "contains NaN or infinite values")
            flat = pack_levels_jit(self.data.array, shape[1], shape[0], self.channels)
            self.pyramid.flat_jit = flat
            self.pyramid._levels, self.pyramid._flat = None, None
            self.lookups.buf = flat
            self.lookups.track_grad = dr.grad_enabled(flat)
            self._jit_arrays = self.lookups.jit_arrays()
            self._lookup_cache.entry = None
            self._texels_host, self._mean = None, None
            self._texels_changed_for_sampling()  # on the device, if it was built
            return True

        @property
        def texels(self):
            """Level 0 as a (H, W, C) float32 numpy array, linear."""
            if self._texels_host is None:
                data = np.array(self.data.numpy(), dtype=np.float32)
                self._texels_host = data[:, :, None] if data.ndim == 2 else data
            return self._texels_host

        @texels.setter
        def texels(self, value):
            self._texels_host = value

        def to_string(self):
            w, h = self.pyramid.width, self.pyramid.height
            s = ", ".join(f"{k}={v:g}" for k, v in self.settings.items())
            return (f"EllipseBitmap[source=\"{self.source}\", resolution={w}x{h}, "
                    f"channels={self.channels}, filter_type={self.filter_type}, "
                    f"wrap_mode={self.wrap_mode}, levels={self.pyramid.level_count}, {s}]")

    return EllipseBitmap


register = per_variant(_define_class, "register_texture", "ellipse_bitmap")


if mi.variant() is not None:
    register()
