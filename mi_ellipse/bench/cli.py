"""The ``mi-ellipse`` command (also ``python -m mi_ellipse``).

::

    mi-ellipse render SCENE [-D key=value]... [--variant V] [--spp N] -o OUT.exr|.png
    mi-ellipse compare SCENE [--filters nearest,bilinear,trilinear,anisotropic,ewa]
                       [--peers oiio:default] [--no-upgrade] -o DIR
    mi-ellipse upgrade IN.xml OUT.xml [--filter-type T]
    mi-ellipse bench [--quick] [--scene SCENE] --out DIR
    mi-ellipse bench --texture-count [--quick] [--film box|gaussian]... --out DIR
    mi-ellipse textures [--out DIR] [--force]
    mi-ellipse maketx IN OUT.exr [--raw] [--half] [--tile N] [--compression C]
    mi-ellipse selftest [--lookups N] [--json]

``-D key=value`` sets a scene ``<default>`` parameter (``mi-ellipse render
scenes/plane.xml -D filter_type=bilinear``); an unknown key is an error that
lists the scene's parameters. References are cached under ``--cache``
(default ``$MI_ELLIPSE_CACHE`` or ``cache/`` in the repository). A scene written
for Mitsuba only (``bitmap``, ``path``) is compared upgraded to ours
(:mod:`mi_ellipse.upgrade`); ``upgrade`` writes that scene to a file. A plugin
that refuses a parameter is reported in one line: the scene file and line,
the plugin, the parameter and its legal values.
"""
from __future__ import annotations

import argparse
import re
import shlex
import sys
import time
import warnings
from pathlib import Path
from typing import List, Optional, Sequence

__all__ = ["main", "build_parser"]

DEFAULT_VARIANT = "llvm_ad_rgb"
ALL_FILTERS = ("nearest", "bilinear", "trilinear", "anisotropic", "ewa")
TEXTURE_COUNT_FILMS = ("box", "gaussian")  # mi_ellipse.bench.texture_count.FILMS


class CLIError(Exception):
    """A problem the user can fix; printed as ``mi-ellipse <cmd>: error: ...``."""


def _define(text: str):
    key, sep, value = text.partition("=")
    if not sep or not key or not key.replace("_", "a").isalnum() or key[0].isdigit():
        raise argparse.ArgumentTypeError(
            f"expected key=value with a parameter name as key (e.g. -D filter_type=ewa), "
            f"got '{text}'")
    return key, value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got '{text}'")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _filters(text: str) -> List[str]:
    names = [f.strip() for f in text.split(",") if f.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected a comma-separated list of filter types, "
                                         f"from: {','.join(ALL_FILTERS)}")
    bad = [f for f in names if f not in ALL_FILTERS]
    if bad:
        raise argparse.ArgumentTypeError(
            f"unknown filter type(s) {', '.join(bad)}; must be among: {','.join(ALL_FILTERS)}")
    return names


def _builtin_list(text: str):
    """``bilinear@1,bilinear@64`` → [("bilinear", 1), ("bilinear", 64)]; ``none`` → []."""
    if text.strip().lower() in ("", "none"):
        return []
    out = []
    for item in text.split(","):
        ft, sep, spp = item.strip().partition("@")
        if ft not in ("nearest", "bilinear") or not sep or not spp.isdigit() or int(spp) < 1:
            raise argparse.ArgumentTypeError(
                f"expected FILTER@SPP items with FILTER nearest or bilinear (e.g. "
                f"bilinear@1,bilinear@64) or 'none', got '{item.strip()}'")
        out.append((ft, int(spp)))
    return out


def _peers(text: str) -> List[str]:
    from .oiio_peer import METHOD
    names = [n.strip() for n in text.split(",") if n.strip() and n.strip() != "none"]
    bad = [n for n in names if n != METHOD]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown peer(s) {', '.join(bad)}; must be "
                                         f"{METHOD} or none")
    return names


def _crop(text: str):
    try:
        x, y, w, h = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y,w,h in pixels, got '{text}'")
    if w < 1 or h < 1 or x < 0 or y < 0:
        raise argparse.ArgumentTypeError(f"crop {text}: need x, y >= 0 and w, h >= 1")
    return x, y, w, h


