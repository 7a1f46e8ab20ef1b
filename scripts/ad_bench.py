"""Backward-pass time and peak memory of ``ellipse_path`` (path replay, EWA
texture) against its own primal and against Mitsuba's ``prb`` + ``bitmap``
on the same scene at the same spp.

Two scenes: the horizon plane of ``scenes/plane.xml`` (an emissive
checkerboard seen directly, max_depth 1; the texels are the parameter) and a
Cornell box whose floor is textured (diffuse reflectance, max_depth 2, 4, 16;
at max_depth 1 only its light is seen, the floor has no gradient:
path replay keeps backward memory flat in the depth). One scene is loaded at
a time; every timing is the median of ``--runs`` after one warm-up (which
compiles the kernels), in one process, so ratios compare like with like.
Peak memory is Dr.Jit's allocation watermark during the backward pass
(``dr.detail.malloc_watermark``), texel buffers and the image included.

Run:

    .venv/bin/python scripts/ad_bench.py [--res 1024] [--box-res 512] [--spp 1] [--runs 5] [--out docs/ad_bench.md]

The defaults are about a megapixel (1024x768 at 1 spp, 512x512 at 4 spp),
where cost targets are set: at 256x192 fixed per-render costs dominate.
"""
from __future__ import annotations

import argparse
import gc
import statistics
import time
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

mi.set_variant("llvm_ad_rgb")

import mi_ellipse  # noqa: E402  (registers the plugins)
from mi_ellipse.bench.textures import checker  # noqa: E402


def _texture(kind, data, repeats):
    uv = mi.ScalarTransform4f().scale([repeats, repeats, 1])
    if kind == "bitmap":
        return {"type": "bitmap", "data": mi.TensorXf(data), "to_uv": uv}
    return {"type": "ellipse_bitmap", "data": mi.TensorXf(data), "filter_type": "ewa",
            "to_uv": uv}


def plane(kind, integrator, res, max_depth=1):
    """scenes/plane.xml with an in-memory 256^2 checkerboard."""
    data = checker(256, 8).astype(np.float32) / 255.0
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": integrator, "max_depth": max_depth},
        "sensor": {"type": "perspective", "fov": 45, "fov_axis": "x",
                   "to_world": mi.ScalarTransform4f().look_at(
                       origin=[0, 1, 0], target=[0, -0.15, -5], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res * 3 // 4,
                            "rfilter": {"type": "box"}}},
        "plane": {"type": "rectangle",
                  "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(1000),
                  "emitter": {"type": "area", "radiance": _texture(kind, data, 781.25)}}})


def cornell(kind, integrator, res, max_depth):
    """Mitsuba's Cornell box, the floor's reflectance a checkerboard."""
    d = mi.cornell_box()
    d["integrator"] = {"type": integrator, "max_depth": max_depth}
    d["sensor"]["film"].update(width=res, height=res, rfilter={"type": "box"})
    data = 0.2 + 0.6 * checker(256, 8).astype(np.float32) / 255.0
    d["floor"]["bsdf"] = {"type": "diffuse", "reflectance": _texture(kind, data, 4.0)}
    return mi.load_dict(d)


def _key(params):
    return [k for k in params.keys() if k.endswith(".data")][0]


def measure(scene, spp, runs):
    """(primal s, backward s, backward peak MiB) medians over ``runs``."""
    params = mi.traverse(scene)
    key = _key(params)
    with dr.suspend_grad():
        target = mi.render(scene, spp=spp, seed=10_000) * 0.9
        dr.eval(target)
    primal, backward, peak = [], [], []
    for it in range(runs + 1):
        # Primal alone (what a user renders), no gradients tracked.
        t0 = time.perf_counter()
        with dr.suspend_grad():
            image = mi.render(scene, spp=spp, seed=it)
            dr.eval(image)
        # (dr.eval only launches an LLVM kernel: without the sync the primal
        # read as 4 ms at 1024x768 and its remaining run landed in the next
        # timing.)
        dr.sync_thread()
        t1 = time.perf_counter()
        # An optimisation step's render: primal with gradients, then backward.
        dr.enable_grad(params[key])
        params.set_dirty(key)
        params.update()          # (ellipse_bitmap: the pyramid graph anew)
        dr.eval(params[key])
        image = mi.render(scene, params, spp=spp, seed=it)
        loss = dr.mean(dr.square(image - target), axis=None)
        dr.eval(loss)
        dr.sync_thread()
        gc.collect()
        dr.detail.malloc_clear_statistics()
        t2 = time.perf_counter()
        dr.backward(loss)
        grad = dr.grad(params[key])
        dr.eval(grad)
        dr.sync_thread()
        t3 = time.perf_counter()
        mem = dr.detail.malloc_watermark(dr.JitBackend.LLVM) / 2**20
        assert float(dr.max(dr.abs(grad), axis=None).array[0]) > 0, "zero gradient"
        dr.disable_grad(params[key])
        del image, loss, grad
        if it > 0:   # the first run compiles
            primal.append(t1 - t0)
            backward.append(t3 - t2)
            peak.append(mem)
    return statistics.median(primal), statistics.median(backward), statistics.median(peak), \
        (min(backward), max(backward))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, default=1024, help="plane film width (height 3/4)")
    ap.add_argument("--box-res", type=int, default=512, help="Cornell box film size")
    ap.add_argument("--spp", type=int, default=1, help="plane spp")
    ap.add_argument("--box-spp", type=int, default=4, help="Cornell box spp")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args(argv)
    mi_ellipse.register()

    rows = []
    cases = [("plane", 1, plane, args.res, args.spp)]
    cases += [("cornell", depth, cornell, args.box_res, args.box_spp) for depth in (2, 4, 16)]
    for name, depth, make, res, spp in cases:
        out = {}
        for label, kind, integ in (("ellipse_path + ewa", "ewa", "ellipse_path"),
                                   ("prb + bitmap", "bitmap", "prb")):
            scene = make(kind, integ, res, max_depth=depth)
            out[label] = measure(scene, spp, args.runs)
            del scene
            gc.collect()
            p, b, m, (lo, hi) = out[label]
            print(f"{name:8s} depth {depth:2d} {label:19s} primal {p * 1e3:7.1f} ms  "
                  f"backward {b * 1e3:7.1f} ms ({lo * 1e3:.1f}-{hi * 1e3:.1f})  "
                  f"peak {m:7.1f} MiB", flush=True)
        e, r = out["ellipse_path + ewa"], out["prb + bitmap"]
        rows.append((name, depth, res, spp, e, r))

    lines = ["| scene | max_depth | ewa primal ms | ewa backward ms | backward / own primal "
             "| prb+bitmap primal ms | prb+bitmap backward ms | ewa / prb backward "
             "| ewa peak MiB | prb peak MiB |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, depth, res, spp, e, r in rows:
        size = f"{res}x{res * 3 // 4}" if name == "plane" else f"{res}x{res}"
        lines.append(f"| {name} {size} {spp}spp | {depth} | {e[0] * 1e3:.1f} | {e[1] * 1e3:.1f} | "
                     f"{e[1] / e[0]:.2f}x | {r[0] * 1e3:.1f} | {r[1] * 1e3:.1f} | "
                     f"{e[1] / r[1]:.2f}x | {e[2]:.1f} | {r[2]:.1f} |")
    table = "\n".join(lines)
    print(table)
    if args.out:
        args.out.write_text(f"`python scripts/ad_bench.py {' '.join(argv or [])}`"
                            f" (median of {args.runs} after a warm-up)\n\n{table}\n")


if __name__ == "__main__":
    import sys
    main(sys.argv[1:])
