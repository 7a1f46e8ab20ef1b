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
the equal-error speed-up, the targets of issue 5) and ``accuracy_vs_time.png``.
"""
from __future__ import annotations

import datetime
import json
import math
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from ..metrics import equal_error, flip, flip_and_map, pareto_front, rmse
from .figures import settings_text
from .reference import BOX, ReferenceSpec, film_name, gaussian_name, get_reference
from .oiio_peer import METHOD as PEER_METHOD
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
    import drjit as dr
    import mitsuba as mi
    from ..plugins.ellipse_path import footprint_textures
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


#: How the peer's ``seconds`` are to be read (a field of its records).
PEER_TIMING = ("Python-called TextureSystem lookups, one per pixel: the time of the binding, "
               "not comparable with render times")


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


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{cpu}, {n} cores"


def _fmt_s(s: float) -> str:
    return f"{s * 1e3:.1f} ms" if s < 1 else f"{s:.2f} s"


def _pick(records, **kw):
    return [r for r in records if all(r.get(k) == v for k, v in kw.items())]


def _film_records(records, film: str):
    """The records of ``film`` (records of a run without films: box)."""
    return [r for r in records if r.get("film", "box") == film]


def equal_error_summary(records: Sequence[dict], scene: str, settings: Mapping[str, float],
                        film: str = "box", key: str = "rmse") -> Optional[dict]:
    """EWA with ``settings`` at 1 spp against the ``bitmap:bilinear`` spp curve,
    both against ``film``'s reference (what that film converges to), by
    ``key`` (``rmse`` or ``rmse_texture``)."""
    records = _film_records(records, film)
    ref = film_name(film)
    ewa = _pick(records, scene=scene, method=f"{ELLIPSE_TEXTURE}:ewa", spp=1, reference=ref,
                settings=dict(settings))
    bil = sorted(_pick(records, scene=scene, method="bitmap:bilinear", reference=ref),
                 key=lambda r: r["spp"])
    if not ewa or not bil or any(r.get(key) is None for r in ewa[:1] + bil):
        return None
    e = ewa[0]
    eq = equal_error(e[key], [r["spp"] for r in bil], [r[key] for r in bil],
                     [r["seconds"] for r in bil])
    return {"ewa": e, "bilinear": bil, "match": eq, "ratio": eq["seconds"] / e["seconds"],
            "key": key}


def bench_markdown(records, ref_info, notes, plan: Plan, command: str, elapsed: float,
                   defaults_by_scene: Mapping[str, Mapping[str, float]]) -> str:
    import drjit as dr
    import mitsuba as mi
    llvm = ".".join(map(str, dr.detail.llvm_version() or ())) or "none"
    lines = [
        "# Accuracy vs render time",
        "",
        f"Command: `{command or 'mi-ellipse bench'}` — {elapsed:.0f} s in all.",
        f"Machine: {_machine()}; Mitsuba {mi.__version__}, Dr.Jit {dr.__version__}, "
        f"variant `{mi.variant()}`, LLVM {llvm}; "
        f"{datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}.",
        "",
        "Times are the median of 3 renders after a warm-up render (spread [min–max]), "
        "one scene loaded at a time; every scene is measured with each film of the plan "
        "(its `rfilter` parameter: `box`, and Mitsuba's default `gaussian`), each against "
        "that film's own reference. RMSE is of linear "
        "radiance over all pixels and channels; FLIP is LDR-FLIP of the sRGB images "
        "(67 px/degree), both averaged over the 3 renders. `bitmap:*` is Mitsuba's "
        "`bitmap` with `path` (jittered samples); `ellipse_bitmap:*` is ours with "
        "`ellipse_path` (its default: the centres of nx × ny strata, the pixel centre at "
        "1 spp; `ewa` with the film's kernel unless `kernel=gaussian`).",
        "",
        "**References.** `film:gaussian`: what the gaussian film converges to (the "
        "supersampled render weighted by the film's rfilter). `box`: the box-filtered pixel, "
        "what supersampling converges to with a box film — "
        "the fair target for every method. `gaussian(radius=r,alpha=a)`: the EWA kernel "
        "w = exp(−a·d²/r²) − exp(−a) over pixel distance d < r in screen space — the "
        "error of the texture filtering alone, without the box-vs-Gaussian difference "
        "(supersampling does not converge to it). Both come from one render of Mitsuba's "
        "`bitmap` (bilinear) and `path` on a film k× finer per axis; convergence is the "
        "estimated RMSE of the reference itself (half the RMSE between two independent "
        "halves).",
        "",
        f"Measured: Mitsuba's `bitmap` at {', '.join(map(str, plan.builtin_spp))} spp; each "
        f"`ellipse_bitmap` filter type at {', '.join(map(str, plan.ours_spp))} spp with the "
        "scene's settings"
        + ("; one-at-a-time sweeps: " + "; ".join(
            f"{ft} {key} ∈ {{{', '.join(f'{v:g}' for v in values)}}} at "
            f"{', '.join(map(str, spp))} spp" for ft, key, values, spp in plan.sweeps)
           if plan.sweeps else "") + ".",
        "",
        "| scene | reference spp | k | convergence (RMSE) | file |",
        "|---|---|---|---|---|",
    ]
    for ri in ref_info:
        conv = "; ".join(f"{k}: {v:.5f}" for k, v in ri["convergence"].items())
        lines.append(f"| {ri['scene']} | {ri['spp']} | {ri['supersample']} | {conv} | "
                     f"`{os.path.relpath(ri['path'])}` |")
    for n in notes:
        lines += ["", f"> Note: {n}"]
    all_records = records
    lines += film_summary_lines(all_records, defaults_by_scene)
    for scene in dict.fromkeys(r["scene"] for r in all_records):
        defaults = defaults_by_scene.get(scene, {})
        for film in dict.fromkeys(r.get("film", "box") for r in all_records
                                  if r["scene"] == scene):
            records = _film_records(all_records, film)
            ref = film_name(film)
            lines += ["", f"## {scene}, `{film}` film (reference `{ref}`)", ""]
            summary = equal_error_summary(records, scene, defaults, film)
            lines += _summary_lines(records, scene, summary, defaults,
                                    checks=film == "box")
            best = _best_ewa(records, scene, ref)
            if best is not None and best["settings"] != dict(defaults):
                sb = equal_error_summary(records, scene, best["settings"], film)
                lines += ["", "Most accurate EWA setting measured at 1 spp ("
                          + settings_text(best["settings"], defaults) + "):"]
                lines += _summary_lines(records, scene, sb, best["settings"], checks=False)
            lines += ["", f"| method | settings | spp | time [min–max] | RMSE | RMSE texture-only "
                          f"| FLIP | RMSE gauss | FLIP gauss | gaussian reference |",
                      "|---|---|---|---|---|---|---|---|---|---|"]
            main = [r for r in _pick(records, scene=scene, reference=ref)
                    if r["method"] != PEER_METHOD]  # the peer has a table of its own
            front = set(id(main[k]) for k in pareto_front([r["seconds"] for r in main],
                                                          [r["rmse"] for r in main]))
            for r in main:
                g = [x for x in records if x["scene"] == scene and x["method"] == r["method"]
                     and x["settings"] == r["settings"] and x["spp"] == r["spp"]
                     and x["reference"].startswith("gaussian")]
                g = g[0] if g else None
                sets = settings_text(r["settings"], defaults) or (
                    "defaults" if r["settings"] else "")
                star = " ★" if id(r) in front else ""
                lo, hi = r.get("seconds_spread", [r["seconds"]] * 2)
                tex = f"{r['rmse_texture']:.5f}" if r.get("rmse_texture") is not None else ""
                lines.append(
                    f"| {r['method']}{star} | {sets} | {r['spp']} | {_fmt_s(r['seconds'])} "
                    f"[{_fmt_s(lo)}–{_fmt_s(hi)}] | {r['rmse']:.5f} | {tex} | {r['flip']:.4f} | "
                    + (f"{g['rmse']:.5f} | {g['flip']:.4f} | {g['reference']} |" if g
                       else "| | |"))
            lines += ["", f"★: on the Pareto front (time, RMSE against `{ref}`)."]
            if film == "box":
                lines += _peer_lines(records, scene, defaults)
    lines += ["", "Plot: `accuracy_vs_time.png` (log-log; dashed: Pareto front)."]
    if defaults_by_scene:
        d = next(iter(defaults_by_scene.values()))
        lines += ["", "Ellipse settings \"defaults\": "
                  + ", ".join(f"{k}={v:g}" for k, v in d.items()) + " (the scenes' <default>s)."]
    return "\n".join(lines) + "\n"


def film_summary(records, scene: str, film: str, defaults: Mapping[str, float]) -> dict:
    """Issue 13's figures for one scene and film: RMSE (whole image and
    texture-only) of ewa (film kernel), ewa kernel=gaussian and anisotropic
    at 1 spp, the bilinear spp each equals, and ewa's spp sweep."""
    recs = _film_records(records, film)
    ref = film_name(film)
    ewa = f"{ELLIPSE_TEXTURE}:ewa"
    out = {"scene": scene, "film": film}
    recs = _pick(recs, scene=scene, reference=ref)
    bil = sorted(_pick(recs, method="bitmap:bilinear"), key=lambda r: r["spp"])
    # (anisotropic keeps its GPU radius: the scene's other settings)
    no_radius = {k: v for k, v in defaults.items() if k != "radius"}
    rows = {
        "ewa": _pick(recs, method=ewa, spp=1, settings=dict(defaults)),
        "ewa_gaussian": _pick(recs, method=ewa, spp=1, settings={**defaults, "kernel": "gaussian"}),
        "anisotropic": [r for r in _pick(recs, method=f"{ELLIPSE_TEXTURE}:anisotropic", spp=1)
                        if {k: v for k, v in r["settings"].items() if k != "radius"} == no_radius],
    }
    sweep = sorted(_pick(recs, method=ewa, settings=dict(defaults)), key=lambda r: r["spp"])
    for key in ("rmse", "rmse_texture"):
        for name, rs in rows.items():
            if not rs or rs[0].get(key) is None or not bil or bil[0].get(key) is None:
                continue
            eq = equal_error(rs[0][key], [r["spp"] for r in bil], [r[key] for r in bil],
                             [r["seconds"] for r in bil])
            out[f"{name}_{key}"] = rs[0][key]
            out[f"{name}_{key}_spp"] = eq["spp"]
            out[f"{name}_{key}_status"] = eq["status"]
        out[f"sweep_{key}"] = [(r["spp"], r[key]) for r in sweep if r.get(key) is not None]
    return out


