"""OpenImageIO's TextureSystem as a peer in the benchmark (method ``oiio:default``).

Studios filter their textures with OpenImageIO (behind Arnold, RenderMan and
OSL shading); a user choosing mi_ellipse compares it with that. The peer
renders a scene's directly visible emissive texture the way a shading system
with OIIO would at one sample per pixel:

1. uv and ``duv_dx``/``duv_dy`` at the pixel centres from Mitsuba's own
   ``aov`` integrator (``uv``, ``duv_dx``, ``duv_dy``; stratified sampler with
   ``jitter=false``, one sample, box pixel filter) on the scene's
   Mitsuba-builtin twin. Unlike ``path``/``prb``, ``aov`` does fill the
   partials in 3.9.1 (it calls ``compute_uv_partials`` on the camera's ray
   differential; checked against ``sensor.sample_ray_differential`` +
   ``si.compute_uv_partials`` by a test). The texture's ``to_uv`` is applied to
   uv and (its linear part) to the partials.
2. Which pixels see the texture directly: the same pixel-centre rays traced in
   Python, a front-facing hit on an emitter. Everything else stays black, so
   on mirror.xml the floor seen in the sphere is missing: there the peer only
   covers part of the image (``direct_fraction`` in its records) and its RMSE
   includes the black sphere.
3. One ``TextureSystem.texture`` lookup per pixel with OIIO's default options
   (``TextureOpt()``: anisotropic EWA-like filtering, up to 32 probes,
   smart-bicubic magnification), wrap modes set to the scene's ``wrap_mode``,
   on a mip-mapped texture made by OIIO's own ``make_texture`` (maketx
   defaults) from the linear float texels of ``ellipse_bitmap``'s loader
   (written to an EXR first; cached under ``<cache>/oiio``).

Texture axes: OIIO's t = 0 is the first scan line of the file, as Mitsuba's
v = 0 is texel row 0 (row j grows with v): uv go to (s, t) unflipped (a test
checks this against Mitsuba's ``bitmap``).

The lookups are called from Python, one call per pixel: their time
(``lookup_seconds``) measures the binding, not OIIO's filter, and is not
comparable with render times. OpenImageIO is an optional extra
(``pip install 'mi_ellipse[oiio]'``); without it the method is skipped with
:data:`MISSING`.
"""
from __future__ import annotations

import copy
import hashlib
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Tuple

import numpy as np

from .scenes import ELLIPSE_TEXTURE, SceneError, SceneFile, builtin_twin, load_scene

__all__ = ["METHOD", "MISSING", "available", "applies", "PeerTexture", "PeerResult",
           "scene_texture", "make_texture", "pixel_footprints", "lookup", "render_peer",
           "WRAPS"]

METHOD = "oiio:default"
MISSING = ("method oiio:default needs OpenImageIO, an optional extra: "
           "pip install 'mi_ellipse[oiio]' (or pip install openimageio)")
#: Mitsuba ``wrap_mode`` -> OpenImageIO ``Wrap`` member name.
WRAPS = {"repeat": "Periodic", "mirror": "Mirror", "clamp": "Clamp"}


def available() -> bool:
    """Whether the OpenImageIO package can be imported."""
    try:
        import OpenImageIO  # noqa: F401
    except ImportError:
        return False
    return True


def _radiance_textures(sf: SceneFile):
    """Texture elements that are an area emitter's ``radiance``."""
    out = []
    for em in sf.tree.iter("emitter"):
        if em.get("type") != "area":
            continue
        for tex in em.findall("texture"):
            if tex.get("name") == "radiance" and tex.get("type") in (ELLIPSE_TEXTURE, "bitmap"):
                out.append(tex)
    return out


def applies(sf: SceneFile) -> Optional[str]:
    """None if the peer can render ``sf``, else why not."""
    n = len(_radiance_textures(sf))
    if n != 1:
        return (f"oiio:default needs exactly one bitmap or {ELLIPSE_TEXTURE} as an area "
                f"emitter's radiance, scene '{sf.name}' has {n}")
    return None


@dataclass
class PeerTexture:
    """The scene's emissive texture as the peer sees it."""
    texels: np.ndarray   # (H, W, C) linear float32, as ellipse_bitmap loads them
    wrap_mode: str
    to_uv: np.ndarray    # 3x3 affine uv transform
    source: str


