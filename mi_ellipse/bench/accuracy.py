"""The accuracy-vs-time benchmark (``mi-ellipse bench``).

Command lines (from the repository root)::

    mi-ellipse bench --quick --out out/bench        # <= 3 minutes on 2 cores
    mi-ellipse bench --out docs                      # the full run, <= 20 minutes

For every method — Mitsuba's ``bitmap`` nearest and bilinear supersampled at
1…256 spp (the price of accuracy by supersampling), and each ``ellipse_bitmap``
filter type at 1, 4, 16 spp plus a few settings of ``radius``,
``max_eccentricity`` and ``max_minor_texels``, and OpenImageIO's
TextureSystem as a peer (``oiio:default``, :mod:`mi_ellipse.bench.oiio_peer`; an
optional extra, skipped with a note without it) — it measures the render time
(median of 3 renders after a warm-up render; one scene configuration loaded at
a time, the sample count and seed changed through ``mi.render``) and the error
against two cached converged references (:mod:`mi_ellipse.bench.reference`):

* ``box``: what the box-filtered film converges to. The fair comparison:
  supersampling converges to it, and it is what a pixel "really" shows.
* ``gaussian(radius=r,alpha=a)``: the EWA kernel in screen space. Error
  against it is the error of the filtering alone, without the difference
  between EWA's Gaussian and the box pixel (supersampling does not converge
  to it, so it is no target for the ``bitmap`` runs).

Writes ``bench.json`` (a list of records: ``scene``, ``method``,
``settings``, ``spp``, ``seconds``, ``rmse``, ``flip``, ``reference``, and
``seconds_spread`` = [min, max] of the timed renders; the peer's add
``lookup_seconds``, ``aov_seconds``, ``direct_fraction``, ``missed_fraction``
and ``timing``), ``bench.md`` (tables,
the equal-error speed-up, the targets) and ``accuracy_vs_time.png``.
"""
from __future__ import annotations

import json
import math
import statistics
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from ..metrics import flip, flip_and_map, rmse
from .reference import BOX, ReferenceSpec, film_name, gaussian_name, get_reference
from .oiio_peer import METHOD as PEER_METHOD
from .report import PEER_TIMING, _machine, bench_markdown
from .scenes import (BUILTIN_FILTERS, ELLIPSE_FILTERS, ELLIPSE_TEXTURE, SceneError, SceneFile,
                     load_scene, plugins_available, release_scenes, render_timed)

__all__ = ["Method", "Plan", "QUICK", "FULL", "parse_method", "measure", "score_records",
           "run_bench", "root_message", "release_scenes", "SETTING_KEYS"]

#: The ellipse_bitmap settings the benchmark varies (scene ``<default>`` names).
SETTING_KEYS = ("radius", "max_eccentricity", "max_minor_texels")
REPEATS = 3  # timed renders per point, after one warm-up render


@dataclass(frozen=True)
class Method:
    """A texture plugin and filter type (``bitmap:bilinear``,
    ``ellipse_bitmap:ewa``) with the settings that differ from the scene's."""
    name: str
    settings: Tuple[Tuple[str, float], ...] = ()

    @property
    def plugin(self) -> str:
        return self.name.split(":")[0]

    @property
    def filter_type(self) -> str:
        return self.name.split(":")[1]

    @property
    def builtin(self) -> bool:
        return self.plugin == "bitmap"

    @property
    def peer(self) -> bool:
        """Another renderer's texture filter (``oiio:default``), not a render."""
        return self.name == PEER_METHOD


def parse_method(text: str) -> Method:
    """``bitmap:<nearest|bilinear>``, ``ellipse_bitmap:<filter type>`` or
    ``oiio:default``."""
    plugin, _, ft = text.partition(":")
    legal = {"bitmap": BUILTIN_FILTERS, ELLIPSE_TEXTURE: ELLIPSE_FILTERS, "oiio": ("default",)}
    if plugin not in legal or ft not in legal[plugin]:
        options = [f"bitmap:{f}" for f in BUILTIN_FILTERS] + \
                  [f"{ELLIPSE_TEXTURE}:{f}" for f in ELLIPSE_FILTERS] + [PEER_METHOD]
        raise ValueError(f"unknown method '{text}', must be one of: {', '.join(options)}")
    return Method(text)


