"""Texture lookups on a packed pyramid: nearest, bilinear, trilinear,
anisotropic, EWA (elliptical weighted average) and the film-matched
kernel, one module each, behind one dispatch.

:class:`Lookups` owns the Dr.Jit copy of a :class:`~mi_ellipse.pyramid.Pyramid`
and evaluates lookups for the active Mitsuba variant. ``decode`` turns a
fetched texel (``mi.Float`` or a 4-wide ``mi.Vector4f``) into the value that is
averaged: its RGB part for RGB, an sRGB-model spectrum in spectral variants
(as Mitsuba's ``bitmap`` upsamples each texel before blending).

``nearest`` and ``bilinear`` use exactly the arithmetic of Dr.Jit's
``Texture`` (the storage of Mitsuba's ``bitmap``): same position rounding,
same corner order and fused multiply-adds, so they reproduce ``bitmap``.

The parts: ``texels`` (the pyramid's arrays, wrap modes, gathers, the
branch, the two-level blend and the span loop), ``bilinear`` (nearest,
bilinear, trilinear), ``anisotropic``, ``ewa``, ``film`` (the film kernel's
lookup), ``film_level`` (its weights on one level), ``film_magnify`` (the
box film's magnification); ``tuning`` holds the tuned constants.
"""
from __future__ import annotations

import drjit as dr

from ..ellipse import logical_not as _not
from .anisotropic import AnisotropicLookup
from .bilinear import BilinearLookups
from .common import FILTER_TYPES, WRAP_MODES, blend, exp2_clamped  # noqa: F401  (the API)
from .ewa import EwaLookup
from .film import FilmLookup
from .film_level import FilmLevel
from .film_magnify import BoxMagnify
from .texels import Texels
from .tuning import (_BOX_GAUSS, _BOX_MAGNIFY, _FILM_BLEND, _MAGNIFY_BLEND,  # noqa: F401
                     _MAGNIFY_BLEND_ALIGNED)


class Lookups(Texels, BilinearLookups, AnisotropicLookup, EwaLookup, FilmLookup, FilmLevel,
              BoxMagnify):
    """Every lookup of one texture's pyramid for the active variant (see the
    package docstring); ``ellipse_bitmap`` calls :meth:`nearest`,
    :meth:`bilinear`, :meth:`footprint_filter` and :meth:`film`."""

    def footprint_filter(self, filter_type, uv, e, params, active):
        """``ewa``, ``trilinear`` or ``anisotropic`` at ``uv`` for the
        footprint ``e`` (with stand-ins, see ``with_stand_in``), with the
        degenerate cases of ellipse_bitmap's docstring: an undefined
        footprint (NaN or zero Jacobian) is the bilinear lookup, an infinite
        one the texture's mean (a NaN level or tap count would gather
        anywhere); EWA also magnifies footprints below a texel.

        Returns (value, level, texels touched)."""
        if filter_type == "ewa":
            return self.ewa(uv, e, params, active)
        fine = active & e.valid
        undefined = active & _not(e.valid) & _not(e.huge)
        huge = active & e.huge
        level = 0.0
        if filter_type == "trilinear":
            level = dr.select(fine, self.level_of_major(e), 0.0)
            value, count = self.trilinear(uv, level, fine), 8
        else:
            value, taps = self.anisotropic(uv, e, params[1], fine)
            count = dr.select(fine, 8 * taps, 4)
        value = self.branch(undefined, lambda uv, v: self.bilinear(uv, undefined), lambda uv, v: v,
                            (uv, value))
        value = dr.select(huge, self.coarsest(huge), value)
        return value, level, count
