"""The parts of the ``ellipse_path`` integrator (``plugins/ellipse_path.py``
keeps the Mitsuba-facing class and its manual): ``scene`` (which textures
need footprints), ``strata`` (sample placement and the film kernel),
``render`` (the primal render's blocks), ``footprints`` (ray differentials
and the footprint at a hit), ``loop`` (the path loop) and ``replay`` (the
differential phases: path replay)."""
