"""Upgrading a scene written for Mitsuba to mi_ellipse's plugins.

* :func:`upgrade` — a ``mi.load_dict`` dictionary;
* :func:`upgrade_tree` — a parsed XML scene (``xml.etree.ElementTree``);
* :func:`upgrade_file` — an XML file to a new file (``mi-ellipse upgrade IN.xml OUT.xml``),
  relative file names rewritten for the new location (:func:`rebase_filenames`).

What changes, in all three:

* every ``bitmap`` texture, wherever it is nested (an emitter's radiance, a
  BSDF's reflectance, inside ``normalmap``, ``bumpmap``, ``blendbsdf``, ``mask``,
  a texture declared once and referenced by id), becomes ``ellipse_bitmap``
  with the same parameters, except its filter type: ``bilinear`` (Mitsuba's
  default, given or not) becomes ``filter_type`` (default ``ewa``), while
  ``nearest`` is kept, a deliberate choice (pixel art, lookup tables);
* the scene's ``path`` integrator becomes ``ellipse_path`` with the same
  parameters: it hands textures the pixel footprint they filter with;
* any other integrator has no footprint-carrying twin: it is named in a
  warning and left as it is, and its ``ellipse_bitmap`` textures, seeing no
  footprint, filter as ``bilinear`` (as the plugin documents), which is
  Mitsuba's own lookup.

Nothing else changes; a scene with none of these comes back unchanged. The
reverse, ours to Mitsuba's, is :func:`mi_ellipse.bench.scenes.builtin_twin`.
"""
from __future__ import annotations

import os
import re
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import NamedTuple, Optional

__all__ = ["upgrade", "upgrade_tree", "upgrade_file", "rebase_filenames", "Upgraded",
           "UpgradeWarning", "TEXTURE_TWINS", "INTEGRATOR_TWINS"]

#: Mitsuba plugin → its mi_ellipse twin.
TEXTURE_TWINS = {"bitmap": "ellipse_bitmap"}
INTEGRATOR_TWINS = {"path": "ellipse_path"}
#: Mitsuba's Python integrators, which ``PluginManager.plugin_type`` cannot see.
_PYTHON_INTEGRATORS = ("prb", "prb_basic", "prbvolpath", "prb_projective", "direct_projective",
                       "volprim_rf_basic")
_PARAM_RE = re.compile(r"\$([A-Za-z_]\w*)")


class UpgradeWarning(UserWarning):
    """Part of a scene could not be upgraded (the message says which and why)."""


class Upgraded(NamedTuple):
    """What an upgrade changed: how many textures and integrators."""
    textures: int
    integrators: int


def _filter_types():
    from .filters import FILTER_TYPES
    return FILTER_TYPES


def _check_filter_type(filter_type: Optional[str], caller: str) -> None:
    legal = _filter_types()
    if filter_type is not None and filter_type not in legal:
        options = ", ".join(f'"{v}"' for v in legal[:-1]) + f', or "{legal[-1]}"'
        raise ValueError(f'{caller}: invalid filter_type "{filter_type}", must be one of: '
                         f"{options} (or None: keep every texture's own)!")


def _is_integrator(plugin: str) -> bool:
    if plugin in INTEGRATOR_TWINS or plugin in INTEGRATOR_TWINS.values() \
            or plugin in _PYTHON_INTEGRATORS:
        return True
    import mitsuba as mi
    return mi.PluginManager.instance().plugin_type(plugin) == mi.ObjectType.Integrator


def _no_twin(plugin: str) -> str:
    return (f'integrator "{plugin}" has no footprint-carrying twin (mi_ellipse has '
            + ", ".join(f'"{v}" for "{k}"' for k, v in INTEGRATOR_TWINS.items())
            + f'); it is kept, and the ellipse_bitmap textures it renders get no footprint '
              f'and filter as "bilinear"')


def _warn(messages, stacklevel: int) -> None:
    for m in messages:
        warnings.warn(m, UpgradeWarning, stacklevel=stacklevel + 1)


# ---------------------------------------------------------------------------
#                             mi.load_dict dictionaries
# ---------------------------------------------------------------------------

