"""Scene files: parameters, Mitsuba-builtin twins, supersampled copies, loading, timing.

Every benchmark scene is written once, for mi_ellipse (``ellipse_bitmap`` textures,
``ellipse_path`` integrator, ``$filter_type`` and friends as ``<default>``
parameters). :func:`builtin_twin` rewrites such a scene for Mitsuba's own
``bitmap`` and ``path`` — same geometry, camera and texture mapping, the
ellipse-only properties dropped — so that a comparison never depends on two
hand-written files staying in sync (``plane_builtin.xml`` is checked against it
by a test); :func:`upgraded` goes the other way, for a user's Mitsuba scene
(``mi-ellipse compare``). :func:`supersampled` turns a twin into the converged reference's
scene: the film ``k``× larger in each axis with a box pixel filter.
"""
from __future__ import annotations

import copy
import gc
import re
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from ..upgrade import rebase_filenames, upgrade_tree
from .textures import write_missing

__all__ = [
    "ELLIPSE_TEXTURE", "ELLIPSE_INTEGRATOR", "BUILTIN_FILTERS", "ELLIPSE_FILTERS",
    "SceneFile", "SceneError", "builtin_twin", "upgraded", "supersampled", "load_scene",
    "render_timed", "filter_times", "release_scenes", "plugins_available", "repo_scene",
    "ensure_scene_textures",
]

ELLIPSE_TEXTURE = "ellipse_bitmap"
ELLIPSE_INTEGRATOR = "ellipse_path"
#: ``filter_type`` values of Mitsuba's ``bitmap`` and of ``ellipse_bitmap``.
BUILTIN_FILTERS = ("nearest", "bilinear")
ELLIPSE_FILTERS = ("nearest", "bilinear", "trilinear", "anisotropic", "ewa")
#: Properties Mitsuba's ``bitmap`` / ``path`` accept (the rest is ellipse-only).
_BITMAP_PROPS = {"filename", "bitmap", "data", "filter_type", "wrap_mode", "raw", "to_uv",
                 "format", "accel"}
_PATH_PROPS = {"max_depth", "rr_depth", "hide_emitters"}
_PARAM_RE = re.compile(r"\$([A-Za-z_]\w*)")


class SceneError(ValueError):
    """A scene file or a parameter given for it is unusable (message says why)."""


def repo_scene(name: str) -> Path:
    """Path of ``scenes/<name>`` in the repository this package lives in."""
    return Path(__file__).resolve().parents[2] / "scenes" / name


