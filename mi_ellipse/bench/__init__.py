"""The harness: what measures mi_ellipse, apart from what it is.

The library (``mi_ellipse``: pyramid, ellipse maths, film kernels, filters,
projections, mip-mapped EXR, image I/O, metrics and pictures, the scene
upgrade and the image-diff helpers of ``mi_ellipse.testing``, and the
plugins) never imports this package. Here live the benchmark scenes and
their converged references, the accuracy-vs-time benchmark, the comparison,
the plots, OpenImageIO's TextureSystem as a peer, the stability self-test,
the generated test textures and meshes, the per-lookup, integrator and
projection benchmarks, and the ``mi-ellipse`` command:

=====================  =====================================================
``scenes``             parsed XML scenes, their built-in twins, loading
``reference``          converged references (supersampled once, cached EXR)
``accuracy``           ``mi-ellipse bench``: error against time
``report``             the benchmark's bench.md (tables, summaries, targets)
``compare``            ``mi-ellipse compare``: side by side, crops, heat maps
``figures``            the benchmark's plots
``oiio_peer``          OpenImageIO's TextureSystem on the same lookups
``selftest``           ``mi-ellipse selftest``: the numerical-stability check
``textures``           generated test textures (checker, zone plate, ...)
``meshes``             generated test meshes
``filter_bench``       ``python -m mi_ellipse.bench.filter_bench``: per lookup
``integrator_bench``   ``python -m mi_ellipse.bench.integrator_bench``
``projection_bench``   ``python -m mi_ellipse.bench.projection_bench``
``cli``                the ``mi-ellipse`` command
=====================  =====================================================
"""
