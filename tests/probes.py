"""Probe textures for the integrator tests: what a texture is handed
(``si.duv_dx``, uv, ...) returned as its value or recorded, so that a test
can compare it with the geometry it expects."""
import mitsuba as mi

_registered = set()


def register_probe(name, eval_fn, init=None, needs_footprint=True, **methods):
    """Register the texture plugin ``name`` for the active variant (once): an
    ``mi.Texture`` whose ``eval(si)`` is ``eval_fn(self, si)``, that asks
    for footprints (``needs_footprint``, also a property of the same name),
    and is 1 for ``eval_1``/``mean``. ``init(self, props)`` adds state,
    ``methods`` more methods (e.g. ``footprint_info``)."""
    if (name, mi.variant()) in _registered:
        return

    class Probe(mi.Texture):
        def __init__(self, props):
            mi.Texture.__init__(self, props)
            self.needs_footprint = props.get("needs_footprint", needs_footprint)
            self.k = mi.Float(1.0)
            if init is not None:
                init(self, props)

        def eval(self, si, active=True):
            return eval_fn(self, si)

        def eval_1(self, si, active=True):
            return mi.Float(1.0)

        def mean(self):
            return 1.0

        def is_spatially_varying(self):
            return True

        def traverse(self, cb):
            cb.put("k", self.k, mi.ParamFlags.NonDifferentiable)

        def parameters_changed(self, keys=[]):
            pass

    for key, fn in methods.items():
        setattr(Probe, key, fn)
    mi.register_texture(name, lambda props: Probe(props))
    _registered.add((name, mi.variant()))