@dataclass
class SceneFile:
    """An XML scene with its declared ``<default>`` parameters.

    ``tree`` is the parsed document (comments dropped); ``path`` is where it was
    read from (relative file names in it are relative to ``path.parent``).
    """
    path: Path
    tree: ET.ElementTree
    name: str = ""
    derived: bool = False  # rewritten in memory: load from the XML text, not the file

    @classmethod
    def read(cls, path) -> "SceneFile":
        path = Path(path)
        if not path.is_file():
            raise SceneError(f"scene file not found: '{path}'")
        try:
            tree = ET.parse(path)
        except ET.ParseError as e:
            raise SceneError(f"'{path}' is not valid XML: {e}") from None
        if tree.getroot().tag != "scene":
            raise SceneError(f"'{path}' is not a Mitsuba scene (root element "
                             f"<{tree.getroot().tag}>, expected <scene>)")
        return cls(path=path, tree=tree, name=path.stem)

    # -- parameters --------------------------------------------------------------
    @property
    def defaults(self) -> Dict[str, str]:
        """Declared parameters and their default values, in file order."""
        return {e.get("name"): e.get("value", "") for e in self.tree.getroot()
                if e.tag == "default"}

    def params(self, overrides: Optional[Mapping[str, object]] = None) -> Dict[str, str]:
        """Validated parameter overrides for this scene, as strings.

        Unknown names raise :class:`SceneError` listing the declared ones. When
        the scene declares ``res`` and ``res_y`` and only ``res`` is given,
        ``res_y`` keeps the default aspect ratio.
        """
        defaults = self.defaults
        out = {}
        for key, value in (overrides or {}).items():
            if key not in defaults:
                declared = ", ".join(defaults) or "none"
                raise SceneError(f"scene '{self.path}' declares no parameter '{key}' "
                                 f"(it declares: {declared})")
            out[key] = str(value)
        if "res" in out and "res_y" in defaults and "res_y" not in out:
            w0, h0 = float(defaults["res"]), float(defaults["res_y"])
            out["res_y"] = str(max(1, int(round(int(out["res"]) * h0 / w0))))
        return out

    def resolve(self, value: str, params: Mapping[str, str]) -> str:
        """``value`` with ``$name`` replaced as Mitsuba's parser does."""
        values = {**self.defaults, **params}
        return _PARAM_RE.sub(lambda m: values.get(m.group(1), m.group(0)), value)

    # -- what the scene uses -----------------------------------------------------
    def plugin_types(self) -> set:
        return {e.get("type") for e in self.tree.iter() if e.get("type")}

    @property
    def uses_ellipse(self) -> bool:
        """Whether any texture is an ``ellipse_bitmap``."""
        return any(e.tag == "texture" and e.get("type") == ELLIPSE_TEXTURE
                   for e in self.tree.iter())

    @property
    def filters(self) -> Tuple[str, ...]:
        """The ``filter_type`` values this scene can render."""
        return ELLIPSE_FILTERS if self.uses_ellipse else BUILTIN_FILTERS

    def rfilter_types(self, params: Mapping[str, str] = {}) -> List[str]:
        """Pixel filter of every film (``gaussian`` where none is given, as in Mitsuba)."""
        out = []
        for film in self.tree.iter("film"):
            rf = film.find("rfilter")
            out.append(self.resolve(rf.get("type"), params) if rf is not None else "gaussian")
        return out

    def film_size(self, params: Mapping[str, str] = {}) -> Tuple[int, int]:
        """(width, height) of the (first) film, with ``params`` applied."""
        film = next(self.tree.iter("film"), None)
        if film is None:
            raise SceneError(f"scene '{self.path}' has no film")
        size = {"width": "768", "height": "576"}  # hdrfilm's defaults
        for e in film:
            if e.get("name") in size:
                size[e.get("name")] = self.resolve(e.get("value"), params)
        return int(size["width"]), int(size["height"])

    def to_xml(self) -> str:
        return ET.tostring(self.tree.getroot(), encoding="unicode")

    # -- files -------------------------------------------------------------------
    def file_path(self, value: str) -> Path:
        """The file a ``filename`` value of this scene names: relative values
        are relative to the scene's folder, as Mitsuba resolves them. The
        one place of that rule (loading from text, references' keys, test
        textures and the OIIO peer use it)."""
        p = Path(value)
        return p if p.is_absolute() else (self.path.parent / p).resolve()

    def filenames(self, params: Mapping[str, str] = {}) -> List[Path]:
        """Every file the scene's ``<string name="filename">`` values name,
        with ``params`` applied (values that still hold a parameter are
        skipped)."""
        out = []
        for e in self.tree.iter("string"):
            if e.get("name") == "filename":
                value = self.resolve(e.get("value", ""), params)
                if value and "$" not in value:
                    out.append(self.file_path(value))
        return out

    def twin(self) -> "SceneFile":
        """:func:`builtin_twin` of this scene, derived once (do not modify it)."""
        cached = getattr(self, "_twin", None)
        if cached is None:
            cached = builtin_twin(self)
            object.__setattr__(self, "_twin", cached)
        return cached

    def referenced_params(self) -> set:
        """Names of the parameters some attribute value uses."""
        names = set()
        for e in self.tree.iter():
            if e.tag == "default":
                continue
            for v in e.attrib.values():
                names.update(_PARAM_RE.findall(v))
        return names


def _absolute_filenames(scene: SceneFile) -> None:
    """Make relative ``filename`` values absolute (the copy loads from a string)."""
    rebase_filenames(scene.tree.getroot(), scene.path.parent)