@dataclass
class Plan:
    """What a benchmark run measures."""
    builtin_spp: Tuple[int, ...]
    ours_spp: Tuple[int, ...]
    # (filter type, setting, values, spp): one-at-a-time sweeps around the defaults.
    sweeps: Tuple[Tuple[str, str, Tuple[float, ...], Tuple[int, ...]], ...]
    reference: ReferenceSpec
    scenes: Tuple[str, ...] = ("plane.xml",)
    # Films (the scenes' ``rfilter``), each measured against its own reference.
    films: Tuple[str, ...] = ("box", "gaussian")
    # ``ewa``'s spp sweep (the other filter types use ours_spp).
    ewa_spp: Tuple[int, ...] = (1, 4, 16)

    def limit(self, max_spp: Optional[int] = None, ref_spp: Optional[int] = None) -> "Plan":
        """A smaller plan (tests, trials): spp counts capped, a cheaper reference."""
        plan = self
        if max_spp is not None:
            cap = lambda xs: tuple(s for s in xs if s <= max_spp) or (min(xs),)
            plan = replace(plan, builtin_spp=cap(plan.builtin_spp), ours_spp=cap(plan.ours_spp),
                           ewa_spp=cap(plan.ewa_spp),
                           sweeps=tuple((f, k, v, cap(s)) for f, k, v, s in plan.sweeps))
        if ref_spp is not None:
            plan = replace(plan, reference=plan.reference.with_spp(ref_spp))
        return plan


QUICK = Plan(
    builtin_spp=(1, 4, 16, 64, 256),
    ours_spp=(1, 4, 16),
    sweeps=(("ewa", "radius", (0.5, 0.7, 1.0), (1,)),
            ("ewa", "max_eccentricity", (16.0,), (1,))),
    reference=ReferenceSpec(spp=4096, supersample=8),
    ewa_spp=(1, 2, 4, 8),
)
FULL = Plan(
    builtin_spp=(1, 2, 4, 8, 16, 32, 64, 128, 256),
    ours_spp=(1, 4, 16),
    sweeps=(("ewa", "radius", (0.35, 0.5, 0.7, 0.9, 1.0), (1, 4, 16)),
            ("ewa", "max_eccentricity", (4.0, 16.0, 32.0), (1, 4)),
            ("ewa", "max_minor_texels", (0.5, 2.0, 4.0), (1, 4)),
            ("anisotropic", "max_eccentricity", (4.0, 16.0), (1,))),
    # 16x finer, not 8x: a film reference weighs each sub-pixel's box mean by
    # the rfilter at its centre, which blurs it by a sub-pixel's box (h^2 / 12
    # px^2). Against Mitsuba's own path + bitmap rendered with the gaussian
    # film at 16384 spp, the tunnel's 8x reference was 0.00173 off (texture
    # pixels; 0.00165 from the two references' noise), the 16x one 0.00159
    # (0.00159): with the 8x one ewa's 16 / 32 / 64 spp error rose (0.00080
    # / 0.00083 / 0.00085), with the 16x one it falls (0.00051 / 0.00050 /
    # 0.00048). 90 s against 75 s for the tunnel, 1.7 GB.
    reference=ReferenceSpec(spp=16384, supersample=16),
    scenes=("plane.xml", "zoneplate.xml", "tunnel.xml", "mirror.xml"),
    ewa_spp=(1, 2, 3, 4, 8, 16, 32, 64),
)

#: ``ewa`` with mental ray's Gaussian instead of the film's kernel.
GAUSSIAN_KERNEL = (("kernel", "gaussian"),)


