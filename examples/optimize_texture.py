"""Recover the checkerboard of ``scenes/plane.xml`` from renders, through
``mi.render`` and ``mi.ad.Adam`` (issues 8 and 14).

The scene is ``scenes/plane.xml`` as it is (an emissive plane to the horizon,
``ellipse_path``, box pixels), at a smaller film. The target is its converged
image: the true texture looked up ``bilinear`` at 1024 jittered samples per
pixel (the mean radiance over each pixel, what supersampling converges to).
With a 64-spp target the fit's texture error rose again after its minimum
(0.207 at iteration 71, 0.211 at 150): the target's own noise was most of
the truth's image loss (1.98e-3 against 5.2e-4 at 1024 spp), and with more
texels (256^2) than pixels (128 x 96) the fit learnt that noise, its image
loss going below the truth's (1.46e-3). At 1024 spp the error falls to the
last iteration.
Starting from grey, ``mi.ad.Adam`` fits the texels (``data`` of the
``ellipse_bitmap``) to it from 1-spp renders, once with ``filter_type=ewa``
(the footprint-filtered lookup, samples at pixel centres) and once with
``bilinear`` (Mitsuba's lookup: without footprints ``ellipse_path`` renders
jittered samples, as ``path``). The loop is the few lines a user writes:
``mi.traverse``, ``mi.ad.Adam``, ``mi.render(scene, params, seed=it)``,
``dr.backward``, ``opt.step()``, ``params.update(opt)``.

Both are compared at equal iterations and at equal time (the texture RMSE
against the truth when the slower method has used its time budget).
``--jitter`` renders EWA's samples at jittered positions instead (no film
kernel, a Gaussian footprint): the measurement behind the docstring's note
on why the pixel-centre EWA texture error rises again after its minimum.

Run (about a minute on 2 cores; figure and numbers in examples/out/):

    .venv/bin/python examples/optimize_texture.py [--iterations 150] [--res 128] [--lr 0.02]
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

import mi_ellipse  # noqa: E402  (registers ellipse_bitmap and ellipse_path)
from mi_ellipse.bench.scenes import repo_scene  # noqa: E402
from mi_ellipse.bench.textures import ensure_scene_textures  # noqa: E402

OUT = Path(__file__).resolve().parent / "out"
SCENE = repo_scene("plane.xml")


def load(filter_type: str, res: int, **kw):
    """scenes/plane.xml at ``res`` x 3/4 ``res`` with ``filter_type``."""
    ensure_scene_textures(SCENE)
    return mi.load_file(str(SCENE), filter_type=filter_type, res=str(res),
                        res_y=str(res * 3 // 4), **{k: str(v) for k, v in kw.items()})


def texel_key(params) -> str:
    return next(k for k in params.keys() if k.endswith("radiance.data"))


def optimise(scene, truth, target, iterations, lr):
    """Adam on the texels. Returns the texture, the texture RMSE against
    ``truth`` and the image loss per iteration, and the time per iteration."""
    params = mi.traverse(scene)
    key = texel_key(params)
    opt = mi.ad.Adam(lr=lr)
    opt[key] = mi.TensorXf(np.full(truth.shape, 0.5, np.float32))
    params.update(opt)
    errors, losses, times = [], [], []
    for it in range(iterations):
        t0 = time.perf_counter()
        image = mi.render(scene, params, spp=1, seed=it)
        loss = dr.mean(dr.square(image - target), axis=None)
        dr.backward(loss)
        opt.step()
        opt[key] = dr.clip(opt[key], 0.0, 1.0)
        params.update(opt)
        dr.eval(params[key])
        times.append(time.perf_counter() - t0)
        losses.append(float(loss.array[0]))
        errors.append(float(np.sqrt(np.mean((params[key].numpy() - truth) ** 2))))
    return params[key].numpy().copy(), errors, losses, times


def image_loss(scene, texels, target, seeds=(501, 502, 503, 504)):
    """Mean 1-spp image loss of ``scene`` with ``texels``."""
    params = mi.traverse(scene)
    params[texel_key(params)] = mi.TensorXf(texels)
    params.update()
    with dr.suspend_grad():
        return float(np.mean([dr.mean(dr.square(mi.render(scene, spp=1, seed=s) - target),
                                      axis=None).array[0] for s in seeds]))


def at_time(errors, times, budget):
    """Texture RMSE after the iterations that fit in ``budget`` s at the
    median iteration time. (With the cumulative times of a run instead, the
    shared machine's stalls moved the equal-time iteration of ``ewa``, on the
    steep part of its curve: 0.20 and 0.39 in two runs of the same curves.)"""
    n = int(budget / float(np.median(times[1:] if len(times) > 1 else times)) + 1e-6)
    return errors[max(min(n, len(errors)) - 1, 0)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--res", type=int, default=128, help="film width (height 3/4 of it)")
    ap.add_argument("--lr", type=float, default=0.02)
    ap.add_argument("--reference-spp", type=int, default=1024)
    ap.add_argument("--jitter", action="store_true",
                    help="EWA at jittered sample positions (no film kernel)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    mi_ellipse.register()
    args.out.mkdir(parents=True, exist_ok=True)

    with dr.suspend_grad():
        # Converged target: jittered box-pixel supersampling of the truth.
        reference_scene = load("bilinear", args.res)
        truth = mi.traverse(reference_scene)[texel_key(mi.traverse(reference_scene))].numpy().copy()
        target = mi.render(reference_scene, spp=args.reference_spp, seed=10_000)
        dr.eval(target)
        del reference_scene

    results = {}
    for ft in ("ewa", "bilinear"):
        scene = load(ft, args.res)
        if ft == "ewa" and args.jitter:
            scene = mi.load_dict({"type": "scene", "integrator": {
                "type": "ellipse_path", "max_depth": 1, "jitter": True}, **_children(scene)})
        data, errors, losses, times = optimise(scene, truth, target, args.iterations, args.lr)
        best = int(np.argmin(errors))
        # Is the truth the minimum of this model's loss? (Its loss against
        # the loss the fit reached; 4 seeds.)
        loss_truth, loss_fit = (image_loss(scene, t, target) for t in (truth, data))
        results[ft] = dict(texture=data, errors=errors, losses=losses, times=times,
                           seconds_per_iteration=float(np.median(times[1:])),
                           best=(best, errors[best]), loss_truth=loss_truth, loss_fit=loss_fit)
        print(f"{ft:9s} texture RMSE after {args.iterations} iterations {errors[-1]:.4f} "
              f"(lowest {errors[best]:.4f} at {best + 1}); image loss {losses[0]:.2e} -> "
              f"{losses[-1]:.2e}; the truth's loss {loss_truth:.2e}, the fit's {loss_fit:.2e}; "
              f"{np.median(times[1:]) * 1e3:.0f} ms per iteration", flush=True)
        del scene

    budget = min(len(r["times"]) * r["seconds_per_iteration"] for r in results.values())
    summary = {ft: dict(texture_rmse=r["errors"][-1], lowest_texture_rmse=r["best"][1],
                        lowest_at=r["best"][0] + 1, final_image_loss=r["losses"][-1],
                        texture_rmse_at_equal_time=at_time(r["errors"], r["times"], budget),
                        image_loss_of_truth=r["loss_truth"], image_loss_of_fit=r["loss_fit"],
                        seconds_per_iteration=r["seconds_per_iteration"])
               for ft, r in results.items()}
    summary.update(iterations=args.iterations, res=args.res, lr=args.lr, jitter=args.jitter,
                   reference_spp=args.reference_spp, equal_time_budget_s=budget)
    for ft, s in summary.items():
        if isinstance(s, dict):
            print(f"{ft:9s} texture RMSE at equal time ({budget:.1f} s): "
                  f"{s['texture_rmse_at_equal_time']:.4f}")
    name = "optimize_texture_jitter" if args.jitter else "optimize_texture"
    (args.out / f"{name}.json").write_text(json.dumps(summary, indent=2))
    figure(results, truth, np.array(target), args.out / f"{name}.png")
    print(f"wrote {args.out / (name + '.png')} and {args.out / (name + '.json')}")


def _children(scene):
    """The sensor and shapes of a loaded scene, for a dict with another
    integrator."""
    out = {"sensor": scene.sensors()[0]}
    out.update({f"shape{i}": s for i, s in enumerate(scene.shapes())})
    return out


def figure(results, truth, target, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 6, figsize=(21, 3.6))
    crop = (slice(0, 64), slice(0, 64))   # a corner of the 256^2 texture
    panels = [("target render (converged)", target), ("true texture (corner)", truth[crop])]
    panels += [(f"recovered, {ft} 1 spp\nRMSE {r['errors'][-1]:.3f}", r["texture"][crop])
               for ft, r in results.items()]
    for ax, (label, img) in zip(axes, panels):
        ax.imshow(np.clip(img, 0, 1) ** (1 / 2.2), interpolation="nearest")
        ax.set_title(label, fontsize=9)
        ax.axis("off")
    for ft, r in results.items():
        axes[4].semilogy(r["losses"], label=ft)
        axes[5].plot(r["errors"], label=f"{ft} ({r['seconds_per_iteration'] * 1e3:.0f} ms/it)")
    axes[4].set_xlabel("iteration")
    axes[4].set_ylabel("image loss (MSE)")
    axes[5].set_xlabel("iteration")
    axes[5].set_ylabel("texture RMSE against the truth")
    for ax in axes[4:]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