def builtin_twin(scene: SceneFile) -> SceneFile:
    """The scene with Mitsuba's ``bitmap``/``path`` in place of ours.

    ``ellipse_bitmap`` → ``bitmap`` keeping only ``bitmap``'s properties and
    mapping a filter type ``bitmap`` lacks to ``bilinear`` (also in the
    ``<default>`` it comes from); ``ellipse_path`` → ``path`` keeping
    ``max_depth``, ``rr_depth``, ``hide_emitters``. Defaults no longer used are
    dropped. A scene without our plugins comes back unchanged (as a copy).
    """
    twin = SceneFile(path=scene.path, tree=copy.deepcopy(scene.tree), name=scene.name,
                     derived=True)
    root = twin.tree.getroot()
    filter_params = set()
    for parent in root.iter():
        for e in list(parent):
            if e.get("type") == ELLIPSE_TEXTURE:
                e.set("type", "bitmap")
                for prop in list(e):
                    name = prop.get("name")
                    keep = name == "to_uv" if prop.tag == "transform" else name in _BITMAP_PROPS
                    if not keep:
                        e.remove(prop)
                    elif name == "filter_type":
                        value = prop.get("value", "")
                        refs = _PARAM_RE.findall(value)
                        if refs:
                            filter_params.update(refs)
                        elif value not in BUILTIN_FILTERS:
                            prop.set("value", "bilinear")
            elif e.get("type") == ELLIPSE_INTEGRATOR:
                e.set("type", "path")
                for prop in list(e):
                    if prop.get("name") not in _PATH_PROPS:
                        e.remove(prop)
    used = twin.referenced_params()
    for d in [d for d in root if d.tag == "default"]:
        if d.get("name") not in used:
            root.remove(d)
        elif d.get("name") in filter_params and d.get("value") not in BUILTIN_FILTERS:
            d.set("value", "bilinear")
    return twin


def upgraded(scene: SceneFile, filter_type: str = "ewa") -> SceneFile:
    """The scene with our ``ellipse_bitmap``/``ellipse_path`` in place of
    Mitsuba's ``bitmap``/``path`` (:func:`mi_ellipse.upgrade.upgrade_tree`):
    the reverse of :func:`builtin_twin`. Every upgraded texture that was
    ``bilinear`` follows the scene parameter ``filter_type`` (declared with
    default ``filter_type`` when the scene has none), so the benchmark can
    switch it. Warns (:class:`mi_ellipse.upgrade.UpgradeWarning`) about an
    integrator without a footprint-carrying twin."""
    out = SceneFile(path=scene.path, tree=copy.deepcopy(scene.tree), name=scene.name,
                    derived=True)
    upgrade_tree(out.tree.getroot(), filter_type=filter_type)
    return out


def supersampled(scene: SceneFile, params: Mapping[str, str], k: int) -> SceneFile:
    """The scene with a film ``k``× larger in each axis and a box pixel filter.

    Averaging each k×k block of its image gives the box-filtered image of the
    original film; other pixel kernels are sums over blocks with weights
    (see :mod:`mi_ellipse.bench.reference`).
    """
    width, height = scene.film_size(params)
    out = SceneFile(path=scene.path, tree=copy.deepcopy(scene.tree), name=scene.name,
                    derived=True)
    for film in out.tree.iter("film"):
        for e in list(film):
            if e.get("name") in ("width", "height"):
                film.remove(e)
            elif e.tag == "rfilter":
                film.remove(e)
        ET.SubElement(film, "integer", name="width", value=str(width * k))
        ET.SubElement(film, "integer", name="height", value=str(height * k))
        ET.SubElement(film, "rfilter", type="box")
    used = out.referenced_params()
    root = out.tree.getroot()
    for d in [d for d in root if d.tag == "default"]:
        if d.get("name") not in used:
            root.remove(d)
    return out


def plugins_available(scene: SceneFile) -> List[str]:
    """The plugin types the scene uses that the active variant lacks.

    Python-registered plugins are invisible to ``PluginManager.plugin_type``, so
    an unknown type is instantiated once (with no properties) to find out: only
    "not found" counts as missing.
    """
    import mitsuba as mi
    pm = mi.PluginManager.instance()
    missing = []
    for t in sorted(scene.plugin_types()):
        if "$" in t or pm.plugin_type(t) != mi.ObjectType.Unknown:
            continue
        try:
            mi.load_dict({"type": t})
        except Exception as e:  # noqa: BLE001 - only the message matters here
            if f'Plugin "{t}" not found' in str(e):
                missing.append(t)
    return missing