def scene_texture(sf: SceneFile, params) -> PeerTexture:
    """Load the emissive texture of ``sf`` (texels, wrap mode, ``to_uv``)."""
    import mitsuba as mi
    from ..pyramid import load_texels
    reason = applies(sf)
    if reason:
        raise SceneError(reason)
    elem = copy.deepcopy(_radiance_textures(sf.twin())[0])
    for e in elem.iter():  # $parameters, file names relative to the scene
        for k, v in e.attrib.items():
            e.set(k, sf.resolve(v, params))
        if e.tag == "string" and e.get("name") == "filename":
            e.set("value", str(sf.file_path(e.get("value"))))
    get = {e.get("name"): e.get("value") for e in elem if e.tag in ("string", "boolean")}
    wrap = get.get("wrap_mode", "repeat")
    if wrap not in WRAPS:
        raise SceneError(f"oiio:default: unknown wrap_mode '{wrap}'")
    props = mi.Properties("bitmap")
    props["filename"] = get["filename"]
    props["raw"] = get.get("raw", "false").lower() == "true"
    props["format"] = get.get("format", "auto")
    texels, source = load_texels(props, "oiio:default")
    # to_uv exactly as Mitsuba's bitmap parses it.
    elem.attrib.pop("name", None)
    elem.set("version", "3.0.0")
    for e in [e for e in elem if e.get("name") == "filter_type"]:
        elem.remove(e)
    bitmap = mi.load_string(ET.tostring(elem, encoding="unicode"))
    to_uv = np.array(mi.traverse(bitmap)["to_uv"].matrix, dtype=np.float64)
    return PeerTexture(texels=texels, wrap_mode=wrap, to_uv=to_uv, source=source)


def make_texture(texels: np.ndarray, cache_dir: Path) -> Path:
    """A mip-mapped texture made by OIIO's ``make_texture`` (default
    settings) from ``texels`` written to a float EXR; cached by content."""
    import OpenImageIO as oiio
    from ..images import temporary_name, write_exr
    rgb = texels if texels.shape[2] == 3 else np.repeat(texels, 3, axis=2)
    rgb = np.ascontiguousarray(rgb, dtype=np.float32)
    key = hashlib.sha1(rgb.tobytes() + str(rgb.shape).encode() +
                       oiio.__version__.encode()).hexdigest()[:16]
    folder = Path(cache_dir) / "oiio"
    out = folder / f"tex-{key}.exr"
    if out.is_file():
        return out
    src = write_exr(folder / f"src-{key}.exr", {"RGB": rgb})
    tmp = temporary_name(out)
    if not oiio.ImageBufAlgo.make_texture(oiio.MakeTxTexture, str(src), str(tmp),
                                          oiio.ImageSpec()):
        raise RuntimeError(f"oiio:default: make_texture failed: {oiio.geterror()}")
    tmp.replace(out)
    src.unlink()
    return out


def _aov_scene(sf: SceneFile) -> SceneFile:
    """The builtin twin with an ``aov`` integrator and one sample per pixel
    at its centre."""
    twin = builtin_twin(sf)
    root = twin.tree.getroot()
    for e in root.findall("integrator"):
        root.remove(e)
    integ = ET.Element("integrator", type="aov")
    ET.SubElement(integ, "string", name="aovs", value="uv:uv,dx:duv_dx,dy:duv_dy")
    root.insert(0, integ)
    for sensor in root.iter("sensor"):
        for s in sensor.findall("sampler"):
            sensor.remove(s)
        sampler = ET.SubElement(sensor, "sampler", type="stratified")
        ET.SubElement(sampler, "integer", name="sample_count", value="1")
        ET.SubElement(sampler, "boolean", name="jitter", value="false")
        for film in sensor.iter("film"):
            for rf in film.findall("rfilter"):
                film.remove(rf)
            ET.SubElement(film, "rfilter", type="box")  # the centre sample, unblurred
    return twin


