"""Which textures of a scene need footprints, and on which shapes."""
from __future__ import annotations

import mitsuba as mi


def _scene_graph(root):
    """Parents of every object reachable from ``root`` through ``traverse()``.

    ``mi.traverse`` keeps one parent per object; a BSDF shared by several
    shapes needs all of them, so we walk the graph ourselves."""
    parents = {root: []}

    class Walk(mi.TraversalCallback):
        def __init__(self, node):
            mi.TraversalCallback.__init__(self)
            self.node = node

        def put(self, name, value, flags, cpptype=None):
            if isinstance(value, mi.Object):
                self.put_object(name, value, flags)

        def put_value(self, name, value, flags, cpptype=None):
            pass

        def put_object(self, name, obj, flags):
            if obj is None:
                return
            seen = obj in parents
            parents.setdefault(obj, []).append(self.node)
            if not seen:
                obj.traverse(Walk(obj))

    root.traverse(Walk(root))
    return parents


class _Held:
    """Attributes out of sight of Dr.Jit's loop-state traversal. The
    integrator is state of its own path loop, and Dr.Jit traverses its
    attributes (a dict, a JIT array) for JIT arrays; a plain Python object
    is passed through as it is."""

    def __init__(self, **objects):
        self.__dict__.update(objects)


def footprint_textures(scene):
    """The textures reachable from a shape's BSDF or emitter that need a pixel
    footprint (attribute ``needs_footprint``), each with the shapes using it.

    Returns a list of ``(texture, [shape, ...])``."""
    return _scene_textures(scene)[0]


def _scene_textures(scene):
    """(:func:`footprint_textures`, the textures that keep a pyramid built
    from ``data``, ``ellipse_bitmap``'s ``_rebuild_on_device``), from one
    walk of the scene graph."""
    parents = _scene_graph(scene)
    pyramids = [n for n in parents if hasattr(n, "_rebuild_on_device")]
    out = []
    for node in parents:
        if not getattr(node, "needs_footprint", False):
            continue
        shapes, todo, seen = [], [node], set()
        while todo:
            n = todo.pop()
            if n in seen:
                continue
            seen.add(n)
            if isinstance(n, mi.Shape):
                shapes.append(n)
            else:
                todo.extend(parents.get(n, []))
        if shapes:
            out.append((node, shapes))
    return out, pyramids


# ---------------------------------------------------------------------------
#                              Differential maths
# ---------------------------------------------------------------------------