def _common_args(p, defines: bool = True) -> None:
    """--variant and (with ``defines``) -D KEY=VALUE."""
    p.add_argument("--variant", default=DEFAULT_VARIANT,
                   help=f"Mitsuba variant (default: {DEFAULT_VARIANT})")
    if defines:
        p.add_argument("-D", dest="defines", action="append", type=_define, default=[],
                       metavar="KEY=VALUE", help="set a scene <default> parameter "
                       "(repeatable)")


def _cache_args(p) -> None:
    """--cache, --ref-spp and --no-progress (the commands that use references)."""
    p.add_argument("--cache", type=Path, default=None, metavar="DIR",
                   help="where references are cached (default: $MI_ELLIPSE_CACHE or "
                        "cache/ in the repository)")
    p.add_argument("--ref-spp", type=_positive_int, default=None, metavar="N",
                   help="samples per pixel of the reference (default: 4096; "
                        "bench's full run 16384)")
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bars")


def _add_render(sub) -> None:
    """The ``render`` subcommand."""
    p = sub.add_parser("render", help="render a scene to EXR (linear) or PNG (sRGB)",
                       description="Render SCENE once and write OUT (.exr: linear float; "
                                   ".png: 8-bit sRGB).")
    p.add_argument("scene", type=Path, metavar="SCENE")
    _common_args(p)
    p.add_argument("--spp", type=_positive_int, default=None, metavar="N",
                   help="samples per pixel (default: the scene's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUT",
                   help="output image, .exr or .png")


def _add_compare(sub) -> None:
    """The ``compare`` subcommand."""
    p = sub.add_parser("compare", help="filter types side by side with error maps",
                       description="Render SCENE with each filter type and Mitsuba's bitmap "
                                   "baselines; write compare.png, crops.png, errors.png, "
                                   "compare.md and compare.json into DIR. A scene written "
                                   "for Mitsuba (bitmap, path) is upgraded on the fly, as "
                                   "`mi-ellipse upgrade` would write it.")
    p.add_argument("scene", type=Path, metavar="SCENE")
    _common_args(p)
    p.add_argument("--filters", type=_filters, default=None, metavar="LIST",
                   help="comma-separated filter types (default: all the scene's texture "
                        f"supports: {','.join(ALL_FILTERS)} for ellipse_bitmap)")
    p.add_argument("--builtin", type=_builtin_list, default=None, metavar="LIST",
                   help="Mitsuba bitmap baselines as FILTER@SPP (default: "
                        "bilinear@1,bilinear@64; 'none' for none)")
    p.add_argument("--spp", type=_positive_int, default=1, metavar="N",
                   help="samples per pixel of the filter types (default: 1)")
    p.add_argument("--crop", type=_crop, default=None, metavar="X,Y,W,H",
                   help="region for crops.png (default: the hardest one)")
    p.add_argument("--peers", type=_peers, default=[], metavar="LIST",
                   help="other renderers' texture filters to show beside ours: oiio:default "
                        "(OpenImageIO's TextureSystem; optional extra: pip install "
                        "'mi_ellipse[oiio]'), or none (default: none)")
    p.add_argument("--no-upgrade", dest="upgrade", action="store_false",
                   help="compare a scene written for Mitsuba (bitmap, path) as it is, "
                        "Mitsuba's filters only (default: upgraded to ellipse_bitmap and "
                        "ellipse_path, as `mi-ellipse upgrade` writes it)")
    p.add_argument("-o", "--out", dest="out", type=Path, required=True, metavar="DIR")
    _cache_args(p)


def _add_upgrade(sub) -> None:
    """The ``upgrade`` subcommand."""
    p = sub.add_parser("upgrade", help="rewrite a Mitsuba scene for ellipse_bitmap and "
                                       "ellipse_path",
                       description="Write IN.xml to OUT.xml with every bitmap texture (however "
                                   "nested) an ellipse_bitmap with the same parameters and the "
                                   "path integrator an ellipse_path; textures that were "
                                   "bilinear follow the new scene parameter filter_type "
                                   "(-D filter_type=...). Relative file names are rewritten "
                                   "for OUT's folder. An integrator without a "
                                   "footprint-carrying twin is named in a warning.")
    p.add_argument("input", type=Path, metavar="IN.xml")
    p.add_argument("output", type=Path, metavar="OUT.xml")
    p.add_argument("--filter-type", default="ewa", choices=ALL_FILTERS, metavar="T",
                   help="default of the filter_type parameter: "
                        f"{', '.join(ALL_FILTERS)} (default: ewa)")