def upgrade(scene_dict: dict, filter_type: Optional[str] = "ewa") -> dict:
    """``scene_dict`` (a ``mi.load_dict`` dictionary) with mi_ellipse's plugins.

    Returns a new dictionary (``scene_dict`` is not modified; values that are
    not dictionaries, e.g. transforms, ``mi.Bitmap`` or already loaded
    objects, are shared, and loaded objects are not upgraded). Every ``bitmap``
    dictionary, at any depth, becomes ``ellipse_bitmap``; a ``filter_type``
    that is absent or ``"bilinear"`` becomes ``filter_type`` (``None``: every
    parameter kept as it is, so a texture without one gets ``ellipse_bitmap``'s
    default, ``ewa``). A ``path`` integrator (``scene_dict`` itself or one of
    its entries) becomes ``ellipse_path``; other integrators are named in an
    :class:`UpgradeWarning` and kept. See :mod:`mi_ellipse.upgrade`.

    .. code-block:: python

        scene = mi.load_dict(mi_ellipse.upgrade({
            "type": "scene",
            "integrator": {"type": "path", "max_depth": 3},
            "shape": {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": {
                "type": "bitmap", "filename": "checker.png"}}},
            ...}))
    """
    if not isinstance(scene_dict, dict):
        raise TypeError(f"upgrade(): expected a mi.load_dict dictionary, got "
                        f"{type(scene_dict).__name__}")
    _check_filter_type(filter_type, "upgrade()")
    messages = []

    def walk(d: dict, top: bool) -> dict:
        out = {}
        for key, value in d.items():
            if isinstance(value, dict):
                value = walk(value, top=False)
                if top:  # the scene's integrators are its entries
                    value = integrator(value)
            out[key] = value
        if out.get("type") in TEXTURE_TWINS:
            out["type"] = TEXTURE_TWINS[out["type"]]
            if filter_type is not None and out.get("filter_type", "bilinear") == "bilinear":
                out["filter_type"] = filter_type
        return out

    def integrator(d: dict) -> dict:
        plugin = d.get("type")
        if not isinstance(plugin, str) or not _is_integrator(plugin):
            return d
        if plugin in INTEGRATOR_TWINS:
            return {**d, "type": INTEGRATOR_TWINS[plugin]}
        if plugin not in INTEGRATOR_TWINS.values():
            messages.append(f"upgrade(): {_no_twin(plugin)}")
        return d

    is_scene = scene_dict.get("type") == "scene"
    out = walk(scene_dict, top=is_scene)
    if not is_scene:
        out = integrator(out)
    _warn(messages, stacklevel=2)
    return out


# ---------------------------------------------------------------------------
#                                   XML scenes
# ---------------------------------------------------------------------------

def upgrade_tree(root: ET.Element, filter_type: Optional[str] = "ewa",
                 parameter: Optional[str] = "filter_type") -> Upgraded:
    """Upgrade the XML scene ``root`` (its ``<scene>`` element) in place.

    As :func:`upgrade`, and: a texture's filter type that is absent or
    ``bilinear`` becomes the scene parameter ``parameter`` (``$filter_type``;
    a ``<default name="filter_type" value="ewa"/>``, ``filter_type`` being the
    value, is added when the scene declares none), so that the upgraded scene
    renders every filter with ``-D filter_type=...``; ``parameter=None``
    writes ``filter_type`` itself. A filter type that is already a parameter
    (``$name``) stays one, and its ``<default>`` becomes ``filter_type`` if it
    was ``bilinear``. Only the scene's own ``<integrator>`` elements are
    upgraded (a ``path`` nested in an ``aov`` is left to the ``aov``). An
    ``<include>`` is named in an :class:`UpgradeWarning`: its file is not
    upgraded. Returns the counts of what changed.
    """
    if root.tag != "scene":
        raise ValueError(f"upgrade_tree(): expected a <scene> element, got <{root.tag}>")
    _check_filter_type(filter_type, "upgrade_tree()")
    if parameter is not None and not re.fullmatch(r"[A-Za-z_]\w*", parameter):
        raise ValueError(f"upgrade_tree(): parameter '{parameter}' is not a parameter name")
    messages, textures, integrators = [], 0, 0
    referenced = set()  # parameters the upgraded textures' filter types use
    uses_parameter = False
    for e in root.iter():
        if e.tag == "include":
            messages.append(f"upgrade_tree(): <include filename=\"{e.get('filename')}\"/> "
                            "is not upgraded; upgrade that file too")
        if e.tag != "texture" or e.get("type") not in TEXTURE_TWINS:
            continue
        e.set("type", TEXTURE_TWINS[e.get("type")])
        textures += 1
        if filter_type is None:
            continue
        prop = next((p for p in e if p.get("name") == "filter_type"), None)
        value = prop.get("value", "") if prop is not None else "bilinear"
        if _PARAM_RE.search(value):
            referenced.update(_PARAM_RE.findall(value))
        elif value == "bilinear":
            if prop is None:
                prop = ET.Element("string", name="filter_type")
                prop.tail = e.text  # the texture's indentation
                e.insert(0, prop)
            prop.set("value", f"${parameter}" if parameter else filter_type)
            uses_parameter |= parameter is not None
    for e in root.findall("integrator"):
        plugin = e.get("type", "")
        if plugin in INTEGRATOR_TWINS:
            e.set("type", INTEGRATOR_TWINS[plugin])
            integrators += 1
        elif "$" in plugin:
            messages.append(f"upgrade_tree(): integrator type \"{plugin}\" is a parameter; "
                            f"it is not upgraded")
        elif plugin not in INTEGRATOR_TWINS.values():
            messages.append(f"upgrade_tree(): {_no_twin(plugin)}")
    defaults = [d for d in root if d.tag == "default"]
    for d in defaults:
        if d.get("name") in referenced and d.get("value") == "bilinear":
            d.set("value", filter_type)
    if uses_parameter and not any(d.get("name") == parameter for d in defaults):
        # After the last <default> (declared before use), indented as its neighbours.
        d = ET.Element("default", name=parameter, value=filter_type)
        d.tail = (defaults[-1].tail if defaults else root.text) or "\n"
        root.insert(list(root).index(defaults[-1]) + 1 if defaults else 0, d)
    _warn(messages, stacklevel=2)
    return Upgraded(textures, integrators)