def _method_overrides(scene: SceneFile, params: Mapping[str, str], method: Method
                      ) -> Dict[str, str]:
    """The parameters ``method`` sets on top of the scene's and the user's.

    Filter types that follow the GPU convention of a footprint one pixel wide
    (ellipse_bitmap's ``GPU_FILTERS``, radius 0.5, their best setting on every
    scene) get their own default radius instead of the scene's, which is
    EWA's (0.8), unless a run sets ``radius`` itself (a sweep or -D)."""
    from ..plugins.ellipse_bitmap import GPU_FILTERS, GPU_RADIUS
    over = {k: str(v) for k, v in method.settings}
    if (not method.builtin and method.filter_type in GPU_FILTERS and "radius" not in over
            and "radius" in scene.defaults
            and float(params.get("radius", scene.defaults["radius"]))
            == float(scene.defaults["radius"])):
        over["radius"] = str(GPU_RADIUS)
    return over


def _settings_of(scene: SceneFile, params: Mapping[str, str], method: Method) -> Dict[str, float]:
    """The full ellipse settings a run uses (scene defaults + overrides)."""
    if method.builtin or method.peer:
        return {}
    values = {**scene.defaults, **params, **_method_overrides(scene, params, method)}
    out = {k: float(values[k]) for k in SETTING_KEYS if k in values}
    if method.filter_type == "ewa" and values.get("kernel", "film") != "film":
        out["kernel"] = values["kernel"]  # (a string: the one non-default kernel)
    return out


def _gaussian_of(scene: SceneFile, params: Mapping[str, str], settings: Mapping[str, float]
                 ) -> str:
    # (ellipse_bitmap's defaults where the scene sets none)
    from ..plugins.ellipse_bitmap import DEFAULTS
    values = {**scene.defaults, **params}
    radius = settings.get("radius", float(values.get("radius", DEFAULTS["radius"])))
    alpha = float(values.get("alpha", DEFAULTS["alpha"]))
    return gaussian_name(radius, alpha)


def scene_for(scene: SceneFile, method: Method, params: Mapping[str, str]
              ) -> Tuple[SceneFile, Dict[str, str]]:
    """The scene file and parameters that render ``method``."""
    if method.builtin:
        target = scene.twin() if scene.uses_ellipse else scene
    else:
        if not scene.uses_ellipse:
            raise SceneError(f"scene '{scene.path}' has no {ELLIPSE_TEXTURE} texture; "
                             f"method {method.name} needs one")
        target = scene
    p = {k: v for k, v in params.items() if k in target.defaults}
    p.update(_method_overrides(scene, params, method))
    if "filter_type" not in target.defaults:
        raise SceneError(f"scene '{scene.path}' declares no 'filter_type' parameter; the "
                         "benchmark switches filters through it")
    p["filter_type"] = method.filter_type
    return target, p


def measure(mi_scene, spp: int, refs: Mapping[str, np.ndarray], repeats: int = REPEATS,
            mask: Optional[np.ndarray] = None, flip_maps: Optional[dict] = None
            ) -> Tuple[Dict[str, Tuple[float, float, Optional[float]]], float,
                       Tuple[float, float], np.ndarray]:
    """Time ``repeats`` renders (after a warm-up) and score them against ``refs``.

    Returns ({reference: (rmse, flip, rmse on the ``mask`` pixels or None)}
    averaged over the renders, median seconds, (min, max) seconds, the first
    image). A ``flip_maps`` dict receives the first image's FLIP map per
    reference (the one the mean FLIP came from: compare's heat maps).
    """
    images, times = render_timed(mi_scene, spp, seeds=list(range(1, repeats + 1)))
    scores = {}
    for name, ref in refs.items():
        per = []
        for k, img in enumerate(images):
            if k and np.array_equal(img, images[0]):  # deterministic (pixel centres, strata)
                per.append(per[0])
            else:
                masked = (rmse(img[mask], ref[mask]) if mask is not None and mask.any()
                          else None)
                fmap, fmean = flip_and_map(img, ref)
                if k == 0 and flip_maps is not None:
                    flip_maps[name] = fmap
                per.append((rmse(img, ref), fmean, masked))
        scores[name] = (float(np.mean([p[0] for p in per])), float(np.mean([p[1] for p in per])),
                        None if per[0][2] is None else float(np.mean([p[2] for p in per])))
    return scores, statistics.median(times), (min(times), max(times)), images[0]