def _add_bench(sub) -> None:
    """The ``bench`` subcommand."""
    p = sub.add_parser("bench", help="error vs render time of every method",
                       description="Benchmark error (RMSE, FLIP against cached references) "
                                   "against render time; write bench.json, bench.md and "
                                   "accuracy_vs_time.png into DIR. With --texture-count: "
                                   "render time against the number of textures instead "
                                   "(mi_ellipse.bench.texture_count), written to "
                                   "texture_count.md and texture_count.json.")
    p.add_argument("--quick", action="store_true",
                   help="fewer spp counts and settings, plane.xml only (<= 3 min on 2 cores); "
                        "with --texture-count: N = 1, 8 and 3 renders each")
    p.add_argument("--texture-count", action="store_true",
                   help="render time of N = 1, 8, 32, 128 textured rectangles, ours against "
                        "bitmap, unfrozen (tracing, execution) and under dr.freeze "
                        "(a few minutes on 2 cores)")
    p.add_argument("--film", dest="films", action="append", default=None,
                   choices=TEXTURE_COUNT_FILMS,
                   help="with --texture-count: the film's rfilter (repeatable; default: box)")
    p.add_argument("--scene", dest="scenes", type=Path, action="append", default=None,
                   metavar="SCENE", help="scene to benchmark (repeatable; default: "
                   "scenes/plane.xml with --quick, all four benchmark scenes otherwise)")
    _common_args(p)
    p.add_argument("--methods", default=None, metavar="LIST",
                   help="only these methods, e.g. bitmap:bilinear,ellipse_bitmap:ewa; "
                        "oiio:default is OpenImageIO's TextureSystem (run by default when the "
                        "optional extra is installed)")
    p.add_argument("--max-spp", type=_positive_int, default=None, metavar="N",
                   help="leave out spp counts above N (for trials)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    _cache_args(p)


def _add_textures(sub) -> None:
    """The ``textures`` subcommand."""
    p = sub.add_parser("textures", help="write the scenes' generated textures",
                       description="Write the generated test textures (checker, zoneplate).")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder (default: cache/textures in the repository, where the "
                        "scenes look)")
    p.add_argument("--force", action="store_true", help="overwrite existing files")


def _add_maketx(sub) -> None:
    """The ``maketx`` subcommand."""
    p = sub.add_parser("maketx", help="write a mip-mapped EXR texture (our pyramid)",
                       description="Read IN (any image Mitsuba reads), decode it to linear "
                                   "texels as ellipse_bitmap does, build its pyramid (exact "
                                   "for odd sizes) and write OUT as a tiled MIPMAP_LEVELS "
                                   "OpenEXR, which ellipse_bitmap loads without building.")
    p.add_argument("input", type=Path, metavar="IN")
    p.add_argument("output", type=Path, metavar="OUT.exr")
    p.add_argument("--raw", action="store_true",
                   help="keep the stored values (no sRGB decoding), as the plugin's 'raw'")
    p.add_argument("--half", action="store_true",
                   help="store float16 instead of float32 (half the size; every level "
                        "rounded to float16)")
    p.add_argument("--tile", type=_positive_int, default=64, metavar="N",
                   help="tile size in texels (default: 64)")
    p.add_argument("--compression", default="zip", metavar="C",
                   help="OpenEXR compression: none, zip, zips, piz, ... (default: zip)")


def _add_selftest(sub) -> None:
    """The ``selftest`` subcommand."""
    p = sub.add_parser("selftest", help="randomized stability check of the filters",
                       description="Run the compact stability suite (mi_ellipse.bench.selftest): "
                                   "random and adversarial lookups in every filter type; "
                                   "print cases, failures and loop counts.")
    p.add_argument("--lookups", type=_positive_int, default=None, metavar="N",
                   help="random lookups in all (default: mi_ellipse.bench.selftest's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variant", default=DEFAULT_VARIANT)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mi-ellipse",
        description="Elliptical projection (EWA) texture filtering for Mitsuba 3: render, "
                    "compare filters, benchmark accuracy against time.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_render(sub)
    _add_compare(sub)
    _add_upgrade(sub)
    _add_bench(sub)
    _add_textures(sub)
    _add_maketx(sub)
    _add_selftest(sub)
    return parser


def _setup_variant(variant: str) -> None:
    import mitsuba as mi
    if variant not in mi.variants():
        raise CLIError(f"unknown variant '{variant}'; this Mitsuba has: "
                       + ", ".join(mi.variants()))
    mi.set_variant(variant)
    import mi_ellipse
    try:
        mi_ellipse.register()
    except mi_ellipse.LLVMUnusableError as e:
        raise CLIError(str(e))
    except Exception as e:  # a broken plugin must not stop Mitsuba-only work
        print(f"mi-ellipse: warning: the mi_ellipse plugins failed to register "
              f"({type(e).__name__}: {e}); only Mitsuba's own plugins are available",
              file=sys.stderr)


def _scene_params(scene_path: Path, defines):
    from .scenes import SceneFile
    sf = SceneFile.read(scene_path)
    return sf, sf.params(dict(defines))


def _cmd_render(args) -> int:
    from .scenes import load_scene
    from ..images import write_image
    if args.output.suffix.lower() not in (".exr", ".png"):
        raise CLIError(f"output '{args.output}' must end in .exr or .png")
    sf, params = _scene_params(args.scene, args.defines)
    if args.spp is not None and "spp" in sf.defaults and "spp" not in params:
        params["spp"] = str(args.spp)  # the sampler agrees with the render call
    _setup_variant(args.variant)
    import mitsuba as mi
    import drjit as dr
    scene = load_scene(sf, params)
    spp = args.spp or 0  # 0: the sensor's sampler decides
    t0 = time.perf_counter()
    img = mi.render(scene, spp=spp, seed=args.seed)
    dr.eval(img)
    dr.sync_thread()
    seconds = time.perf_counter() - t0
    import numpy as np
    write_image(args.output, np.array(img, dtype=np.float32)[..., :3])
    n = spp or scene.sensors()[0].sampler().sample_count()
    print(f"{args.output}: {sf.name}, {n} spp, {seconds:.2f} s (including compilation)")
    return 0


def _ref_spec(args, default):
    return default if args.ref_spp is None else default.with_spp(args.ref_spp)


def _upgrade_warnings(command: str, caught) -> None:
    for w in caught:
        print(f"mi-ellipse {command}: warning: {w.message}", file=sys.stderr)


def _cmd_compare(args) -> int:
    from .compare import DEFAULT_BUILTIN, run_compare
    from .reference import ReferenceSpec
    from .scenes import SceneFile, upgraded
    from ..upgrade import UpgradeWarning
    sf = SceneFile.read(args.scene)
    if args.upgrade and not sf.uses_ellipse:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UpgradeWarning)
            up = upgraded(sf)
        if up.uses_ellipse:  # it had bitmap textures
            _upgrade_warnings("compare", caught)
            print(f"mi-ellipse compare: '{args.scene}' uses Mitsuba's bitmap only; comparing "
                  f"it upgraded to ellipse_bitmap/ellipse_path (mi-ellipse upgrade writes "
                  f"that scene; --no-upgrade compares it as it is)", file=sys.stderr)
            sf = up
    params = sf.params(dict(args.defines))
    filters = args.filters or list(sf.filters)
    bad = [f for f in filters if f not in sf.filters]
    if bad:
        raise CLIError(f"scene '{args.scene}' uses Mitsuba's bitmap, which has no filter "
                       f"type {', '.join(bad)}; use a scene with ellipse_bitmap (e.g. "
                       f"scenes/plane.xml), leave out --no-upgrade, or --filters "
                       f"{','.join(sf.filters)}")
    _setup_variant(args.variant)
    builtin = DEFAULT_BUILTIN if args.builtin is None else args.builtin
    run_compare(sf, args.out, filters, spp=args.spp, params=params, builtin=builtin,
                ref_spec=_ref_spec(args, ReferenceSpec()), cache_dir=args.cache,
                crop=args.crop, progress=args.progress, peers=args.peers)
    print(f"Wrote {args.out}/compare.png (side by side), {args.out}/crops.png (hardest region), "
          f"{args.out}/errors.png (error maps); numbers in {args.out}/compare.md and "
          f"compare.json")
    return 0


