"""Benchmark of the ``ellipse_path`` integrator.

Command lines (from the repository root)::

    python -m mi_ellipse.bench.integrator_bench --quick          # about a minute on 2 cores
    python -m mi_ellipse.bench.integrator_bench                  # the full run, a few minutes
    python -m mi_ellipse.bench.integrator_bench --only mirror,spp --json out/bench_integrator.json

Sections (``--only`` takes a comma-separated subset):

``equality``
    Cornell box with a glass and a mirror sphere and a built-in ``bitmap``
    floor (no ``ellipse_bitmap``): ``path`` and ``ellipse_path`` at 1024 spp
    (``--quick``: 256), each as 8 independent renders, so the per-pixel
    noise sigma is measured; reports the share of pixels whose difference
    exceeds 3 sigma and the image-mean difference in sigmas.
``time``
    Time of ``ellipse_path`` / ``path`` on scenes without footprint textures
    (the Cornell box, a ``bitmap``-textured plane), and the fixed cost per
    render (an 8x8 image: Python tracing of ``sample()``).
``overhead``
    A plane textured with ``ellipse_bitmap``: ``ellipse_path`` with
    ``differentials=on`` against ``path`` on the *bilinear* texture (the same
    lookups, so the ratio is the cost of the differentials alone), and
    ``ellipse_path`` + EWA against ``path`` + bilinear (the whole price).
``mirror``
    A checkerboard floor to the horizon seen directly and in a flat mirror:
    RMSE in the mirrored region against a converged box-filtered reference
    (``path`` + bilinear, jittered, many spp) of EWA at 1 spp versus
    bilinear at 1 and 16 spp.
``spp``
    How jitter and the footprint scale combine at 1, 4 and 16 spp on the
    plane (``jitter`` x ``spp_exponent``), RMSE against the reference; and
    the RMSE at 1 spp for ``offset`` 0, 0.3 and 1.
``rough``
    ``rough`` = ``none`` / ``glossy`` / ``camera`` on a glossy mirror
    (roughconductor, alpha 0.03): RMSE in the mirror at 4 spp and time; and
    their time on a Cornell box with EWA-textured walls (lookups after diffuse
    bounces, where filtering cannot be seen).

Timings: one scene loaded at a time, a warm-up render first (compilation),
then ``--runs`` renders of each integrator interleaved in the same process;
medians, with [min, max] as the spread. Numbers depend on the machine: compare
ratios, not seconds.
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import statistics
import sys
import time

import numpy as np

from . import textures
from ..metrics import rmse

SECTIONS = ("equality", "time", "overhead", "mirror", "spp", "rough")


# ---------------------------------------------------------------- scenes
def _mi():
    import mitsuba as mi
    return mi


def checker(n=256, check=8):
    """RGB checkerboard (float32, values 0/1), squares of ``check`` texels."""
    return textures.checker(n, check).astype(np.float32) / 255


def _sensor(origin, target, res, fov):
    mi = _mi()
    return {"type": "perspective", "fov": fov,
            "to_world": mi.ScalarTransform4f().look_at(origin=origin, target=target,
                                                       up=[0, 0, 1]),
            "sampler": {"type": "independent"},
            "film": {"type": "hdrfilm", "width": res[0], "height": res[1],
                     "rfilter": {"type": "box"}, "pixel_format": "rgb"}}


def _texture(kind, filter_type, repeats=60.0):
    mi = _mi()
    return {"type": kind, "bitmap": mi.Bitmap(checker()), "raw": True,
            "filter_type": filter_type,
            "to_uv": mi.ScalarTransform4f().scale([repeats, repeats, 1])}


def floor_scene(filter_type, res, kind="ellipse_bitmap", mirror=None, emissive=True):
    """Checkerboard floor to the horizon (emissive: no lighting noise), and
    optionally a mirror wall (``mirror`` = a BSDF dict) that shows it."""
    mi = _mi()
    T = mi.ScalarTransform4f
    tex = _texture(kind, filter_type)
    floor = {"type": "rectangle", "to_world": T().scale(300)}
    if emissive:
        floor["emitter"] = {"type": "area", "radiance": tex}
        floor["bsdf"] = {"type": "diffuse", "reflectance": 0.0}
    else:
        floor["bsdf"] = {"type": "diffuse", "reflectance": tex}
    d = {"type": "scene",
         "integrator": {"type": "path", "max_depth": 3 if mirror else 1},
         "sensor": _sensor([0, -6, 1], [0, 0, 1.1] if mirror else [0, 0, 0.3], res, 60),
         "floor": floor}
    if not emissive:
        d["light"] = {"type": "constant"}
        d["integrator"]["max_depth"] = -1
    if mirror is not None:
        d["mirror"] = {"type": "rectangle",
                       "to_world": T().translate([0, 2, 1.5]).rotate([1, 0, 0], 90)
                       .scale([4, 1.4, 1]),
                       "bsdf": mirror}
    return mi.load_dict(d)


def cornell_scene(res):
    mi = _mi()
    d = mi.cornell_box()
    d["sensor"]["film"]["width"], d["sensor"]["film"]["height"] = res
    d["sensor"]["film"]["rfilter"] = {"type": "box"}
    d["glass"] = {"type": "sphere", "center": [-0.4, -0.6, 0.2], "radius": 0.35,
                  "bsdf": {"type": "dielectric"}}
    d["mirror"] = {"type": "sphere", "center": [0.45, -0.7, -0.3], "radius": 0.3,
                   "bsdf": {"type": "conductor", "material": "none"}}
    checks = np.kron(np.indices((4, 4)).sum(0) % 2, np.ones((4, 4)))[..., None]
    d["floor"]["bsdf"] = {"type": "diffuse", "reflectance": {
        "type": "bitmap", "bitmap": mi.Bitmap(checks.astype(np.float32) * 0.8 + 0.1)}}
    return mi.load_dict(d)


# ---------------------------------------------------------------- helpers
def _integrator(kind="ellipse_path", **params):
    return _mi().load_dict(dict(type=kind, **params))


def render(scene, integrator, spp, seed=0):
    import drjit as dr
    mi = _mi()
    img = mi.render(scene, integrator=integrator, spp=spp, seed=seed)
    dr.eval(img)
    dr.sync_thread()
    return img


def timed(scene, integrators, spp, runs):
    """Median and [min, max] seconds per integrator, runs interleaved."""
    for integ in integrators.values():
        render(scene, integ, spp)                            # warm-up: compile
    times = {k: [] for k in integrators}
    for r in range(runs):
        for k, integ in integrators.items():
            t0 = time.perf_counter()
            render(scene, integ, spp, seed=1 + r)
            times[k].append(time.perf_counter() - t0)
    return {k: (statistics.median(v), min(v), max(v)) for k, v in times.items()}


def accumulate(render_pass, spp, chunk=256, seed=1000):
    """Mean of ``spp`` samples per pixel rendered in passes of at most
    ``chunk`` (bounded memory): ``render_pass(n, seed)`` gives an n-spp
    image, the passes take seeds ``seed``, ``seed + 1``, ... and are weighted
    by their n. (The converged references of the benchmarks.)"""
    acc, done = 0.0, 0
    while done < spp:
        n = min(chunk, spp - done)
        acc = acc + np.array(render_pass(n, seed), np.float64) * n
        done, seed = done + n, seed + 1
    return acc / spp


def converged(scene, integrator, spp, chunk=256, seed=1000):
    """``integrator``'s image of ``scene`` at ``spp`` (:func:`accumulate`)."""
    return accumulate(lambda n, s: render(scene, integrator, n, seed=s), spp, chunk, seed)


