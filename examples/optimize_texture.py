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

``--frozen`` wraps the optimisation step (render, loss, ``dr.backward``,
``opt.step()``, ``params.update(opt)``) in ``dr.freeze``: the first calls
record it (Adam's step count and the seed start as literals, and
``auto_opaque`` records again when they change), later calls replay the
recorded kernels without tracing Python. The scene is rendered once unfrozen
before the first frozen call (a smooth film kernel's tables must be on the
device before recording; it also saves a recording). ``--compare`` runs both
modes for each filter type and prints their median per-iteration times.

Run (about a minute on 2 cores; figure and numbers in examples/out/):

    .venv/bin/python examples/optimize_texture.py [--iterations 150] [--res 128] [--lr 0.02]
    .venv/bin/python examples/optimize_texture.py --frozen
    .venv/bin/python examples/optimize_texture.py --compare --iterations 40
"""
from __future__ import annotations

import argparse
import gc
import json
import time
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

mi.set_variant("llvm_ad_rgb")

import mi_ellipse  # noqa: E402  (registers ellipse_bitmap and ellipse_path)
from mi_ellipse.bench.scenes import ensure_scene_textures, repo_scene  # noqa: E402

OUT = Path(__file__).resolve().parent / "out"
SCENE = repo_scene("plane.xml")


def load(filter_type: str, res: int, **kw):
    """scenes/plane.xml at ``res`` x 3/4 ``res`` with ``filter_type``."""
    ensure_scene_textures(SCENE)
    return mi.load_file(str(SCENE), filter_type=filter_type, res=str(res),
                        res_y=str(res * 3 // 4), **{k: str(v) for k, v in kw.items()})


def texel_key(params) -> str:
    return next(k for k in params.keys() if k.endswith("radiance.data"))


def converged_target(res: int, spp: int):
    """The true texels and the converged target image: jittered box-pixel
    supersampling of the truth (``bilinear``, ``spp`` samples per pixel)."""
    with dr.suspend_grad():
        reference_scene = load("bilinear", res)
        params = mi.traverse(reference_scene)
        truth = params[texel_key(params)].numpy().copy()
        target = mi.render(reference_scene, spp=spp, seed=10_000)
        dr.eval(target)
    del params, reference_scene
    gc.collect()
    return truth, target


def make_step(key: str, frozen: bool = False):
    """One optimisation step of the texels ``key``: a 1-spp render, the image
    loss, its gradient, Adam's step clipped to [0, 1], the scene updated.
    ``frozen``: wrapped in ``dr.freeze``; call it with ``seed=mi.UInt32(it)``
    (a Python int would be a static input, recorded again at every call)."""
    def step(scene, params, opt, target, seed):
        image = mi.render(scene, params, spp=1, seed=seed)
        loss = dr.mean(dr.square(image - target), axis=None)
        dr.backward(loss)
        opt.step()
        opt[key] = dr.clip(opt[key], 0.0, 1.0)
        params.update(opt)
        return loss
    return dr.freeze(step) if frozen else step


def optimise(scene, truth, target, iterations, lr, frozen=False):
    """Adam on the texels. Returns the texture, the texture RMSE against
    ``truth`` and the image loss per iteration, the time per iteration, and
    the number of recordings of the frozen step (0 unfrozen)."""
    params = mi.traverse(scene)
    key = texel_key(params)
    opt = mi.ad.Adam(lr=lr)
    opt[key] = mi.TensorXf(np.full(truth.shape, 0.5, np.float32))
    params.update(opt)
    if frozen:
        with dr.suspend_grad():  # see the module docstring
            dr.eval(mi.render(scene, spp=1, seed=0))
        gc.collect()  # no stale JIT variables in the recording's inputs
    step = make_step(key, frozen)
    gc.collect()
    errors, losses, times = [], [], []
    for it in range(iterations):
        t0 = time.perf_counter()
        loss = step(scene, params, opt, target, mi.UInt32(it) if frozen else it)
        dr.eval(params[key])
        dr.sync_thread()
        times.append(time.perf_counter() - t0)
        losses.append(float(loss.array[0]))
        errors.append(float(np.sqrt(np.mean((params[key].numpy() - truth) ** 2))))
    recordings = step.n_recordings if frozen else 0
    texture = params[key].numpy().copy()
    del step, opt, params
    gc.collect()
    return texture, errors, losses, times, recordings


def steady(times, recordings=0):
    """Median seconds per iteration once compiled (unfrozen: after the
    first) or recorded (frozen: after the recording calls)."""
    skip = max(recordings, 1)
    return float(np.median(times[skip:] if len(times) > skip else times))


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
    ap.add_argument("--frozen", action="store_true",
                    help="the optimisation step under dr.freeze")
    ap.add_argument("--compare", action="store_true",
                    help="run each filter type unfrozen and frozen and print the median "
                         "per-iteration times (no figure)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    mi_ellipse.register()
    args.out.mkdir(parents=True, exist_ok=True)

    truth, target = converged_target(args.res, args.reference_spp)
    if args.compare:
        return compare(args, truth, target)

    results = {}
    for ft in ("ewa", "bilinear"):
        scene = scene_for(ft, args)
        data, errors, losses, times, recordings = optimise(
            scene, truth, target, args.iterations, args.lr, frozen=args.frozen)
        best = int(np.argmin(errors))
        # Is the truth the minimum of this model's loss? (Its loss against
        # the loss the fit reached; 4 seeds.)
        loss_truth, loss_fit = (image_loss(scene, t, target) for t in (truth, data))
        results[ft] = dict(texture=data, errors=errors, losses=losses, times=times,
                           seconds_per_iteration=steady(times, recordings),
                           recordings=recordings,
                           best=(best, errors[best]), loss_truth=loss_truth, loss_fit=loss_fit)
        print(f"{ft:9s} texture RMSE after {args.iterations} iterations {errors[-1]:.4f} "
              f"(lowest {errors[best]:.4f} at {best + 1}); image loss {losses[0]:.2e} -> "
              f"{losses[-1]:.2e}; the truth's loss {loss_truth:.2e}, the fit's {loss_fit:.2e}; "
              f"{steady(times, recordings) * 1e3:.0f} ms per iteration"
              + (f" (frozen, {recordings} recordings)" if args.frozen else ""), flush=True)
        del scene
        gc.collect()

    budget = min(len(r["times"]) * r["seconds_per_iteration"] for r in results.values())
    summary = {ft: dict(texture_rmse=r["errors"][-1], lowest_texture_rmse=r["best"][1],
                        lowest_at=r["best"][0] + 1, final_image_loss=r["losses"][-1],
                        texture_rmse_at_equal_time=at_time(r["errors"], r["times"], budget),
                        image_loss_of_truth=r["loss_truth"], image_loss_of_fit=r["loss_fit"],
                        seconds_per_iteration=r["seconds_per_iteration"],
                        first_iteration_s=r["times"][0], recordings=r["recordings"])
               for ft, r in results.items()}
    summary.update(iterations=args.iterations, res=args.res, lr=args.lr, jitter=args.jitter,
                   frozen=args.frozen, reference_spp=args.reference_spp,
                   equal_time_budget_s=budget)
    for ft, s in summary.items():
        if isinstance(s, dict):
            print(f"{ft:9s} texture RMSE at equal time ({budget:.1f} s): "
                  f"{s['texture_rmse_at_equal_time']:.4f}")
    name = "optimize_texture" + ("_jitter" if args.jitter else "") + (
        "_frozen" if args.frozen else "")
    (args.out / f"{name}.json").write_text(json.dumps(summary, indent=2))
    figure(results, truth, np.array(target), args.out / f"{name}.png")
    print(f"wrote {args.out / (name + '.png')} and {args.out / (name + '.json')}")


def scene_for(ft: str, args):
    scene = load(ft, args.res)
    if ft == "ewa" and args.jitter:
        scene = mi.load_dict({"type": "scene", "integrator": {
            "type": "ellipse_path", "max_depth": 1, "jitter": True}, **_children(scene)})
    return scene


def compare(args, truth, target):
    """Each filter type unfrozen, then frozen, from the same start: per-iteration
    times (first iteration apart) and the largest texel difference at the end."""
    rows = []
    for ft in ("ewa", "bilinear"):
        texture = {}
        for frozen in (False, True):
            scene = scene_for(ft, args)
            texture[frozen], _, _, times, recordings = optimise(
                scene, truth, target, args.iterations, args.lr, frozen=frozen)
            del scene
            gc.collect()
            rows.append(dict(filter_type=ft, frozen=frozen, first_ms=times[0] * 1e3,
                             recordings=recordings, recording_ms=[t * 1e3 for t in
                                                                  times[:recordings]],
                             median_ms=steady(times, recordings) * 1e3,
                             iterations=args.iterations))
        rows[-1]["max_texel_difference"] = float(np.max(np.abs(texture[True] - texture[False])))
        rows[-1]["speedup"] = rows[-2]["median_ms"] / rows[-1]["median_ms"]
    print(f"\n{args.iterations} iterations at {args.res}x{args.res * 3 // 4}, 1 spp; median ms "
          f"per iteration after the first (frozen: after the recording calls); the frozen run "
          f"comes second, its recording finding the unfrozen run's kernels in the cache\n")
    print("| filter_type | mode | first iteration ms | recordings | median ms | speed-up "
          "| max texel difference |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['filter_type']} | {'frozen' if r['frozen'] else 'unfrozen'} "
              f"| {r['first_ms']:.0f} | {r['recordings'] or '-'} | {r['median_ms']:.1f} "
              f"| {r.get('speedup', 1.0):.2f}x | "
              + (f"{r['max_texel_difference']:.1e}" if r["frozen"] else "-") + " |")
    name = "optimize_texture_compare" + ("_jitter" if args.jitter else "")
    (args.out / f"{name}.json").write_text(json.dumps(dict(
        rows=rows, res=args.res, lr=args.lr, jitter=args.jitter,
        reference_spp=args.reference_spp), indent=2))
    print(f"\nwrote {args.out / (name + '.json')}")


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
