"""Render time of EWA vs bilinear with the same integrator and the same
differentials (the cost of the filter in a render), on scenes/plane.xml at 1 spp.

    python scripts/render_ratio.py [--res 256,512] [--runs 9]

`ellipse_path` is forced to trace differentials for both (`differentials=on`),
so the ratio is the cost of the filter alone. The plane's texture is switched
between the two filters in interleaved rounds after a warm-up round
(`mi_ellipse.bench.scenes.filter_times`); printed are the median times and the
median of the per-round ratios, twice per resolution.
"""
import argparse
import statistics
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", default="256,512")
    ap.add_argument("--runs", type=int, default=9)
    args = ap.parse_args(argv)
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_ellipse
    mi_ellipse.register()
    from mi_ellipse.path.scene import footprint_textures
    from mi_ellipse.bench.scenes import SceneFile, filter_times, load_scene, release_scenes

    sf = SceneFile.read(ROOT / "scenes" / "plane.xml")
    for res in args.res.split(","):
        scene = load_scene(sf, sf.params({"res": res}))
        scene.integrator().differentials = "on"
        tex = footprint_textures(scene)[0][0]
        for _ in range(2):
            t = filter_times(scene, tex, ("bilinear", "ewa"), args.runs)
            b, e = (1e3 * statistics.median(t[k]) for k in ("bilinear", "ewa"))
            ratio = statistics.median(x / y for x, y in zip(t["ewa"], t["bilinear"]))
            print(f"{res}x{int(res) * 3 // 4}: bilinear {b:.1f} ms, ewa {e:.1f} ms, "
                  f"ewa / bilinear = {ratio:.2f}", flush=True)
        del scene, tex
        release_scenes()  # one scene alive at a time


if __name__ == "__main__":
    main()
