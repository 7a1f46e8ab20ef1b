"""Max abs difference of ellipse_bitmap nearest/bilinear against Mitsuba's
bitmap: the cases of tests/test_ellipse_bitmap.py::test03 (which asserts
<= 4 float32 ulp of max(|value|, 1)), printed.

    python scripts/parity.py [--variant llvm_ad_rgb] [--n 10000]
"""
import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--n", type=int, default=10000, help="random uv per case")
    args = ap.parse_args(argv)
    import mitsuba as mi
    mi.set_variant(args.variant)
    import mi_ellipse
    mi_ellipse.register()
    sys.path.insert(0, str(ROOT / "tests"))
    from lookup_utils import evaluate

    rng = np.random.default_rng(7)
    PF = mi.Bitmap.PixelFormat
    d = Path(tempfile.mkdtemp())
    images = {"png_rgb 1000x600": (rng.random((600, 1000, 3)) * 255).astype(np.uint8),
              "exr_y 1000x600": (rng.random((600, 1000, 1)) * 2).astype(np.float32),
              "exr_rgb 1x7": rng.random((7, 1, 3)).astype(np.float32),
              "exr_y 7x1": rng.random((1, 7, 1)).astype(np.float32)}
    to_uv = mi.ScalarTransform4f().rotate([0, 0, 1], 33).scale([2.5, 1.5, 1])
    half = args.n // 2
    uv = np.concatenate([rng.uniform(0, 1, (half, 2)), rng.uniform(-40, 40, (half, 2))])
    for name, img in images.items():
        path = str(d / (name.split()[0] + (".png" if img.dtype == np.uint8 else ".exr")))
        mi.Bitmap(img, PF.RGB if img.shape[2] == 3 else PF.Y).write(path)
        for ft in ("nearest", "bilinear"):
            worst = 0.0
            for wm in ("repeat", "mirror", "clamp"):
                kw = dict(filename=path, filter_type=ft, wrap_mode=wm, to_uv=to_uv)
                a = mi.load_dict(dict(type="bitmap", **kw))
                b = mi.load_dict(dict(type="ellipse_bitmap", **kw))
                worst = max(worst, float(np.max(np.abs(evaluate(a, uv) - evaluate(b, uv)))))
            print(f"{args.variant} {name} {ft}: max abs difference {worst:.2e} "
                  f"({len(uv)} uv x 3 wrap modes)")


if __name__ == "__main__":
    main()
