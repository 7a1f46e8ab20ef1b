"""The lookups' tuned constants, in one place. Each line names the
measurement that set it; the measurements in full are in
``docs/performance.md`` ("Tuned constants of the lookups")."""

#: Largest alpha for which EWA's weights along a span come from a product
#: recurrence (two exp2 an iteration, not one a texel): up to it no factor of
#: the recurrence leaves ``exp2_clamped``'s range inside an ellipse.
_RECURRENCE_MAX_ALPHA = 20.0

#: Texels of a span per EWA loop iteration: 4, 5, 6, 8 gave 61, 60, 63, 65 ms
#: per 10^6 of the plane's lookups (mi_ellipse.bench.filter_bench, AVX-512).
_UNROLL = 4

#: The same for the film kernel's loop: 1, 2, 4, 8 gave 945, 717, 638, 664 ms
#: for 2 x 10^5 random footprints, gaussian film.
_FILM_UNROLL = 4

#: Width (levels) of the film lookup's blend around the midpoint of two
#: levels; one level outside it: widths 1, 0.4, 0.2 took the plane at
#: 1024x768 from 480 to 388 to 352 ms (gaussian film) for the same bench
#: RMSE to 1e-4.
_FILM_BLEND = 0.25

#: Where the box kernel's level-0 lookup magnifies, as the texel tent's std
#: along its shorter screen axis (strata): (texels along the screen axes,
#: texels turned 45 degrees), linear in sin 2 theta between. Zone plate,
#: texture-only RMSE, box film: both rises in spp gone (4 -> 64 spp 0.00058
#: -> 0.00019); aligned texels magnified as early took 1 spp 0.00064 -> 0.00083.
_BOX_MAGNIFY = (1.0, 0.3)

#: Gauss-Legendre points per axis of a magnified box lookup: 5 x 5 kept every
#: step in spp falling on the zone plate (4 x 4 left 32 -> 64 rising, 3 x 3
#: left 3 -> 4; the level-0 oracle 1.3e-5 median, 2 x 2 points 1.4e-4).
_BOX_GAUSS = 5

#: Where a smooth film kernel's level-0 lookup goes over to bilinear (texel
#: tent std, strata; texels 2 to 4 strata wide): the level-0 oracle's
#: median / max error for texels 4-10 strata wide 2.3e-2 / 6.1e-2 with the
#: kernel, 1.1e-3 / 5.6e-3 bilinear.
_MAGNIFY_BLEND = (0.8, 1.6)

#: The same for texels whose axes lie along the screen's (sliding with the
#: turn): for them the per-axis kernel is exact but for the tables; texels
#: 4-6 strata on the oracle 1.4e-3 / 8.3e-3 against bilinear's 2.1e-3 /
#: 1.4e-2; the zone plate's 8 -> 16 spp rise gone.
_MAGNIFY_BLEND_ALIGNED = (1.6, 2.8)
