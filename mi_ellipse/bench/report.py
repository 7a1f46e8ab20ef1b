"""The benchmark's report (``bench.md``): the tables, the film summary, the
equal-error speed-up, the peer's lines and the targets, from the records of
:func:`mi_ellipse.bench.accuracy.run_bench`."""
from __future__ import annotations

import datetime
import os
import platform
from typing import List, Mapping, Optional, Sequence

from ..metrics import equal_error, pareto_front
from .figures import settings_text
from .oiio_peer import METHOD as PEER_METHOD
from .reference import BOX, film_name
from .scenes import ELLIPSE_TEXTURE

__all__ = ["PEER_TIMING", "bench_markdown", "equal_error_summary", "film_summary",
           "film_summary_lines", "peer_verdict"]

#: How the peer's ``seconds`` are to be read (a field of its records).
PEER_TIMING = ("Python-called TextureSystem lookups, one per pixel: the time of the binding, "
               "not comparable with render times")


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


def bench_markdown(records, ref_info, notes, plan, command: str, elapsed: float,
                   defaults_by_scene: Mapping[str, Mapping[str, float]]) -> str:
    """``bench.md`` of a run: ``plan`` is its
    :class:`~mi_ellipse.bench.accuracy.Plan`, ``ref_info`` the references'
    rows, ``notes`` the warnings, ``defaults_by_scene`` each scene's settings."""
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
            lines += ["", "| method | settings | spp | time [min–max] | RMSE | RMSE texture-only "
                          "| FLIP | RMSE gauss | FLIP gauss | gaussian reference |",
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
    """The film summary's figures for one scene and film: RMSE (whole image and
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
    """The summary table of the films (each against its own reference) and the
    spp sweeps."""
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
        out += ["", f"| target{where} | met | measured |", "|---|---|---|"]
        out += [f"| {name} | {'yes' if ok else 'no'} | {val} |" for name, ok, val in checks]
    return out