def _cmd_texture_count(args, argv) -> int:
    from .texture_count import FULL, QUICK, run_texture_count
    given = [name for name, value in (("--scene", args.scenes), ("--methods", args.methods),
                                      ("-D", args.defines), ("--max-spp", args.max_spp),
                                      ("--ref-spp", args.ref_spp), ("--cache", args.cache))
             if value]
    if given:
        raise CLIError(f"--texture-count renders its own generated scenes, without "
                       f"references; leave out {', '.join(given)}")
    if not args.variant.startswith(("llvm_", "cuda_")):
        raise CLIError(f"--texture-count measures dr.freeze, which needs a JIT variant "
                       f"(e.g. llvm_ad_rgb), not '{args.variant}'")
    _setup_variant(args.variant)
    plan = (QUICK if args.quick else FULL).with_films(args.films)
    command = "mi-ellipse " + " ".join(shlex.quote(a) for a in argv)
    result = run_texture_count(args.out, plan, progress=args.progress, command=command)
    failed = [r for r in result["records"] if r["frozen"]["error"]]
    print(f"Wrote {args.out}/texture_count.md and {args.out}/texture_count.json"
          + (f" ({len(failed)} frozen runs failed: see the table)" if failed else ""))
    return 0


def _cmd_bench(args, argv) -> int:
    if args.texture_count:
        return _cmd_texture_count(args, argv)
    if args.films:
        raise CLIError("--film applies to --texture-count (the accuracy benchmark takes "
                       "each scene's films)")
    from .accuracy import FULL, QUICK, parse_method, run_bench
    from .scenes import SceneFile, repo_scene
    plan = QUICK if args.quick else FULL
    # Each scene read once (a bad path fails here), then handed on parsed.
    scenes = [SceneFile.read(s) for s in (args.scenes or [repo_scene(s) for s in plan.scenes])]
    params = {}
    if args.defines:
        if len(scenes) > 1:
            raise CLIError("-D applies to one scene; give a single --scene with it")
        params = scenes[0].params(dict(args.defines))
    methods = None
    if args.methods:
        try:
            methods = [parse_method(m.strip()) for m in args.methods.split(",") if m.strip()]
        except ValueError as e:
            raise CLIError(f"--methods: {e}")
        from .oiio_peer import METHOD, MISSING, available
        if any(m.name == METHOD for m in methods) and not available():
            raise CLIError(f"--methods: {MISSING}")
    plan = plan.limit(max_spp=args.max_spp, ref_spp=args.ref_spp)
    _setup_variant(args.variant)
    command = "mi-ellipse " + " ".join(shlex.quote(a) for a in argv)
    run_bench(args.out, plan, scenes, params=params, methods=methods, cache_dir=args.cache,
              progress=args.progress, command=command)
    print(f"Wrote {args.out}/bench.json, {args.out}/bench.md, {args.out}/accuracy_vs_time.png")
    return 0


