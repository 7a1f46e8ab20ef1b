"""The benchmark's plots (PNG, matplotlib): the log-log accuracy-vs-time plot
with its Pareto front and error against spp. The pictures of renders (side by
side, crops, heat maps) are :mod:`mi_ellipse.pictures`'s, re-exported here."""
from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Optional, Sequence

from ..metrics import pareto_front
from ..pictures import Panel, _plt, _save, crops, error_maps, side_by_side  # noqa: F401

__all__ = ["side_by_side", "crops", "error_maps", "accuracy_vs_time", "error_vs_spp",
           "series_label"]


def settings_text(settings: dict, defaults: Optional[dict] = None) -> str:
    """The settings that differ from ``defaults``, as ``k=v, ...`` (floats
    as %g, strings as they are); "" when none do. The one place of the
    label rule (the plots' legends, bench.md's tables)."""
    diff = {k: v for k, v in settings.items() if defaults is None or defaults.get(k) != v}
    return ", ".join(f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}"
                     for k, v in diff.items())


def series_label(rec: dict, defaults: Optional[dict] = None) -> str:
    """``method`` plus the settings that differ from ``defaults``."""
    text = settings_text(rec.get("settings", {}), defaults)
    return f"{rec['method']} ({text})" if text else rec["method"]


def accuracy_vs_time(records: Sequence[dict], path: Path, defaults: Optional[dict] = None,
                     title: str = "", dpi: int = 110) -> Path:
    """Log-log RMSE against seconds; one row per scene, one column per kind of
    reference: ``box``, and each run's matching ``gaussian(...)``.

    Each (method, settings) is a line through its spp counts (labelled at the
    points); the Pareto front of all points in a panel is the dashed black
    staircase with rings (below and left of it nothing was measured).
    """
    plt = _plt()
    from matplotlib.ticker import NullFormatter
    scenes = list(OrderedDict.fromkeys(r["scene"] for r in records))
    kinds = [k for k in ("box", "film:gaussian", "gaussian")
             if any(_kind(r["reference"]) == k for r in records)]
    fig, axes = plt.subplots(len(scenes), len(kinds), squeeze=False,
                             figsize=(7.0 * len(kinds), 5.2 * len(scenes)))
    ours_colors = {"nearest": "#8c564b", "bilinear": "#e377c2", "trilinear": "#2ca02c",
                   "anisotropic": "#1f77b4", "ewa": "#d62728"}
    builtin_colors = {"bitmap:nearest": "#7f7f7f", "bitmap:bilinear": "#111111"}
    for i, scene in enumerate(scenes):
        for j, kind in enumerate(kinds):
            ax = axes[i, j]
            recs = [r for r in records if r["scene"] == scene and _kind(r["reference"]) == kind
                    and r["rmse"] is not None]
            groups = OrderedDict()
            for r in recs:
                groups.setdefault(series_label(r, defaults), []).append(r)
            for label, rs in groups.items():
                rs = sorted(rs, key=lambda r: r["spp"])
                xs = [r["seconds"] for r in rs]
                ys = [r["rmse"] for r in rs]
                method = rs[0]["method"]
                is_default = label == method
                if method in builtin_colors:
                    color, marker, ls = builtin_colors[method], "s", "-"
                else:
                    color = ours_colors.get(method.split(":")[-1], None)
                    marker, ls = ("o", "-") if is_default else ("^", ":")
                ax.plot(xs, ys, ls, marker=marker, color=color, ms=5 if is_default else 4,
                        lw=1.2 if is_default else 0.8, alpha=1.0 if is_default else 0.75,
                        label=label)
                if is_default:
                    for r in rs:
                        ax.annotate(f"{r['spp']}", (r["seconds"], r["rmse"]), fontsize=6,
                                    textcoords="offset points", xytext=(3, 3), color=color)
            if recs:
                front = pareto_front([r["seconds"] for r in recs], [r["rmse"] for r in recs])
                fx = [recs[k]["seconds"] for k in front]
                fy = [recs[k]["rmse"] for k in front]
                ax.step(fx, fy, "--", where="post", color="k", lw=0.8, label="Pareto front")
                ax.plot(fx, fy, "o", mfc="none", mec="k", ms=9, mew=0.8)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.grid(True, which="both", lw=0.3, alpha=0.5)
            ax.set_xlabel("render time [s] (median of 3, after a warm-up)")
            ax.set_ylabel("RMSE (linear radiance)")
            what = {"box": "the box film's reference (what supersampling converges to)",
                    "gaussian": "each run's matching screen-space Gaussian (EWA's kernel)"
                    }.get(kind, f"the `{kind[5:]}` film's reference")
            ax.set_title(f"{scene}: error against {what}", fontsize=9)
            ax.legend(fontsize=6, loc="best")
    return _save(fig, path, title, dpi, title_size=10)


def _kind(reference: str) -> str:
    return "gaussian" if reference.startswith("gaussian") else reference


def error_vs_spp(records: Sequence[dict], path: Path, defaults: Optional[dict] = None,
                 title: str = "", dpi: int = 110) -> Path:
    """Log-log RMSE against spp, one panel per (scene, film): ``ewa`` with the
    film's kernel (whole image and texture-only pixels), ``bitmap`` bilinear
    + ``path`` beside it, each against the film's own reference."""
    plt = _plt()
    from .reference import film_name
    pairs = list(OrderedDict.fromkeys((r["scene"], r.get("film", "box")) for r in records))
    ncols = 2
    nrows = (len(pairs) + ncols - 1) // ncols
    fig, axes = plt.subplots(nrows, ncols, squeeze=False, figsize=(6.0 * ncols, 4.2 * nrows))
    for ax, (scene, film) in zip(axes.ravel(), pairs):
        ref = film_name(film)
        recs = [r for r in records if r["scene"] == scene and r.get("film", "box") == film
                and r["reference"] == ref]
        series = [("bitmap:bilinear + path", "#111111",
                   [r for r in recs if r["method"] == "bitmap:bilinear"]),
                  ("ewa (film kernel)", "#d62728",
                   [r for r in recs if r["method"] == "ellipse_bitmap:ewa"
                    and (defaults is None or r["settings"] == dict(defaults))])]
        for label, color, rs in series:
            rs = sorted(rs, key=lambda r: r["spp"])
            if not rs:
                continue
            ax.plot([r["spp"] for r in rs], [r["rmse"] for r in rs], "-o", color=color, ms=4,
                    label=f"{label}, whole image")
            tex = [r for r in rs if r.get("rmse_texture") is not None]
            if tex:
                ax.plot([r["spp"] for r in tex], [r["rmse_texture"] for r in tex], ":s",
                        color=color, ms=3, label=f"{label}, texture-only pixels")
            for r in rs:
                ax.annotate(f"{r['seconds'] * 1e3:.0f} ms", (r["spp"], r["rmse"]), fontsize=5,
                            textcoords="offset points", xytext=(3, 3), color=color)
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.set_xlabel("samples per pixel (labels: render time)")
        ax.set_ylabel("RMSE against the film's reference")
        ax.set_title(f"{scene}, {film} film", fontsize=9)
        ax.legend(fontsize=6, loc="best")
    for ax in axes.ravel()[len(pairs):]:
        ax.axis("off")
    return _save(fig, path, title, dpi, title_size=10)
