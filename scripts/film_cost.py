"""What the film-matched kernel costs at about a megapixel.

    python scripts/film_cost.py [--res 1024] [--runs 5] [--scenes plane,zoneplate,tunnel,mirror]
                                [--films box,gaussian] [--out docs/film_cost.md] [--texels]

For every bench scene and film: the render time at ``res`` x 3/4 ``res``, 1 spp,
of ``ellipse_bitmap`` ``ewa`` (``kernel=film``) with ``ellipse_path`` against
Mitsuba's own ``path`` + ``bitmap`` bilinear (the scene's built-in twin), what a
user switches from. One scene loaded at a time (every loaded scene's emitters
join the emitter dispatch), a warm-up render each, then the median of
``runs``; the two alternate ``rounds`` times so that a slow spell of the shared
machine hits both. The accuracy of the same renders is ``mi-ellipse bench``'s.
With ``--texels``: also the texels a lookup reads (mean and 99th percentile
over the pixels, the first footprint lookup of each, from ``ellipse_path``'s
``footprint_aovs``; an AOV is reconstructed by the film, so with a gaussian
film each pixel's count is a weighted mean of its neighbours'), a column of
the table.
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import drjit as dr
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")
import mi_ellipse  # noqa: E402,F401  (registers the plugins)
from mi_ellipse.bench import scenes  # noqa: E402


def _times(scene_file, params, runs):
    sc = scenes.load_scene(scene_file, params)
    out = []
    for k in range(runs + 1):
        t0 = time.perf_counter()
        dr.eval(mi.render(sc, spp=1, seed=k))
        dr.sync_thread()
        out.append(time.perf_counter() - t0)
    del sc
    scenes.release_scenes()
    return out[1:]  # after the warm-up render


def _texels(scene_file, params):
    """Mean and 99th percentile of the texels the first footprint lookup of
    a pixel reads (pixels with one), at 1 spp."""
    import numpy as np
    sc = scenes.load_scene(scene_file, params)
    depth = sc.integrator().max_depth
    integrator = mi.load_dict({"type": "ellipse_path", "footprint_aovs": True,
                               "max_depth": -1 if depth == 0xFFFFFFFF else int(depth)})
    count = np.array(mi.render(sc, integrator=integrator, spp=1))[..., -1]
    del sc, integrator
    scenes.release_scenes()
    count = count[count > 0]
    return float(count.mean()), float(np.percentile(count, 99))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=1024)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--scenes", default="plane,zoneplate,tunnel,mirror")
    ap.add_argument("--films", default="box,gaussian")
    ap.add_argument("--out", default=None)
    ap.add_argument("--texels", action="store_true",
                    help="also the texels a lookup reads (mean, 99th percentile)")
    args = ap.parse_args(argv)
    res = {"res": str(args.res), "res_y": str(args.res * 3 // 4)}
    lines = [f"# Film kernel cost: {args.res}x{args.res * 3 // 4}, 1 spp, `llvm_ad_rgb`", "",
             f"Command: `python scripts/film_cost.py --res {args.res} --runs {args.runs} "
             f"--rounds {args.rounds}{' --texels' if args.texels else ''}`. "
             f"Median of {args.runs} renders after a warm-up, {args.rounds} alternating "
             "rounds, one scene loaded at a time.", "",
             "| scene | film | ewa (film kernel) + ellipse_path | path + bitmap bilinear | ratio |"
             + (" texels a lookup (mean, p99) |" if args.texels else ""),
             "|---|---|---|---|---|" + ("---|" if args.texels else "")]
    print("\n".join(lines), flush=True)
    for name in args.scenes.split(","):
        sf = scenes.SceneFile.read(scenes.repo_scene(f"{name}.xml"))
        twin = sf.twin()
        for film in args.films.split(","):
            p = {**res, "rfilter": film}
            ours, theirs = [], []
            for _ in range(args.rounds):
                ours += _times(sf, {**p, "filter_type": "ewa"}, args.runs)
                theirs += _times(twin, {**p, "filter_type": "bilinear"}, args.runs)
            a, b = statistics.median(ours), statistics.median(theirs)
            lines.append(f"| {name} | {film} | {a * 1e3:.0f} ms | {b * 1e3:.0f} ms | "
                         f"{a / b:.2f}× |")
            if args.texels:
                mean, p99 = _texels(sf, {**p, "filter_type": "ewa"})
                lines[-1] += f" {mean:.1f}, {p99:.0f} |"
            print(lines[-1], flush=True)
    if args.out:
        Path(args.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