def texture_only_mask(scene: SceneFile, params: Mapping[str, str], margin: float,
                      step: float = 0.5) -> np.ndarray:
    """Pixels whose every camera ray within ``margin`` pixels of the pixel
    centre (a grid ``step`` apart, inside the disc) first hits a shape with a
    footprint texture: there one ray cannot resolve a silhouette, and the
    error is the texture filter's. (H, W) bool."""
    import mitsuba as mi
    from ..path.scene import footprint_textures
    sc = load_scene(scene, params)
    shapes = [sh for _, shs in footprint_textures(sc) for sh in shs]
    sensor = sc.sensors()[0]
    w, h = (int(v) for v in sensor.film().crop_size())
    ok = np.ones((h, w), bool)
    n = int(math.floor(margin / step))
    ys, xs = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    for dy in range(-n, n + 1):
        for dx in range(-n, n + 1):
            ox, oy = dx * step, dy * step
            if ox * ox + oy * oy > margin * margin + 1e-9:
                continue
            pos = mi.Point2f(((xs + ox) / w).ravel(), ((ys + oy) / h).ravel())
            ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5))
            pi = sc.ray_intersect_preliminary(ray)
            hit = mi.Bool(False)
            for sh in shapes:
                hit |= pi.is_valid() & (pi.shape == mi.ShapePtr(sh))
            ok &= np.array(hit, bool).reshape(h, w)
    del sc
    release_scenes()
    return ok


def score_records(common: Mapping[str, object], spp: int, scores: Mapping[str, tuple],
                  extra: Mapping[str, object]) -> List[dict]:
    """The records of one measured run, one per reference: ``common``
    (scene, film, method, settings), ``spp``, the scores (rmse, flip[,
    rmse_texture]) and ``extra`` (timings). The one place of the record's
    fields (bench.json, compare.json)."""
    return [{**common, "spp": spp, "rmse": sc[0], "flip": sc[1],
             "rmse_texture": sc[2] if len(sc) > 2 else None, "reference": name, **extra}
            for name, sc in scores.items()]


def measure_peer(sf: SceneFile, params: Mapping[str, str], refs: Mapping[str, np.ndarray],
                 cache_dir: Optional[Path] = None):
    """Render ``sf`` with OIIO's TextureSystem (:func:`oiio_peer.render_peer`);
    returns ({reference: (rmse, flip)}, the :class:`oiio_peer.PeerResult`)."""
    from .oiio_peer import render_peer
    # (The peer's own scene has no film to filter: the rfilter is not its.)
    res = render_peer(sf, {k: v for k, v in params.items() if k != "rfilter"}, cache_dir)
    scores = {name: (rmse(res.image, ref), flip(res.image, ref)) for name, ref in refs.items()}
    # Lit in the reference but not seen directly (the floor in mirror.xml's sphere).
    ref = refs[BOX] if BOX in refs else next(iter(refs.values()))
    res.missed_fraction = float(np.mean(res.indirect & (ref.max(axis=2) > 0)))
    return scores, res


def peer_fields(res) -> Dict[str, object]:
    """The record fields of a peer run besides the common ones."""
    return {"seconds": res.lookup_seconds, "seconds_spread": [res.lookup_seconds] * 2,
            "lookup_seconds": res.lookup_seconds, "aov_seconds": res.aov_seconds,
            "direct_fraction": res.direct_fraction,
            "missed_fraction": res.missed_fraction, "timing": PEER_TIMING}


