"""The ``ellipse_path`` integrator plugin: Mitsuba's ``path`` that hands the
pixel footprint (``si.duv_dx``/``si.duv_dy``) to textures, and pays for it only
in scenes whose textures ask for it.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from mi_ellipse.path.footprints import Footprints
from mi_ellipse.path.loop import PathLoop
from mi_ellipse.path.render import Rendering
from mi_ellipse.path.replay import PathReplay
from mi_ellipse.path.scene import _Held, _scene_textures
from mi_ellipse.path.strata import Strata
from mi_ellipse.registry import choice, per_variant

#: Names of the optional footprint AOVs, in the order they are written.
AOV_NAMES = ("footprint_major", "footprint_minor", "footprint_level", "footprint_texels")
DIFFERENTIAL_MODES = ("auto", "on", "off")
ROUGH_MODES = ("none", "glossy", "camera")

# Defaults (the class docstring says why; ``python -m mi_ellipse.bench.integrator_bench``
# measures them).
DEFAULT_OFFSET = 0.3          # mental ray's projection helper's offset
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



def _with_parts(*parts):
    """Class decorator: the methods of the ``parts`` (plain classes of
    ``mi_ellipse.path``) become the class's own."""
    def decorate(cls):
        for part in parts:
            for name, value in vars(part).items():
                if not (name.startswith("__") and name.endswith("__")):
                    setattr(cls, name, value)
        return cls
    return decorate


def _define_class():
    """Build the plugin class for the active variant (a Python plugin class is
    bound to the variant active when its ``class`` statement runs)."""

    # (The parts as methods of the class: a nanobind class takes one base.)
    @_with_parts(Strata, Rendering, Footprints, PathLoop, PathReplay)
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

        # ------------------------------------------- differentiable rendering
        # ------------------------------------------------------------ sample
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

        def to_string(self):
            depth = -1 if self.max_depth == 0xFFFFFFFF else self.max_depth
            return (f"EllipsePathIntegrator[max_depth={depth}, rr_depth={self.rr_depth}, "
                    f"hide_emitters={self.hide_emitters}, differentials={self.differentials}, "
                    f"offset={self.offset:g}, jitter={self.jitter}, "
                    f"spp_exponent={self.spp_exponent:g}, rough={self.rough}, "
                    f"footprint_aovs={self.footprint_aovs}]")

    return EllipsePathIntegrator


register = per_variant(_define_class, "register_integrator", "ellipse_path")


if mi.variant() is not None:
    register()
