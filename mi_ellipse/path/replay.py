"""The differential phases of ``mi.render``: path replay (Vicini et al.
2021, as Mitsuba's ``prb``) through ``ellipse_path``'s own loop."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi


def _area_jacobian(o, p, n, active):
    """Solid angle to area change of variables at ``p`` (normal ``n``) seen
    from ``o``; its relative gradient carries the motion of path vertices."""
    d = o - p
    dist2 = dr.squared_norm(d)
    cos = dr.abs_dot(d, n) * dr.rsqrt(dist2)
    return dr.select(active, cos * dr.rcp(dist2), 1.0)


class PathReplay:
    """Forward and reverse mode (a part of ``EllipsePathIntegrator``)."""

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