def _spp_text(summary, key) -> str:
    v = summary.get(f"{key}_spp")
    if v is None:
        return ""
    status = summary.get(f"{key}_status")
    return {"interpolated": f"≈ {v:.0f}", "below": f"≤ {v:.0f}"}.get(status, f"> {v:.0f}")


def film_summary_lines(records, defaults_by_scene) -> List[str]:
    """The summary table of issue 13 (films) and the spp sweeps."""
    scenes = list(dict.fromkeys(r["scene"] for r in records))
    films = list(dict.fromkeys(r.get("film", "box") for r in records))
    lines = ["", "## Summary: each film against its own reference, 1 spp", "",
             "RMSE (whole image / texture-only pixels: those whose every camera ray within "
             "the film filter's radius + 0.5 px of the pixel centre hits the textured surface) "
             "and, in brackets, the spp `bitmap` bilinear + `path` needs for the same error "
             "(log-log interpolation on its curve; `>` where it never got there).", "",
             "| scene | film | ewa (film kernel) | ewa kernel=gaussian | anisotropic | "
             "ewa error non-increasing in spp |", "|---|---|---|---|---|---|"]
    sweeps = []
    for scene in scenes:
        d = defaults_by_scene.get(scene, {})
        for film in films:
            if not _pick(_film_records(records, film), scene=scene):
                continue
            sm = film_summary(records, scene, film, d)
            cells = []
            for name in ("ewa", "ewa_gaussian", "anisotropic"):
                parts = []
                for key in ("rmse", "rmse_texture"):
                    v = sm.get(f"{name}_{key}")
                    parts.append("–" if v is None else
                                 f"{v:.4f} ({_spp_text(sm, f'{name}_{key}')})")
                cells.append(" / ".join(parts))
            mono = []
            for key in ("rmse", "rmse_texture"):
                errs = [e for _, e in sm[f"sweep_{key}"]]
                if len(errs) > 1:
                    worst = max(b / a for a, b in zip(errs, errs[1:]))
                    mono.append(("yes" if worst <= 1.0 else f"no (worst step ×{worst:.4f})"))
            lines.append(f"| {scene} | {film} | " + " | ".join(cells) + " | "
                         + " / ".join(mono) + " |")
            if sm["sweep_rmse"]:
                sweeps.append((scene, film, sm["sweep_rmse"], sm["sweep_rmse_texture"]))
    if sweeps:
        lines += ["", "ewa (film kernel) spp sweep, RMSE whole image / texture-only:", "",
                  "| scene | film | " + " | ".join(f"{s} spp" for s, _ in sweeps[0][2]) + " |",
                  "|---|---|" + "---|" * len(sweeps[0][2])]
        for scene, film, whole, tex in sweeps:
            tex_d = dict(tex)
            lines.append(f"| {scene} | {film} | " + " | ".join(
                f"{e:.4f} / {tex_d[s]:.4f}" if s in tex_d else f"{e:.4f}" for s, e in whole)
                + " |")
    return lines


