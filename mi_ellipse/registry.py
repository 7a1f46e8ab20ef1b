"""Registration and parameter parsing shared by the Python plugins.

A Python plugin class is bound to the Mitsuba variant that was active when
its ``class`` statement ran, so each plugin module defines its class inside a
function and registers, for the active variant, a class built once per
variant (see ``../shared/MITSUBA_NOTES.md``).
"""
import mitsuba as mi


def per_variant(define, register_with: str, name: str):
    """A ``register()`` function for plugin ``name``: builds the class with
    ``define()`` the first time a variant is seen and registers it with
    ``mi.<register_with>`` (``"register_texture"``, ``"register_integrator"``;
    looked up at call time, since ``mi``'s functions follow the active
    variant). Idempotent; returns the class."""
    classes = {}

    def register():
        variant = mi.variant()
        if variant not in classes:
            classes[variant] = define()
        cls = classes[variant]
        getattr(mi, register_with)(name, lambda props: cls(props))
        return cls

    register.__doc__ = f"Register ``{name}`` for the active variant (idempotent)."
    return register


def choice(props, key, default, legal, plugin):
    """String property ``key`` checked against ``legal``, failing at load with
    Mitsuba's wording (``Invalid wrap mode "x", must be one of: ...``)."""
    value = str(props.get(key, default))
    if value not in legal:
        options = ", ".join(f'"{v}"' for v in legal[:-1]) + f', or "{legal[-1]}"'
        raise ValueError(f'{plugin}: invalid {key} "{value}", must be one of: {options}!')
    return value
