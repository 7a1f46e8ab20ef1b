"""The primal render: the image block of a render with differentials,
sample by sample or as one wavefront."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..film_kernel import film_kernel_built


class Rendering:
    """``render()``'s blocks (a part of ``EllipsePathIntegrator``)."""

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