def root_message(e: BaseException) -> str:
    """``Type: message`` of the innermost cause (Mitsuba wraps Python errors
    raised while tracing in "... (see above)")."""
    while e.__cause__ is not None:
        e = e.__cause__
    return f"{type(e).__name__}: {e}"


def methods_of(plan: Plan, scene: SceneFile, only: Optional[Sequence[Method]] = None,
               ours: bool = True) -> List[Tuple[Method, Tuple[int, ...]]]:
    """(method, spp counts) to run on ``scene``, in the order they run."""
    runs = []
    for ft in BUILTIN_FILTERS:
        runs.append((Method(f"bitmap:{ft}"), plan.builtin_spp))
    if ours and scene.uses_ellipse:
        for ft in ELLIPSE_FILTERS:
            runs.append((Method(f"{ELLIPSE_TEXTURE}:{ft}"),
                         plan.ewa_spp if ft == "ewa" else plan.ours_spp))
        declared = scene.defaults
        if "kernel" in declared:
            runs.append((Method(f"{ELLIPSE_TEXTURE}:ewa", GAUSSIAN_KERNEL), (1,)))
        for ft, key, values, spp in plan.sweeps:
            if key not in declared:
                continue
            for v in values:
                if float(declared[key]) != float(v):
                    # (radius shapes only the Gaussian kernel: its sweep is of that)
                    extra = GAUSSIAN_KERNEL if (ft == "ewa" and key == "radius"
                                                and "kernel" in declared) else ()
                    runs.append((Method(f"{ELLIPSE_TEXTURE}:{ft}",
                                        ((key, float(v)),) + extra), spp))
    if only is not None:
        names = {m.name for m in only}
        runs = [(m, s) for m, s in runs if m.name in names]
    return runs


def peer_runs(scene: SceneFile, only: Optional[Sequence[Method]] = None) -> Tuple[list, str]:
    """([(oiio:default, (1,))] or [], why not): the peer where it applies,
    OpenImageIO is installed and ``only`` (if given) names it."""
    from .oiio_peer import MISSING, applies, available
    if only is not None and PEER_METHOD not in {m.name for m in only}:
        return [], ""
    if not available():
        return [], MISSING
    reason = applies(scene)
    return ([], reason) if reason else ([(Method(PEER_METHOD), (1,))], "")


