"""Deliberate bugs, one at a time, in a temporary copy of the tree: which of
them survive the test files that should catch them.

A development tool, not part of ``make test``. The tree (without .venv and
.git) is copied once to a temporary folder; the copy, not this checkout, is
imported (checked before anything runs: PYTHONPATH puts the copy first and
``mi_ellipse/plugins`` there points at the copy's ``plugins/``, which the
editable install would otherwise map to this checkout). Each mutation is a
text substitution in one file; it fails loudly when its text is not found
exactly once. First the unmutated copy must pass every test file used (the
baseline), then each mutation runs its test files with ``pytest -x`` and the
file is restored. Bytecode is not written, so a restored file is never
shadowed by a stale .pyc.

    .venv/bin/python scripts/mutations.py            # all, prints a table
    .venv/bin/python scripts/mutations.py --list     # names only
    .venv/bin/python scripts/mutations.py --only aniso_half_spread rough_camera_doubled
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PYTHON = ROOT / ".venv" / "bin" / "python"

# Test files by what they cover (fast, oracle-based ones first: with -x a
# killed mutation stops at its first failure).
FILTER_TESTS = ("tests/test_oracles.py", "tests/test_ewa.py")
BITMAP_TESTS = ("tests/test_ellipse_bitmap.py",)
PATH_TESTS = ("tests/test_rough.py", "tests/test_accuracy.py", "tests/test_ellipse_path.py")
FILM_TESTS = ("tests/test_film_kernel.py", "tests/test_film_renders.py")


@dataclass
class Mutation:
    name: str
    path: str          # file, relative to the repository root
    old: str           # exact text replaced (must occur exactly once)
    new: str
    tests: tuple       # test files that should kill it
    why: str = ""


# The strata's footprint scale (n_x x n_y strata for every spp) in
# mi_ellipse/path/loop.py. When it changes, update OLD/NEW here: the bug is
# "each stratum keeps the full pixel's footprint" (no 1/n shrink).
STRATA = Mutation(
    "strata_not_shrunk", "mi_ellipse/path/loop.py",
    old="fp_scale = (1.0 / strata[0], 1.0 / strata[1])",
    new="fp_scale = (1.0, 1.0)  # MUTATION: strata keep full-pixel footprints",
    tests=FILM_TESTS + PATH_TESTS, why="strata footprints not shrunk")

MUTATIONS = [
    # ---- strata, rough camera, anisotropic taps, eval_1_grad, bilinear weights, reconstruction
    STRATA,
    Mutation("rough_camera_doubled", "mi_ellipse/path/footprints.py",
             "out.append(_uv_partials(si, dp))", "out.append(2.0 * _uv_partials(si, dp))",
             PATH_TESTS, "rough=camera partials doubled"),
    Mutation("aniso_half_spread", "mi_ellipse/filters/anisotropic.py",
             "axis = mi.Vector2f(e.major * e.cos / self.w0, e.major * e.sin / self.h0)",
             "axis = mi.Vector2f(0.5 * e.major * e.cos / self.w0, 0.5 * e.major * e.sin / self.h0)",
             FILTER_TESTS, "taps over half the major axis"),
    Mutation("aniso_half_taps", "mi_ellipse/filters/anisotropic.py",
             "taps = dr.clip(dr.ceil(e.major / e.minor - 1e-3), 1.0, max_eccentricity)",
             "taps = dr.clip(dr.ceil(0.5 * e.major / e.minor - 1e-3), 1.0, max_eccentricity)",
             FILTER_TESTS, "half as many taps"),
    Mutation("grad_swapped", "plugins/ellipse_bitmap.py",
             "return mi.Vector2f(w * (m00 * gx + m10 * gy), h * (m01 * gx + m11 * gy))",
             "return mi.Vector2f(h * (m01 * gx + m11 * gy), w * (m00 * gx + m10 * gy))",
             ("tests/test_oracles.py",) + BITMAP_TESTS, "eval_1_grad swapped"),
    Mutation("bilinear_weights_2e-6", "mi_ellipse/filters/bilinear.py",
             "weight = (1.0 * (w1.x if bx else w0.x))",
             "weight = ((1.0 + 2e-6) * (w1.x if bx else w0.x))",
             BITMAP_TESTS, "bilinear weights x (1 + 2e-6)"),
    Mutation("recon_in_level0_texels", "mi_ellipse/ellipse.py",
             "    sxx = dr.fma(ax, ax, dr.fma(bx, bx, reconstruction))\n"
             "    syy = dr.fma(ay, ay, dr.fma(by, by, reconstruction))",
             "    sxx = dr.fma(ax, ax, dr.fma(bx, bx, reconstruction * sx * sx))\n"
             "    syy = dr.fma(ay, ay, dr.fma(by, by, reconstruction * sy * sy))",
             FILTER_TESTS, "reconstruction in level-0 texels on coarse levels"),
    # ---- EWA
    Mutation("ewa_level_off_by_one", "mi_ellipse/filters/ewa.py",
             "e = clamp_eccentricity(e, max_ecc)\n        lvl = level_of(e.minor, max_minor, self.levels_arg)\n        l0 = dr.floor(lvl)",
             "e = clamp_eccentricity(e, max_ecc)\n        lvl = level_of(e.minor, 0.5 * max_minor, self.levels_arg)\n        l0 = dr.floor(lvl)",
             FILTER_TESTS, "EWA one level too coarse"),
    Mutation("ewa_levels_not_blended", "mi_ellipse/filters/ewa.py",
             "run1 = run & (t > 0)\n            if self.loops_over_levels(uv):",
             "run1 = run & (t > 2.0)\n            if self.loops_over_levels(uv):",
             FILTER_TESTS, "EWA uses the finer level only (pops)"),
    Mutation("ewa_not_truncated", "mi_ellipse/filters/ewa.py",
             "w_edge = dr.exp(-alpha)", "w_edge = dr.exp(-alpha) * 0.5",
             FILTER_TESTS, "EWA weight exp(-a q) - exp(-a)/2: the rim is not zero"),
    Mutation("eccentricity_clamp_loose", "mi_ellipse/ellipse.py",
             "minor = dr.maximum(e.minor, e.major / max_eccentricity)",
             "minor = dr.maximum(e.minor, e.major / (2.0 * max_eccentricity))",
             FILTER_TESTS, "clamp at twice max_eccentricity"),
    # ---- trilinear / anisotropic
    Mutation("trilinear_one_level", "mi_ellipse/filters/bilinear.py",
             "v1 = self.bilinear(uv, active & (t > 0), l1u)",
             "v1 = self.bilinear(uv, active & (t > 0), l0u)",
             FILTER_TESTS, "trilinear blends a level with itself"),
    Mutation("trilinear_level_radius", "mi_ellipse/filters/bilinear.py",
             "return level_of(2.0 * e.major, 1.0, self.levels_arg)",
             "return level_of(e.major, 1.0, self.levels_arg)",
             FILTER_TESTS, "trilinear level from the radius, not the diameter"),
    Mutation("aniso_level_radius", "mi_ellipse/filters/anisotropic.py",
             "lvl = level_of(2.0 * e.minor, 1.0, self.levels_arg)",
             "lvl = level_of(e.minor, 1.0, self.levels_arg)",
             FILTER_TESTS, "anisotropic level from the minor radius"),
    Mutation("aniso_taps_one_sided", "mi_ellipse/filters/anisotropic.py",
             "return self.trilinear(uv + axis * (2.0 * (k + 0.5) / taps - 1.0), lvl, mask)",
             "return self.trilinear(uv + axis * ((k + 0.5) / taps), lvl, mask)",
             FILTER_TESTS, "taps on one side of the centre"),
    # ---- nearest / bilinear / wraps / pyramid
    Mutation("nearest_rounds", "mi_ellipse/filters/bilinear.py",
             "pos = mi.Point2f(uv.x * width, uv.y * height)\n        pos_i = mi.Point2i(dr.floor(pos))",
             "pos = mi.Point2f(uv.x * width, uv.y * height)\n        pos_i = mi.Point2i(dr.round(pos))",
             BITMAP_TESTS, "nearest rounds instead of flooring"),
    Mutation("mirror_off_by_one", "mi_ellipse/filters/texels.py",
             "r = dr.select(odd, n - 1.0 - r, r)", "r = dr.select(odd, n - r, r)",
             BITMAP_TESTS + FILTER_TESTS, "mirror wrap repeats the edge texel wrongly"),
    Mutation("pyramid_equal_taps", "mi_ellipse/pyramid.py",
             "rows.append([(j, (min(hi, j + 1) - max(lo, j)) / scale)",
             "rows.append([(j, 1.0 / (math.ceil(hi) - math.floor(lo)))",
             ("tests/test_oracles.py",) + BITMAP_TESTS, "box filter ignores partial coverage"),
    # ---- plugin plumbing
    Mutation("to_uv_not_followed", "plugins/ellipse_bitmap.py",
             'if not keys or "to_uv" in keys:', "if not keys:",
             ("tests/test_oracles.py",), "traverse's to_uv ignored"),
    Mutation("spectral_coarse_levels_rgb", "plugins/ellipse_bitmap.py",
             "for i in range(flat.shape[0]):", "for i in range(pyr.width * pyr.height):",
             ("tests/test_oracles.py",) + BITMAP_TESTS, "coarse levels keep RGB, not coefficients"),
    # ---- integrator
    Mutation("rough_glossy_is_camera", "mi_ellipse/path/footprints.py",
             "fp_ok = _not(fp.diffuse) & si.is_valid()", "fp_ok = si.is_valid()",
             PATH_TESTS, "glossy mode keeps footprints after diffuse bounces"),
    Mutation("rough_camera_not_per_unit_dir", "mi_ellipse/path/loop.py",
             "cam = (mi.Point3f(ray_.o), dr.norm(fp.dD_x) * dr.rcp(fp.scale), dr.norm(fp.dO_x))",
             "cam = (mi.Point3f(ray_.o), dr.norm(fp.dD_x), dr.norm(fp.dO_x))",
             PATH_TESTS, "camera approximation's direction change not per unit direction"),
    Mutation("secant_y_uses_x", "mi_ellipse/path/footprints.py",
             "tex_y = _uv_partials(si, _transfer(si.n, D, tau, fp.dO_y, fp.dD_y, s))",
             "tex_y = _uv_partials(si, _transfer(si.n, D, tau, fp.dO_y, fp.dD_x, s))",
             PATH_TESTS, "primary duv_dy from the x direction change"),
    Mutation("mirror_ignores_curvature", "mi_ellipse/path/footprints.py",
             "d_refl = dd + 2.0 * (dc * n + c * dn)", "d_refl = dd + 2.0 * (dc * n)",
             PATH_TESTS, "reflection ignores the normal's change (curved mirrors)"),
    Mutation("refraction_no_eta", "mi_ellipse/path/footprints.py",
             "d_refr = eta_rel * dd + dmu * n + mu * dn", "d_refr = dd + dmu * n + mu * dn",
             PATH_TESTS, "refracted direction change without the IOR ratio"),
    Mutation("spp_exponent_sign", "mi_ellipse/path/loop.py",
             "scale = float(sampler.sample_count()) ** -self.spp_exponent if differentials",
             "scale = float(sampler.sample_count()) ** self.spp_exponent if differentials",
             PATH_TESTS, "footprints grow with spp"),
    # ---- film-matched kernels
    Mutation("strata_rows_use_nx", "mi_ellipse/path/strata.py",
             "(mi.Float(row) + 0.5) * (1.0 / ny))", "(mi.Float(row) + 0.5) * (1.0 / nx))",
             FILM_TESTS, "stratum rows placed with the column count"),
    Mutation("branch_drops_uv_gradient", "mi_ellipse/filters/texels.py",
             "if not (self.track_grad or any(dr.grad_enabled(a) for a in args)):",
             "if not self.track_grad:",
             ("tests/test_differentiable.py", "tests/test_film_kernel.py"),
             "symbolic conditionals where uv carries a gradient (its derivative lost)"),
    Mutation("film_table_gradient_nearest", "mi_ellipse/filters/film_level.py",
             "if _is_jit() and dr.grad_enabled(x):",
             "if False:",
             ("tests/test_film_kernel.py",),
             "differentiated lookups read the tables' nearest sample (zero derivative)"),
    Mutation("film_span_last_slot_dropped", "mi_ellipse/filters/film_level.py",
             "inside = left >= float(k)",
             "inside = left > float(k)",
             FILM_TESTS, "each span's last texel left out"),
    Mutation("film_flat_strip_empty", "mi_ellipse/filters/film_level.py",
             "dr.select(flat, es, r * dr.abs(inv_ms))",
             "dr.select(flat, -1.0, r * dr.abs(inv_ms))",
             FILM_TESTS, "a strip along the span axis taken as empty, not the whole line"),
    Mutation("film_no_cross_covariance", "mi_ellipse/filters/film_level.py",
             "cov = var * dr.fma(m00, m10, m01 * m11)",
             "cov = var * dr.fma(m00, m10, m01 * m11) * 0.0",
             FILM_TESTS, "the texel's screen covariance across the axes ignored"),
    Mutation("film_levels_switch", "mi_ellipse/filters/film.py",
             "t = dr.clip((t - 0.5) * (1.0 / _FILM_BLEND) + 0.5, 0.0, 1.0)",
             "t = dr.clip((t - 0.5) * 1e6 + 0.5, 0.0, 1.0)",
             FILM_TESTS, "the film kernel switches levels outright (pops)"),
    Mutation("film_level_widen_ignored", "mi_ellipse/filters/film.py",
             "widen = dr.clip(e.minor / dr.maximum(unclamped_minor, 1e-30), 1.0, 2.0)",
             "widen = 1.0",
             FILM_TESTS, "the film level ignores how far the clamp widened the minor axis"),
    Mutation("film_reach_unblurred", "mi_ellipse/film_kernel.py",
             "return min(float(np.abs(self.positions[far]).max()) + self.step, bound)",
             "return self.support",
             FILM_TESTS, "the film loop's support ignores the texel's blur"),
    Mutation("film_magnify_late", "mi_ellipse/filters/tuning.py",
             "_MAGNIFY_BLEND = (0.8, 1.6)", "_MAGNIFY_BLEND = (1e9, 2e9)",
             FILM_TESTS, "a smooth film kernel keeps its per-axis model on texels many strata wide"),
    Mutation("lattice_offset_odd", "mi_ellipse/film_kernel.py",
             "return 0.0 if n % 2 else 0.5", "return 0.0",
             FILM_TESTS, "even strata lattices solved as if centred on the pixel"),
    Mutation("film_no_texel_blur", "mi_ellipse/filters/film_level.py",
             "blur_x = dr.sqrt(var * dr.fma(m00, m00, m01 * m01))",
             "blur_x = 0.0 * dr.sqrt(var * dr.fma(m00, m00, m01 * m01))",
             FILM_TESTS, "the texel's reconstruction ignored on screen x"),
    Mutation("film_span_axes_swapped", "mi_ellipse/filters/film_level.py",
             "msx, msy = dr.select(along_y, m01, m00), dr.select(along_y, m11, m10)",
             "msx, msy = dr.select(along_y, m00, m01), dr.select(along_y, m10, m11)",
             FILM_TESTS, "screen offsets along spans from the wrong column of J^-1"),
    Mutation("film_corner_cut_deep", "mi_ellipse/film_kernel.py",
             "if mass[diamond > c].sum() <= CORNER_TOLERANCE * total:",
             "if mass[diamond > c].sum() <= 0.05 * total:",
             FILM_TESTS, "the film loop drops its kernel's corners down to 5% of its mass"),
    Mutation("film_pair_halves_swapped", "mi_ellipse/filters/common.py",
             "return low, high", "return high, low",
             FILM_TESTS, "a texel's weight read from the derivative half of the packed table"),
    Mutation("film_blur_rows_coarse", "mi_ellipse/film_kernel.py",
             "BLUR_ROWS = 129", "BLUR_ROWS = 33",
             FILM_TESTS, "the blur family's rows 13-20% apart where texels are a stratum wide"),
    Mutation("box_magnify_centre_only", "mi_ellipse/filters/film_magnify.py",
             "px = dr.fma(x, ua.x, dr.fma(y, ub.x, rx))", "px = rx",
             FILM_TESTS, "the box's magnified lookup at the stratum's centre along x, not its Gauss points"),
    Mutation("box_sheared_points_centre_only", "mi_ellipse/filters/film_magnify.py",
             "at = mi.Point2f(dr.fma(x, da, dr.fma(y, db, uv)))", "at = mi.Point2f(uv)",
             FILM_TESTS, "a magnified box lookup too long for the texel block one bilinear point"),
    Mutation("box_gauss_points_2x2", "mi_ellipse/filters/tuning.py",
             "_BOX_GAUSS = 5", "_BOX_GAUSS = 2",
             FILM_TESTS, "the box's magnified lookup at 2 x 2 Gauss points, not 5 x 5"),
    Mutation("film_no_stretch", "mi_ellipse/filters/film_level.py",
             "stretch_x = BLUR_MAX / dr.maximum(blur_x, BLUR_MAX)", "stretch_x = 1.0",
             FILM_TESTS, "a smooth kernel's x axis read from the widest row however much wider the texel"),
    Mutation("box_turned_magnify_off", "mi_ellipse/filters/tuning.py",
             "_BOX_MAGNIFY = (1.0, 0.3)", "_BOX_MAGNIFY = (1.0, 1.0)",
             FILM_TESTS, "turned texels 0.7-2.4 strata wide left to the box's per-axis closed form"),
    Mutation("box_aligned_magnify_early", "mi_ellipse/filters/tuning.py",
             "_BOX_MAGNIFY = (1.0, 0.3)", "_BOX_MAGNIFY = (0.3, 0.3)",
             FILM_TESTS, "aligned texels 0.7-2.4 strata wide magnified as turned ones"),
    Mutation("film_aligned_blend_off", "mi_ellipse/filters/tuning.py",
             "_MAGNIFY_BLEND_ALIGNED = (1.6, 2.8)", "_MAGNIFY_BLEND_ALIGNED = (0.8, 1.6)",
             FILM_TESTS, "aligned texels 2-4 strata wide blended into the bilinear point as turned ones"),
    Mutation("film_moment_unconstrained", "mi_ellipse/film_kernel.py",
             "moment *= 100.0 *", "moment *= 0.0 *",
             FILM_TESTS, "the film kernel solved without its second-moment row"),
    Mutation("box_closed_form_wide", "mi_ellipse/filters/film_level.py",
             "lambda p: (cdf(p + 0.5) - cdf(p - 0.5),", "lambda p: (cdf(p + 0.55) - cdf(p - 0.55),",
             FILM_TESTS, "the box film's closed-form weights 10% wider than the stratum"),
    # ---- a drop-in for real scenes: frozen renders, many textures, emitters
    Mutation("freeze_arrays_hidden", "plugins/ellipse_bitmap.py",
             "            self._jit_arrays = self.lookups.jit_arrays()\n            self._lookup_cache.entry = None\n            self.apply_settings()",
             "            self._jit_arrays = ()\n            self._lookup_cache.entry = None\n            self.apply_settings()",
             ("tests/test_freeze.py",), "the lookups' arrays out of dr.freeze's sight"),
    Mutation("device_rebuild_keeps_old_buffer", "plugins/ellipse_bitmap.py",
             "            self.lookups.buf = flat\n",
             "            pass  # MUTATION: lookups keep the old buffer\n",
             ("tests/test_freeze.py",), "a same-shape data change not reaching the lookups"),
    Mutation("ad_pyramid_not_rebuilt", "mi_ellipse/path/replay.py",
             "                if dr.grad_enabled(t.data):\n                    t._rebuild_on_device(check=False)",
             "                if False:\n                    t._rebuild_on_device(check=False)",
             ("tests/test_freeze.py",), "frozen gradient steps lose the texel gradients"),
    Mutation("ad_pyramid_rebuilt_in_forward_mode", "mi_ellipse/path/replay.py",
             "        if mode == dr.ADMode.Backward:\n            for t in self._scene_textures(scene)[1]:",
             "        if True:\n            for t in self._scene_textures(scene)[1]:",
             ("tests/test_ellipse_path_ad.py",), "forward-mode tangents dropped by a rebuild"),
    Mutation("two_levels_blend_reversed", "mi_ellipse/filters/texels.py",
             "value = dr.select(first, v, blend(v0, v, t1))",
             "value = dr.select(first, v, blend(v, v0, t1))",
             FILTER_TESTS + FILM_TESTS, "the level loop blends the wrong way round"),
    Mutation("two_levels_second_level_skipped", "mi_ellipse/filters/texels.py",
             "cond=lambda k, v0, value, count: (run0 | run1) & ((k == 0) | ((k == 1) & run1)),",
             "cond=lambda k, v0, value, count: (run0 | run1) & (k == 0),",
             FILTER_TESTS + FILM_TESTS, "the level loop stops after the finer level"),
    Mutation("infinite_partials_through_to_uv", "mi_ellipse/ellipse.py",
             "return mi.Vector2f(dr.select(dr.isinf(v.x), 0.0, v.x), dr.select(dr.isinf(v.y), 0.0, v.y))",
             "return v",
             ("tests/test_stability.py",), "0 * inf = NaN through an opaque to_uv"),
    Mutation("lookup_cache_across_scopes", "plugins/ellipse_bitmap.py",
             "if cached is not None and cached[0] == key and cached[1] == dr.detail.scope(backend):",
             "if cached is not None and cached[0][2] == key[2]:",
             BITMAP_TESTS + ("tests/test_mitsuba_bitmap.py", "tests/test_freeze.py"),
             "a traced lookup reused for another filter path or scope"),
    Mutation("emitter_tent_missing", "mi_ellipse/emitter_sampling.py",
             "uv = (mi.Point2f(pos) + 0.5 + mi.warp.square_to_tent(rest)) * inv_res",
             "uv = (mi.Point2f(pos) + rest) * inv_res",
             ("tests/test_emitter_sampling.py",), "bilinear emitters sampled as nearest"),
    Mutation("empty_partials_not_bilinear", "mi_ellipse/ellipse.py",
             "    if dr.width(si.duv_dx) == 0 or dr.width(si.duv_dy) == 0:",
             "    if False:",
             ("tests/test_mitsuba_bitmap.py",), "a default interaction's empty partials reach the filter"),

    # ---- where features meet: the film kernel under projections
    Mutation("film_projection_shape_partials", "plugins/ellipse_bitmap.py",
             "duv_dx, duv_dy, self._to_uv, lk.w0, lk.h0)",
             "*uv_partials(si), self._to_uv, lk.w0, lk.h0)",
             ("tests/test_film_projection.py",),
             "kernel=film under a projection fed the shape's uv partials, not the projection's Jacobian"),
    Mutation("film_footprint_without_to_uv", "plugins/ellipse_bitmap.py",
             "duv_dx, duv_dy, self._to_uv, lk.w0, lk.h0)",
             "duv_dx, duv_dy, mi.Transform3f(), lk.w0, lk.h0)",
             ("tests/test_film_projection.py",),
             "kernel=film's footprint not mapped by to_uv's linear part (the uv still are)"),
    # ---- strata and the user's settings
    Mutation("spp_exponent_overridden_by_strata", "mi_ellipse/path/loop.py",
             "if differentials and strata is not None and self.spp_exponent_default:",
             "if differentials and strata is not None:",
             ("tests/test_strata_settings.py",), "a user's spp_exponent silently replaced by the strata"),
    Mutation("eccentricity_scale_min", "mi_ellipse/film_kernel.py",
             "self.eccentricity_scale = max(self.aspect,",
             "self.eccentricity_scale = min(self.aspect,",
             ("tests/test_strata_settings.py",), "the clamp's strata scaling max(nx/ny, sqrt spp) as the min"),
    Mutation("strata_columns_use_ny", "mi_ellipse/path/strata.py",
             "(mi.Float(mi.UInt32(sample) - row * nx) + 0.5) * (1.0 / nx),",
             "(mi.Float(mi.UInt32(sample) - row * nx) + 0.5) * (1.0 / ny),",
             ("tests/test_strata_settings.py",), "stratum columns placed with the row count"),
    Mutation("explicit_zero_exponent_as_default", "plugins/ellipse_path.py",
             'self.spp_exponent_default = "spp_exponent" not in props',
             'self.spp_exponent_default = float(props.get("spp_exponent", 0.0)) == 0.0',
             ("tests/test_strata_settings.py",),
             "a user's spp_exponent = 0 taken for the default (stratum footprints, not the pixel's)"),
    Mutation("one_vertex_branch_full_pixel", "mi_ellipse/path/loop.py",
             "fp_ok = self._footprint_at(si, ray, fp, self.offset, c.fp_scale,",
             "fp_ok = self._footprint_at(si, ray, fp, self.offset, (1.0, 1.0),",
             ("tests/test_strata_settings.py",), "max_depth 1 (no loop) hands textures the pixel's footprint"),
    Mutation("rough_camera_not_strata_scaled", "mi_ellipse/path/footprints.py",
             "cam_x, cam_y = _camera_partials(si, *cam, self._held.axis)",
             "cam_x, cam_y = (c * (1.0 / f) for c, f in\n"
             "                                zip(_camera_partials(si, *cam, self._held.axis), fp_scale))",
             ("tests/test_strata_settings.py",), "rough=camera footprints keep the full pixel at strata"),
    # ---- non-square strata and the film kernel's construction
    Mutation("film_y_reach_from_x_rows", "mi_ellipse/filters/film_level.py",
             "pair_y, ry = axis_weight(blur_y, ky_tab, kernel.y_offset, BLUR_ROWS)",
             "pair_y, ry = axis_weight(blur_y, ky_tab, kernel.y_offset, 0)",
             ("tests/test_film_strata.py",), "the y axis's support read from the x axis's rows"),
    Mutation("film_y_rows_from_x_rows", "mi_ellipse/filters/film_level.py",
             "pair_y, ry = axis_weight(blur_y, ky_tab, kernel.y_offset, BLUR_ROWS)",
             "pair_y, ry = axis_weight(blur_y, ky_tab, 0, BLUR_ROWS)",
             ("tests/test_film_strata.py",), "the y axis's kernel read from the x axis's rows"),
    Mutation("film_y_support_from_x", "mi_ellipse/filters/film_level.py",
             "kx_tab.support, dr.abs(f11) * ky_tab.support",
             "kx_tab.support, dr.abs(f11) * kx_tab.support",
             ("tests/test_film_strata.py",), "the support's y extent from the x axis's support"),
    Mutation("film_coarse_levels_tent_blur", "mi_ellipse/filters/film_level.py",
             "var = dr.select(lvl == 0, 1.0 / 6.0, 1.0 / 12.0) if not isinstance(lvl, int) else (\n"
             "            1.0 / 6.0 if lvl == 0 else 1.0 / 12.0)",
             "var = dr.select(lvl == 0, 1.0 / 6.0, 1.0 / 6.0) if not isinstance(lvl, int) else (\n"
             "            1.0 / 6.0)",
             ("tests/test_film_strata.py",), "coarse levels blurred with level 0's tent variance (1/6, not 1/12)"),
    Mutation("film_blend_off_centre", "mi_ellipse/filters/film.py",
             "t = dr.clip((t - 0.5) * (1.0 / _FILM_BLEND) + 0.5, 0.0, 1.0)",
             "t = dr.clip((t - 0.375) * (1.0 / _FILM_BLEND) + 0.5, 0.0, 1.0)",
             ("tests/test_film_strata.py",), "the film lookup's level blend an eighth of a level off centre"),
    Mutation("fine_tolerance_at_4_strata", "mi_ellipse/film_kernel.py",
             "IDENTITY_TOLERANCE if n <= FINE_STRATA else",
             "IDENTITY_TOLERANCE if n < FINE_STRATA else",
             ("tests/test_film_strata.py",), "4 strata an axis solved to the finer tolerance"),
    Mutation("film_reach_rows_swapped", "mi_ellipse/film_kernel.py",
             "self.reach = np.concatenate([x.reach, y.reach]).astype(np.float32)",
             "self.reach = np.concatenate([y.reach, x.reach]).astype(np.float32)",
             ("tests/test_film_strata.py",), "each axis's loop bound read from the other axis's reach rows"),
    Mutation("lattice_offset_parity_swapped", "mi_ellipse/film_kernel.py",
             "return 0.0 if n % 2 else 0.5",
             "return 0.5 if n % 2 else 0.0",
             ("tests/test_film_strata.py",), "the stratum-centre lattice offset by half a stratum for odd n, none for even"),
    # ---- the AD replay at every depth
    Mutation("ad_primal_skipped_at_depth_2", "mi_ellipse/path/replay.py",
             "if self.max_depth > 1 or primal_image:",
             "if self.max_depth > 2 or primal_image:",
             ("tests/test_ad_depth.py",), "the replay's primal pass skipped at max_depth 2"),
    Mutation("ad_emitter_area_jacobian_dropped", "mi_ellipse/path/replay.py",
             "return ds, em_weight * dr.relative_grad(J)",
             "return ds, em_weight",
             ("tests/test_ad_depth.py",), "the emitter sample's area Jacobian gradient dropped"),
    Mutation("ad_bsdf_area_jacobian_dropped", "mi_ellipse/path/replay.py",
             "return L * dr.relative_grad(bsdf_val) * dr.relative_grad(J)",
             "return L * dr.relative_grad(bsdf_val)",
             ("tests/test_ad_depth.py",), "the BSDF sample's area Jacobian gradient dropped"),
    Mutation("ad_emitter_direction_detached", "mi_ellipse/path/replay.py",
             "ds_diff.d = dr.select(textured, ds_diff.d, dr.normalize(ds.p - si.p))",
             "ds_diff.d = dr.select(textured, ds_diff.d, ds.d)",
             ("tests/test_ad_depth.py",),
             "the direction to an emitter sample does not follow the moving shading point"),
    Mutation("ad_bsdf_direction_detached", "mi_ellipse/path/replay.py",
             "wo_world = dr.replace_grad(ray_next.d, dr.select(\n"
             "                si_next.is_valid(), dr.normalize(si_next.p - si.p), ray_next.d))",
             "wo_world = ray_next.d",
             ("tests/test_ad_depth.py",),
             "the direction to the BSDF sample's next vertex does not follow the moving shading point"),

    # ---- a reviewer's fresh list (written from the code alone)
    Mutation('strata_fp_scale_axes_swapped', 'mi_ellipse/path/loop.py',
             'fp_scale = (1.0 / strata[0], 1.0 / strata[1])',
             'fp_scale = (1.0 / strata[1], 1.0 / strata[0])  # MUTATION',
             FILM_TESTS + PATH_TESTS + ("tests/test_strata_settings.py",), "Non-square strata x footprint axes: at 2, 8, 32 spp (nx != ny) the x partials are scaled by 1/ny and the y partials by 1/nx, so each sample's footprint is the transposed stratum rather than its own."),
    Mutation('film_kernel_y_axis_built_for_nx', 'mi_ellipse/film_kernel.py',
             'ty = axis_table(f, radius, ny, is_box, key)',
             'ty = axis_table(f, radius, nx, is_box, key)  # MUTATION',
             ("tests/test_film_kernel.py", "tests/test_film_strata.py", "tests/test_film_renders.py"), "Film kernel x non-square strata: the y axis's table is solved for nx strata, so for smooth films at 2x1, 4x2, 8x4 strata the y kernel (and its reach) is the x one and the splat identity fails along y."),
    Mutation('jit_downsample_rounds_first_tap', 'mi_ellipse/pyramid.py',
             'first = dr.floor(lo)',
             'first = dr.round(lo)  # MUTATION',
             ("tests/test_oracles.py", "tests/test_freeze.py", "tests/test_differentiable.py") + BITMAP_TESTS, 'Odd pyramid sizes x JIT build: the Dr.Jit fractional box filter starts at the rounded (not floored) fine index, dropping part of the first overlapped texel for odd sizes, so JIT coarse levels differ from the numpy/scalar build and stop preserving the mean (even sizes unaffected).'),
    Mutation('repeat_step_wrapped_off_by_one', 'mi_ellipse/filters/texels.py',
             'return dr.select(xw >= n, xw - n, xw)',
             'return dr.select(xw > n, xw - n, xw)  # MUTATION',
             FILTER_TESTS + ("tests/test_film_kernel.py", "tests/test_stability.py"), "Repeat wrap mode x span loops (EWA / film kernel): a span crossing a level's far edge reads slot xw == n unwrapped, i.e. the next row's first texel or another level's texels, instead of texel 0 of the same line."),
    Mutation('film_level_divides_by_clamp_widening', 'mi_ellipse/filters/film.py',
             'lvl = level_of(0.5 * e.minor * widen, max_minor * kernel.level_texels,',
             'lvl = level_of(0.5 * e.minor / widen, max_minor * kernel.level_texels,  # MUTATION',
             ("tests/test_film_kernel.py", "tests/test_strata_settings.py"), 'Level choice x eccentricity clamp (film kernel): where the clamp widened the minor axis the level is moved finer by log2(widen) instead of coarser, so eccentric footprints get a lower footprint_level and more texels.'),
    Mutation('texel_map_dy_skips_to_uv', 'mi_ellipse/ellipse.py',
             'dy = to_uv @ finite(duv_dy)',
             'dy = finite(duv_dy)  # MUTATION',
             FILTER_TESTS + ("tests/test_film_projection.py",), "to_uv x footprint (EWA, trilinear, anisotropic and the film kernel's map): the y partial is not transformed by to_uv's linear part, so a scaled or rotated to_uv gives a wrong footprint ellipse / level (identity to_uv unaffected)."),
    Mutation('emitter_sampling_filtered_as_nearest', 'plugins/ellipse_bitmap.py',
             'self.filter_type != "nearest", self.wrap_mode)',
             'self.filter_type == "bilinear", self.wrap_mode)  # MUTATION',
             ("tests/test_emitter_sampling.py",), "Emitter sampling x filter_type: textured area emitters / projectors with trilinear, anisotropic or ewa textures sample positions and report pdfs with the nearest (uniform-in-texel) reconstruction instead of bitmap's bilinear tent."),
    Mutation('device_rebuild_keeps_stale_emitter_distribution', 'plugins/ellipse_bitmap.py',
             'self._texels_changed_for_sampling()  # on the device, if it was built',
             'pass  # MUTATION',
             ("tests/test_emitter_sampling.py", "tests/test_freeze.py"), 'Data updates (params.update / frozen step, JIT on-device rebuild) x emitter sampling: a same-shape data change rebuilds the pyramid but keeps the old sampling distribution, so sample_position / pdf_position follow the old texels.'),
    Mutation('ad_replay_differentials_scaled_by_sqrt_spp', 'mi_ellipse/path/replay.py',
             'kw = dict(differentials=diff, diff_scale=1.0,',
             'kw = dict(differentials=diff, diff_scale=float(spp) ** 0.5,  # MUTATION',
             ("tests/test_ellipse_path_ad.py", "tests/test_ad_depth.py"), "AD replay x strata / spp: the gradient passes treat camera differentials as if scaled by 1/sqrt(spp) (the C++ loop's convention used by sample()), so for spp > 1 replayed footprints are sqrt(spp) times the primal's and gradients no longer match finite differences of render()."),
    Mutation('scalar_film_reconstruction_variance_swapped', 'mi_ellipse/filters/film_level.py',
             '1.0 / 6.0 if lvl == 0 else 1.0 / 12.0)',
             '1.0 / 12.0 if lvl == 0 else 1.0 / 6.0)  # MUTATION',
             ("tests/test_film_kernel.py", "tests/test_film_strata.py"), 'Scalar variant x film kernel: the per-texel reconstruction variance (tent 1/6 at level 0, box 1/12 above) is swapped only on the scalar (Python int level) branch, so scalar film-kernel lookups blur differently from the JIT ones.'),
]


# ---------------------------------------------------------------- running
def _copy_tree(dest: Path) -> Path:
    tree = dest / "tree"
    ignore = shutil.ignore_patterns(".venv", ".git", "__pycache__", ".pytest_cache",
                                    ".hypothesis", "out", "*.egg-info")
    shutil.copytree(ROOT, tree, ignore=ignore, symlinks=True)
    # The editable install maps mi_ellipse.plugins to this checkout's
    # plugins/; a package folder in the copy's mi_ellipse wins over it.
    (tree / "mi_ellipse" / "plugins").symlink_to(Path("..") / "plugins")
    return tree


def _env(tree: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(tree)] + [p for p in
                                        env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def _check_imports(tree: Path) -> None:
    code = ("import mitsuba as mi; mi.set_variant('scalar_rgb'); import mi_ellipse; "
            "import mi_ellipse.plugins.ellipse_bitmap as b, mi_ellipse.plugins.ellipse_path as p; "
            "print(mi_ellipse.__file__); print(b.__file__); print(p.__file__)")
    out = subprocess.run([str(PYTHON), "-c", code], cwd=tree, env=_env(tree),
                         capture_output=True, text=True)
    files = out.stdout.split()
    print("imported from:", *files, sep="\n  ")
    real = str(tree.resolve())
    if out.returncode or len(files) != 3 or not all(
            os.path.realpath(f).startswith(real + os.sep) for f in files):
        sys.exit(f"mutations.py: the copy is not what gets imported (expected files under "
                 f"{real}):\n{out.stdout}{out.stderr}")


def _pytest(tree: Path, tests, timeout: float, stop_first: bool = True):
    """(passed?, first failing test or error line, seconds)."""
    cmd = [str(PYTHON), "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rf"]
    cmd += (["-x"] if stop_first else []) + list(tests)
    t0 = time.perf_counter()
    try:
        out = subprocess.run(cmd, cwd=tree, env=_env(tree), capture_output=True, text=True,
                             timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, f"timeout after {timeout:.0f} s", time.perf_counter() - t0
    seconds = time.perf_counter() - t0
    text = out.stdout + out.stderr
    if out.returncode == 0:
        return True, "", seconds
    failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", text, re.M)
    if failed:
        return False, failed[0], seconds
    tail = [ln for ln in text.strip().splitlines() if ln.strip()][-1:] or ["?"]
    return False, f"rc {out.returncode}: {tail[0][:80]}", seconds


def _apply(tree: Path, m: Mutation) -> str:
    path = tree / m.path
    text = path.read_text()
    n = text.count(m.old)
    if n != 1:
        raise SystemExit(f"mutations.py: mutation {m.name!r}: the text to replace occurs "
                         f"{n} times in {m.path} (must be exactly once):\n{m.old}")
    path.write_text(text.replace(m.old, m.new))
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="mutation names to run")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per pytest run")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.only or m.name in args.only]
    if args.list:
        for m in MUTATIONS:
            print(f"{m.name:28s} {m.path:28s} {m.why}")
        return 0
    unknown = set(args.only or ()) - {m.name for m in MUTATIONS}
    if unknown:
        sys.exit(f"mutations.py: unknown mutation(s) {sorted(unknown)}; see --list")

    with tempfile.TemporaryDirectory(prefix="mutations-") as tmp:
        tree = _copy_tree(Path(tmp))
        _check_imports(tree)
        # Every text must be found before anything runs (fail loudly, early).
        for m in chosen:
            original = _apply(tree, m)
            (tree / m.path).write_text(original)
        files = sorted({t for m in chosen for t in m.tests})
        print(f"baseline: {' '.join(files)}")
        ok, first, seconds = _pytest(tree, files, args.timeout, stop_first=False)
        print(f"  {'passed' if ok else 'FAILED: ' + first} ({seconds:.0f} s)")
        if not ok:
            sys.exit("mutations.py: the unmutated copy fails its tests; fix that first")
        rows = []
        for m in chosen:
            original = _apply(tree, m)
            try:
                passed, first, seconds = _pytest(tree, m.tests, args.timeout)
            finally:
                (tree / m.path).write_text(original)
            verdict = "SURVIVED" if passed else "killed"
            rows.append((m, verdict, first, seconds))
            print(f"  {m.name}: {verdict} {first} ({seconds:.0f} s)", flush=True)

    print()
    print("| mutation | file | replaces | verdict | first failing test | s |")
    print("|---|---|---|---|---|---|")
    for m, verdict, first, seconds in rows:
        # (the first line the mutation changes)
        old = next((a for a, b in zip(m.old.splitlines(), m.new.splitlines()) if a != b),
                   m.old).strip()
        old = old if len(old) <= 60 else old[:57] + "..."
        print(f"| {m.name} | {m.path} | `{old}` | {verdict} | {first or '-'} | {seconds:.0f} |")
    survived = [m.name for m, v, *_ in rows if v == "SURVIVED"]
    print(f"\n{len(rows) - len(survived)} of {len(rows)} killed"
          + (f"; survived: {', '.join(survived)}" if survived else ""))
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
