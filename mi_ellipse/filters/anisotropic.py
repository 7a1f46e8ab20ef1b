"""GPU-style anisotropic filtering: trilinear taps along the major axis."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..ellipse import clamp_eccentricity, level_of
from .common import _SUM_LOOP


class AnisotropicLookup:
    """Equal-weight trilinear taps along the clamped ellipse's major axis."""

    def anisotropic(self, uv, e, max_eccentricity, active):
        """Equal-weight trilinear taps along the major axis (the GPU scheme).

        The level is where the clamped minor *diameter* is one texel; the
        number of taps is major/minor (at most ``max_eccentricity``) spread
        evenly over the major axis. Returns (value, number of taps)."""
        e = clamp_eccentricity(e, max_eccentricity)
        lvl = level_of(2.0 * e.minor, 1.0, self.levels_arg)
        taps = dr.clip(dr.ceil(e.major / e.minor - 1e-3), 1.0, max_eccentricity)
        axis = mi.Vector2f(e.major * e.cos / self.w0, e.major * e.sin / self.h0)
        # Whole periods off first: at |uv| = 1e7 float32 steps by 1 and
        # every tap offset would round away (all taps at the centre).
        uv = self.reduce_uv(uv)

        def tap(k, mask):
            return self.trilinear(uv + axis * (2.0 * (k + 0.5) / taps - 1.0), lvl, mask)

        # Average as differences to the first tap (exact for constants).
        # The loop sees it detached (see ewa_level); its gradient, 1 / taps,
        # is added after the loop.
        ref_ad = tap(0.0, active)
        ref = dr.detach(ref_ad)

        def body(k, acc):
            acc = acc + (tap(k, active) - ref)
            return k + 1.0, acc

        k, acc = dr.while_loop(
            state=(mi.Float(1.0), self.zero()),
            cond=lambda k, acc: active & (k < taps),
            body=body, labels=("k", "acc"), label="anisotropic_taps",
            max_iterations=_SUM_LOOP)
        # (ref_ad - ref) is 0 with ref_ad's gradient: the value is unchanged.
        return ref + acc / taps + (ref_ad - ref) / taps, taps
