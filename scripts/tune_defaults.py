"""Sweep ellipse_bitmap's footprint parameters on a scene: RMSE against the
cached box reference, and mean texels touched, at 1 spp (pixel centres).

    python scripts/tune_defaults.py [--scene scenes/plane.xml] [--out docs/tuning.md]

Accuracy only (deterministic at pixel centres), so a busy machine doesn't
change the numbers; costs are texel counts (from the footprint AOVs), timing
is the benchmark's job.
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
    args = ap.parse_args(argv)

    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_ellipse
    mi_ellipse.register()
    from mi_ellipse.plugins.ellipse_path import footprint_textures
    from mi_ellipse.reference import get_reference, BOX
    from mi_ellipse.scenes import SceneFile, load_scene
    from mi_ellipse.textures import ensure_scene_textures

    path = Path(args.scene)
    ensure_scene_textures(path)
    sf = SceneFile.read(path)
    params = sf.params({})
    ref = get_reference(sf, params).image(BOX)
    scene = load_scene(sf, params)
    tex = footprint_textures(scene)[0][0]
    grid = [list(map(float, getattr(args, k).split(","))) for k in
            ("radius", "max_minor_texels", "reconstruction", "max_eccentricity", "alpha")]
    rows = []
    for r, m, rec, e, a in itertools.product(*grid):
        tex.settings.update(radius=r, max_minor_texels=m, reconstruction=rec,
                            max_eccentricity=e, alpha=a)
        tex._build(tex.texels)
        img = np.array(mi.render(scene, spp=1, seed=0))[..., :3]
        rmse = float(np.sqrt(np.mean((img - ref) ** 2)))
        count = _mean_texels(scene, tex)
        rows.append((r, m, rec, e, a, rmse, count))
        print(f"radius={r:g} max_minor_texels={m:g} reconstruction={rec:g} "
              f"max_eccentricity={e:g} alpha={a:g}: RMSE {rmse:.5f}, texels {count:.1f}",
              flush=True)
    rows.sort(key=lambda t: t[5])
    lines = [f"# Footprint parameter sweep on `{args.scene}` (1 spp, pixel centres, box reference)",
             "", "`python scripts/tune_defaults.py --scene " + args.scene + "`", "",
             "| radius | max_minor_texels | reconstruction | max_eccentricity | alpha | RMSE "
             "| texels/lookup |", "|---|---|---|---|---|---|---|"]
    lines += [f"| {r:g} | {m:g} | {rec:g} | {e:g} | {a:g} | {x:.5f} | {c:.1f} |"
              for r, m, rec, e, a, x, c in rows]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)


def _mean_texels(scene, tex):
    """Mean texels per lookup over the image's primary hits."""
    from mi_ellipse.bench_filter import primary_hits
    si = primary_hits(scene)
    count = np.array(tex.footprint_info(si, si.is_valid())[3])
    valid = np.array(si.is_valid())
    return float(count[valid].mean())


if __name__ == "__main__":
    main()
