"""The path loop: Mitsuba's ``path`` with the footprint at each hit, and the
same loop replayed with gradients (the differential phases)."""
from __future__ import annotations

from types import SimpleNamespace

import drjit as dr
import mitsuba as mi

from .footprints import _not, _scatter_delta


def _mis_weight(pdf_a, pdf_b):
    """Power heuristic, as Mitsuba's ``path``."""
    a2, b2 = dr.square(pdf_a), dr.square(pdf_b)
    w = a2 * dr.rcp(a2 + b2)   # rcp: no ZeroDivisionError in scalar variants
    return dr.detach(dr.select(dr.isfinite(w), w, 0.0))


class PathLoop:
    """The path loop (a part of ``EllipsePathIntegrator``)."""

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
        """The loop of :meth:`_sample` (arguments as there). Primal: the
        image of ``render()``. Forward/Backward: path replay (Vicini et al.
        2021, as Mitsuba's ``prb``): the same samples again, each vertex's
        contribution re-evaluated with gradients and propagated at once,
        ``result`` holding the radiance still to come (the primal minus what
        is already replayed). The helpers of its body get ``c``: what the
        loop knows before it starts (Python values, the camera approximation)."""
        aov_count = len(self.aov_names())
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
        δL, δ_out, ray_prev, pi_prev = self._replay_start(ray, adjoint, δL, state_in)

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

        pi = self._first_hit(scene, ray, active)

        c = SimpleNamespace(primal=primal, adjoint=adjoint, mode=mode, diff=diff, jit=jit,
                            ray_flags=ray_flags, fp_scale=fp_scale, bsdf_ctx=bsdf_ctx,
                            aovs_on=aovs_on, aov_pairs=aov_pairs, cam=cam if rough_camera else None)
        if dr.hint(self.max_depth == 1, mode="scalar"):
            result, valid_ray, aov, aov_done, δ_out = self._one_vertex(
                scene, ray, pi, active, fp, prev_si, throughput, result, valid_ray, aov, aov_done,
                δL, δ_out, c)
        else:
            # (aov_pairs holds textures: as loop state Dr.Jit would traverse
            # their texel buffers, find them unchanged, and trace the whole
            # body a second time to drop them.)
            while dr.hint(active, max_iterations=self.max_depth, label="ellipse_path",
                          exclude=[aov_pairs]):
                si = self._hit(pi, ray, pi_prev, ray_prev, depth, c)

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
                result, Le, Lr_dir = self._emission(scene, si, prev_si, prev_bsdf_pdf,
                                                    prev_bsdf_delta, throughput, result, c)

                # Continue tracing the path at this point?
                active_next = (depth + 1 < self.max_depth) & si.is_valid()

                # Scalar variants stop here at the end of a path (JIT variants
                # run the rest masked, as `path` does).
                if dr.hint(jit or active_next, mode="scalar"):
                    bsdf = si.bsdf(ray)

                    bsdf_sample, bsdf_weight, result, Lr_dir = self._scatter(
                        scene, sampler, si, bsdf, active, active_next, throughput, result, Le,
                        Lr_dir, c)

                    # ---------------------- BSDF sampling ----------------------
                    wo_world = si.to_world(bsdf_sample.wo)
                    if dr.hint(adjoint, mode="scalar"):
                        ray_prev, pi_prev = mi.Ray3f(ray), pi   # for the next vertex
                    ray = si.spawn_ray(wo_world)
                    # (A select: the ray's time, one value for all lanes, would be a
                    # loop variable left unchanged; see _sample. These lanes stop.)
                    ray.time = dr.select(active_next, ray.time, 0.0)

                    # ----------- Differentials through specular vertices -----------
                    if dr.hint(diff, mode="scalar"):
                        fp = self._through_specular(fp, si, bsdf_sample, wo_world, d_in, dp_x,
                                                    dp_y, duv_x, duv_y)

                    # ------ Update loop variables based on current interaction ------
                    throughput, eta, valid_ray, depth, active = self._advance(
                        sampler, si, bsdf_sample, bsdf_weight, active, active_next, throughput,
                        eta, valid_ray, depth)
                    # Information about the current vertex needed by the next iteration
                    prev_si = mi.Interaction3f(dr.detach(si))
                    prev_bsdf_pdf = bsdf_sample.pdf
                    prev_bsdf_delta = mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Delta)

                    pi = scene.ray_intersect_preliminary(ray, coherent=False, active=active)

                    # ------------------ Differential phases only ------------------
                    if dr.hint(adjoint, mode="scalar"):
                        Lr_ind = self._reflected_replay(bsdf, bsdf_ctx, si, ray, pi, result,
                                                        active)
                        δ_out = self._replayed(δL, δ_out, (Le, Lr_dir, Lr_ind), c)

                else:
                    if dr.hint(adjoint, mode="scalar"):
                        δ_out = self._replayed(δL, δ_out, (Le,), c)
                    valid_ray |= active & si.is_valid()
                    active = False

        if dr.hint(adjoint, mode="scalar"):
            return δ_out, valid_ray, [mi.Float(0.0)] * aov_count, (result, valid_ray)
        return dr.select(valid_ray, result, 0.0), valid_ray, aov, (result, valid_ray)

    def _replay_start(self, ray, adjoint, δL, state_in):
        """The differential phases' loop state: (adjoint radiance, forward
        tangent, previous ray and hit), or Nones in the primal."""
        δ_out = ray_prev = pi_prev = None
        if adjoint:
            δL = mi.Spectrum(δL if δL is not None else 0.0)   # Adjoint radiance
            if state_in is not None:
                # Lanes whose primal was masked out (alpha 0) have no gradient.
                δL = dr.select(state_in[1], δL, 0.0)
            δ_out = mi.Spectrum(0.0)                          # Forward-mode tangent
            ray_prev = mi.Ray3f(ray)                          # Previous ray
            pi_prev = dr.zeros(mi.PreliminaryIntersection3f)  # ... and its hit
        return δL, δ_out, ray_prev, pi_prev

    def _replayed(self, δL, δ_out, terms, c):
        """A vertex's replayed contributions ``terms`` (with gradients)
        propagated: returns the forward tangent so far. (Summed here, with
        gradients resumed: a sum made by the caller would be detached.)"""
        with dr.resume_grad():
            L = terms[0]
            for term in terms[1:]:
                L = L + term
            δ = self._propagate(c.mode, δL, L)
            if c.mode == dr.ADMode.Forward:
                δ_out += δ
        return δ_out

    def _hit(self, pi, ray, pi_prev, ray_prev, depth, c):
        """The surface interaction of the preliminary hit ``pi``: attached in
        the differential phases (uv, for textures, and positions follow
        differentiable shape parameters), with ``wi`` following the motion
        of the previous vertex."""
        with dr.resume_grad(when=c.adjoint):
            si = pi.compute_surface_interaction(ray, c.ray_flags)
            if c.adjoint:
                prev_diff = pi_prev.compute_surface_interaction(
                    ray_prev, mi.RayFlags.Minimal, depth >= 1)
                si_d = dr.detach(si)
                wi = si_d.to_local(dr.normalize(prev_diff.p - si_d.p))
                si.wi = dr.replace_grad(si.wi, dr.select(depth >= 1, wi, si_d.wi))
        return si

    def _first_hit(self, scene, ray, active):
        """The camera ray's first hit (coherent), past area emitters where
        they are hidden."""
        jit = dr.is_jit_v(mi.Float)
        # First bounce is coherent
        pi = scene.ray_intersect_preliminary(ray, coherent=True, active=active)

        # ---------------------- Hide area emitters ----------------------
        if self.hide_emitters and (jit or pi.is_valid()):
            # Did we hit an area emitter? If so, skip all area emitters along this ray
            skip = pi.is_valid() & (pi.shape.emitter() != None) & active  # noqa: E711
            si_skip = pi.compute_surface_interaction(ray, mi.RayFlags.Minimal, skip)
            pi_after = self.skip_area_emitters(scene, si_skip.spawn_ray(ray.d), True, skip)
            pi = dr.select(skip, pi_after, pi)
        return pi

    def _advance(self, sampler, si, bsdf_sample, bsdf_weight, active, active_next, throughput,
                 eta, valid_ray, depth):
        """The path's state after the BSDF sample at ``si``, with Russian
        roulette. Returns (throughput, eta, valid_ray, depth, active)."""
        throughput *= bsdf_weight
        eta *= bsdf_sample.eta
        valid_ray |= (active & si.is_valid()
                      & _not(mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Null)))

        # -------------------- Stopping criterion ---------------------
        depth = dr.select(si.is_valid(), depth + 1, depth)
        throughput_max = dr.max(mi.unpolarized_spectrum(throughput))
        rr_prob = dr.minimum(throughput_max * dr.square(eta), 0.95)
        rr_active = depth >= self.rr_depth
        rr_continue = sampler.next_1d() < rr_prob
        throughput = dr.select(rr_active, throughput * dr.rcp(dr.detach(rr_prob)),
                               throughput)
        active = active_next & (_not(rr_active) | rr_continue) & (throughput_max != 0.0)
        return throughput, eta, valid_ray, depth, active

    def _one_vertex(self, scene, ray, pi, active, fp, prev_si, throughput, result, valid_ray,
                    aov, aov_done, δL, δ_out, c):
        """The path of ``max_depth`` 1: one vertex, no loop (what the loop
        does in its one iteration; as loop state the path state would be
        loop-invariant, and Dr.Jit traces such a body twice, the texture
        lookups with it: ~1 ms per render with EWA). ``c``: the path's
        constants (see :meth:`_sample_loop`). Returns (result, valid_ray, aov,
        aov_done, δ_out)."""
        with dr.resume_grad(when=c.adjoint):
            si = pi.compute_surface_interaction(ray, c.ray_flags, active)
        if c.diff:
            fp_ok = self._footprint_at(si, ray, fp, self.offset, c.fp_scale,
                                       c.cam)[-1]
            if c.aovs_on:
                aov, aov_done = self._footprint_aovs(si, active & fp_ok, aov,
                                                     aov_done, c.aov_pairs)
        # Directly visible emission (the MIS weight of a first vertex is 1).
        if c.jit or si.emitter(scene) is not None:
            ds = mi.DirectionSample3f(scene, si=si, ref=prev_si)
            if c.primal:
                result = dr.fma(throughput, ds.emitter.eval(si, active), result)
        if c.jit:
            valid_ray |= (active & si.is_valid() & _not(mi.has_flag(
                si.bsdf(ray).flags(), mi.BSDFFlags.Null)))
        else:
            valid_ray |= active & si.is_valid()
        if c.adjoint:
            # (No primal pass: the mask is known here.)
            with dr.resume_grad():
                Lo = throughput * ds.emitter.eval(si, active)
                δ = self._propagate(c.mode, dr.select(valid_ray, δL, 0.0), Lo)
                if c.mode == dr.ADMode.Forward:
                    δ_out = dr.select(valid_ray, δ, 0.0)
        return result, valid_ray, aov, aov_done, δ_out

    def _emission(self, scene, si, prev_si, prev_bsdf_pdf, prev_bsdf_delta, throughput,
                  result, c):
        """Emission seen at ``si``, MIS-weighted against the emitter sampling
        of the previous vertex: added to ``result`` (primal) or returned as
        ``Le`` with gradients (differential phases, where ``Lr_dir`` starts
        at 0 too). Returns (result, Le, Lr_dir)."""
        Le = Lr_dir = None
        # ---------------------- Direct emission ----------------------
        # (In scalar variants only if an emitter was hit: no null calls.)
        if c.adjoint:
            Le = mi.Spectrum(0.0)                     # Replayed emission
            Lr_dir = mi.Spectrum(0.0)                 # ... emitter sample
        if c.jit or si.emitter(scene) is not None:
            ds = mi.DirectionSample3f(scene, si=si, ref=prev_si)
            # (select: scalar variants ignore the mask)
            em_pdf = dr.select(prev_bsdf_delta, 0.0, scene.pdf_emitter_direction(
                prev_si, ds, _not(prev_bsdf_delta)))
            mis_bsdf = _mis_weight(prev_bsdf_pdf, em_pdf)
            if c.primal:
                em_val = ds.emitter.eval(si, prev_bsdf_pdf > 0.0)
                result = dr.fma(throughput, em_val * mis_bsdf, result)
            else:
                with dr.resume_grad():
                    Le = throughput * ds.emitter.eval(si, prev_bsdf_pdf > 0.0) * mis_bsdf
        return result, Le, Lr_dir

    def _scatter(self, scene, sampler, si, bsdf, active, active_next, throughput, result,
                 Le, Lr_dir, c):
        """Next-event estimation at ``si`` and the BSDF sample that continues
        the path (the sampler's dimensions in ``path``'s order). Returns
        (bsdf_sample, bsdf_weight, result, Lr_dir)."""
        # ---------------------- Emitter sampling ----------------------
        active_em = active_next & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
        ds, em_weight = scene.sample_emitter_direction(
            si, sampler.next_2d(), True, active_em)
        active_em &= ds.pdf != 0.0
        if c.adjoint:
            # The detached sample, its value re-evaluated with
            # gradients (textured and moving emitters).
            ds, em_weight = self._attach_emitter_sample(scene, si, ds, em_weight,
                                                        active_em)
        with dr.resume_grad(when=c.adjoint):
            wo = si.to_local(ds.d)

        # ------ Evaluate BSDF * cos(theta) and sample direction -------
        sample_1 = sampler.next_1d()
        sample_2 = sampler.next_2d()
        if c.primal:
            bsdf_val, bsdf_pdf, bsdf_sample, bsdf_weight = bsdf.eval_pdf_sample(
                c.bsdf_ctx, si, wo, sample_1, sample_2, active)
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
                c.bsdf_ctx, si, sample_1, sample_2, active)
            with dr.resume_grad():
                bsdf_val, bsdf_pdf = bsdf.eval_pdf(c.bsdf_ctx, si, wo, active_em)
            bsdf_pdf = dr.detach(bsdf_pdf)

        # --------------- Emitter sampling contribution ----------------
        mis_em = dr.select(ds.delta, 1.0, _mis_weight(ds.pdf, bsdf_pdf))
        if c.primal:
            result = dr.select(active_em,
                               dr.fma(throughput, bsdf_val * em_weight * mis_em, result),
                               result)
        else:
            with dr.resume_grad():
                Lr_dir = dr.select(active_em,
                                   throughput * bsdf_val * em_weight * mis_em, 0.0)
            result = result - dr.detach(Le) - dr.detach(Lr_dir)
        return bsdf_sample, bsdf_weight, result, Lr_dir

    def _through_specular(self, fp, si, bsdf_sample, wo_world, d_in, dp_x, dp_y, duv_x, duv_y):
        """The ray differentials ``fp`` carried through the vertex ``si``
        (reflected or refracted at a delta BSDF, as Igehy 1999; lost at a
        rough one). Returns ``fp``."""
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
        return fp
