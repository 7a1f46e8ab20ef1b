"""Render time of EWA vs bilinear with the same integrator and the same
differentials (issue 3's render-cost target), on scenes/plane.xml at 1 spp.

    python scripts/render_ratio.py [--res 256,512] [--runs 9]

`ellipse_path` is forced to trace differentials for both (`differentials=on`),
so the ratio is the cost of the filter alone. Medians of --runs after two
warm-up renders, one scene loaded at a time, both measured twice in one run.
"""
import argparse
import gc
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", default="256,512")
    ap.add_argument("--runs", type=int, default=9)
    args = ap.parse_args(argv)
    import drjit as dr
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_ellipse
    mi_ellipse.register()
    from mi_ellipse.textures import ensure_scene_textures

    scene_path = ROOT / "scenes" / "plane.xml"
    ensure_scene_textures(scene_path)
    xml = scene_path.read_text().replace("../cache", str(ROOT / "cache")).replace(
        '<integrator type="ellipse_path">',
        '<integrator type="ellipse_path"><string name="differentials" value="on"/>')

    def timed(**params):
        scene = mi.load_string(xml, **params)
        for _ in range(2):
            dr.eval(mi.render(scene, spp=1))
            dr.sync_thread()
        times = []
        for seed in range(args.runs):
            t0 = time.perf_counter()
            dr.eval(mi.render(scene, spp=1, seed=seed))
            dr.sync_thread()
            times.append(time.perf_counter() - t0)
        del scene
        gc.collect()
        return statistics.median(times) * 1e3

    for res in args.res.split(","):
        size = dict(res=res, res_y=str(int(res) * 3 // 4))
        for _ in range(2):
            b = timed(filter_type="bilinear", **size)
            e = timed(filter_type="ewa", **size)
            print(f"{res}x{int(res) * 3 // 4}: bilinear {b:.1f} ms, ewa {e:.1f} ms, "
                  f"ewa / bilinear = {e / b:.2f}", flush=True)


if __name__ == "__main__":
    main()
