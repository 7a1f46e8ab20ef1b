"""Sweep ellipse_bitmap's footprint parameters on a scene: RMSE against the
cached box reference, mean texels touched, and render time, at 1 spp
(pixel centres).

    python scripts/tune_defaults.py [--scene scenes/plane.xml] [--out docs/tuning.md]

The RMSE is deterministic (pixel centres) and the texel counts come from the
footprint AOVs, so a busy machine changes neither. Times are the
median over ``--runs`` pairs of renders of the ratio to the same scene
rendered with ``filter_type=bilinear`` by the same integrator with the same
differentials (the tunables are opaque JIT values: every row runs the same
kernel).
"""
import argparse
import itertools
from pathlib import Path

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="scenes/plane.xml")
    ap.add_argument("--out", default=None)
    ap.add_argument("--radius", default="0.5,0.6,0.7,0.8,0.9")
    ap.add_argument("--max_minor_texels", default="0.5,1,2")
    ap.add_argument("--reconstruction", default="0.25,0.5,1")
    ap.add_argument("--max_eccentricity", default="8,16")
    ap.add_argument("--alpha", default="2")
    ap.add_argument("--runs", type=int, default=7, help="timed renders per row (0: no timing)")
    args = ap.parse_args(argv)

    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_ellipse
    mi_ellipse.register()
    from mi_ellipse import metrics
    from mi_ellipse.path.scene import footprint_textures
    from mi_ellipse.bench.reference import get_reference, BOX
    from mi_ellipse.bench.scenes import SceneFile, ensure_scene_textures, load_scene

    path = Path(args.scene)
    ensure_scene_textures(path)
    sf = SceneFile.read(path)
    params = sf.params({})
    ref = get_reference(sf, params).image(BOX)
    scene = load_scene(sf, params)
    tex = footprint_textures(scene)[0][0]
    # Same integrator, same differentials for both filters (ellipse_path
    # would skip them for bilinear alone).
    if hasattr(scene.integrator(), "differentials"):
        scene.integrator().differentials = "on"
    grid = [list(map(float, getattr(args, k).split(","))) for k in
            ("radius", "max_minor_texels", "reconstruction", "max_eccentricity", "alpha")]
    rows = []
    for r, m, rec, e, a in itertools.product(*grid):
        tex.settings.update(radius=r, max_minor_texels=m, reconstruction=rec,
                            max_eccentricity=e, alpha=a)
        tex.apply_settings()
        img = np.array(mi.render(scene, spp=1, seed=0))[..., :3]
        rmse = metrics.rmse(img, ref)
        count = _mean_texels(scene, tex)
        ratio = float("nan")
        if args.runs:
            ratio = _time_ratio(scene, tex, args.runs)
        rows.append((r, m, rec, e, a, rmse, count, ratio))
        print(f"radius={r:g} max_minor_texels={m:g} reconstruction={rec:g} "
              f"max_eccentricity={e:g} alpha={a:g}: RMSE {rmse:.5f}, texels {count:.1f}, "
              f"time x bilinear {ratio:.2f}", flush=True)
    rows.sort(key=lambda t: t[5])
    lines = [f"# Footprint parameter sweep on `{args.scene}` (1 spp, pixel centres, box reference)",
             "", "`python scripts/tune_defaults.py " + " ".join(
                 f"--{k} {v}" for k, v in vars(args).items() if k != "out") + "`", "",
             "| radius | max_minor_texels | reconstruction | max_eccentricity | alpha | RMSE "
             "| texels/lookup | render time × bilinear |", "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r:g} | {m:g} | {rec:g} | {e:g} | {a:g} | {x:.5f} | {c:.1f} | {t:.2f} |"
              for r, m, rec, e, a, x, c, t in rows]
    timed = [row for row in rows if row[7] == row[7]]  # not NaN
    if timed:
        fastest = min(timed, key=lambda row: row[7])
        lines += ["", f"Fastest row: {fastest[7]:.2f}x bilinear (radius {fastest[0]:g}, "
                  f"max_minor_texels {fastest[1]:g}, reconstruction {fastest[2]:g}, "
                  f"max_eccentricity {fastest[3]:g}: {fastest[6]:.1f} texels/lookup, "
                  f"RMSE {fastest[5]:.5f})."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)


def _time_ratio(scene, tex, runs):
    """Median over ``runs`` pairs of 1-spp renders of (time with ``tex`` as
    EWA) / (time with it bilinear)."""
    import statistics
    from mi_ellipse.bench.scenes import filter_times
    t = filter_times(scene, tex, ("ewa", "bilinear"), runs)
    return statistics.median(e / b for e, b in zip(t["ewa"], t["bilinear"]))


def _mean_texels(scene, tex):
    """Mean texels per lookup over the image's primary hits."""
    from mi_ellipse.bench.filter_bench import primary_hits
    si = primary_hits(scene)
    count = np.array(tex.footprint_info(si, si.is_valid())[3])
    valid = np.array(si.is_valid())
    return float(count[valid].mean())


if __name__ == "__main__":
    main()
