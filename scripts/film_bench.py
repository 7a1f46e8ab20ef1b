"""Film-matched kernels against each film's own converged reference (issue 13).

    python scripts/film_bench.py [--scene scenes/plane.xml] [--res 256] [--ref-spp 4096]
                                 [--films box,gaussian] [--out docs/film_bench.md]

For each film (the scene's ``rfilter`` default): the reference is Mitsuba's
``path`` + ``bitmap`` bilinear (the scene's built-in twin) at ``--ref-spp``
jittered samples with that film; rows are RMSE (whole image) of ``ewa``
(``kernel=film``) over an spp sweep, ``ewa`` with ``kernel=gaussian`` and
``anisotropic`` at 1 spp, and bilinear + path at 1..256 spp, with the spp
bilinear needs for ewa's 1-spp error (log-log interpolation of its curve).
Then the render time at 1024x768, 1 spp: ewa (film kernel) against
``path`` + ``bitmap`` bilinear, interleaved, after a warm-up, median of 5.
"""
from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

mi.set_variant("llvm_ad_rgb")
import mi_ellipse  # noqa: E402  (registers the plugins)
from mi_ellipse.bench import scenes  # noqa: E402

SWEEP = (1, 2, 3, 4, 8, 16, 32, 64)
BILINEAR = (1, 4, 16, 64, 256)


def render(scene_file, params, spp, seed=0):
    scene = scenes.load_scene(scene_file, params)
    img = np.array(mi.render(scene, spp=spp, seed=seed), np.float64)[..., :3]
    del scene
    scenes.release_scenes()
    return img


def reference(twin, params, spp, chunk=256):
    acc = None
    scene = scenes.load_scene(twin, params)
    for k in range(max(1, spp // chunk)):
        img = np.array(mi.render(scene, spp=min(spp, chunk), seed=1000 + k), np.float64)[..., :3]
        acc = img if acc is None else acc + img
    del scene
    scenes.release_scenes()
    return acc / max(1, spp // chunk)


def rmse(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)))


def equivalent_spp(err, curve):
    """spp bilinear needs for ``err``, log-log interpolated on ``curve``
    [(spp, err)], extrapolated past its end with the last slope."""
    xs = np.log([s for s, _ in curve])
    ys = np.log([e for _, e in curve])
    y = math.log(err)
    for i in range(len(xs) - 1):
        if ys[i] >= y >= ys[i + 1]:
            t = (y - ys[i]) / (ys[i + 1] - ys[i])
            return float(math.exp(xs[i] + t * (xs[i + 1] - xs[i])))
    slope = (ys[-1] - ys[-2]) / (xs[-1] - xs[-2])
    if y > ys[0]:
        return float(math.exp(xs[0] + (y - ys[0]) / slope))
    return float(math.exp(xs[-1] + (y - ys[-1]) / slope))


def timing(scene_file, twin, params, runs=5):
    a = scenes.load_scene(scene_file, params)
    ta = []
    for k in range(runs + 1):
        t0 = time.perf_counter()
        dr.eval(mi.render(a, spp=1, seed=k))
        dr.sync_thread()
        ta.append(time.perf_counter() - t0)
    del a
    scenes.release_scenes()
    b = scenes.load_scene(twin, {**params, "filter_type": "bilinear"})
    tb = []
    for k in range(runs + 1):
        t0 = time.perf_counter()
        dr.eval(mi.render(b, spp=1, seed=k))
        dr.sync_thread()
        tb.append(time.perf_counter() - t0)
    del b
    scenes.release_scenes()
    return statistics.median(ta[1:]), statistics.median(tb[1:])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="scenes/plane.xml")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--ref-spp", type=int, default=4096)
    ap.add_argument("--films", default="box,gaussian")
    ap.add_argument("--timing-res", type=int, default=1024)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    sf = scenes.SceneFile.read(args.scene)

    twin = scenes.builtin_twin(sf)
    lines = [f"# Film-matched kernels: {args.scene}, {args.res}x{args.res * 3 // 4}, "
             f"reference path+bitmap bilinear at {args.ref_spp} spp with the same film", ""]
    for film in args.films.split(","):
        base = {"res": str(args.res), "res_y": str(args.res * 3 // 4), "rfilter": film}
        ref = reference(twin, {**base, "filter_type": "bilinear"}, args.ref_spp)
        curve = [(s, rmse(render(twin, {**base, "filter_type": "bilinear", "spp": str(s)}, s),
                          ref)) for s in BILINEAR]
        rows = []
        for s in SWEEP:
            e = rmse(render(sf, {**base, "filter_type": "ewa", "spp": str(s)}, s), ref)
            rows.append((f"ewa kernel=film {s} spp", e))
        rows.append(("ewa kernel=gaussian 1 spp",
                     rmse(render(sf, {**base, "filter_type": "ewa", "kernel": "gaussian"}, 1),
                          ref)))
        rows.append(("anisotropic 1 spp",
                     rmse(render(sf, {**base, "filter_type": "anisotropic"}, 1), ref)))
        lines += [f"## film `{film}`", "", "| method | RMSE | bilinear spp for it |", "|---|---|---|"]
        for name, e in rows:
            lines.append(f"| {name} | {e:.4f} | {equivalent_spp(e, curve):.0f} |")
        for s, e in curve:
            lines.append(f"| bitmap bilinear + path {s} spp | {e:.4f} | {s} |")
        lines.append("")
        print("\n".join(lines[-(len(rows) + len(curve) + 4):]), flush=True)
    tr = {"res": str(args.timing_res), "res_y": str(args.timing_res * 3 // 4), "rfilter": "gaussian"}
    te, tb = timing(sf, twin, {**tr, "filter_type": "ewa"}, runs=5)
    lines += [f"Time at {tr['res']}x{tr['res_y']}, 1 spp, gaussian film (median of 5 after a "
              f"warm-up): ewa kernel=film {te * 1e3:.0f} ms, path + bitmap bilinear "
              f"{tb * 1e3:.0f} ms, ratio {te / tb:.2f}", ""]
    print(lines[-2], flush=True)
    if args.out:
        Path(args.out).write_text("\n".join(lines))


if __name__ == "__main__":
    main()