def _cmd_upgrade(args) -> int:
    from ..upgrade import UpgradeWarning, upgrade_file
    if args.output.suffix.lower() != ".xml":
        raise CLIError(f"output '{args.output}' must end in .xml")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UpgradeWarning)
        try:
            done = upgrade_file(args.input, args.output, filter_type=args.filter_type)
        except ValueError as e:
            raise CLIError(str(e).replace("upgrade_file(): ", ""))
    _upgrade_warnings("upgrade", caught)
    print(f"{args.output}: {done.textures} bitmap -> ellipse_bitmap, {done.integrators} path "
          f"-> ellipse_path" + ("" if done.textures or done.integrators else
                                " (nothing to upgrade: written unchanged)"))
    return 0


#: Mitsuba's wording of a plugin that failed at load, and of a bad value in a file.
_PLUGIN_FAILED = re.compile(r"At (?P<file>.+?) \(line (?P<line>\d+), col \d+\): failed to "
                            r"instantiate (?:\w+ )?plugin of type \"(?P<plugin>[^\"]+)\": "
                            r"(?P<why>.*)", re.S)
_LOAD_FAILED = re.compile(r"Error while loading (?P<file>.+?) \(line (?P<line>\d+), col \d+\): "
                          r"(?P<why>.*)", re.S)