def run_bench(out_dir: Path, plan: Plan, scenes: Sequence, params: Mapping[str, str] = {},
              methods: Optional[Sequence[Method]] = None, cache_dir: Optional[Path] = None,
              progress: bool = True, command: str = "", log=print) -> List[dict]:
    """Run ``plan`` on ``scenes`` (paths or parsed :class:`SceneFile`); write
    bench.json, bench.md, accuracy_vs_time.png and error_vs_spp.png."""
    import mitsuba as mi
    from tqdm import tqdm
    from .figures import accuracy_vs_time, error_vs_spp

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    records: List[dict] = []
    notes: List[str] = []
    ref_info: List[dict] = []
    scene_files = [p if isinstance(p, SceneFile) else SceneFile.read(p) for p in scenes]
    todo = []
    for sf in scene_files:
        p = sf.params(params)
        missing = plugins_available(sf) if sf.uses_ellipse else []
        ours = not missing
        if missing:
            notes.append(f"{sf.name}: {', '.join(missing)} not available in variant "
                         f"{mi.variant()}; only Mitsuba's bitmap was measured.")
            log(f"mi-ellipse bench: warning: {notes[-1]}", file=sys.stderr)
        peer, why = peer_runs(sf, methods)
        if why:
            notes.append(f"{sf.name}: {PEER_METHOD} not measured: {why}.")
            log(f"mi-ellipse bench: warning: {notes[-1]}", file=sys.stderr)
        todo.append((sf, p, methods_of(plan, sf, methods, ours=ours) + peer))
    total = sum(len(s) * (len(plan.films) if "rfilter" in sf.defaults else 1)
                for sf, _, runs in todo for _, s in runs)
    bar = tqdm(total=total, desc="bench", unit="run", disable=not progress, dynamic_ncols=True)
    for sf, p0, runs in todo:
        ref = get_reference(sf, p0, plan.reference, cache_dir, progress=progress)
        has_film = "rfilter" in sf.defaults
        films = plan.films if has_film else tuple(sf.rfilter_types(p0)[:1])
        for film in films:
            p = {**p0, "rfilter": film} if has_film else p0
            film_ref = film_name(film)
            kinds = {film_ref}
            if film == "box":  # the EWA kernel's own references (the filter alone)
                for m, _ in runs:
                    kinds.add(_gaussian_of(sf, p, _settings_of(sf, p, m)))
            ref_images = {k: ref.image(k) for k in sorted(kinds)}
            radius = _rfilter_radius(film)
            mask = texture_only_mask(sf, p, radius + 0.5) if sf.uses_ellipse else None
            ref_info.append({"scene": sf.name, "film": film, "spp": ref.spp,
                             "supersample": ref.k, "path": str(ref.path),
                             "seconds": ref.seconds, "cached": ref.cached,
                             "texture_only_pixels": (float(mask.mean()) if mask is not None
                                                     else None),
                             "convergence": {k: ref.convergence(k) for k in sorted(kinds)}})
            for method, spps in runs:
                if method.peer and film != "box":
                    continue  # (OpenImageIO has no pixel filter of its own)
                target, tp = (sf, p) if method.peer else scene_for(sf, method, p)
                settings = _settings_of(sf, p, method)
                refs = {film_ref: ref_images[film_ref]}
                if film == "box":
                    gauss = _gaussian_of(sf, p, settings)
                    refs[gauss] = ref_images[gauss]
                bar.set_postfix_str(f"{sf.name} {film} {method.name} "
                                    f"{dict(method.settings) or ''}")
                mi_scene = None
                common = {"scene": sf.name, "film": film, "method": method.name,
                          "settings": settings}
                try:
                    if method.peer:
                        scores, res = measure_peer(sf, p, refs, cache_dir)
                        records += score_records(common, 1, scores, peer_fields(res))
                        bar.update(1)
                        release_scenes()
                        continue
                    mi_scene = load_scene(target, tp)
                    for spp in spps:
                        scores, sec, spread, _ = measure(mi_scene, spp, refs, mask=mask)
                        records += score_records(common, spp, scores,
                                                 {"seconds": sec, "seconds_spread": list(spread)})
                        bar.update(1)
                except Exception as e:  # one broken method must not lose the others
                    notes.append(f"{sf.name} ({film} film): {method.name} "
                                 f"{dict(method.settings) or ''} failed: {root_message(e)}")
                    log(f"mi-ellipse bench: warning: {notes[-1]}", file=sys.stderr)
                del mi_scene
                release_scenes()
    bar.close()
    elapsed = time.perf_counter() - t_start

    (out_dir / "bench.json").write_text(json.dumps(records, indent=1))
    defaults = _default_settings(scene_files[0])
    accuracy_vs_time([r for r in records if r["method"] != PEER_METHOD],
                     out_dir / "accuracy_vs_time.png", defaults=defaults,
                     title=f"Error vs render time, {mi.variant()}, {_machine()}")
    error_vs_spp([r for r in records if r["method"] != PEER_METHOD],
                 out_dir / "error_vs_spp.png", defaults=defaults,
                 title=f"Error vs spp against each film's reference, {mi.variant()}")
    md = bench_markdown(records, ref_info, notes, plan, command, elapsed,
                        {sf.name: _default_settings(sf) for sf in scene_files})
    (out_dir / "bench.md").write_text(md)
    return records


def _rfilter_radius(rfilter: str) -> float:
    import mitsuba as mi
    return float(mi.load_dict({"type": rfilter}).radius())


def _default_settings(sf: SceneFile) -> Dict[str, float]:
    d = sf.defaults
    return {k: float(d[k]) for k in SETTING_KEYS if k in d}
