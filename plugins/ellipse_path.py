"""The ``ellipse_path`` integrator plugin: Mitsuba's ``path`` that hands the
pixel footprint (``si.duv_dx``/``si.duv_dy``) to textures, and pays for it only
in scenes whose textures ask for it.
"""
from __future__ import annotations

import contextlib
import math

import drjit as dr
import mitsuba as mi

from mi_ellipse.film_kernel import film_kernel, film_kernel_built, strata as strata_of
from mi_ellipse.registry import choice, per_variant

#: Names of the optional footprint AOVs, in the order they are written.
AOV_NAMES = ("footprint_major", "footprint_minor", "footprint_level", "footprint_texels")
DIFFERENTIAL_MODES = ("auto", "on", "off")
ROUGH_MODES = ("none", "glossy", "camera")

# Defaults (the class docstring says why; ``python -m mi_ellipse.bench.integrator_bench``
# measures them).
DEFAULT_OFFSET = 0.3          # mental ray's projection helper, as issue 4 asks
DEFAULT_SPP_EXPONENT = 0.0    # full-pixel footprints at every sample count


def _number(props, key, default, lo, hi):
    value = props.get(key, default)
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"ellipse_path: parameter '{key}' must be a number, got {value!r}")
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"ellipse_path: parameter '{key}' = {value} must be finite and "
                         f"in [{lo:g}, {hi:g}]")
    return value


# ---------------------------------------------------------------------------
#                  Which textures of a scene need footprints
# ---------------------------------------------------------------------------

def _scene_graph(root):
    """Parents of every object reachable from ``root`` through ``traverse()``.

    ``mi.traverse`` keeps one parent per object; a BSDF shared by several
    shapes needs all of them, so we walk the graph ourselves."""
    parents = {root: []}

    class Walk(mi.TraversalCallback):
        def __init__(self, node):
            mi.TraversalCallback.__init__(self)
            self.node = node

        def put(self, name, value, flags, cpptype=None):
            if isinstance(value, mi.Object):
                self.put_object(name, value, flags)

        def put_value(self, name, value, flags, cpptype=None):
            pass

        def put_object(self, name, obj, flags):
            if obj is None:
                return
            seen = obj in parents
            parents.setdefault(obj, []).append(self.node)
            if not seen:
                obj.traverse(Walk(obj))

    root.traverse(Walk(root))
    return parents


class _Held:
    """Attributes out of sight of Dr.Jit's loop-state traversal. The
    integrator is state of its own path loop, and Dr.Jit traverses its
    attributes (a dict, a JIT array) for JIT arrays; a plain Python object
    is passed through as it is."""

    def __init__(self, **objects):
        self.__dict__.update(objects)


def footprint_textures(scene):
    """The textures reachable from a shape's BSDF or emitter that need a pixel
    footprint (attribute ``needs_footprint``), each with the shapes using it.

    Returns a list of ``(texture, [shape, ...])``."""
    return _scene_textures(scene)[0]


def _scene_textures(scene):
    """(:func:`footprint_textures`, the textures that keep a pyramid built
    from ``data``, ``ellipse_bitmap``'s ``_rebuild_on_device``), from one
    walk of the scene graph."""
    parents = _scene_graph(scene)
    pyramids = [n for n in parents if hasattr(n, "_rebuild_on_device")]
    out = []
    for node in parents:
        if not getattr(node, "needs_footprint", False):
            continue
        shapes, todo, seen = [], [node], set()
        while todo:
            n = todo.pop()
            if n in seen:
                continue
            seen.add(n)
            if isinstance(n, mi.Shape):
                shapes.append(n)
            else:
                todo.extend(parents.get(n, []))
        if shapes:
            out.append((node, shapes))
    return out, pyramids


# ---------------------------------------------------------------------------
#                              Differential maths
# ---------------------------------------------------------------------------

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


def _area_jacobian(o, p, n, active):
    """Solid angle to area change of variables at ``p`` (normal ``n``) seen
    from ``o``; its relative gradient carries the motion of path vertices."""
    d = o - p
    dist2 = dr.squared_norm(d)
    cos = dr.abs_dot(d, n) * dr.rsqrt(dist2)
    return dr.select(active, cos * dr.rcp(dist2), 1.0)


def _not(mask):
    """Logical not of a Dr.Jit mask or a Python bool (scalar variants)."""
    return not mask if isinstance(mask, bool) else ~mask


def _mis_weight(pdf_a, pdf_b):
    """Power heuristic, as Mitsuba's ``path``."""
    a2, b2 = dr.square(pdf_a), dr.square(pdf_b)
    w = a2 * dr.rcp(a2 + b2)   # rcp: no ZeroDivisionError in scalar variants
    return dr.detach(dr.select(dr.isfinite(w), w, 0.0))