def pixel_footprints(sf: SceneFile, params) -> Tuple[np.ndarray, np.ndarray, np.ndarray,
                                                     np.ndarray, np.ndarray, float]:
    """(uv, duv_dx, duv_dy, direct, indirect, seconds) at the pixel centres
    of ``sf``: (H, W, 2) arrays from the ``aov`` integrator, the (H, W) masks
    of pixels that see an emitter's front directly and of those that see
    something else (a mirror, a back face), and the aov render's time."""
    import drjit as dr
    import mitsuba as mi
    scene = load_scene(_aov_scene(sf), params)
    t0 = time.perf_counter()
    img = mi.render(scene, spp=1)
    dr.eval(img)
    dr.sync_thread()
    seconds = time.perf_counter() - t0
    img = np.array(img, dtype=np.float32)
    names = list(scene.integrator().aov_names())
    pick = lambda a, b: img[..., [names.index(a), names.index(b)]]
    uv, dx, dy = pick("uv.U", "uv.V"), pick("dx.U", "dx.V"), pick("dy.U", "dy.V")
    # The same pixel-centre rays, to know which pixels see the texture directly.
    sensor = scene.sensors()[0]
    film = sensor.film()
    (W, H), (ox, oy), full = film.crop_size(), film.crop_offset(), film.size()
    idx = dr.arange(mi.UInt32, W * H)
    x, y = mi.Float(idx % W + ox) + 0.5, mi.Float(idx // W + oy) + 0.5
    ray, _ = sensor.sample_ray_differential(0.0, 0.5, mi.Point2f(x / full[0], y / full[1]),
                                            mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    valid = si.is_valid()
    direct = valid & si.shape.is_emitter() & (mi.Frame3f.cos_theta(si.wi) > 0)
    direct = np.array(direct, dtype=bool).reshape(H, W)
    indirect = np.array(valid, dtype=bool).reshape(H, W) & ~direct
    del scene
    return uv, dx, dy, direct, indirect, seconds


def lookup(texture_path: Path, wrap_mode: str, s: np.ndarray, t: np.ndarray,
           ds_dx: np.ndarray, dt_dx: np.ndarray, ds_dy: np.ndarray, dt_dy: np.ndarray,
           options=None) -> Tuple[np.ndarray, float]:
    """One TextureSystem lookup per entry of the flat arrays: ((N, 3) RGB,
    seconds). ``options``: a ``TextureOpt`` (default: ``TextureOpt()`` with
    the wrap modes of ``wrap_mode``)."""
    import OpenImageIO as oiio
    opt = options
    if opt is None:
        opt = oiio.TextureOpt()
        opt.swrap = opt.twrap = getattr(oiio.Wrap, WRAPS[wrap_mode])
    ts = oiio.TextureSystem(False)  # private: no state shared with other callers
    name = str(texture_path)
    out = np.zeros((len(s), 3), dtype=np.float32)
    args = np.stack([s, t, ds_dx, dt_dx, ds_dy, dt_dy], axis=1).astype(np.float64).tolist()
    texture = ts.texture
    t0 = time.perf_counter()
    for i, a in enumerate(args):
        out[i] = texture(name, opt, *a, 3)
    seconds = time.perf_counter() - t0
    if ts.has_error():
        raise RuntimeError(f"oiio:default: TextureSystem error: {ts.geterror()}")
    oiio.TextureSystem.destroy(ts)
    return out, seconds


@dataclass
class PeerResult:
    image: np.ndarray        # (H, W, 3) linear radiance
    lookup_seconds: float    # the Python-called lookups (not comparable with renders)
    aov_seconds: float       # the aov render giving uv and partials
    direct_fraction: float   # share of pixels that see the texture directly
    direct: np.ndarray       # (H, W) bool: the pixels it covers
    indirect: np.ndarray     # (H, W) bool: pixels that see another surface (not covered)
    texture: Path            # the maketx texture used
    #: share of pixels lit in a reference whose centre sees another surface, so
    #: that the peer leaves them black (set by the benchmark)
    missed_fraction: Optional[float] = None


def render_peer(sf: SceneFile, params, cache_dir: Optional[Path] = None) -> PeerResult:
    """The image OIIO's TextureSystem gives ``sf`` (see the module docstring)."""
    if not available():
        raise RuntimeError(MISSING)
    from .reference import default_cache_dir
    tex = scene_texture(sf, params)
    path = make_texture(tex.texels, Path(cache_dir or default_cache_dir()))
    uv, dx, dy, direct, indirect, aov_seconds = pixel_footprints(sf, params)
    m = tex.to_uv
    H, W = direct.shape
    u, v = uv[direct, 0].astype(np.float64), uv[direct, 1].astype(np.float64)
    s = m[0, 0] * u + m[0, 1] * v + m[0, 2]
    t = m[1, 0] * u + m[1, 1] * v + m[1, 2]
    lin = lambda d: (m[0, 0] * d[direct, 0] + m[0, 1] * d[direct, 1],
                     m[1, 0] * d[direct, 0] + m[1, 1] * d[direct, 1])
    (ds_dx, dt_dx), (ds_dy, dt_dy) = lin(dx), lin(dy)
    values, seconds = lookup(path, tex.wrap_mode, s, t, ds_dx, dt_dx, ds_dy, dt_dy)
    image = np.zeros((H, W, 3), dtype=np.float32)
    image[direct] = values
    return PeerResult(image=image, lookup_seconds=seconds, aov_seconds=aov_seconds,
                      direct_fraction=float(direct.mean()), direct=direct, indirect=indirect, texture=path)