def _one_line(e: BaseException, scene: Optional[Path] = None) -> str:
    """A Mitsuba loading error as one line, ``FILE:LINE: plugin: why``.

    Mitsuba's parser message holds the file, line and plugin; a Python
    plugin's error comes with its traceback, of which only the last line (the
    exception's message) is kept; a C++ plugin's ``[ClassName]`` tag is
    dropped. A scene loaded from memory (rewritten by mi-ellipse) is named by
    ``scene`` without a line (its lines are not the file's). Other errors:
    ``Type: message`` of the innermost cause, traceback removed.
    """
    from .accuracy import root_message
    text = str(e)
    m = None
    for pattern in (_PLUGIN_FAILED, _LOAD_FAILED):
        m = m or next(iter(reversed(list(pattern.finditer(text)))), None)
    if m is None:
        text = root_message(e)
        if "Traceback (most recent call last):" in text:
            head, _, tail = text.partition("Traceback (most recent call last):")
            text = head.strip() + " " + tail.strip().splitlines()[-1]
        return " ".join(text.split())
    why = m.group("why").strip()
    if "Traceback (most recent call last):" in why:
        why = why.splitlines()[-1]
        why = re.sub(r"^\w+(Error|Exception): ", "", why)
    why = re.sub(r"^\[\w+\] ", "", why)
    where = f"{m.group('file')}:{m.group('line')}"
    if m.group("file") == "string":
        where = f"{scene} (as rewritten by mi-ellipse)" if scene else "scene (from a string)"
    plugin = m.groupdict().get("plugin")
    if plugin and not why.startswith(f"{plugin}:"):
        why = f"{plugin}: {why}"
    return " ".join(f"{where}: {why}".split())


def _cmd_textures(args) -> int:
    from .textures import write_textures
    for path in write_textures(args.out, force=args.force):
        print(path)
    return 0


def _cmd_maketx(args) -> int:
    import mitsuba as mi
    from ..mipmap_exr import write_mipmap
    from ..pyramid import build_levels, load_texels
    if args.output.suffix.lower() != ".exr":
        raise CLIError(f"output '{args.output}' must end in .exr")
    if not args.input.is_file():
        raise CLIError(f"input image not found: '{args.input}'")
    if mi.variant() is None:
        mi.set_variant("scalar_rgb")  # loading needs a variant, any one
    t0 = time.perf_counter()
    props = mi.Properties("bitmap")
    props["filename"] = str(args.input.resolve())
    props["raw"] = bool(args.raw)
    try:
        texels, _ = load_texels(props, "maketx")
        levels = build_levels(texels)
        write_mipmap(args.output, levels, tile_size=args.tile, half=args.half,
                     compression=args.compression,
                     metadata={"mi_ellipse:pyramid": "fractional box filter, levels halved "
                               "rounding up (mi_ellipse.pyramid.build_levels)"})
    except ValueError as e:
        raise CLIError(str(e))
    h, w, c = texels.shape
    print(f"{args.output}: {w}x{h} {'RGB' if c == 3 else 'Y'}, {len(levels)} levels, "
          f"{'float16' if args.half else 'float32'}, "
          f"{args.output.stat().st_size / 1e6:.1f} MB in {time.perf_counter() - t0:.2f} s")
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``mi-ellipse``; returns the exit status (2: usage error)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    from .scenes import SceneError
    try:
        if args.command == "render":
            return _cmd_render(args)
        if args.command == "compare":
            return _cmd_compare(args)
        if args.command == "bench":
            return _cmd_bench(args, argv)
        if args.command == "selftest":
            from . import selftest
            rest = (["--lookups", str(args.lookups)] if args.lookups else []) + [
                "--seed", str(args.seed), "--variant", args.variant] + (
                ["--json"] if args.json else [])
            return selftest.main(rest)
        if args.command == "maketx":
            return _cmd_maketx(args)
        if args.command == "upgrade":
            return _cmd_upgrade(args)
        return _cmd_textures(args)
    except (CLIError, SceneError) as e:
        sub = parser._subparsers._group_actions[0].choices[args.command]
        sub.error(str(e))  # exits with status 2
    except RuntimeError as e:  # Mitsuba's own errors (scene loading, rendering)
        print(f"mi-ellipse {args.command}: error: {_one_line(e, getattr(args, 'scene', None))}",
              file=sys.stderr)
        return 1
    return 1


if __name__ == "__main__":
    sys.exit(main())