def ensure_scene_textures(scene) -> List[Path]:
    """Generate every missing texture that an XML scene refers to.

    ``scene`` is a :class:`SceneFile` (or the path of one). A file name
    (:meth:`SceneFile.filenames`: relative to the scene's folder, as Mitsuba
    resolves them) that is missing and whose stem names one of
    :data:`mi_ellipse.bench.textures.TEXTURES` is generated there. Other
    missing files are left for Mitsuba to report. Returns the paths generated.
    """
    if not isinstance(scene, SceneFile):
        scene = SceneFile.read(scene)
    return write_missing(scene.filenames())


def load_scene(scene: SceneFile, params: Mapping[str, str] = {}):
    """Load ``scene`` with ``params`` (validated) into Mitsuba; textures made if missing.

    An unmodified scene loads from its file; a derived one (twin, supersampled)
    from its XML text with absolute file names. Only parameters the scene
    declares are passed.
    """
    import mitsuba as mi
    ensure_scene_textures(scene)
    declared = scene.defaults
    kwargs = {k: str(v) for k, v in params.items() if k in declared}
    missing = plugins_available(scene)
    if missing:
        raise SceneError(f"scene '{scene.path}' uses plugin(s) {', '.join(missing)} that "
                         f"variant '{mi.variant()}' does not have (did mi_ellipse register?)")
    if not scene.derived:
        return mi.load_file(str(scene.path), **kwargs)
    text = SceneFile(path=scene.path, tree=copy.deepcopy(scene.tree), name=scene.name)
    _absolute_filenames(text)
    # A parameter given at its default keeps the default's rebased file name.
    rebased = text.defaults
    kwargs = {k: rebased[k] if v == declared[k] else v for k, v in kwargs.items()}
    return mi.load_string(text.to_xml(), **kwargs)


def release_scenes() -> None:
    """Collect unreachable scenes now, before the next one loads: a scene kept
    alive by a reference cycle (Python plugins make them) would still take part
    in every scene's emitter dispatch and change the kernels being timed.
    Callers drop their own references first (``del scene``)."""
    import drjit as dr
    gc.collect()
    dr.sync_thread()


def render_timed(scene, spp: int, seeds: Sequence[int], warmup: bool = True
                 ) -> Tuple[List[np.ndarray], List[float]]:
    """Render once per seed and time each render (kernel launch to completion).

    A warm-up render (seed 0, not returned) first pays for tracing and kernel
    compilation, so the times are of the steady state.
    """
    import drjit as dr
    import mitsuba as mi
    if warmup:
        img = mi.render(scene, spp=spp, seed=0)
        dr.eval(img)
        dr.sync_thread()
    images, times = [], []
    for seed in seeds:
        t0 = time.perf_counter()
        img = mi.render(scene, spp=spp, seed=seed)
        dr.eval(img)
        dr.sync_thread()
        times.append(time.perf_counter() - t0)
        images.append(np.array(img, dtype=np.float32)[..., :3])
    return images, times


def filter_times(scene, texture, filter_types: Sequence[str], runs: int, spp: int = 1
                 ) -> Dict[str, List[float]]:
    """Render times (s) of ``scene`` with ``texture`` (a loaded
    ``ellipse_bitmap``) switched to each of ``filter_types`` in turn: ``runs``
    rounds after a warm-up round, each rendering every type once (seed = the
    round), so machine load hits all alike. One scene with its texture
    switched, not one scene per filter: every render traces anew, so
    switching costs nothing, while a second scene alive would join the
    emitter calls of this one's kernel. The texture's filter is restored."""
    saved = texture.filter_type
    times: Dict[str, List[float]] = {ft: [] for ft in filter_types}
    try:
        for r in range(runs + 1):
            for ft in filter_types:
                texture.filter_type = ft
                seconds = render_timed(scene, spp, [r], warmup=False)[1][0]
                if r:  # round 0 traces and compiles each type's kernel
                    times[ft].append(seconds)
    finally:
        texture.filter_type = saved
    return times
