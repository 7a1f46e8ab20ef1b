"""What the analytic projection Jacobian buys, on scenes/cylinder.xml.

    python -m mi_ellipse.bench.projection_bench [--ref-spp 2048] [--out docs/projection.md]

The scene is a coarse cylinder mesh (24 flat facets) with a fine checker. Two
parametrisations of the same texture: ``projection=uv`` (the mesh's
interpolated vertex uv; the integrator's Jacobian comes from each facet's
plane) and ``projection=cylinder`` (uv from the hit position, Jacobian
analytic). Each is compared with its own converged reference: the same
texture with ``filter_type=bilinear`` and jittered supersampling at
``--ref-spp`` (Mitsuba's ``bitmap`` cannot do projections, so the reference
uses ``ellipse_bitmap``'s bilinear lookup, which is ``bitmap``'s exactly).

Reports, per parametrisation: RMSE of EWA at 1 spp, of bilinear at 1..64 spp,
the spp bilinear needs to match EWA, and the per-lookup cost of EWA with the
analytic Jacobian relative to ``projection=uv`` (10^6 lookups from the
scene's primary hits; median of 5 after a warm-up).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..metrics import rmse as _rmse


def _render(sf, params, spp, seed=0):
    import drjit as dr
    import mitsuba as mi
    from .scenes import load_scene
    scene = load_scene(sf, params)
    img = mi.render(scene, spp=spp, seed=seed)
    dr.eval(img)
    return np.array(img, dtype=np.float64)[..., :3]


def _reference(sf, params, spp):
    """Jittered bilinear supersampling, accumulated in passes of <= 256 spp."""
    from .integrator_bench import accumulate
    p = dict(params, filter_type="bilinear")
    return accumulate(lambda n, seed: _render(sf, p, n, seed), spp)


def _lookup_cost(sf, params, lanes, runs):
    """Seconds per 10^6 EWA lookups at the scene's primary hits."""
    import drjit as dr
    import mitsuba as mi
    from .filter_bench import median_eval_time, primary_hits
    from ..path.scene import footprint_textures
    from .scenes import load_scene
    scene = load_scene(sf, params)
    si = primary_hits(scene)
    valid = np.flatnonzero(np.array(si.is_valid()))
    pick = mi.UInt32(np.resize(valid, lanes).astype(np.uint32))
    si = dr.gather(mi.SurfaceInteraction3f, si, pick)
    dr.eval(si)
    texture = footprint_textures(scene)[0][0]
    return median_eval_time(lambda: texture.eval(si), runs)[0] * 1e6 / lanes


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(Path(__file__).resolve().parents[2]
                                           / "scenes" / "cylinder.xml"))
    ap.add_argument("--ref-spp", type=int, default=2048)
    ap.add_argument("--lanes", type=int, default=1_000_000)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_ellipse
    mi_ellipse.register()
    from ..metrics import equal_error
    from .scenes import SceneFile

    sf = SceneFile.read(Path(args.scene))
    lines = ["# Analytic cylinder projection vs the mesh's interpolated uv", "",
             f"`python -m mi_ellipse.bench.projection_bench --ref-spp {args.ref_spp}` on "
             f"`scenes/cylinder.xml` (24-facet mesh), llvm_ad_rgb, 2 cores.", "",
             "| projection | EWA 1 spp RMSE | bilinear 1 / 4 / 16 / 64 spp RMSE "
             "| bilinear spp to match EWA | EWA ns / lookup |", "|---|---|---|---|---|"]
    costs = {}
    for proj in ("uv", "cylinder"):
        params = sf.params({"projection": proj})
        ref = _reference(sf, params, args.ref_spp)
        ewa = _rmse(_render(sf, dict(params, filter_type="ewa"), 1), ref)
        spps = [1, 4, 16, 64]
        bil = [_rmse(_render(sf, dict(params, filter_type="bilinear"), n, seed=7), ref)
               for n in spps]
        eq = equal_error(ewa, spps, bil, [float(n) for n in spps])
        costs[proj] = _lookup_cost(sf, dict(params, filter_type="ewa"), args.lanes, args.runs)
        match_txt = {"below": "≤ 1", "beyond": f"> {spps[-1]}"}.get(
            eq["status"], f"≈ {eq['spp']:.0f}")
        lines.append(f"| {proj} | {ewa:.4f} | " + " / ".join(f"{b:.4f}" for b in bil)
                     + f" | {match_txt} | {costs[proj] * 1e3:.0f} |")
        print(lines[-1], flush=True)
    lines += ["", f"Per-lookup cost of the analytic Jacobian relative to `projection=uv`: "
              f"{costs['cylinder'] / costs['uv']:.2f}× (same filter, same hits)."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
