"""Per-lookup cost and pyramid error of the filters.

    python -m mi_ellipse.bench.filter_bench [--lanes 1000000] [--runs 5] [--out docs/filter_bench.md]

Part 1, throughput: 10^6 lookups whose (uv, duv_dx, duv_dy) come from the
pixels of a checkerboard plane running to the horizon (camera ray
differentials + ``compute_uv_partials``), evaluated by Mitsuba's built-in
``bitmap`` (bilinear) and each ``ellipse_bitmap`` filter type in
``llvm_ad_rgb``. Each timing is the median of ``--runs`` rounds (each round
times every method, the fastest of 3 back-to-back evaluations, so machine
load hits all alike) after a warm-up round (JIT compilation), with min-max
spread; texels touched (mean, p99, max) come from ``footprint_info``.

Part 2, the price of the pyramid: EWA with the default clamps against the
brute-force level-0 convolution of the *unclamped* ellipse (numpy), as a
function of eccentricity and minor radius, on a 512^2 checkerboard (8-texel
squares, values 0/1): RMS and max abs error over random orientations.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from . import textures
from .selftest import surface_interactions


def primary_hits(scene):
    """Surface interactions of rays through the pixel centres of the scene's
    first sensor, with ``duv_dx``/``duv_dy`` from their one-pixel ray
    differentials (``compute_uv_partials``)."""
    import drjit as dr
    import mitsuba as mi

    sensor = scene.sensors()[0]
    w, h = sensor.film().crop_size()
    idx = dr.arange(mi.UInt32, w * h)
    pos = mi.Point2f((mi.Float(idx % w) + 0.5) / w, (mi.Float(idx // w) + 0.5) / h)
    ray, _ = sensor.sample_ray_differential(0.0, 0.5, pos, mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    si.compute_uv_partials(ray)
    return si


def _eval_time(fn):
    """Seconds to evaluate ``fn()``, the queue drained before and after."""
    import drjit as dr

    dr.sync_thread()
    t0 = time.perf_counter()
    dr.eval(fn())
    dr.sync_thread()
    return time.perf_counter() - t0


def median_eval_time(fn, runs: int):
    """(median, min, max) seconds of evaluating ``fn()`` over ``runs`` runs,
    after one untimed run that compiles the kernel."""
    times = [_eval_time(fn) for _ in range(runs + 1)][1:]
    return statistics.median(times), min(times), max(times)


def _plane_footprints(lanes: int):
    import mitsuba as mi

    side = int(np.sqrt(lanes))
    scene = mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at(
                       origin=[0, 1, 0], target=[0, 0.75, -4], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": side, "height": side}},
        "plane": {"type": "rectangle",
                  "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(200)}})
    si = primary_hits(scene)
    hit = np.array(si.is_valid())
    uv = np.stack([np.array(si.uv.x), np.array(si.uv.y)], 1)[hit] * 400  # 400 tiles
    jac = np.stack([np.array(v) for v in (si.duv_dx.x, si.duv_dx.y,
                                          si.duv_dy.x, si.duv_dy.y)], 1)[hit] * 400
    reps = int(np.ceil(lanes / len(uv)))
    return np.tile(uv, (reps, 1))[:lanes], np.tile(jac, (reps, 1))[:lanes]


def _checker(size=512, square=8):
    """One-channel 0/1 checkerboard, squares of ``square`` texels."""
    return textures.checker(size, square)[..., :1].astype(np.float32) / 255


def throughput(lanes: int, runs: int):
    import drjit as dr
    import mitsuba as mi

    uv, jac = _plane_footprints(lanes)
    data = np.repeat(_checker(1024, 16), 3, axis=2)
    si = surface_interactions(uv.astype(np.float32), jac.astype(np.float32))
    dr.eval(si)

    methods = [("bitmap:bilinear", {"type": "bitmap", "filter_type": "bilinear"})]
    for ft in ("nearest", "bilinear", "trilinear", "anisotropic", "ewa"):
        methods.append((f"ellipse_bitmap:{ft}", {"type": "ellipse_bitmap", "filter_type": ft}))
    textures = [(name, mi.load_dict(dict(d, data=mi.TensorXf(data)))) for name, d in methods]
    # Rounds over all methods (not all runs of one, then the next): a busy
    # shared machine slows every method of a round alike. In a round, a
    # method's time is the fastest of 3 back-to-back evaluations: its own
    # data in the caches, as in a loop of lookups (the first after another
    # method's runs up to 2x slower for bitmap, whose 4 texels a lookup are
    # memory-bound, and 1.2x for EWA).
    times = {name: [] for name, _ in textures}
    for i in range(runs + 1):
        for name, tex in textures:
            seconds = min(_eval_time(lambda: tex.eval(si)) for _ in range(3))
            if i:  # round 0 compiles the kernels
                times[name].append(seconds)
    rows = []
    for name, tex in textures:
        if name.startswith("ellipse"):
            count = np.array(tex.footprint_info(si)[3])
        else:
            count = np.full(lanes, 4.0)
        t = times[name]
        rows.append(dict(method=name, seconds=statistics.median(t),
                         spread=(min(t), max(t)), mean_texels=float(count.mean()),
                         p99_texels=float(np.percentile(count, 99)),
                         max_texels=float(count.max())))
    base = rows[0]
    for r in rows:
        r["ratio"] = r["seconds"] / base["seconds"]
        r["ns_per_texel"] = 1e9 * r["seconds"] / (lanes * r["mean_texels"])
        r["per_texel_vs_bilinear"] = r["ns_per_texel"] / (1e9 * base["seconds"] / (lanes * 4))
    return rows


def _brute(data, uv, M, alpha=2.0, rec=1.0):
    h, w, _ = data.shape
    S = M @ M.T + rec * np.eye(2)
    Si = np.linalg.inv(S)
    c = np.array([uv[0] * w - 0.5, uv[1] * h - 0.5])
    ext = np.sqrt(np.diag(S)) + 2
    xs = np.arange(int(c[0] - ext[0]), int(c[0] + ext[0]) + 2)
    ys = np.arange(int(c[1] - ext[1]), int(c[1] + ext[1]) + 2)
    X, Y = np.meshgrid(xs, ys)
    d = np.stack([X - c[0], Y - c[1]], -1)
    q = np.einsum("...i,ij,...j->...", d, Si, d)
    wgt = np.where(q < 1, np.exp(-alpha * q) - np.exp(-alpha), 0.0)
    vals = data[np.mod(Y, h), np.mod(X, w), 0]
    return float((wgt * vals).sum() / wgt.sum())


def pyramid_error_table(samples: int = 40, seed: int = 1):
    """RMS / max error of default-clamped EWA vs unclamped level-0 EWA."""
    import mitsuba as mi

    data = _checker()
    size = data.shape[0]
    # radius 0.5: the Jacobians below are built for it (M = 0.5 size J).
    tex = mi.load_dict({"type": "ellipse_bitmap", "data": mi.TensorXf(data), "radius": 0.5})
    rng = np.random.default_rng(seed)
    rows = []
    for minor in (1.0, 2.0, 4.0, 8.0, 16.0):
        for ecc in (1.0, 4.0, 8.0, 16.0, 32.0, 64.0):
            uv = rng.uniform(0, 1, (samples, 2))
            ang = rng.uniform(0, np.pi, samples)
            Ms, jac = [], []
            for a in ang:
                R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
                M = R @ np.diag([minor * ecc, minor])
                Ms.append(M)
                J = M / (0.5 * size)
                jac.append([J[0, 0], J[1, 0], J[0, 1], J[1, 1]])
            jac = np.array(jac)
            si = surface_interactions(uv.astype(np.float32), jac.astype(np.float32))
            got = np.array(tex.eval(si))[0]
            ref = np.array([_brute(data, u, M) for u, M in zip(uv, Ms)])
            err = got - ref
            rows.append(dict(minor=minor, eccentricity=ecc,
                             rms=float(np.sqrt(np.mean(err ** 2))),
                             max=float(np.max(np.abs(err)))))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lanes", type=int, default=1_000_000)
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--samples", type=int, default=40, help="lookups per pyramid-error cell")
    ap.add_argument("--out", default=None, help="also write the tables to this Markdown file")
    args = ap.parse_args(argv)

    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_ellipse
    mi_ellipse.register()

    lines = ["# Filter cost and pyramid error\n",
             f"`python -m mi_ellipse.bench.filter_bench --lanes {args.lanes} --runs {args.runs}`"
             f" (llvm_ad_rgb; median of {args.runs} interleaved rounds after a warm-up round)\n",
             "| method | ms / 10^6 lookups | spread | × bitmap bilinear | texels mean | p99 | max "
             "| ns / texel | per texel vs bitmap bilinear |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in throughput(args.lanes, args.runs):
        scale = 1e3 * 1e6 / args.lanes
        lines.append(
            f"| {r['method']} | {r['seconds'] * scale:.1f} | {r['spread'][0] * scale:.1f}–"
            f"{r['spread'][1] * scale:.1f} | {r['ratio']:.2f} | {r['mean_texels']:.1f} | "
            f"{r['p99_texels']:.0f} | {r['max_texels']:.0f} | {r['ns_per_texel']:.2f} | "
            f"{r['per_texel_vs_bilinear']:.2f} |")
    lines += ["", "## EWA (defaults) vs unclamped level-0 EWA, 512² checkerboard of 8-texel squares",
              "", "| minor (texels) | eccentricity | RMS error | max error |", "|---|---|---|---|"]
    for r in pyramid_error_table(args.samples):
        lines.append(f"| {r['minor']:g} | {r['eccentricity']:g} | {r['rms']:.4f} | {r['max']:.4f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)


if __name__ == "__main__":
    main()
