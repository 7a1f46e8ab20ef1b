"""Converged reference images, rendered once and cached as EXR.

A reference is the scene's Mitsuba-builtin twin (``bitmap`` bilinear, ``path``)
rendered on a film ``k``× finer in each axis with a box pixel filter, at many
samples per sub-pixel, in two independent halves (even and odd passes). From
that one supersampled image come both references the benchmark uses:

``box``
    the mean over each k×k block: the box-filtered pixel, exactly what the
    scenes' films (``rfilter type="box"``) converge to with more spp. The fair
    target for every method: supersampling converges to it, and a texture
    filter that integrates the pixel footprint exactly would too.
``gaussian(radius=r,alpha=a)``
    the weighted sum over sub-pixels with the EWA kernel in screen space, the
    truncated Gaussian w = exp(-a·d²/r²) - exp(-a) for pixel distance d < r
    around the pixel centre (which ``ellipse_bitmap`` maps into texture space),
    normalised by the weights inside the film. The target EWA itself aims at: it
    separates the error of filtering from the choice of kernel. Box-filtered
    supersampling does not converge to it.

``film:<rfilter>`` (e.g. ``film:gaussian``, Mitsuba's default film)
    the sum over sub-pixels weighted by the film's reconstruction filter
    ``f(dx) f(dy)`` (its own ``eval``) around the pixel centre, normalised
    by the weights inside the film: what a film with that ``rfilter``
    converges to (it splats only samples inside the image). ``film:box`` is
    ``box``.

How converged a reference is: half the RMSE between the images of the two
halves estimates the RMSE of their mean against the limit
(:meth:`Reference.convergence`).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Dict, Mapping, Optional, Tuple

import numpy as np

from ..metrics import rmse
from .scenes import SceneFile, ensure_scene_textures, load_scene, release_scenes, supersampled

__all__ = ["ReferenceSpec", "Reference", "get_reference", "box_downsample",
           "gaussian_downsample", "gaussian_kernel", "gaussian_name", "default_cache_dir", "BOX",
           "film_name", "film_kernel_weights"]

BOX = "box"
#: Lanes per reference pass (Dr.Jit's wavefront memory grows with it).
_MAX_LANES = 1 << 22


def default_cache_dir() -> Path:
    """``$MI_ELLIPSE_CACHE`` or ``cache/`` in the repository (git-ignored)."""
    env = os.environ.get("MI_ELLIPSE_CACHE")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "cache"


@dataclass(frozen=True)
class ReferenceSpec:
    """How a reference is rendered: ``spp`` per final pixel on a ``supersample``×
    finer film (so ``spp / supersample²`` per sub-pixel, at least 2), seeds from
    ``seed``."""
    spp: int = 4096
    supersample: int = 8
    seed: int = 1_000_000

    def __post_init__(self):
        if self.supersample < 1:
            raise ValueError(f"ReferenceSpec: supersample={self.supersample} must be >= 1")
        if self.spp < 2 * self.supersample ** 2:
            raise ValueError(f"ReferenceSpec: spp={self.spp} must be at least 2·supersample² "
                             f"= {2 * self.supersample ** 2} (two halves of >= 1 sample per "
                             "sub-pixel)")

    def with_spp(self, spp: int) -> "ReferenceSpec":
        """This spec at ``spp``, the supersampling halved until ``spp`` is
        at least 2·supersample²."""
        k = self.supersample
        while k > 1 and spp < 2 * k * k:
            k //= 2
        return replace(self, spp=spp, supersample=k)


def gaussian_name(radius: float, alpha: float) -> str:
    return f"gaussian(radius={radius:g},alpha={alpha:g})"


def film_name(rfilter: str) -> str:
    """The reference kind a film with ``rfilter`` converges to."""
    return BOX if rfilter == "box" else f"film:{rfilter}"


def film_kernel_weights(k: int, rfilter: str) -> Tuple[np.ndarray, int]:
    """Sub-pixel weights of a Mitsuba ``rfilter`` (its ``eval``, separable):
    as :func:`gaussian_kernel`, (K, q0)."""
    import mitsuba as mi
    from ..film_kernel import filter_function
    rf = mi.load_dict({"type": rfilter})
    radius = float(rf.radius())
    q0 = math.floor(k / 2 - 0.5 - radius * k)
    q1 = math.ceil(k / 2 - 0.5 + radius * k)
    off = (np.arange(q0, q1 + 1) + 0.5 - k / 2) / k
    f = filter_function(rf)(off)
    return np.outer(f, f), q0


def _weighted_downsample(sup: np.ndarray, k: int, kern: np.ndarray, q0: int) -> np.ndarray:
    """Pixel values of ``sup`` (H·k, W·k, C) under sub-pixel weights ``kern``
    starting at sub-pixel offset ``q0``; sub-pixels outside the film have no
    weight, so border pixels are normalised by the weights that remain."""
    hk, wk, c = sup.shape
    h, w = hk // k, wk // k
    n = kern.shape[0]
    pad = max(0, -q0, q0 + n - k)
    sp = np.zeros((hk + 2 * pad, wk + 2 * pad, c), dtype=np.float64)
    sp[pad:pad + hk, pad:pad + wk] = sup
    inside = np.zeros(sp.shape[:2], dtype=np.float64)
    inside[pad:pad + hk, pad:pad + wk] = 1.0
    acc = np.zeros((h, w, c))
    wsum = np.zeros((h, w))
    for a in range(n):
        y0 = pad + q0 + a
        for b in range(n):
            wt = kern[a, b]
            if wt == 0.0:
                continue
            x0 = pad + q0 + b
            acc += wt * sp[y0:y0 + h * k:k, x0:x0 + w * k:k]
            wsum += wt * inside[y0:y0 + h * k:k, x0:x0 + w * k:k]
    return (acc / wsum[..., None]).astype(np.float32)


def box_downsample(sup: np.ndarray, k: int) -> np.ndarray:
    """Mean of each k×k block of ``sup`` (H·k, W·k, C) → (H, W, C)."""
    hk, wk = sup.shape[:2]
    if hk % k or wk % k:
        raise ValueError(f"box_downsample(): image {wk}x{hk} is not a multiple of k={k}")
    return sup.reshape(hk // k, k, wk // k, k, -1).mean(axis=(1, 3))


def gaussian_kernel(k: int, radius: float, alpha: float) -> Tuple[np.ndarray, int]:
    """Weights of sub-pixels around a pixel for the truncated Gaussian.

    Returns (K, q0): K[a, b] weighs sub-pixel (i·k + q0 + a, j·k + q0 + b) for
    pixel (i, j); sub-pixel q's centre lies (q + ½ - k/2)/k pixels from the
    pixel centre, and w(d) = exp(-alpha·d²/radius²) - exp(-alpha) for d < radius.
    """
    if radius <= 0 or alpha <= 0:
        raise ValueError(f"gaussian_kernel(): radius={radius} and alpha={alpha} must be > 0")
    q0 = math.floor(k / 2 - 0.5 - radius * k)
    q1 = math.ceil(k / 2 - 0.5 + radius * k)
    q = np.arange(q0, q1 + 1)
    off = (q + 0.5 - k / 2) / k
    d2 = off[:, None] ** 2 + off[None, :] ** 2
    w = np.exp(-alpha * d2 / radius ** 2) - math.exp(-alpha)
    w[d2 >= radius ** 2] = 0.0
    return np.maximum(w, 0.0), q0


def gaussian_downsample(sup: np.ndarray, k: int, radius: float, alpha: float) -> np.ndarray:
    """Pixel values of ``sup`` (H·k, W·k, C) under the truncated screen-space Gaussian.

    Sub-pixels outside the film have no weight (the film only sees samples
    inside it), so border pixels are normalised by the weights that remain.
    """
    kern, q0 = gaussian_kernel(k, radius, alpha)
    return _weighted_downsample(sup, k, kern, q0)


@dataclass
class Reference:
    """Two independent halves of a supersampled reference render."""
    half_a: np.ndarray  # (H·k, W·k, 3) mean of the even passes
    half_b: np.ndarray  # ... of the odd passes
    spec: ReferenceSpec
    path: Optional[Path] = None
    seconds: float = 0.0      # render time when it was made
    cached: bool = False      # loaded from the cache rather than rendered now
    spp: int = 0              # samples per final pixel actually taken
    # Filtered images by kind: compare and bench ask for the same ones per run.
    _images: Dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    @property
    def k(self) -> int:
        return self.spec.supersample

    def _filter(self, kind: str, img: np.ndarray) -> np.ndarray:
        if kind == BOX:
            return box_downsample(img, self.k)
        if kind.startswith("film:"):
            return _weighted_downsample(img, self.k, *film_kernel_weights(self.k, kind[5:]))
        radius, alpha = _parse_gaussian(kind)
        return gaussian_downsample(img, self.k, radius, alpha)

    def image(self, kind: str = BOX) -> np.ndarray:
        """The reference image of ``kind`` (``"box"`` or a :func:`gaussian_name`),
        filtered once per kind (read-only: it is shared)."""
        if kind not in self._images:
            img = self._filter(kind, 0.5 * (self.half_a + self.half_b)).astype(np.float32)
            img.setflags(write=False)
            self._images[kind] = img
        return self._images[kind]

    def convergence(self, kind: str = BOX) -> float:
        """Estimated RMSE of :meth:`image` against its infinite-spp limit."""
        return 0.5 * rmse(self._filter(kind, self.half_a), self._filter(kind, self.half_b))


def _parse_gaussian(kind: str) -> Tuple[float, float]:
    if not (kind.startswith("gaussian(") and kind.endswith(")")):
        raise ValueError(f"Reference: unknown kind '{kind}', must be 'box', 'film:<rfilter>' "
                         "or 'gaussian(radius=R,alpha=A)'")
    fields = dict(p.split("=") for p in kind[len("gaussian("):-1].split(","))
    return float(fields["radius"]), float(fields["alpha"])


def _reference_params(scene: SceneFile, params: Mapping[str, str]) -> Dict[str, str]:
    """Parameters that shape the reference: those the builtin twin uses, but
    with bilinear lookups and without the sample count."""
    twin = scene.twin()
    used = twin.referenced_params()
    out = {k: str(v) for k, v in {**twin.defaults, **params}.items() if k in used}
    out.pop("spp", None)
    out.pop("rfilter", None)  # rendered with box sub-pixels; films are filters of it
    if "filter_type" in out:
        out["filter_type"] = "bilinear"
    return out


def _reference_key(scene: SceneFile, params: Mapping[str, str], spec: ReferenceSpec,
                   variant: str) -> Tuple[str, dict]:
    import mitsuba as mi
    twin = scene.twin()
    ss = supersampled(twin, params, spec.supersample)
    files = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()[:16]
             for p in ss.filenames(params) if p.exists()}
    desc = {"scene": scene.name, "xml": ss.to_xml(), "params": dict(sorted(params.items())),
            "spec": asdict(spec), "variant": variant, "mitsuba": mi.__version__,
            "files": files}
    key = hashlib.sha256(json.dumps(desc, sort_keys=True).encode()).hexdigest()
    return key, desc


def get_reference(scene: SceneFile, params: Mapping[str, str] = {},
                  spec: ReferenceSpec = ReferenceSpec(), cache_dir: Optional[Path] = None,
                  progress: bool = True) -> Reference:
    """The cached reference of ``scene`` with ``params``, rendering it if needed.

    Cached in ``cache_dir/references/<scene>-<key>.exr`` (layers A and B, the two
    halves), keyed by the rewritten scene, its parameters, ``spec``, the variant,
    Mitsuba's version and the texture files' contents.
    """
    import mitsuba as mi
    from ..images import read_exr, write_exr

    ensure_scene_textures(scene)  # the key hashes the textures
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    rparams = _reference_params(scene, params)
    key, desc = _reference_key(scene, rparams, spec, mi.variant())
    path = cache_dir / "references" / f"{scene.name}-{key[:16]}.exr"
    if path.exists():
        try:
            layers, header = read_exr(path)
            if header.get("mi_ellipse_key") == key:
                return Reference(layers["A"], layers["B"], spec, path,
                                 float(header.get("mi_ellipse_seconds", 0)), cached=True,
                                 spp=int(header.get("mi_ellipse_spp", spec.spp)))
        except Exception:  # unreadable or foreign file: render it again
            pass

    twin = scene.twin()
    ss = supersampled(twin, rparams, spec.supersample)
    width, height = ss.film_size(rparams)
    sub_spp = max(2, spec.spp // spec.supersample ** 2)
    per_pass = max(1, min(sub_spp // 2, _MAX_LANES // (width * height)))
    passes = max(2, 2 * math.ceil(sub_spp / (2 * per_pass)))  # even: two halves
    t0 = time.perf_counter()
    sc = load_scene(ss, rparams)
    acc = [np.zeros((height, width, 3)), np.zeros((height, width, 3))]
    bar = _progress(passes, f"reference {scene.name} ({spec.spp} spp)", progress)
    for i in range(passes):
        img = mi.render(sc, spp=per_pass, seed=spec.seed + i)
        acc[i % 2] += np.array(img, dtype=np.float64)[..., :3]
        bar.update(1)
    bar.close()
    del sc
    release_scenes()
    seconds = time.perf_counter() - t0
    half = passes // 2
    ref = Reference((acc[0] / half).astype(np.float32), (acc[1] / half).astype(np.float32),
                    spec, path, seconds, spp=spec.supersample ** 2 * per_pass * passes)
    write_exr(path, {"A": ref.half_a, "B": ref.half_b},
              {"mi_ellipse_key": key, "mi_ellipse_seconds": f"{seconds:.3f}",
               "mi_ellipse_spp": str(ref.spp),
               "mi_ellipse_desc": json.dumps({k: v for k, v in desc.items() if k != "xml"})})
    return ref


def _progress(total: int, desc: str, enabled: bool):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="pass", disable=not enabled, leave=False,
                dynamic_ncols=True)