def _define_class():
    """Build the plugin class for the active variant (a Python plugin class is
    bound to the variant active when its ``class`` statement runs)."""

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

    class EllipsePathIntegrator(mi.SamplingIntegrator):
        r"""
        Path tracer with texture footprints (:monosp:`ellipse_path`)
        -------------------------------------------------------------

        .. pluginparameters::

         * - max_depth
           - |int|
           - Longest path depth in the output image (-1 is :math:`\infty`). A
             value of 1 renders directly visible emitters only, 2 direct
             illumination, and so on. (Default: -1)
         * - rr_depth
           - |int|
           - Path depth at which Russian roulette starts. (Default: 5)
         * - hide_emitters
           - |bool|
           - Hide directly visible emitters. (Default: no, i.e. |false|)
         * - differentials
           - |string|
           - ``auto``: trace ray differentials only if a texture reachable from
             a shape's BSDF or emitter has ``needs_footprint`` (an
             ``ellipse_bitmap`` whose ``filter_type`` is ``trilinear``,
             ``anisotropic`` or ``ewa``); ``on``: always (to measure their cost);
             ``off``: never. (Default: ``auto``)
         * - offset
           - |float|
           - Offset in pixels of the two extra rays of the projection helper
             at primary hits; 0 is the analytic limit. (Default: 0.3)
         * - jitter
           - |bool|
           - Jitter the sample positions inside the pixel. When differentials
             are traced and this is not given: every sample count spp = nx x
             ny (closest to square, nx >= ny: 2 = 2x1, 8 = 4x2, a prime p =
             p x 1) samples the centres of nx x ny strata, each with its
             stratum as footprint (the partials scaled by 1/nx and 1/ny,
             unless ``spp_exponent`` is given), which tile the pixel; 1 spp is
             the pixel centre. The film's kernel for those strata is reported
             to ``kernel=film`` textures. ``true``: jittered (no kernel is
             reported); ``false``: pixel centres. Without differentials
             positions are always jittered, as in ``path``. (Default: unset)
         * - spp_exponent
           - |float|
           - The footprint given to textures is the per-pixel one times
             :math:`\text{spp}^{-\text{spp\_exponent}}`; 0.5 is what Mitsuba's
             C++ render loop does to ray differentials. (Default: 0)
         * - rough
           - |string|
           - Footprints after non-specular bounces: ``none`` (zero partials:
             textures fall back to bilinear), ``camera`` (pbrt-v4's
             approximation: the footprint the point would have if the camera
             saw it directly) or ``glossy`` (``camera`` after glossy bounces,
             ``none`` once a diffuse bounce happened). (Default: ``glossy``)
         * - footprint_aovs
           - |bool|
           - Add the AOVs ``footprint_major``, ``footprint_minor`` (radii in
             texels), ``footprint_level`` and ``footprint_texels`` of the first
             footprint lookup along each path (from the texture's
             ``footprint_info``; zero where there is none). (Default: |false|)

        The estimator is that of Mitsuba's ``path``: emitter sampling and BSDF
        sampling combined by multiple importance sampling (power heuristic),
        Russian roulette from ``rr_depth`` on, throughput and IOR scaling
        alike. What it adds is the pixel footprint: before every BSDF
        evaluation or sample and every emitter evaluation (a textured
        ``area`` light), ``si.duv_dx``/``si.duv_dy`` hold the change of the uv
        coordinates per one-pixel step in x and y, so any texture lookup
        (``eval``, ``eval_1``, ``eval_3``) can filter. Emitter samples drawn by
        next-event estimation have no footprint (they are not seen through a
        pixel) and see zero partials.

        *Primary hits* use mental ray's projection helper: the camera rays
        offset by ``offset`` pixels in x and in y (same time, wavelength and
        aperture sample; for projective cameras the exact rays of the offset
        sample positions, built from the sensor's ray differentials) are
        intersected with the tangent plane of the hit, and the differences
        divided by ``offset``; 0 is the derivative. Where the camera-to-surface
        map is affine (orthographic cameras, or a plane parallel to the image
        plane) the result does not depend on ``offset``; on a tilted plane
        under perspective it is the secant over ``offset`` pixels, which
        differs from the derivative by the factor
        :math:`1/(1 + \text{offset}\,r)`, :math:`r` the relative change of
        depth per pixel (small except near a horizon). 0.3 keeps the secant
        close to the local derivative while staying a finite difference.
        ``offset = 1`` is what ``si.compute_uv_partials`` computes from the
        sensor's ray differentials, but for one detail: Mitsuba starts camera
        rays on the near-clip plane and sets ``o_x = o``, so its offset rays
        miss the lens by ``near_clip`` and its partials are off by about
        ``near_clip / distance``; here the offset rays start at the lens.

        *Specular chains*: through perfect reflection and refraction (any
        BSDF lobe flagged ``DeltaReflection``/``DeltaTransmission``: smooth
        ``conductor``, ``dielectric``, ``thindielectric``, ``plastic``'s
        coating) the differentials are transferred to the hit and
        reflected or refracted with the shading normal and its derivative
        (Igehy 1999), so a texture seen in a mirror or through glass is
        filtered with the footprint of its virtual image. After a rough
        bounce the differentials are dropped; what textures see then is set
        by ``rough``. Measured (``bench_integrator``, section ``rough``): in a
        glossy mirror (roughconductor, alpha 0.03) the camera approximation
        cuts the RMSE at 4 spp from 0.140 (none, the same as bilinear) to
        0.103; after diffuse bounces filtering cannot be seen but costs
        (``camera`` takes 2.5x the time of ``none`` on a Cornell box with
        EWA-textured walls, ``glossy`` 1.01x), hence ``glossy``.

        *Sample count, strata and the film*: spp = nx x ny (the
        factorisation closest to square, nx >= ny: 2 = 2x1, 8 = 4x2, 32 =
        8x4, a prime p = p x 1); sample k goes through the centre of stratum
        (k mod nx, k div nx) and hands textures its stratum as footprint
        (``duv_dx`` / nx, ``duv_dy`` / ny), so that the footprints tile the
        pixel at every sample count. For that lattice the integrator computes
        the per-sample kernel with which the film's own splatting converges
        to the film's reference (:func:`mi_ellipse.film_kernel.film_kernel`
        from ``film.rfilter()``: the stratum's box for ``box``, a
        cardinal-like kernel for ``gaussian``) and reports it, for the
        render, to every ``kernel=film`` texture (``set_film_kernel``).
        Under ``dr.freeze`` a smooth film's kernel must exist before the
        first frozen call (building it evaluates the filter and uploads its
        tables, which a recording cannot do): render once unfrozen with the
        same film and spp; a recording that would build one stops with an
        error saying so. Its path loop is recorded once (Dr.Jit's
        ``OptimizeLoops`` off around it: it records a body a second time to
        drop an unchanged loop variable, and every texture with it).
        Measured (``mi-ellipse bench``, plane, EWA film kernel, RMSE against
        each film's own reference): see the README's table; before, with
        full-pixel footprints at non-square counts, 2, 8 and 32 spp were 2-3x
        worse than 1 spp, and strata with the stratum's box now make a box
        film's render equal the exact pixel integral at every spp
        (``tests/test_film_renders.py``). ``jitter=true`` jitters the
        positions (footprints per pixel times
        :math:`\text{spp}^{-\text{spp\_exponent}}`, no kernel reported:
        textures use their Gaussian); measured on the plane before strata
        (EWA, box reference, ``bench_integrator`` section ``spp``): jittered
        samples 0.137 at 1 spp against 0.066 for the pixel centre, exponent
        0 / 0.25 / 0.5 gave 0.071 / 0.079 / 0.087 at 4 spp, so 0 is its
        default. ``jitter=false`` puts every sample at the pixel centre.
        ``offset`` 0 / 0.3 / 1 gave 0.064 / 0.066 / 0.069 at 1 spp.

        Without footprint-needing textures (``differentials = auto``) the
        integrator renders with Mitsuba's C++ render loop and traces plain
        rays: the same samples, sampler dimensions and cost as ``path``.
        With them, a Python render loop of the same structure generates the
        camera rays (stratum centres, pixel centres or jittered, see
        ``jitter``). The C++ loop
        scales camera-ray differentials by :math:`1/\sqrt{\text{spp}}` before
        calling ``sample()``; ``sample()`` undoes that, so calling it from
        either loop gives the same partials.

        *Differentiable rendering* (AD variants: ``llvm_ad_rgb``,
        ``cuda_ad_rgb``, ...): ``mi.render(scene, params, spp, seed,
        seed_grad)`` followed by ``dr.backward`` (reverse mode) or
        ``dr.forward_to`` (forward mode) works as with Mitsuba's ``prb``:
        path replay backpropagation (Vicini et al. 2021), so the backward
        pass's memory does not grow with ``max_depth``. The primal image is
        ``render()``'s; the gradient pass replays exactly the samples of
        ``render()`` with ``seed_grad`` (strata, footprints, specular chains,
        the ``differentials = auto`` gating, the film kernel reported to
        ``kernel=film`` textures in the primal and the gradient passes), so
        its gradients are those of the image ``mi.render`` returns for that
        seed: finite differences of renders with ``seed = seed_grad`` check
        them. Differentiated, as ``prb``: texels (``data`` of
        ``ellipse_bitmap``, every ``filter_type``, and of ``bitmap``), BSDF
        and emitter values and textures, reached directly, through specular
        chains and by next-event estimation; uv and positions follow shape
        parameters as in ``prb`` (no projective sampling: no visibility
        gradients). **The footprint is detached**: ``si.duv_dx``/``si.duv_dy``
        carry no gradient, so the lookups' derivative with respect to
        geometry ignores how the filter's size and shape change with it (a
        small effect, measured nowhere). Footprint AOVs have no gradient.
        Delta BSDFs are sampled detached (``prb``'s behaviour): a parameter
        whose only influence is through one (a smooth conductor's
        ``specular_reflectance``) is a ``RuntimeError`` naming the cause, as
        is any render whose replay depends on no differentiated parameter,
        never a silent zero gradient. Forward mode runs in Dr.Jit's evaluated
        mode where footprint textures are traced (see ``render_forward``).
        Variants without AD (``scalar_*``) raise in ``render_forward`` /
        ``render_backward``. Measured (``scripts/ad_bench.py``): backward
        peak memory flat in ``max_depth``; time in the README.

        .. warning::
            Polarized variants are not supported.

        .. tab-set-code::

            .. code-block:: xml

                <integrator type="ellipse_path">
                    <integer name="max_depth" value="8"/>
                </integrator>

            .. code-block:: python

                'type': 'ellipse_path',
                'max_depth': 8
        """

        def __init__(self, props):
            mi.SamplingIntegrator.__init__(self, props)
            if mi.is_polarized:
                raise RuntimeError("ellipse_path: polarized variants are not supported; "
                                   "use an rgb, mono or spectral variant.")
            max_depth = int(props.get("max_depth", -1))
            if max_depth < -1:
                raise ValueError('ellipse_path: "max_depth" must be set to -1 (infinite) '
                                 "or a value >= 0")
            self.max_depth = 0xFFFFFFFF if max_depth == -1 else max_depth
            self.rr_depth = int(props.get("rr_depth", 5))
            if self.rr_depth <= 0:
                raise ValueError('ellipse_path: "rr_depth" must be set to a value greater '
                                 "than zero!")
            self.differentials = choice(props, "differentials", "auto", DIFFERENTIAL_MODES, "ellipse_path")
            self.offset = _number(props, "offset", DEFAULT_OFFSET, 0.0, 16.0)
            self.jitter = bool(props["jitter"]) if "jitter" in props else None
            self.spp_exponent_default = "spp_exponent" not in props
            self.spp_exponent = _number(props, "spp_exponent", DEFAULT_SPP_EXPONENT, 0.0, 1.0)
            self.rough = choice(props, "rough", "glossy", ROUGH_MODES, "ellipse_path")
            self.footprint_aovs = bool(props.get("footprint_aovs", False))
            self._near_clip = 0.0  # near-clip distance of the sensor being rendered
            # Held, since the integrator (``self``) is state of the path loop:
            # Dr.Jit traverses it, and its unchanged arrays (the camera axis,
            # the cached textures' buffers) made it trace the body twice.
            self._held = _Held(
                axis=None,  # camera axis of the sensor being rendered
                attached=False,  # a replayed contribution was in the AD graph
                gate={})    # scene id -> (its shapes, footprint textures)

        # ------------------------------------------------------------ set-up
        def aov_names(self):
            return list(AOV_NAMES) if self.footprint_aovs else []

        def footprint_textures(self, scene):
            """Footprint-needing textures of ``scene`` with their shapes
            (cached per scene; see :func:`footprint_textures`)."""
            return self._scene_textures(scene)[0]

        def _scene_textures(self, scene):
            """:func:`_scene_textures`, cached per scene."""
            # Keyed by the scene's shapes, not the scene: holding the scene
            # (which owns this integrator) would be a reference cycle through
            # C++ that keeps every loaded scene, and its emitters in every
            # emitter dispatch, alive. Shapes don't own their scene.
            shapes = tuple(scene.shapes())
            entry = self._held.gate.get(id(scene))
            if (entry is None or len(entry[0]) != len(shapes)
                    or any(a is not b for a, b in zip(entry[0], shapes))):
                entry = (shapes, _scene_textures(scene))
                self._held.gate = {id(scene): entry}  # only the last scene's
            return entry[1]

        def _aov_pairs(self, scene):
            """(texture, shape) for every footprint texture that reports
            ``footprint_info``, once per shape using it."""
            pairs = []
            for tex, shapes in self.footprint_textures(scene):
                if hasattr(tex, "footprint_info"):
                    pairs.extend((tex, shape) for shape in shapes)
            return pairs

        def traces_differentials(self, scene):
            """Whether rendering ``scene`` traces ray differentials."""
            if self.differentials != "auto":
                return self.differentials == "on"
            return len(self.footprint_textures(scene)) > 0

        # ------------------------------------------------------------ render
        def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
            if isinstance(sensor, int):
                sensor = scene.sensors()[sensor]
            if not self.traces_differentials(scene):
                # Plain rays: Mitsuba's own render loop, exactly as for `path`.
                return mi.SamplingIntegrator.render(self, scene, sensor, seed, spp,
                                                    develop, evaluate)
            with dr.suspend_grad():
                return self._render_differentials(scene, sensor, seed, spp,
                                                  develop, evaluate)

        def _sample_layout(self, spp):
            """How samples are placed: ``("strata", (nx, ny))`` (the default:
            the centres of nx x ny strata, each sample's footprint its
            stratum), or ``(True, None)`` jittered / ``(False, None)`` pixel
            centres when ``jitter`` is given."""
            if self.jitter is None:
                return "strata", strata_of(spp)
            return bool(self.jitter), None

        def film_kernel(self, film, spp):
            """The kernel that ``kernel=film`` textures get for a render of
            ``film`` at ``spp`` samples per pixel: the film's rfilter on the
            strata lattice (:func:`mi_ellipse.film_kernel.film_kernel`), or
            None where the samples are on no lattice (``jitter`` given)."""
            layout, grid = self._sample_layout(spp)
            if layout != "strata":
                return None
            return film_kernel(film.rfilter(), *grid)

        def _prepare(self, sensor, seed, spp):
            film = sensor.film()
            sampler = sensor.sampler().clone()
            if spp != 0:
                sampler.set_sample_count(spp)
            spp = sampler.sample_count()
            if dr.is_jit_v(mi.Float):
                sampler.set_samples_per_wavefront(spp)
            film_size = film.crop_size()
            if film.sample_border():
                film_size += 2 * film.rfilter().border_size()
            film.prepare(self.aov_names())
            return film, sampler, spp, film_size

        def _camera_ray(self, sensor, sampler, pixel, jitter, sample=None, spp=1, grid=None):
            """Camera ray (per-pixel differentials) through ``pixel`` + offset
            in the pixel: jittered (``jitter`` True), the centre (False), or
            the centre of stratum ``sample`` of the ``grid`` = (nx, ny)
            strata ("strata"), row by row. Returns (ray, weight, pos)."""
            film = sensor.film()
            if jitter == "strata":
                # Each sample's footprint, its stratum, tiles the pixel.
                nx, ny = grid
                row = mi.UInt32(sample) // nx
                offset_in_pixel = mi.Vector2f(
                    (mi.Float(mi.UInt32(sample) - row * nx) + 0.5) * (1.0 / nx),
                    (mi.Float(row) + 0.5) * (1.0 / ny))
                sampler.next_2d()  # keep the sampler's dimensions as with jitter
            elif jitter:
                offset_in_pixel = sampler.next_2d()
            else:
                offset_in_pixel = mi.Vector2f(0.5)
            pos = pixel + offset_in_pixel
            scale = dr.rcp(mi.ScalarVector2f(film.crop_size()))
            offset = -mi.ScalarVector2f(film.crop_offset()) * scale
            time = sensor.shutter_open()
            if sensor.shutter_open_time() > 0:
                time += sampler.next_1d() * sensor.shutter_open_time()
            wavelength_sample = sampler.next_1d() if mi.is_spectral else mi.Float(0.0)
            aperture = sampler.next_2d() if sensor.needs_aperture_sample() else mi.Point2f(0.5)
            ray, weight = sensor.sample_ray_differential(
                time, wavelength_sample, dr.fma(pos, scale, offset), aperture)
            return ray, weight, pos

        def _render_differentials(self, scene, sensor, seed, spp, develop, evaluate):
            film, sampler, spp, film_size = self._prepare(sensor, seed, spp)
            # Default: the centres of nx x ny strata, each footprint its
            # stratum (see the docstring's measurements).
            jitter, grid = self._sample_layout(spp)
            if (jitter == "strata" and dr.flag(dr.JitFlag.FreezingScope)
                    and self.footprint_textures(scene)):
                # A frozen function can neither build a film kernel (the
                # filter is evaluated and read back) nor upload its tables.
                built = film_kernel_built(film.rfilter(), *grid)
                if not built or not self.film_kernel(film, spp).uploaded(mi.Float, mi.UInt64):
                    raise RuntimeError(
                        f"ellipse_path: dr.freeze is recording a render whose film kernel "
                        f"({str(film.rfilter()).split('[')[0].strip()}, {grid[0]}x{grid[1]} strata) "
                        f"is not built yet, and a frozen function cannot build it. Render "
                        f"the scene once unfrozen with the same film and spp ({spp}) "
                        f"before the first frozen call.")
            kernel = self.film_kernel(film, spp)
            with self._film_kernel_reported(scene, kernel):
                return self._render_layout(scene, sensor, sampler, film, spp, film_size, seed,
                                           jitter, grid, develop, evaluate)

        @contextlib.contextmanager
        def _film_kernel_reported(self, scene, kernel):
            """Report ``kernel`` to the scene's ``kernel=film`` textures for
            the duration of a render (primal and differential passes)."""
            textures = [t for t, _ in self.footprint_textures(scene)
                        if hasattr(t, "set_film_kernel")]
            for t in textures:
                t.set_film_kernel(kernel)
            try:
                yield
            finally:
                for t in textures:
                    t.set_film_kernel(None)
                    # (The lookups it traced are symbolic: let them go.)
                    if hasattr(t, "_lookup_cache"):
                        t._lookup_cache.entry = None

        def _wavefront(self, sampler, film, film_size, spp, seed):
            """Seed ``sampler`` for one wavefront of ``spp`` samples per pixel
            (JIT variants); returns each sample's pixel and index in it."""
            count = dr.prod(film_size) * spp
            if count > 2**32:
                raise RuntimeError(f"render(): {count} samples exceed 2^32; render "
                                   "with fewer samples per pixel or in passes.")
            border = film.rfilter().border_size() if film.sample_border() else 0
            sampler.seed(seed, count)
            sample_idx = dr.arange(mi.UInt32, count)
            idx = sample_idx // dr.opaque(mi.UInt32, spp)
            sample_idx = sample_idx - idx * dr.opaque(mi.UInt32, spp)
            pixel = mi.Vector2i()
            pixel.y = mi.Int32(idx // film_size[0])
            pixel.x = mi.Int32(idx) - pixel.y * film_size[0]
            pixel += mi.Vector2i(film.crop_offset()) - border
            return mi.Vector2f(pixel), sample_idx

        def _render_layout(self, scene, sensor, sampler, film, spp, film_size, seed, jitter,
                           grid, develop, evaluate):
            rfilter = film.rfilter()
            border = rfilter.border_size() if film.sample_border() else 0
            self._set_camera(sensor)
            block = film.create_block()
            if dr.is_jit_v(mi.Float):
                pixel, sample_idx = self._wavefront(sampler, film, film_size, spp, seed)
                block.set_coalesce(block.coalesce() and spp >= 4)
                self._render_wavefront(scene, sensor, sampler, block, film, pixel, jitter,
                                       rfilter, sample_idx, spp, grid)
            else:
                # Scalar variants: one sample at a time (small tests only).
                ox, oy = film.crop_offset()
                for j in range(film_size[1]):
                    for i in range(film_size[0]):
                        sampler.seed(mi.sample_tea_32(int(seed), j * film_size[0] + i)[0])
                        pixel = mi.Vector2f(i + ox - border, j + oy - border)
                        for k in range(spp):
                            self._render_wavefront(scene, sensor, sampler, block, film,
                                                   pixel, jitter, rfilter, k, spp, grid)
                            sampler.advance()
            film.put_block(block)
            if not develop:
                return mi.TensorXf()
            image = film.develop()
            if evaluate:
                dr.eval(image)
            return image

        def _render_wavefront(self, scene, sensor, sampler, block, film, pixel, jitter,
                              rfilter, sample=None, spp=1, grid=None):
            ray, weight, pos = self._camera_ray(sensor, sampler, pixel, jitter, sample, spp, grid)
            L, valid, aovs, _ = self._sample(scene, sampler, ray, mi.Bool(True),
                                             differentials=True, diff_scale=1.0,
                                             strata=grid if jitter == "strata" else None)
            # With a box filter, splat at the pixel (as Mitsuba's AD loop does).
            splat = pixel if rfilter.is_box_filter() else pos
            alpha = dr.select(valid, mi.Float(1.0), mi.Float(0.0))
            self._splat(block, film, splat, L * weight, alpha, aovs, ray.wavelengths)

        @staticmethod
        def _splat(block, film, pos, value, alpha, aovs, wavelengths):
            """Put one wavefront of samples (sample weight 1) into ``block``."""
            if mi.has_flag(film.flags(), mi.FilmFlags.Special):
                values = film.prepare_sample(value, wavelengths, block.channel_count(),
                                             weight=1.0, alpha=alpha)
                block.put(pos, values)
                return
            if mi.is_spectral:
                rgb = mi.spectrum_to_srgb(value, wavelengths)
            elif mi.is_monochromatic:
                rgb = mi.Color3f(value.x)
            else:
                rgb = value
            head = [rgb.x, rgb.y, rgb.z]
            if mi.has_flag(film.flags(), mi.FilmFlags.Alpha):
                head.append(alpha)
            block.put(pos, head + [mi.Float(1.0)] + list(aovs))

        # ------------------------------------------- differentiable rendering
        def render_forward(self, scene, params=None, sensor=0, seed=0, spp=0):
            """Forward-mode derivative of the image (``mi.render`` calls it
            for ``dr.forward_to``): the gradient image, AOVs zero.

            With footprint textures it runs in Dr.Jit's evaluated mode (loops
            and calls as separate kernels): Dr.Jit 1.5 does not
            forward-propagate a texel tangent into a symbolic loop (the EWA
            sum) inside a symbolic call (the BSDF or emitter) -- a zero or an
            "isolate_grad() scope" error. Same values, more memory: forward
            mode is for gradient images of small renders."""
            if not self.traces_differentials(scene):
                return self._render_ad(scene, sensor, seed, spp, dr.ADMode.Forward)
            with dr.scoped_set_flag(dr.JitFlag.SymbolicLoops, False), \
                    dr.scoped_set_flag(dr.JitFlag.SymbolicCalls, False):
                return self._render_ad(scene, sensor, seed, spp, dr.ADMode.Forward)

        def render_backward(self, scene, params, grad_in, sensor=0, seed=0, spp=0):
            """Reverse-mode derivative (``mi.render`` calls it for
            ``dr.backward``): accumulates ``grad_in`` into the gradients of
            the differentiated scene parameters."""
            self._render_ad(scene, sensor, seed, spp, dr.ADMode.Backward, grad_in)

        def _render_ad(self, scene, sensor, seed, spp, mode, grad_in=None, primal_image=False):
            """The differential phases of ``mi.render``: the samples of
            ``render()`` (same camera rays, sampler dimensions and film
            kernel for the same seed), a primal pass for the radiance each
            path replays (skipped at max_depth 1, which needs none), then the
            replay in ``mode``. ``primal_image``: return the image of that
            primal pass instead (for tests: it must be ``render()``'s)."""
            if not dr.is_diff_v(mi.Float):
                raise RuntimeError(
                    f"ellipse_path: variant '{mi.variant()}' has no automatic "
                    "differentiation; render gradients in an AD variant (llvm_ad_rgb, "
                    "cuda_ad_rgb, ...)")
            if isinstance(sensor, int):
                sensor = scene.sensors()[sensor]
            # Texture pyramids rebuilt from their differentiable ``data`` here,
            # in the same pass as their lookups: the graph from the texels to
            # a pyramid built before (by params.update()) is not among a
            # frozen function's inputs (dr.freeze of an optimisation step
            # lost every texel gradient), and one propagation consumes it.
            # (Reverse mode only: in forward mode the texels' tangents were
            # propagated into the pyramid before the render, as Mitsuba's
            # forward-mode recipe asks.)
            if mode == dr.ADMode.Backward:
                for t in self._scene_textures(scene)[1]:
                    if dr.grad_enabled(t.data):
                        t._rebuild_on_device(check=False)
            diff = self.traces_differentials(scene)
            with dr.suspend_grad():
                film, sampler, spp, film_size = self._prepare(sensor, seed, spp)
                rfilter = film.rfilter()
                jitter, grid = self._sample_layout(spp) if diff else (True, None)
                kernel = self.film_kernel(film, spp) if diff else None
                with self._film_kernel_reported(scene, kernel):
                    self._set_camera(sensor)
                    pixel, sample_idx = self._wavefront(sampler, film, film_size, spp, seed)
                    if diff:
                        ray, weight, pos = self._camera_ray(sensor, sampler, pixel, jitter,
                                                            sample_idx, spp, grid)
                    else:
                        ray, weight, pos = self._camera_ray_plain(sensor, sampler, pixel)
                    splat = pixel if rfilter.is_box_filter() else pos
                    kw = dict(differentials=diff, diff_scale=1.0,
                              strata=grid if jitter == "strata" else None)
                    state = None
                    if self.max_depth > 1 or primal_image:
                        L, valid, aovs, state = self._sample(scene, sampler.clone(), ray,
                                                             mi.Bool(True), **kw)
                        if primal_image:
                            block = film.create_block()
                            block.set_coalesce(block.coalesce() and spp >= 4)
                            self._splat(block, film, splat, L * weight,
                                        dr.select(valid, 1.0, 0.0), aovs, ray.wavelengths)
                            film.put_block(block)
                            return film.develop()
                    δL = None
                    if mode == dr.ADMode.Backward:
                        δL = self._adjoint_radiance(film, spp, splat, weight, ray.wavelengths,
                                                    grad_in)
                    self._held.attached = False
                    δ, valid, _, _ = self._sample(scene, sampler, ray, mi.Bool(True), mode=mode,
                                                  δL=δL, state_in=state, **kw)
                    if not self._held.attached:
                        # A silent zero gradient otherwise (prb raises too).
                        raise RuntimeError(
                            "ellipse_path: the path contribution does not depend on any "
                            "parameter being differentiated: enable gradients "
                            "(dr.enable_grad) on a parameter this integrator differentiates "
                            "(texels of ellipse_bitmap / bitmap, BSDF and emitter values; not "
                            "the values of delta BSDFs, which are sampled detached as in "
                            "Mitsuba's prb), then params.update()")
                    if mode == dr.ADMode.Backward:
                        dr.eval()   # the kernels with the gradients' side effects
                        return None
                    block = film.create_block()
                    block.set_coalesce(block.coalesce() and spp >= 4)
                    self._splat(block, film, splat, δ * weight, dr.select(valid, 1.0, 0.0),
                                [mi.Float(0.0)] * len(self.aov_names()), ray.wavelengths)
                    film.put_block(block)
                    return film.develop()

        def _adjoint_radiance(self, film, spp, splat, weight, wavelengths, grad_in):
            """Adjoint radiance per sample: ``grad_in`` back through the
            film's splatting and weight division."""
            with dr.resume_grad():
                L = dr.full(mi.Spectrum, 1.0, dr.width(splat))
                dr.enable_grad(L)
                block = film.create_block()
                block.set_coalesce(block.coalesce() and spp >= 4)
                self._splat(block, film, splat, L * weight, mi.Float(1.0),
                            [mi.Float(0.0)] * len(self.aov_names()), wavelengths)
                film.put_block(block)
                image = film.develop()
                dr.set_grad(image, grad_in)
                dr.enqueue(dr.ADMode.Backward, image)
                dr.traverse(dr.ADMode.Backward)
                δL = dr.grad(L)
            film.clear()
            return δL

        def _camera_ray_plain(self, sensor, sampler, pixel):
            """The camera ray of Mitsuba's C++ render loop (what ``render()``
            uses without differentials): jittered in the pixel, the same
            sampler dimensions in the same order."""
            film = sensor.film()
            pos = pixel + sampler.next_2d()
            aperture = sampler.next_2d() if sensor.needs_aperture_sample() else mi.Point2f(0.5)
            time = mi.Float(sensor.shutter_open())
            if sensor.shutter_open_time() > 0:
                time += sampler.next_1d() * sensor.shutter_open_time()
            wavelength_sample = sampler.next_1d() if mi.is_spectral else mi.Float(0.0)
            scale = dr.rcp(mi.ScalarVector2f(film.crop_size()))
            offset = -mi.ScalarVector2f(film.crop_offset()) * scale
            ray, weight = sensor.sample_ray_differential(
                time, wavelength_sample, dr.fma(pos, scale, offset), aperture)
            return ray, weight, pos

        def _set_camera(self, sensor):
            """Remember the optical axis: the image plane of a projective
            camera is perpendicular to it, which makes its offset rays exact."""
            if isinstance(sensor, mi.ProjectiveCamera):
                self._held.axis = dr.normalize(sensor.world_transform() @ mi.Vector3f(0, 0, 1))
                self._near_clip = float(sensor.near_clip())
            else:
                self._held.axis = None
                self._near_clip = 0.0

        # ------------------------------------------------------------ sample
        def _camera_differentials(self, ray, diff_scale):
            """Per-pixel differentials of a camera ray whose own are scaled
            by 1/diff_scale, directions parametrised on the image plane
            (axis . D = 1): for projective cameras D(x) is then linear in the
            pixel position, so offset rays are the exact camera rays."""
            axis = self._held.axis if self._held.axis is not None else mi.Vector3f(ray.d)
            d_x = dr.fma(ray.d_x - ray.d, diff_scale, ray.d)
            d_y = dr.fma(ray.d_y - ray.d, diff_scale, ray.d)
            k = dr.rcp(dr.dot(axis, ray.d))
            fp = Differentials()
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

        def sample(self, scene, sampler, ray, medium=None, active=True):
            """``SamplingIntegrator.sample``: ``ray`` carries differentials
            scaled by 1/sqrt(spp), as Mitsuba's C++ render loop passes them.
            The camera axis is that of the sensor last rendered (or the
            scene's first sensor)."""
            diff = self.traces_differentials(scene) and bool(ray.has_differentials)
            if diff and self._held.axis is None and len(scene.sensors()) > 0:
                self._set_camera(scene.sensors()[0])
            scale = math.sqrt(sampler.sample_count())
            return self._sample(scene, sampler, ray, mi.Bool(active),
                                differentials=diff, diff_scale=scale)[:3]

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

        def _sample(self, scene, sampler, ray, active, differentials, diff_scale,
                    strata=None, mode=None, δL=None, state_in=None):
            """Radiance along ``ray``; ``differentials``: trace them (a
            Python-level switch), ``diff_scale``: factor that makes the ray's
            differentials per pixel, ``strata``: (nx, ny) when the ray goes
            through the centre of one of nx x ny strata (footprints are then
            the stratum's), else None. ``mode``, ``δL``, ``state_in``: as in
            Mitsuba's ``ADIntegrator.sample`` (None: primal).

            Returns (radiance or its derivative, valid, AOVs, state), the
            state being what the differential phases replay from."""
            if self.max_depth == 0:
                zero = mi.Spectrum(0.0)
                return zero, mi.Bool(False), [mi.Float(0.0)] * len(self.aov_names()), \
                    (zero, mi.Bool(False))
            # Footprint scale per screen axis: the stratum's size (strata =
            # (nx, ny)), else spp^-spp_exponent.
            if differentials and strata is not None and self.spp_exponent_default:
                fp_scale = (1.0 / strata[0], 1.0 / strata[1])
            else:
                scale = float(sampler.sample_count()) ** -self.spp_exponent if differentials else 1.0
                fp_scale = (scale, scale)
            # Dr.Jit records a loop body a second time to drop a loop variable
            # the body leaves unchanged (with OptimizeLoops, also one of the
            # loop's own width: the sampler's PCG32 increment is one), and
            # every texture lookup of the body is traced again with it. Off,
            # the increment stays loop state (one register): each texture is
            # traced once per render, not twice.
            with dr.scoped_set_flag(dr.JitFlag.OptimizeLoops, False):
                return self._sample_loop(scene, sampler, ray, active, differentials,
                                         diff_scale, fp_scale, mode, δL, state_in)

        def _propagate(self, mode, δL, Lo):
            """Path replay: push the adjoint radiance ``δL`` into the scene
            parameters behind ``Lo`` (reverse mode), or return the tangent of
            ``Lo`` (forward mode). Notes whether ``Lo`` was in the AD graph
            (see :meth:`_render_ad`)."""
            self._held.attached = self._held.attached or dr.grad_enabled(Lo)
            # (A vertex may legitimately depend on no parameter, e.g. one loop
            # iteration in evaluated mode: the check is over the whole path.)
            flags = dr.ADFlag.Default | dr.ADFlag.AllowNoGrad
            if mode == dr.ADMode.Backward:
                dr.backward_from(δL * Lo, flags=flags)
                return None
            return dr.forward_to(Lo, flags=flags)

        @dr.syntax
        def _sample_loop(self, scene, sampler, ray_, active, differentials, diff_scale,
                         fp_scale, mode=None, δL=None, state_in=None):
            aov_count = len(self.aov_names())
            # Primal: the image of `render()`. Forward/Backward: path replay
            # (Vicini et al. 2021, as Mitsuba's `prb`): the same samples
            # again, each vertex's contribution re-evaluated with gradients
            # and propagated at once, `result` holding the radiance still to
            # come (the primal minus what is already replayed).
            primal = mode is None or mode == dr.ADMode.Primal
            adjoint = not primal

            # --------------------- Configure loop state ----------------------
            ray = mi.Ray3f(dr.detach(ray_))                       # Current ray
            throughput = mi.Spectrum(1.0)                         # Path throughput weight
            result = mi.Spectrum(0.0 if state_in is None else state_in[0])  # Radiance
            eta = mi.Float(1.0)                                   # IOR scaling of throughput
            depth = mi.UInt32(0)                                  # Depth of current vertex
            active = mi.Bool(active)                              # Active SIMD lanes
            # If hide_emitters is false, the environment emitter is visible
            valid_ray = mi.Bool((not self.hide_emitters) and scene.environment() is not None)
            prev_si = dr.zeros(mi.Interaction3f)                  # Previous vertex
            prev_bsdf_pdf = mi.Float(1.0)                         # BSDF pdf at prev. vertex
            prev_bsdf_delta = mi.Bool(True)                       # ... was it a Dirac delta?
            bsdf_ctx = mi.BSDFContext()
            # Differential phases only (None in the primal: no loop state).
            δ_out = ray_prev = pi_prev = None
            if dr.hint(adjoint, mode="scalar"):
                δL = mi.Spectrum(δL if δL is not None else 0.0)   # Adjoint radiance
                if state_in is not None:
                    # Lanes whose primal was masked out (alpha 0) have no gradient.
                    δL = dr.select(state_in[1], δL, 0.0)
                δ_out = mi.Spectrum(0.0)                          # Forward-mode tangent
                ray_prev = mi.Ray3f(ray)                          # Previous ray
                pi_prev = dr.zeros(mi.PreliminaryIntersection3f)  # ... and its hit

            # Differentials are a Python-level switch: without them the traced
            # loop is exactly `path`'s.
            diff = bool(differentials)
            jit = dr.is_jit_v(mi.Float)
            rough_camera = diff and self.rough != "none"
            aovs_on = diff and aov_count > 0
            ray_flags = mi.RayFlags.All | mi.RayFlags.dNSdUV if diff else mi.RayFlags.All
            # (The footprint is traced outside any resume_grad: detached.)
            fp = self._camera_differentials(ray_, diff_scale) if diff else None
            if dr.hint(rough_camera, mode="scalar"):
                cam = (mi.Point3f(ray_.o), dr.norm(fp.dD_x) * dr.rcp(fp.scale), dr.norm(fp.dO_x))
            aov = [mi.Float(0.0) for _ in range(aov_count)]       # Footprint AOVs
            aov_done = mi.Bool(False) if aovs_on else None        # ... already written?
            aov_pairs = self._aov_pairs(scene) if aovs_on else []

            # First bounce is coherent
            pi = scene.ray_intersect_preliminary(ray, coherent=True, active=active)

            # ---------------------- Hide area emitters ----------------------
            if dr.hint(self.hide_emitters and (jit or pi.is_valid()), mode="scalar"):
                # Did we hit an area emitter? If so, skip all area emitters along this ray
                skip = pi.is_valid() & (pi.shape.emitter() != None) & active  # noqa: E711
                si_skip = pi.compute_surface_interaction(ray, mi.RayFlags.Minimal, skip)
                pi_after = self.skip_area_emitters(scene, si_skip.spawn_ray(ray.d), True, skip)
                pi = dr.select(skip, pi_after, pi)

            if dr.hint(self.max_depth == 1, mode="scalar"):
                # One vertex, no loop: what the loop below does in its one
                # iteration. (As loop state the path state would be
                # loop-invariant, and Dr.Jit traces such a body twice, the
                # texture lookups with it: ~1 ms per render with EWA.)
                with dr.resume_grad(when=adjoint):
                    si = pi.compute_surface_interaction(ray, ray_flags, active)
                if dr.hint(diff, mode="scalar"):
                    fp_ok = self._footprint_at(si, ray, fp, self.offset, fp_scale,
                                               cam if rough_camera else None)[-1]
                    if dr.hint(aovs_on, mode="scalar"):
                        aov, aov_done = self._footprint_aovs(si, active & fp_ok, aov,
                                                             aov_done, aov_pairs)
                # Directly visible emission (the MIS weight of a first vertex is 1).
                if dr.hint(jit or si.emitter(scene) is not None, mode="scalar"):
                    ds = mi.DirectionSample3f(scene, si=si, ref=prev_si)
                    if dr.hint(primal, mode="scalar"):
                        result = dr.fma(throughput, ds.emitter.eval(si, active), result)
                if dr.hint(jit, mode="scalar"):
                    valid_ray |= (active & si.is_valid() & _not(mi.has_flag(
                        si.bsdf(ray).flags(), mi.BSDFFlags.Null)))
                else:
                    valid_ray |= active & si.is_valid()
                if dr.hint(adjoint, mode="scalar"):
                    # (No primal pass: the mask is known here.)
                    with dr.resume_grad():
                        Lo = throughput * ds.emitter.eval(si, active)
                        δ = self._propagate(mode, dr.select(valid_ray, δL, 0.0), Lo)
                        if dr.hint(mode == dr.ADMode.Forward, mode="scalar"):
                            δ_out = dr.select(valid_ray, δ, 0.0)
            else:
                # (aov_pairs holds textures: as loop state Dr.Jit would traverse
                # their texel buffers, find them unchanged, and trace the whole
                # body a second time to drop them.)
                while dr.hint(active, max_iterations=self.max_depth, label="ellipse_path",
                              exclude=[aov_pairs]):
                    with dr.resume_grad(when=adjoint):
                        # Attached in the differential phases: uv (textures)
                        # and positions follow differentiable shape parameters.
                        si = pi.compute_surface_interaction(ray, ray_flags)
                        if dr.hint(adjoint, mode="scalar"):
                            # wi follows the motion of the previous vertex.
                            prev_diff = pi_prev.compute_surface_interaction(
                                ray_prev, mi.RayFlags.Minimal, depth >= 1)
                            si_d = dr.detach(si)
                            wi = si_d.to_local(dr.normalize(prev_diff.p - si_d.p))
                            si.wi = dr.replace_grad(si.wi, dr.select(depth >= 1, wi, si_d.wi))

                    # ------------------- Pixel footprint at the hit -------------------
                    if dr.hint(diff, mode="scalar"):
                        # Offset rays only at the primary hit; later the derivative.
                        d_in, dp_x, dp_y, duv_x, duv_y, fp_ok = self._footprint_at(
                            si, ray, fp, dr.select(depth == 0, self.offset, 0.0), fp_scale,
                            cam if rough_camera else None)
                        if dr.hint(aovs_on, mode="scalar"):
                            aov, aov_done = self._footprint_aovs(si, active & fp_ok, aov,
                                                                 aov_done, aov_pairs)

                    # ---------------------- Direct emission ----------------------
                    # (In scalar variants only if an emitter was hit: no null calls.)
                    if dr.hint(adjoint, mode="scalar"):
                        Le = mi.Spectrum(0.0)                     # Replayed emission
                        Lr_dir = mi.Spectrum(0.0)                 # ... emitter sample
                    if dr.hint(jit or si.emitter(scene) is not None, mode="scalar"):
                        ds = mi.DirectionSample3f(scene, si=si, ref=prev_si)
                        # (select: scalar variants ignore the mask)
                        em_pdf = dr.select(prev_bsdf_delta, 0.0, scene.pdf_emitter_direction(
                            prev_si, ds, _not(prev_bsdf_delta)))
                        mis_bsdf = _mis_weight(prev_bsdf_pdf, em_pdf)
                        if dr.hint(primal, mode="scalar"):
                            em_val = ds.emitter.eval(si, prev_bsdf_pdf > 0.0)
                            result = dr.fma(throughput, em_val * mis_bsdf, result)
                        else:
                            with dr.resume_grad():
                                Le = throughput * ds.emitter.eval(si, prev_bsdf_pdf > 0.0) * mis_bsdf

                    # Continue tracing the path at this point?
                    active_next = (depth + 1 < self.max_depth) & si.is_valid()

                    # Scalar variants stop here at the end of a path (JIT variants
                    # run the rest masked, as `path` does).
                    if dr.hint(jit or active_next, mode="scalar"):
                        bsdf = si.bsdf(ray)

                        # ---------------------- Emitter sampling ----------------------
                        active_em = active_next & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
                        ds, em_weight = scene.sample_emitter_direction(
                            si, sampler.next_2d(), True, active_em)
                        active_em &= ds.pdf != 0.0
                        if dr.hint(adjoint, mode="scalar"):
                            # The detached sample, its value re-evaluated with
                            # gradients (textured and moving emitters).
                            ds, em_weight = self._attach_emitter_sample(scene, si, ds, em_weight,
                                                                        active_em)
                        with dr.resume_grad(when=adjoint):
                            wo = si.to_local(ds.d)

                        # ------ Evaluate BSDF * cos(theta) and sample direction -------
                        sample_1 = sampler.next_1d()
                        sample_2 = sampler.next_2d()
                        if dr.hint(primal, mode="scalar"):
                            bsdf_val, bsdf_pdf, bsdf_sample, bsdf_weight = bsdf.eval_pdf_sample(
                                bsdf_ctx, si, wo, sample_1, sample_2, active)
                        else:
                            # As `prb`: the sample detached (the same as the
                            # primal's), the value at the emitter sample with
                            # gradients, on its lanes only. One call with
                            # gradients would look the texture up twice with
                            # them (AD lookups run both sides of their
                            # branches) and on every active lane. Measured
                            # (scripts/ad_bench.py's Cornell box, 512^2, 4 spp,
                            # max_depth 2, medians of 5 in one process):
                            # backward 440 -> 388 ms, prb 213 ms.
                            bsdf_sample, bsdf_weight = bsdf.sample(
                                bsdf_ctx, si, sample_1, sample_2, active)
                            with dr.resume_grad():
                                bsdf_val, bsdf_pdf = bsdf.eval_pdf(bsdf_ctx, si, wo, active_em)
                            bsdf_pdf = dr.detach(bsdf_pdf)

                        # --------------- Emitter sampling contribution ----------------
                        mis_em = dr.select(ds.delta, 1.0, _mis_weight(ds.pdf, bsdf_pdf))
                        if dr.hint(primal, mode="scalar"):
                            result = dr.select(active_em,
                                               dr.fma(throughput, bsdf_val * em_weight * mis_em, result),
                                               result)
                        else:
                            with dr.resume_grad():
                                Lr_dir = dr.select(active_em,
                                                   throughput * bsdf_val * em_weight * mis_em, 0.0)
                            result = result - dr.detach(Le) - dr.detach(Lr_dir)

                        # ---------------------- BSDF sampling ----------------------
                        wo_world = si.to_world(bsdf_sample.wo)
                        if dr.hint(adjoint, mode="scalar"):
                            ray_prev, pi_prev = mi.Ray3f(ray), pi   # for the next vertex
                        ray = si.spawn_ray(wo_world)
                        # The ray's time (one value for all lanes) would be
                        # a loop variable the body leaves unchanged, which
                        # Dr.Jit drops by recording the body again (see
                        # _sample). A select makes it a new variable; the
                        # lanes it zeroes stop here.
                        ray.time = dr.select(active_next, ray.time, 0.0)

                        # ----------- Differentials through specular vertices -----------
                        if dr.hint(diff, mode="scalar"):
                            delta = mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Delta)
                            null = mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Null)
                            reflected = mi.has_flag(bsdf_sample.sampled_type,
                                                    mi.BSDFFlags.DeltaReflection)
                            refracted = (mi.has_flag(bsdf_sample.sampled_type,
                                                     mi.BSDFFlags.DeltaTransmission)
                                         & (bsdf_sample.eta != 1.0))
                            dd_in_x = (fp.dD_x - d_in * dr.dot(d_in, fp.dD_x)) * dr.rcp(fp.scale)
                            dd_in_y = (fp.dD_y - d_in * dr.dot(d_in, fp.dD_y)) * dr.rcp(fp.scale)
                            n_sh = si.sh_frame.n
                            dn_x = si.dn_du * duv_x.x + si.dn_dv * duv_x.y
                            dn_y = si.dn_du * duv_y.x + si.dn_dv * duv_y.y
                            eta_rel = dr.rcp(bsdf_sample.eta)
                            fp.dD_x = _scatter_delta(d_in, dd_in_x, n_sh, dn_x, wo_world, eta_rel,
                                                     reflected, refracted)
                            fp.dD_y = _scatter_delta(d_in, dd_in_y, n_sh, dn_y, wo_world, eta_rel,
                                                     reflected, refracted)
                            fp.dO_x, fp.dO_y = dp_x, dp_y
                            fp.scale = mi.Float(1.0)
                            fp.lead = mi.Float(0.0)
                            fp.ok &= delta | null
                            fp.diffuse |= mi.has_flag(bsdf_sample.sampled_type,
                                                      mi.BSDFFlags.Diffuse)

                        # ------ Update loop variables based on current interaction ------
                        throughput *= bsdf_weight
                        eta *= bsdf_sample.eta
                        valid_ray |= (active & si.is_valid()
                                      & _not(mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Null)))

                        # Information about the current vertex needed by the next iteration
                        prev_si = mi.Interaction3f(dr.detach(si))
                        prev_bsdf_pdf = bsdf_sample.pdf
                        prev_bsdf_delta = mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Delta)

                        # -------------------- Stopping criterion ---------------------
                        depth = dr.select(si.is_valid(), depth + 1, depth)
                        throughput_max = dr.max(mi.unpolarized_spectrum(throughput))
                        rr_prob = dr.minimum(throughput_max * dr.square(eta), 0.95)
                        rr_active = depth >= self.rr_depth
                        rr_continue = sampler.next_1d() < rr_prob
                        throughput = dr.select(rr_active, throughput * dr.rcp(dr.detach(rr_prob)),
                                               throughput)
                        active = active_next & (_not(rr_active) | rr_continue) & (throughput_max != 0.0)

                        pi = scene.ray_intersect_preliminary(ray, coherent=False, active=active)

                        # ------------------ Differential phases only ------------------
                        if dr.hint(adjoint, mode="scalar"):
                            Lr_ind = self._reflected_replay(bsdf, bsdf_ctx, si, ray, pi, result,
                                                            active)
                            with dr.resume_grad():
                                δ = self._propagate(mode, δL, Le + Lr_dir + Lr_ind)
                                if dr.hint(mode == dr.ADMode.Forward, mode="scalar"):
                                    δ_out += δ

                    else:
                        if dr.hint(adjoint, mode="scalar"):
                            with dr.resume_grad():
                                δ = self._propagate(mode, δL, Le)
                                if dr.hint(mode == dr.ADMode.Forward, mode="scalar"):
                                    δ_out += δ
                        valid_ray |= active & si.is_valid()
                        active = False

            if dr.hint(adjoint, mode="scalar"):
                return δ_out, valid_ray, [mi.Float(0.0)] * aov_count, (result, valid_ray)
            return dr.select(valid_ray, result, 0.0), valid_ray, aov, (result, valid_ray)

        def _attach_emitter_sample(self, scene, si, ds, em_weight, active_em):
            """The emitter sample of next-event estimation, drawn detached,
            with its weight re-evaluated with gradients (emitter values and
            textures, moving emitters and shading points), as ``prb``."""
            with dr.resume_grad():
                surface = mi.has_flag(ds.emitter.flags(), mi.EmitterFlags.Surface)
                infinite = mi.has_flag(ds.emitter.flags(), mi.EmitterFlags.Infinite)
                varying = mi.has_flag(ds.emitter.flags(), mi.EmitterFlags.SpatiallyVarying)
                textured = active_em & surface & varying
                # Re-intersect a textured area light: its uv follow its motion.
                ray_em = si.spawn_ray_to(ds.p)
                ray_em.o = dr.fma(ray_em.d, ray_em.maxt, ray_em.o)
                ray_em.maxt = dr.largest(ray_em.maxt)
                si_em = scene.ray_intersect(ray_em, textured)
                ds_diff = dr.select(textured, mi.DirectionSample3f(scene, si_em, si),
                                    dr.zeros(mi.DirectionSample3f))
                ds_diff.d = dr.select(textured, ds_diff.d, dr.normalize(ds.p - si.p))
                ds_diff.d = dr.select(infinite, ds.d, ds_diff.d)
                ds = dr.replace_grad(ds, ds_diff)
                J = _area_jacobian(si.p, dr.detach(ds.p), dr.detach(ds.n), active_em & surface)
                value = scene.eval_emitter_direction(si, ds, active_em)
                inv_pdf = dr.select(ds.pdf != 0.0, dr.rcp(ds.pdf), 0.0)
                em_weight = dr.replace_grad(em_weight, value * dr.detach(inv_pdf))
                return ds, em_weight * dr.relative_grad(J)

        def _reflected_replay(self, bsdf, bsdf_ctx, si, ray_next, pi_next, L, active_next):
            """Light reflected at ``si`` from the next vertex on, ``L`` (the
            primal radiance still to come), with the gradient of the BSDF
            value and of the geometry term at the sampled direction."""
            si_next = pi_next.compute_surface_interaction(ray_next, mi.RayFlags.Minimal,
                                                          active_next)
            with dr.resume_grad():
                J = _area_jacobian(si.p, si_next.p, si_next.n, active_next & si_next.is_valid())
                wo_world = dr.replace_grad(ray_next.d, dr.select(
                    si_next.is_valid(), dr.normalize(si_next.p - si.p), ray_next.d))
                bsdf_val = bsdf.eval(bsdf_ctx, si, si.to_local(wo_world), active_next)
                return L * dr.relative_grad(bsdf_val) * dr.relative_grad(J)

        def to_string(self):
            depth = -1 if self.max_depth == 0xFFFFFFFF else self.max_depth
            return (f"EllipsePathIntegrator[max_depth={depth}, rr_depth={self.rr_depth}, "
                    f"hide_emitters={self.hide_emitters}, differentials={self.differentials}, "
                    f"offset={self.offset:g}, jitter={self.jitter}, "
                    f"spp_exponent={self.spp_exponent:g}, rough={self.rough}, "
                    f"footprint_aovs={self.footprint_aovs}]")

    return EllipsePathIntegrator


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


register = per_variant(_define_class, "register_integrator", "ellipse_path")


if mi.variant() is not None:
    register()
