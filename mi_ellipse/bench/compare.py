"""``mi-ellipse compare``: filter types side by side on one scene.

Writes into the output folder

* ``compare.png`` — the reference and every method, labelled with RMSE and time;
* ``crops.png``  — the hardest region (by default the window where the methods'
  squared error against the box reference is largest: the horizon on
  plane.xml), magnified;
* ``errors.png`` — heat maps of |error| (linear, mean of RGB) and of FLIP
  against the box reference;
* ``compare.md`` / ``compare.json`` — RMSE, FLIP, time per method against both
  references (records as in ``bench.json``); a peer (``--peers oiio:default``,
  OpenImageIO's TextureSystem, :mod:`mi_ellipse.bench.oiio_peer`) is shown beside
  them, its time being that of Python-called lookups (not comparable);
* ``<method>.png`` / ``reference_box.exr`` — the images themselves.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import List, Mapping, Optional, Sequence, Tuple

import numpy as np

from .accuracy import (PEER_METHOD, PEER_TIMING, Method, _gaussian_of, _settings_of, measure,
                       measure_peer, peer_fields, peer_runs, release_scenes, scene_for,
                       score_records)
from ..metrics import flip_map
from .reference import BOX, ReferenceSpec, film_name, get_reference
from .scenes import ELLIPSE_TEXTURE, SceneError, SceneFile, load_scene, plugins_available

__all__ = ["run_compare", "hardest_window", "DEFAULT_BUILTIN"]

#: Mitsuba-bitmap baselines shown by default: (filter type, spp).
DEFAULT_BUILTIN = (("bilinear", 1), ("bilinear", 64))


def hardest_window(err2: np.ndarray, w: int, h: int) -> Tuple[int, int, int, int]:
    """(x, y, w, h) of the w×h window with the largest sum of ``err2`` (H, W).

    Ties go to the top-most, then left-most window.
    """
    H, W = err2.shape
    w, h = min(w, W), min(h, H)
    s = np.zeros((H + 1, W + 1))
    s[1:, 1:] = np.cumsum(np.cumsum(err2, axis=0), axis=1)
    sums = s[h:, w:] - s[:-h, w:] - s[h:, :-w] + s[:-h, :-w]
    y, x = np.unravel_index(int(np.argmax(sums)), sums.shape)
    return int(x), int(y), w, h


def run_compare(scene_path, out_dir: Path, filters: Sequence[str], spp: int = 1,
                params: Mapping[str, str] = {},
                builtin: Sequence[Tuple[str, int]] = DEFAULT_BUILTIN,
                ref_spec: ReferenceSpec = ReferenceSpec(), cache_dir: Optional[Path] = None,
                crop: Optional[Tuple[int, int, int, int]] = None, progress: bool = True,
                peers: Sequence[str] = ()) -> List[dict]:
    """Render ``filters`` (ellipse_bitmap filter types, or bitmap ones for a scene
    without ellipse_bitmap) at ``spp``, the ``builtin`` baselines and the
    ``peers`` (``oiio:default``); write the figures and tables; return the
    records. ``scene_path`` is a file or a :class:`SceneFile` (e.g. one
    :func:`mi_ellipse.bench.scenes.upgraded`)."""
    from tqdm import tqdm
    from ..pictures import crops, error_maps, side_by_side
    from ..images import write_exr, write_png

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sf = scene_path if isinstance(scene_path, SceneFile) else SceneFile.read(scene_path)
    p = sf.params(params)
    plugin = ELLIPSE_TEXTURE if sf.uses_ellipse else "bitmap"
    runs = [(Method(f"{plugin}:{ft}"), spp) for ft in filters]
    runs += [(Method(f"bitmap:{ft}"), s) for ft, s in builtin
             if (Method(f"bitmap:{ft}"), s) not in runs]  # plane_builtin.xml: no repeats
    runs += [(Method(name), 1) for name in peers]
    if peers:
        why = peer_runs(sf)[1]
        if why:
            raise SceneError(why)
    if sf.uses_ellipse:
        missing = plugins_available(sf)
        if missing:
            raise SceneError(f"scene '{sf.path}' needs plugin(s) {', '.join(missing)}, which "
                             "did not register; see the warning above")

    ref = get_reference(sf, p, ref_spec, cache_dir, progress=progress)
    # The reference is what the scene's film converges to (its rfilter).
    film = (sf.rfilter_types(p) or ["box"])[0]
    main = film_name(film)
    box = ref.image(main)
    records, images = [], []
    bar = tqdm(total=len(runs), desc="compare", unit="render", disable=not progress,
               dynamic_ncols=True)
    for method, n in runs:
        settings = _settings_of(sf, p, method)
        gname = _gaussian_of(sf, p, settings)
        refs = {main: box, gname: ref.image(gname)}
        bar.set_postfix_str(f"{method.name} {n} spp")
        if method.peer:
            scores, res = measure_peer(sf, p, refs, cache_dir)
            img, extra = res.image, peer_fields(res)
            sec = extra["seconds"]
            fmap = flip_map(img, box)
        else:
            target, tp = scene_for(sf, method, p)
            mi_scene = load_scene(target, tp)
            maps = {}
            scores, sec, spread, img = measure(mi_scene, n, refs, flip_maps=maps)
            fmap = maps[main]  # (measure's own: not computed again for the figure)
            del mi_scene
            extra = {"seconds": sec, "seconds_spread": list(spread)}
        release_scenes()
        records += score_records({"scene": sf.name, "film": film, "method": method.name,
                                  "settings": settings}, n, scores, extra)
        images.append((method, n, img, scores[main][:2], sec, fmap))
        write_png(out_dir / f"{method.name.replace(':', '_')}_{n}spp.png", img)
        bar.update(1)
    bar.close()

    write_exr(out_dir / "reference_box.exr" if film == "box" else
              out_dir / f"reference_{film}.exr", {"RGB": box})
    write_png(out_dir / "reference_box.png" if film == "box" else
              out_dir / f"reference_{film}.png", box)
    labels = [f"{m.name} · {n} spp\nRMSE {e:.4f} · FLIP {f:.3f} · {sec * 1e3:.1f} ms"
              + (" (Python lookups)" if m.peer else "") for m, n, _, (e, f), sec, _ in images]
    ref_label = f"reference ({film} film, {ref.spp} spp)"
    panels = [(ref_label, box)] + [(lab, im[2]) for lab, im in zip(labels, images)]
    title = f"{sf.name}: " + ", ".join(f"{k}={v}" for k, v in p.items()) if p else sf.name
    side_by_side(panels, out_dir / "compare.png", title=title)

    err2 = sum(((im[2] - box) ** 2).mean(axis=2) for im in images)
    H, W = box.shape[:2]
    rect = crop or hardest_window(err2, max(8, W // 4), max(8, H // 6))
    crops(panels, rect, out_dir / "crops.png",
          title=f"{sf.name}: {'given' if crop else 'hardest'} region (x, y, w, h) = {rect}")

    abs_maps = [(lab, np.abs(im[2] - box).mean(axis=2)) for lab, im in zip(labels, images)]
    flip_maps = [(lab, im[5]) for lab, im in zip(labels, images)]
    vmax = float(np.percentile(np.concatenate([m.ravel() for _, m in abs_maps]), 99.5)) or 1.0
    error_maps([(f"|error| vs {film} film reference", abs_maps, vmax),
                (f"FLIP vs {film} film reference", flip_maps, 1.0)], out_dir / "errors.png",
               title=f"{sf.name}: error against the {film} film's reference")

    (out_dir / "compare.json").write_text(json.dumps(records, indent=1))
    (out_dir / "compare.md").write_text(_markdown(sf, p, records, ref, rect, crop is None,
                                                  film))
    return records


def _markdown(sf, params, records, ref, rect, auto, film="box") -> str:
    main = film_name(film)
    lines = [f"# {sf.name}: filter comparison", "",
             f"Scene `{sf.path}`" + (f" with {', '.join(f'{k}={v}' for k, v in params.items())}"
                                     if params else "") + f". Film: `{film}`.",
             f"Reference: Mitsuba `bitmap` (bilinear) + `path`, {ref.spp} spp on a "
             f"{ref.k}× finer film; estimated RMSE of the box reference itself "
             f"{ref.convergence(main):.5f}. "
             "`box` is what supersampling converges to (the fair target); "
             "`gaussian(...)` is EWA's own screen-space kernel (the error of the filtering "
             "alone).",
             f"Crop: {'hardest' if auto else 'given'} region (x, y, w, h) = {rect}.", "",
             "| method | spp | ms [min–max] | RMSE film | FLIP film | RMSE gauss | FLIP gauss "
             "| gaussian reference |",
             "|---|---|---|---|---|---|---|---|"]
    for r in [r for r in records if r["reference"] == main]:
        g = next(x for x in records if x["method"] == r["method"] and x["spp"] == r["spp"]
                 and x["reference"] != main)
        lo, hi = r["seconds_spread"]
        lines.append(f"| {r['method']} | {r['spp']} | {r['seconds'] * 1e3:.1f} "
                     f"[{lo * 1e3:.1f}–{hi * 1e3:.1f}] | {r['rmse']:.5f} | {r['flip']:.4f} | "
                     f"{g['rmse']:.5f} | {g['flip']:.4f} | {g['reference']} |")
    lines += ["", "Times: median of 3 renders after a warm-up. Figures: compare.png, crops.png, "
                  "errors.png."]
    if any(r["method"] == PEER_METHOD for r in records):
        lines += ["", f"`{PEER_METHOD}`: OpenImageIO's TextureSystem, one lookup per pixel "
                      "centre (default options), uv and partials from Mitsuba's `aov` "
                      f"integrator, directly visible texture only. Its time: {PEER_TIMING}."]
    return "\n".join(lines) + "\n"