def mirror_mask(scene):
    """Pixels whose camera ray (pixel centre) hits a shape without emitter."""
    from .filter_bench import primary_hits
    film = scene.sensors()[0].film()
    W, H = film.crop_size()
    si = primary_hits(scene)
    return np.array(si.is_valid() & (si.shape.emitter() == None)).reshape(H, W)  # noqa: E711


def _release(*objs):
    del objs
    gc.collect()


def _fmt_t(t):
    med, lo, hi = t
    return f"{med * 1000:.0f} ms [{lo * 1000:.0f}, {hi * 1000:.0f}]"


# ---------------------------------------------------------------- sections
def section_equality(cfg, out):
    spp_total = 256 if cfg.quick else 1024
    runs = 8
    res = (32, 24) if cfg.quick else (64, 48)
    scene = cornell_scene(res)
    stats = {}
    for k, integ in (("path", _integrator("path")), ("ellipse_path", _integrator())):
        seed0 = 10 if k == "path" else 5000                  # independent samples
        imgs = np.stack([np.array(render(scene, integ, spp_total // runs, seed0 + r),
                                  np.float64) for r in range(runs)])
        stats[k] = (imgs.mean(0), imgs.var(0, ddof=1) / runs)
    (m0, v0), (m1, v1) = stats["path"], stats["ellipse_path"]
    sigma = np.sqrt(v0 + v1)
    ok = sigma > 0
    z = np.abs(m1 - m0)[ok] / sigma[ok]
    sigma_mean = math.sqrt((v0 + v1).sum()) / m0.size
    out["equality"] = dict(res=res, spp=spp_total, frac_beyond_3sigma=float(np.mean(z > 3)),
                           expected_normal=0.0027, mean_z=float((m1.mean() - m0.mean())
                                                                 / sigma_mean))
    print(f"[equality] Cornell box {res[0]}x{res[1]}, {spp_total} spp each: "
          f"{100 * np.mean(z > 3):.2f} % of pixel channels beyond 3 sigma (normal: 0.27 %), "
          f"image means differ by {out['equality']['mean_z']:+.2f} sigma")
    _release(scene)


def section_time(cfg, out):
    # (large enough that the few ms of Python tracing per render do not dominate)
    res = (128, 96) if cfg.quick else (192, 128)
    spp = 32 if cfg.quick else 64
    rows = {}
    for name, make in (("cornell", lambda: cornell_scene(res)),
                       ("bitmap_plane", lambda: floor_scene("bilinear", res, kind="bitmap",
                                                            emissive=False))):
        scene = make()
        t = timed(scene, {"path": _integrator("path"), "ellipse_path": _integrator()},
                  spp, cfg.runs)
        rows[name] = dict(path=t["path"], ellipse_path=t["ellipse_path"],
                          ratio=t["ellipse_path"][0] / t["path"][0])
        print(f"[time] {name} {res[0]}x{res[1]} {spp} spp: path {_fmt_t(t['path'])}, "
              f"ellipse_path {_fmt_t(t['ellipse_path'])}, ratio {rows[name]['ratio']:.3f}")
        _release(scene)
    # Fixed cost per render: tracing the Python sample() (kernels are cached)
    scene = cornell_scene((8, 8))
    t = timed(scene, {"path": _integrator("path"), "ellipse_path": _integrator(),
                      "ellipse_path_on": _integrator(differentials="on")}, 1, cfg.runs + 2)
    rows["per_render_8x8_1spp"] = t
    print("[time] per-render cost (8x8, 1 spp, traced and launched): " + ", ".join(
        f"{k} {_fmt_t(v)}" for k, v in t.items()))
    _release(scene)
    out["time"] = rows


def section_overhead(cfg, out):
    res = (96, 64) if cfg.quick else (192, 128)
    spp = 16 if cfg.quick else 64
    rows = {}
    for emissive in (True, False):
        label = "emissive_plane" if emissive else "lit_plane"
        scene = floor_scene("bilinear", res, emissive=emissive)
        t = timed(scene, {"path": _integrator("path"),
                          "ellipse_path_on": _integrator(differentials="on")}, spp, cfg.runs)
        _release(scene)
        scene = floor_scene("ewa", res, emissive=emissive)
        t.update(timed(scene, {"ellipse_path_ewa": _integrator()}, spp, cfg.runs))
        _release(scene)
        r = dict(t, differentials_ratio=t["ellipse_path_on"][0] / t["path"][0],
                 ewa_ratio=t["ellipse_path_ewa"][0] / t["path"][0])
        rows[label] = r
        print(f"[overhead] {label} {res[0]}x{res[1]} {spp} spp: path+bilinear "
              f"{_fmt_t(t['path'])}, ellipse_path(on)+bilinear {_fmt_t(t['ellipse_path_on'])} "
              f"-> differentials x{r['differentials_ratio']:.3f}; ellipse_path+ewa "
              f"{_fmt_t(t['ellipse_path_ewa'])} -> x{r['ewa_ratio']:.3f}")
    out["overhead"] = rows


def section_mirror(cfg, out):
    res = (64, 48) if cfg.quick else (128, 96)
    ref_spp = 512 if cfg.quick else 2048
    conductor = {"type": "conductor", "material": "none"}
    scene = floor_scene("bilinear", res, mirror=conductor)
    mask = mirror_mask(scene)
    path = _integrator("path", max_depth=3)
    ref = converged(scene, path, ref_spp)
    rows = {}
    for spp in (1, 4, 16):
        rows[f"bilinear_path_{spp}spp"] = rmse(render(scene, path, spp, seed=7), ref, mask)
    t_bil = timed(scene, {"path": path}, 16, cfg.runs)["path"]
    _release(scene)
    scene = floor_scene("ewa", res, mirror=conductor)
    ep = _integrator(max_depth=3)
    for spp in (1, 4):
        rows[f"ewa_ellipse_path_{spp}spp"] = rmse(render(scene, ep, spp, seed=7), ref, mask)
    t_ewa = timed(scene, {"ep": ep}, 1, cfg.runs)["ep"]
    _release(scene)
    rows["mirror_pixels"] = int(mask.sum())
    rows["ref_spp"] = ref_spp
    rows["time_ewa_1spp"] = t_ewa
    rows["time_bilinear_16spp"] = t_bil
    ratio = rows["ewa_ellipse_path_1spp"] / rows["bilinear_path_16spp"]
    rows["rmse_ratio_ewa1_over_bilinear16"] = ratio
    out["mirror"] = rows
    print(f"[mirror] {res[0]}x{res[1]}, {int(mask.sum())} mirrored pixels, reference "
          f"{ref_spp} spp: RMSE bilinear 1/4/16 spp "
          f"{rows['bilinear_path_1spp']:.4f}/{rows['bilinear_path_4spp']:.4f}/"
          f"{rows['bilinear_path_16spp']:.4f}, EWA 1/4 spp {rows['ewa_ellipse_path_1spp']:.4f}/"
          f"{rows['ewa_ellipse_path_4spp']:.4f}; EWA@1 / bilinear@16 = {ratio:.3f}; "
          f"time EWA@1 {_fmt_t(t_ewa)} vs bilinear@16 {_fmt_t(t_bil)}")


def section_spp(cfg, out):
    res = (64, 48) if cfg.quick else (128, 96)
    ref_spp = 512 if cfg.quick else 2048
    scene = floor_scene("bilinear", res)
    ref = converged(scene, _integrator("path", max_depth=1), ref_spp)
    rows = {"bilinear_path": {}}
    for spp in (1, 4, 16):
        rows["bilinear_path"][spp] = rmse(render(scene, _integrator("path", max_depth=1),
                                                 spp, seed=3), ref)
    _release(scene)
    scene = floor_scene("ewa", res)
    variants = [("default (strata)", dict()),
                ("centres", dict(jitter=False, spp_exponent=0.0)),
                ("jitter, e=0", dict(jitter=True, spp_exponent=0.0)),
                ("jitter, e=0.25", dict(jitter=True, spp_exponent=0.25)),
                ("jitter, e=0.5", dict(jitter=True, spp_exponent=0.5))]
    seeds = 2 if cfg.quick else 4
    for name, params in variants:
        integ = _integrator(max_depth=1, **params)
        rows[name] = {}
        for spp in (1, 4, 16):
            errs = [rmse(render(scene, integ, spp, seed=11 + s), ref) for s in range(seeds)]
            rows[name][spp] = float(np.mean(errs))
    offsets = {}
    for off in (0.0, 0.3, 1.0):
        offsets[off] = rmse(render(scene, _integrator(max_depth=1, offset=off), 1), ref)
    _release(scene)
    out["spp"] = rows
    out["offset_1spp"] = offsets
    print(f"[spp] plane {res[0]}x{res[1]}, reference {ref_spp} spp, RMSE (mean of {seeds} seeds)")
    print("        setting            1 spp    4 spp   16 spp")
    for name, r in rows.items():
        print(f"        {name:16s} " + " ".join(f"{r[s]:8.4f}" for s in (1, 4, 16)))
    print("[spp] offset at 1 spp (pixel centres): " + ", ".join(
        f"{k:g}: {v:.4f}" for k, v in offsets.items()))


def textured_cornell(res, filter_type="ewa"):
    """Cornell box whose floor, back and side walls carry ellipse_bitmap
    checkerboards: many texture lookups after diffuse bounces."""
    mi = _mi()
    d = mi.cornell_box()
    d["sensor"]["film"]["width"], d["sensor"]["film"]["height"] = res
    d["sensor"]["film"]["rfilter"] = {"type": "box"}
    for k in ("floor", "back", "green-wall", "red-wall"):
        tex = _texture("ellipse_bitmap", filter_type, repeats=4.0)
        tex["bitmap"] = mi.Bitmap(checker() * 0.7 + 0.1)
        d[k]["bsdf"] = {"type": "diffuse", "reflectance": tex}
    return mi.load_dict(d)


def section_rough(cfg, out):
    res = (64, 48) if cfg.quick else (128, 96)
    ref_spp = 512 if cfg.quick else 2048
    modes = ("none", "glossy", "camera")
    glossy = {"type": "roughconductor", "material": "none", "alpha": 0.03}
    scene = floor_scene("bilinear", res, mirror=glossy)
    mask = mirror_mask(scene)
    ref = converged(scene, _integrator("path", max_depth=3), ref_spp)
    rows = {"bilinear_path_4spp": rmse(render(scene, _integrator("path", max_depth=3), 4,
                                              seed=5), ref, mask)}
    _release(scene)
    scene = floor_scene("ewa", res, mirror=glossy)
    integs = {m: _integrator(max_depth=3, rough=m) for m in modes}
    for m, integ in integs.items():
        rows[f"ewa_{m}_4spp"] = rmse(render(scene, integ, 4, seed=5), ref, mask)
    rows["time_glossy_mirror"] = timed(scene, integs, 4, cfg.runs)
    _release(scene)
    # the cost where it cannot help: lookups after diffuse bounces
    scene = textured_cornell(res)
    spp = 16 if cfg.quick else 64
    integs = {m: _integrator(rough=m) for m in modes}
    rows["time_textured_cornell"] = timed(scene, integs, spp, cfg.runs)
    _release(scene)
    out["rough"] = rows
    tg, tc = rows["time_glossy_mirror"], rows["time_textured_cornell"]
    print(f"[rough] glossy mirror (alpha 0.03) {res[0]}x{res[1]} 4 spp, RMSE in the mirror: "
          f"bilinear {rows['bilinear_path_4spp']:.4f}; EWA with rough = " + ", ".join(
              f"{m} {rows[f'ewa_{m}_4spp']:.4f} ({_fmt_t(tg[m])})" for m in modes))
    print(f"[rough] textured Cornell box {res[0]}x{res[1]} {spp} spp, time: " + ", ".join(
        f"{m} {_fmt_t(tc[m])}" for m in modes))


# ---------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m mi_ellipse.bench.integrator_bench",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smaller images and sample counts")
    ap.add_argument("--only", default=",".join(SECTIONS),
                    help=f"comma-separated sections of: {', '.join(SECTIONS)}")
    ap.add_argument("--runs", type=int, default=None, help="timed renders per integrator "
                    "(default 3, --quick 3)")
    ap.add_argument("--json", default=None, help="write the numbers to this JSON file")
    cfg = ap.parse_args(argv)
    cfg.runs = cfg.runs or 3
    only = [s.strip() for s in cfg.only.split(",") if s.strip()]
    bad = [s for s in only if s not in SECTIONS]
    if bad:
        ap.error(f"unknown section(s) {', '.join(bad)}; choose from {', '.join(SECTIONS)}")

    mi = _mi()
    mi.set_variant("llvm_ad_rgb")
    import mi_ellipse
    mi_ellipse.register()

    out = {"command": " ".join(["python -m mi_ellipse.bench.integrator_bench"] + list(argv or sys.argv[1:])),
           "variant": mi.variant()}
    t0 = time.perf_counter()
    for name in only:
        globals()[f"section_{name}"](cfg, out)
    out["elapsed_s"] = time.perf_counter() - t0
    print(f"done in {out['elapsed_s']:.0f} s")
    if cfg.json:
        with open(cfg.json, "w") as f:
            json.dump(out, f, indent=2, default=float)
    return out


if __name__ == "__main__":
    main()
