"""Recover a checkerboard texture from renders of the horizon plane (issue 8).

The scene is ``scenes/plane.xml``'s at a smaller scale: an emissive plane
(radiance = the texture) seen from 1 unit above, running to the horizon. The
target is a converged render of the true checkerboard (box pixels, jittered
supersampling, bilinear lookups: the mean radiance over each pixel). Starting
from grey, ``mi.ad.Adam`` fits the texture to it from 1-spp renders, once
with ``bilinear`` lookups (what Mitsuba's ``bitmap`` differentiates) and once
with ``ewa`` (the footprint-filtered lookup of ``ellipse_bitmap``).

``ellipse_path`` renders with gradients suspended, so this script renders
itself, differentiably, in a few lines: camera rays with one-pixel
differentials (``sensor.sample_ray_differential``), ``scene.ray_intersect``,
``si.compute_uv_partials`` and the texture's ``eval`` (the plane is seen
directly, so a pixel's value is the texture's radiance at the hit).

Run (8-15 s on 2 cores, most of it kernel compilation; figure and numbers in
examples/out/):

    .venv/bin/python examples/optimize_texture.py [--iterations 150] [--res 128]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

mi.set_variant("llvm_ad_rgb")

import mi_ellipse  # noqa: E402  (registers ellipse_bitmap for the variant)
from mi_ellipse.textures import checker  # noqa: E402

OUT = Path(__file__).resolve().parent / "out"


def load_scene(res: int):
    """Camera and plane of scenes/plane.xml (texel 0.02 units here, about
    1.3 texels per pixel in the nearest rows at 128 pixels wide)."""
    return mi.load_dict({
        "type": "scene",
        "sensor": {
            "type": "perspective", "fov": 45, "fov_axis": "x",
            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 1, 0], target=[0, -0.15, -5],
                                                       up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": res, "height": res * 3 // 4,
                     "rfilter": {"type": "box"}},
        },
        "plane": {"type": "rectangle",
                  "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(1000)},
    })


def make_texture(data: np.ndarray, filter_type: str, repeats: float, **kw):
    return mi.load_dict({
        "type": "ellipse_bitmap", "data": mi.TensorXf(data), "filter_type": filter_type,
        "to_uv": mi.ScalarTransform4f().scale([repeats, repeats, 1]), **kw,
    })


def render(scene, texture, spp: int, seed: int):
    """Box-pixel render of the emissive plane: the mean of ``spp`` jittered
    samples per pixel, each the texture's value at the hit (0 beyond the
    plane). Differentiable w.r.t. the texture's ``data``."""
    sensor = scene.sensors()[0]
    w, h = sensor.film().size()
    idx = dr.arange(mi.UInt32, w * h * spp)
    pixel = idx // spp
    sampler = mi.PCG32(size=w * h * spp, initstate=idx + dr.opaque(mi.UInt32, seed * w * h * spp))
    x = mi.Float(pixel % w) + sampler.next_float32()
    y = mi.Float(pixel // w) + sampler.next_float32()
    ray, _ = sensor.sample_ray_differential(
        time=0.0, sample1=0.5, sample2=mi.Point2f(x / w, y / h), sample3=mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    si.compute_uv_partials(ray)   # one-pixel differentials -> duv_dx, duv_dy
    value = dr.select(si.is_valid(), texture.eval(si), mi.Color3f(0.0))
    if spp > 1:
        value = mi.Color3f([dr.block_sum(c, spp) / spp for c in (value.x, value.y, value.z)])
    return value


def to_image(value, res):
    h = res * 3 // 4
    return np.stack([np.array(c).reshape(h, res) for c in (value.x, value.y, value.z)], -1)


def optimise(scene, truth, reference, filter_type, iterations, lr, repeats, **kw):
    """Adam on the texels, the Mitsuba tutorials' loop. Returns the texture,
    the texture RMSE per iteration and the median time per iteration."""
    texture = make_texture(np.full(truth.shape, 0.5, np.float32), filter_type, repeats, **kw)
    params = mi.traverse(texture)
    opt = mi.ad.Adam(lr=lr)
    opt["data"] = params["data"]
    params.update(opt)
    errors, times = [], []
    for it in range(iterations):
        t0 = time.perf_counter()
        image = render(scene, texture, spp=1, seed=1000 + it)
        loss = dr.mean(dr.square(image - reference), axis=None)
        dr.backward(loss)
        opt.step()
        opt["data"] = dr.clip(opt["data"], 0.0, 1.0)
        params.update(opt)
        times.append(time.perf_counter() - t0)
        errors.append(float(np.sqrt(np.mean((params["data"].numpy() - truth) ** 2))))
    return params["data"].numpy().copy(), errors, float(np.median(times[1:]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--res", type=int, default=128, help="film width (height 3/4 of it)")
    ap.add_argument("--lr", type=float, default=0.02)
    ap.add_argument("--reference-spp", type=int, default=64)
    ap.add_argument("--radius", type=float, default=None,
                    help="EWA footprint radius in pixels (default: ellipse_bitmap's)")
    args = ap.parse_args(argv)
    mi_ellipse.register()
    OUT.mkdir(parents=True, exist_ok=True)

    size, texel = 64, 0.02
    truth = (checker(size, 8).astype(np.float32) / 255.0)
    repeats = 2000.0 / (size * texel)
    scene = load_scene(args.res)
    with dr.suspend_grad():
        # Converged target: jittered box-pixel supersampling of the truth.
        reference = render(scene, make_texture(truth, "bilinear", repeats),
                           spp=args.reference_spp, seed=7)
        dr.eval(reference)

    results = {}
    for ft in ("bilinear", "ewa"):
        kw = dict(radius=args.radius) if (ft == "ewa" and args.radius) else {}
        data, errors, dt = optimise(scene, truth, reference, ft, args.iterations, args.lr,
                                    repeats, **kw)
        with dr.suspend_grad():
            # What matters in the end: the recovered texture rendered the way
            # the target was (converged), against the target.
            again = render(scene, make_texture(data, "bilinear", repeats),
                           spp=args.reference_spp, seed=7)
            image_rmse = float(np.sqrt(dr.mean(dr.square(again - reference), axis=None)[0]))
        best = int(np.argmin(errors))
        results[ft] = dict(texture=data, errors=errors, seconds_per_iteration=dt,
                           image_rmse=image_rmse, best=(best, errors[best]))
        print(f"{ft:9s} texture RMSE after {args.iterations} iterations: {errors[-1]:.4f} "
              f"(start {errors[0]:.4f}, lowest {errors[best]:.4f} at {best + 1}); "
              f"re-rendered image RMSE {image_rmse:.4f}; {dt * 1e3:.0f} ms per iteration")

    summary = {ft: dict(texture_rmse=r["errors"][-1], lowest_texture_rmse=r["best"][1],
                        lowest_at=r["best"][0] + 1, image_rmse=r["image_rmse"],
                        seconds_per_iteration=r["seconds_per_iteration"])
               for ft, r in results.items()}
    summary.update(iterations=args.iterations, res=args.res, lr=args.lr,
                   reference_spp=args.reference_spp, radius=args.radius)
    (OUT / "optimize_texture.json").write_text(json.dumps(summary, indent=2))
    figure(results, truth, to_image(reference, args.res), OUT / "optimize_texture.png")
    print(f"wrote {OUT / 'optimize_texture.png'} and {OUT / 'optimize_texture.json'}")


def figure(results, truth, reference, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 5, figsize=(17, 3.6))
    panels = [("target render (converged)", reference), ("true texture", truth)]
    panels += [(f"recovered, {ft} 1 spp\nRMSE {r['errors'][-1]:.3f}", r["texture"])
               for ft, r in results.items()]
    for ax, (label, img) in zip(axes, panels):
        ax.imshow(np.clip(img, 0, 1) ** (1 / 2.2), interpolation="nearest")
        ax.set_title(label, fontsize=9)
        ax.axis("off")
    ax = axes[-1]
    for ft, r in results.items():
        ax.plot(r["errors"], label=f"{ft} ({r['seconds_per_iteration'] * 1e3:.0f} ms/it)")
    ax.set_xlabel("iteration")
    ax.set_ylabel("texture RMSE")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
