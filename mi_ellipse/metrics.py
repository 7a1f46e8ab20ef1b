"""Image error metrics and the accuracy-vs-time bookkeeping of the benchmark.

* :func:`rmse` — root mean square error of linear radiance over all pixels and
  channels (what Mitsuba's own texture-filtering figure reports).
* :func:`flip` — NVIDIA's LDR-FLIP (the ``flip-evaluator`` package) of the two
  images after the sRGB transfer function and clipping to [0, 1], i.e. of what
  a person sees on a display; mean in [0, 1], 0 = identical, at the package's
  default 67 pixels per degree.
* :func:`pareto_front` — the runs no other run beats in both time and error.
* :func:`equal_error` — where a supersampling curve (error, time against spp)
  reaches a given error, by log-log interpolation between measured points.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import numpy as np

from .images import linear_to_srgb

__all__ = ["rmse", "flip", "flip_map", "pareto_front", "loglog_interp", "equal_error"]


def _check_pair(name: str, test: np.ndarray, ref: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    test = np.asarray(test, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if test.shape != ref.shape:
        raise ValueError(f"{name}(): image shapes differ: {test.shape} vs reference {ref.shape}")
    if test.size == 0:
        raise ValueError(f"{name}(): empty images")
    return test, ref


def rmse(test: np.ndarray, ref: np.ndarray, mask: Optional[np.ndarray] = None) -> float:
    """sqrt(mean((test - ref)²)) over every pixel and channel (linear values).

    ``mask`` (H, W) of booleans restricts the mean to those pixels.
    """
    test, ref = _check_pair("rmse", test, ref)
    d2 = (test - ref) ** 2
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != test.shape[:2]:
            raise ValueError(f"rmse(): mask shape {mask.shape} does not match the images' "
                             f"{test.shape[:2]}")
        if not mask.any():
            raise ValueError("rmse(): the mask selects no pixel")
        d2 = d2[mask]
    return float(math.sqrt(d2.mean()))


def _flip(test: np.ndarray, ref: np.ndarray):
    import flip_evaluator
    test, ref = _check_pair("flip", test, ref)
    if test.ndim != 3 or test.shape[2] != 3:
        raise ValueError(f"flip(): expected (H, W, 3) RGB images, got {test.shape}")
    t = linear_to_srgb(test).astype(np.float32)
    r = linear_to_srgb(ref).astype(np.float32)
    err, mean, _ = flip_evaluator.evaluate(r, t, "LDR", inputsRGB=True, applyMagma=False)
    return np.asarray(err, dtype=np.float32).reshape(test.shape[:2]), float(mean)


def flip(test: np.ndarray, ref: np.ndarray) -> float:
    """Mean LDR-FLIP error of ``test`` against ``ref`` (both linear RGB)."""
    return _flip(test, ref)[1]


def flip_map(test: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per-pixel LDR-FLIP error (H, W) in [0, 1] of ``test`` against ``ref``."""
    return _flip(test, ref)[0]


def flip_and_map(test: np.ndarray, ref: np.ndarray):
    """(:func:`flip_map`, :func:`flip`) from one evaluation."""
    return _flip(test, ref)


def pareto_front(seconds: Sequence[float], errors: Sequence[float]) -> list:
    """Indices of the non-dominated points, fastest first.

    Point i is dominated if some j has seconds[j] <= seconds[i] and
    errors[j] <= errors[i] with at least one strict. Of exact duplicates the
    first is kept. Along the returned front time grows and error falls.
    """
    if len(seconds) != len(errors):
        raise ValueError(f"pareto_front(): {len(seconds)} times but {len(errors)} errors")
    order = sorted(range(len(seconds)), key=lambda i: (seconds[i], errors[i], i))
    front, best = [], math.inf
    for i in order:
        if errors[i] < best:
            front.append(i)
            best = errors[i]
    return front


def loglog_interp(x: float, xs: Sequence[float], ys: Sequence[float]) -> float:
    """Piecewise-linear interpolation of log y over log x (xs increasing, all > 0).

    Outside [xs[0], xs[-1]] the end segments are extended.
    """
    if len(xs) != len(ys) or len(xs) < 2:
        raise ValueError("loglog_interp(): need at least two (x, y) points of equal count")
    lx, ly = np.log(np.asarray(xs, float)), np.log(np.asarray(ys, float))
    if np.any(np.diff(lx) <= 0):
        raise ValueError("loglog_interp(): xs must increase strictly")
    t = math.log(x)
    k = int(np.clip(np.searchsorted(lx, t) - 1, 0, len(lx) - 2))
    w = (t - lx[k]) / (lx[k + 1] - lx[k])
    return float(math.exp(ly[k] + w * (ly[k + 1] - ly[k])))


def equal_error(target: float, spp: Sequence[int], errors: Sequence[float],
                seconds: Sequence[float]) -> dict:
    """Where a supersampling curve reaches the error ``target``.

    ``spp`` increasing with matching ``errors`` and ``seconds``. The first
    segment where the error falls from above ``target`` to at or below it is
    interpolated in log-log. Returns a dict: ``spp`` (fractional), ``seconds``
    (interpolated the same way, log-log in spp), ``bracket`` (the two measured
    spp) and ``status``: ``"interpolated"``, ``"below"`` (already at spp[0];
    spp is spp[0]) or ``"beyond"`` (never reached: spp and seconds are the last
    point's, a lower bound).
    """
    if not (len(spp) == len(errors) == len(seconds)) or not spp:
        raise ValueError("equal_error(): spp, errors and seconds must be non-empty and "
                         "of equal length")
    if errors[0] <= target:
        return {"spp": float(spp[0]), "seconds": float(seconds[0]),
                "bracket": (spp[0], spp[0]), "status": "below"}
    for k in range(len(spp) - 1):
        e0, e1 = errors[k], errors[k + 1]
        if e0 > target >= e1:
            # log e linear in log spp on this segment: solve for log spp.
            w = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
            s = math.exp(math.log(spp[k]) + w * (math.log(spp[k + 1]) - math.log(spp[k])))
            t = loglog_interp(s, spp[k:k + 2], seconds[k:k + 2])
            return {"spp": s, "seconds": t, "bracket": (spp[k], spp[k + 1]),
                    "status": "interpolated"}
    return {"spp": float(spp[-1]), "seconds": float(seconds[-1]),
            "bracket": (spp[-1], spp[-1]), "status": "beyond"}