def peer_verdict(records, scene, defaults) -> Optional[dict]:
    """EWA at 1 spp (the scene's settings) against ``oiio:default``, box reference."""
    peer = _pick(records, scene=scene, method=PEER_METHOD, reference=BOX)
    ewa = _pick(records, scene=scene, method=f"{ELLIPSE_TEXTURE}:ewa", spp=1, reference=BOX,
                settings=dict(defaults))
    if not peer or not ewa:
        return None
    return {"ewa": ewa[0]["rmse"], "oiio": peer[0]["rmse"], "ewa_better": ewa[0]["rmse"] <
            peer[0]["rmse"]}


def _peer_lines(records, scene, defaults) -> List[str]:
    peer = _pick(records, scene=scene, method=PEER_METHOD)
    box = [r for r in peer if r["reference"] == BOX]
    if not box:
        return []
    r = box[0]
    g = next((x for x in peer if x["reference"] != BOX), None)
    lines = ["", f"**Peer: OpenImageIO's TextureSystem** (`{PEER_METHOD}`): one lookup per "
             "pixel centre with default `TextureOpt` (wrap modes the scene's) on a texture made "
             "by OIIO's `make_texture` from the linear texels; uv and `duv_dx`/`duv_dy` from "
             "Mitsuba's `aov` integrator. Directly visible texture only.", "",
             "| method | RMSE box | FLIP box | RMSE gauss | FLIP gauss | lookups [s] | "
             "aov render [s] | lit pixels missed |", "|---|---|---|---|---|---|---|---|",
             f"| {r['method']} | {r['rmse']:.5f} | {r['flip']:.4f} | "
             + (f"{g['rmse']:.5f} | {g['flip']:.4f} | " if g else "| | ")
             + f"{r['lookup_seconds']:.3f} | {r['aov_seconds']:.3f} | "
             + (f"{100 * r['missed_fraction']:.1f}% |" if r.get("missed_fraction") is not None
                else "|")]
    partial = (r.get("missed_fraction") or 0) > 0.01  # e.g. a mirror's reflection
    v = peer_verdict(records, scene, defaults)
    if v is not None:
        lines += ["", f"EWA at 1 spp vs {PEER_METHOD} (box reference): RMSE {v['ewa']:.5f} vs "
                  f"{v['oiio']:.5f} — EWA **{'more' if v['ewa_better'] else 'less'} "
                  f"accurate** (the peer's RMSE is {v['oiio'] / v['ewa']:.2f}× EWA's)"
                  + ("; not like for like, see the note below." if partial else ".")]
    if partial:
        lines += ["", f"> The peer misses {100 * r['missed_fraction']:.1f}% of the pixels: they "
                  "are lit in the reference but do not see the texture directly (e.g. its "
                  "reflection); they stay black and count in its error."]
    lines += ["", f"Lookup time: {PEER_TIMING}; not on the plot, not on the Pareto front."]
    return lines


