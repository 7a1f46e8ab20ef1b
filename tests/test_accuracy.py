"""The product's main promise on a tiny scene: EWA at 1 spp is
closer to the converged image than Mitsuba's bitmap bilinear at 16 spp.

A scaled-down ``scenes/plane.xml``: an emissive checkerboard plane to the
horizon, box pixel filter, seen directly. The reference is Mitsuba's own
``path`` + ``bitmap`` bilinear at 1024 spp (what supersampling converges
to). The README's bench reports the same ordering at 64 spp on the full
scene; 16 spp here leaves a margin that a regression (a wrong level, an
unfiltered lookup, footprints lost in the integrator) does not keep."""
import mitsuba as mi
import numpy as np

from mi_ellipse.metrics import rmse
from mi_ellipse.bench.textures import checker

RES = (64, 48)


def _plane(texture, integrator):
    T = mi.ScalarTransform4f
    tex = dict(texture, bitmap=mi.Bitmap(checker(64, 8).astype(np.float32) / 255), raw=True,
               to_uv=T().scale([400.0, 400.0, 1]))
    return mi.load_dict({
        "type": "scene",
        "integrator": dict(integrator, max_depth=1),
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(origin=[0, 1, 0], target=[0, -0.15, -5], up=[0, 1, 0]),
                   "sampler": {"type": "independent"},
                   "film": {"type": "hdrfilm", "width": RES[0], "height": RES[1],
                            "pixel_format": "rgb", "rfilter": {"type": "box"}}},
        "plane": {"type": "rectangle", "to_world": T().scale(1000).rotate([1, 0, 0], -90),
                  "emitter": {"type": "area", "radiance": tex}}})


def _render(scene, spp, seed):
    return np.array(mi.render(scene, spp=spp, seed=seed), np.float64)


def test01_ewa_1spp_beats_bilinear_16spp(variant_llvm_ad_rgb):
    """Measured: RMSE 0.041 (EWA, 1 spp) vs 0.066 (bilinear, 16 spp) and
    0.26 (bilinear, 1 spp)."""
    builtin = _plane({"type": "bitmap", "filter_type": "bilinear"}, {"type": "path"})
    ref = _render(builtin, 1024, seed=99)
    bil16 = rmse(_render(builtin, 16, seed=1), ref)
    ewa = _plane({"type": "ellipse_bitmap", "filter_type": "ewa"}, {"type": "ellipse_path"})
    ewa1 = rmse(_render(ewa, 1, seed=0), ref)
    # (and the scene is hard: bilinear at 1 spp is far off)
    bil1 = rmse(_render(builtin, 1, seed=2), ref)
    assert bil1 > 2 * bil16, (bil1, bil16)
    assert ewa1 < bil16, (ewa1, bil16)
