"""Load time and memory of ellipse_bitmap for a large texture.

    python scripts/load_time.py [--size 4096] [--runs 3]

Writes a random 8-bit sRGB PNG of size x size, then loads it with
``ellipse_bitmap`` ``--runs`` times (decode, linearise, pyramid, upload) and
prints the median and each time, with the packed buffer's size.
"""
import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=4096)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args(argv)
    import drjit as dr
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_ellipse
    mi_ellipse.register()

    path = str(Path(tempfile.mkdtemp()) / "big.png")
    img = (np.random.default_rng(0).random((args.size, args.size, 3)) * 255).astype(np.uint8)
    mi.Bitmap(img, mi.Bitmap.PixelFormat.RGB).write(path)
    times = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        tex = mi.load_dict({"type": "ellipse_bitmap", "filename": path})
        dr.eval(tex.lookups.buf)
        dr.sync_thread()
        times.append(time.perf_counter() - t0)
    mib = dr.width(tex.lookups.buf) * 4 / 2 ** 20
    print(f"{args.size}^2 RGB PNG: load median {statistics.median(times):.2f} s "
          f"({', '.join(f'{t:.2f}' for t in times)}); {tex.pyramid.level_count} levels, "
          f"packed RGBA float32 buffer {mib:.0f} MiB")


if __name__ == "__main__":
    main()