def _best_ewa(records, scene, reference=BOX) -> Optional[dict]:
    ewa = _pick(records, scene=scene, method=f"{ELLIPSE_TEXTURE}:ewa", spp=1,
                reference=reference)
    return min(ewa, key=lambda r: r["rmse"]) if ewa else None


def _summary_lines(records, scene, summary, defaults, checks: bool = True) -> List[str]:
    if summary is None:
        return ["(No equal-error comparison: EWA at 1 spp or bitmap:bilinear missing.)"]
    e, m = summary["ewa"], summary["match"]
    bil = {r["spp"]: r for r in summary["bilinear"]}
    ratio = summary["ratio"]
    speed = f"{ratio:.1f}× faster" if ratio >= 1 else f"{1 / ratio:.1f}× slower"
    head = (f"**Equal-error speed-up.** EWA at 1 spp: RMSE {e['rmse']:.5f} against the box "
            f"reference in {_fmt_s(e['seconds'])}. ")
    if m["status"] == "interpolated":
        text = (f"Built-in bilinear needs ≈ **{m['spp']:.0f} spp** to match it (log-log "
                f"between its {m['bracket'][0]} and {m['bracket'][1]} spp runs), taking "
                f"≈ {_fmt_s(m['seconds'])}: at equal error EWA is **{speed}**.")
    elif m["status"] == "below":
        text = (f"Built-in bilinear matches it already at {m['spp']:.0f} spp, in "
                f"{_fmt_s(m['seconds'])}: at equal error EWA is {speed}.")
    else:
        text = (f"Built-in bilinear never matched it: at its most, {m['spp']:.0f} spp, it took "
                f"{_fmt_s(m['seconds'])} and was still less accurate (RMSE "
                f"{summary['bilinear'][-1]['rmse']:.5f}); "
                + (f"the equal-error speed-up is more than {ratio:.1f}×." if ratio >= 1 else
                   "runs beyond that spp would be needed to find the equal-error speed-up."))
    out = [head + text]
    g = [r for r in _pick(records, scene=scene, method=f"{ELLIPSE_TEXTURE}:ewa", spp=1)
         if r["reference"] != BOX and r["settings"] == dict(defaults)]
    if g:
        out.append(f"Against its own kernel ({g[0]['reference']}) EWA at 1 spp has RMSE "
                   f"{g[0]['rmse']:.5f}.")
    if not checks:
        return out
    checks = []
    if 64 in bil:
        b64 = bil[64]
        checks.append(("EWA 1 spp more accurate than bilinear 64 spp",
                       e["rmse"] < b64["rmse"], f"{e['rmse']:.5f} vs {b64['rmse']:.5f}"))
        checks.append(("... in ≤ 1/10 of its time", e["seconds"] <= b64["seconds"] / 10,
                       f"{_fmt_s(e['seconds'])} vs {_fmt_s(b64['seconds'])}"))
    if 1 in bil:
        b1 = bil[1]
        checks.append(("EWA 1 spp time ≤ 3× bilinear 1 spp", e["seconds"] <= 3 * b1["seconds"],
                       f"{e['seconds'] / b1['seconds']:.2f}×"))
    if checks:
        where = "" if scene == "plane" else " (stated for plane.xml)"
        out += ["", f"| target of issue 5{where} | met | measured |", "|---|---|---|"]
        out += [f"| {name} | {'yes' if ok else 'no'} | {val} |" for name, ok, val in checks]
    return out