def rebase_filenames(root: ET.Element, src_dir: os.PathLike,
                     dst_dir: Optional[os.PathLike] = None) -> None:
    """Rewrite the relative file names of an XML scene read from ``src_dir``
    so that they stay valid for a file in ``dst_dir`` (relative to it), or
    absolute when ``dst_dir`` is ``None`` (a scene loaded from a string).

    File names are ``<string name="filename">`` values and ``filename``
    attributes (``<include>``, ``<spectrum>``). A value that is one parameter
    (``$tex``) has its ``<default>`` rewritten instead; one that starts with
    another parameter is left as it is; absolute ones are kept.
    """
    src_dir = Path(src_dir).resolve()
    dst = Path(dst_dir).resolve() if dst_dir is not None else None

    def rebased(value: str) -> str:
        if not value or Path(value).is_absolute():
            return value
        # (a value with a parameter in it cannot be resolved: only its folder moves)
        target = src_dir / value if "$" in value else (src_dir / value).resolve()
        if dst is None or os.path.commonpath([src_dir, dst]) == src_dir.anchor:
            return str(target)  # nothing shared but the root (or drive): absolute
        folder = Path(os.path.relpath(src_dir, dst))
        return (folder / value if "$" in value else
                Path(os.path.relpath(target, dst))).as_posix()

    defaults = {d.get("name"): d for d in root if d.tag == "default"}
    done = set()
    for e in root.iter():
        if e.tag == "string" and e.get("name") == "filename":
            key = "value"
        elif e.get("filename") is not None:
            key = "filename"
        else:
            continue
        value = e.get(key)
        whole = _PARAM_RE.fullmatch(value or "")
        if whole:
            d = defaults.get(whole.group(1))
            if d is not None and d.get("name") not in done:
                d.set("value", rebased(d.get("value", "")))
                done.add(d.get("name"))
        elif not value.startswith("$"):
            e.set(key, rebased(value))


_PROLOG_ITEM = re.compile(r"\s*(<\?.*?\?>|<!--.*?-->|<!DOCTYPE[^>]*>)", re.S)


def _prolog(text: str) -> str:
    """The text before the root element: XML declaration, comments, doctype."""
    pos = 0
    while True:
        m = _PROLOG_ITEM.match(text, pos)
        if not m:
            return text[:pos]
        pos = m.end()


def upgrade_file(src: os.PathLike, dst: os.PathLike, filter_type: Optional[str] = "ewa",
                 parameter: Optional[str] = "filter_type") -> Upgraded:
    """Write the scene ``src`` upgraded (:func:`upgrade_tree`) to ``dst``.

    Comments and layout are kept; a comment after the file's own header says
    what was upgraded. Relative file names are rewritten to stay valid from
    ``dst``'s folder (:func:`rebase_filenames`). ``dst`` must differ from ``src``.
    """
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise ValueError(f"upgrade_file(): scene file not found: '{src}'")
    if dst.resolve() == src.resolve():
        raise ValueError(f"upgrade_file(): output '{dst}' is the input; write to another file")
    text = src.read_text(encoding="utf-8")
    try:
        root = ET.fromstring(text, parser=ET.XMLParser(
            target=ET.TreeBuilder(insert_comments=True)))
    except ET.ParseError as e:
        raise ValueError(f"upgrade_file(): '{src}' is not valid XML: {e}") from None
    if root.tag != "scene":
        raise ValueError(f"upgrade_file(): '{src}' is not a Mitsuba scene (root element "
                         f"<{root.tag}>, expected <scene>)")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UpgradeWarning)
        done = upgrade_tree(root, filter_type=filter_type, parameter=parameter)
    rebase_filenames(root, src.parent, dst.parent)
    prolog = _prolog(text).rstrip()
    note = (f"<!-- Upgraded from {src.name} by mi_ellipse.upgrade: {done.textures} "
            f"bitmap -> ellipse_bitmap, {done.integrators} path -> ellipse_path; file names "
            f"relative to this file. -->")
    body = ET.tostring(root, encoding="unicode")
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text((prolog + "\n" if prolog else "") + note + "\n" + body + "\n",
                   encoding="utf-8")
    for w in caught:  # re-issued from here, after the file is written
        warnings.warn(str(w.message).replace("upgrade_tree()", "upgrade_file()"),
                      UpgradeWarning, stacklevel=2)
    return done
