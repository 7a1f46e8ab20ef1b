"""Where the samples go: nx x ny strata per pixel (or jittered), their
camera rays, and the film kernel reported to the textures for them."""
from __future__ import annotations

import contextlib

import drjit as dr
import mitsuba as mi

from ..film_kernel import film_kernel, strata as strata_of


class Strata:
    """Sample placement (a part of ``EllipsePathIntegrator``)."""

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
