"""mi_ellipse: elliptical projection texture filtering for Mitsuba 3.

After ``mi.set_variant(...)``, ``import mi_ellipse`` registers the plugins
``ellipse_bitmap`` (texture) and ``ellipse_path`` (integrator) for that variant;
call :func:`register` again after switching variants. :func:`upgrade` turns a
``mi.load_dict`` dictionary written for Mitsuba's ``bitmap``/``path`` into one
for ours (``mi_ellipse.upgrade.upgrade_file`` does it for XML files).
"""
import mitsuba as mi

from ._llvm import LLVMUnusableError, check_llvm
from .upgrade import upgrade

__version__ = "0.1.0"
__all__ = ["register", "upgrade", "LLVMUnusableError", "check_llvm"]

_registered = set()


def register(force: bool = False) -> str:
    """Register the mi_ellipse plugins for Mitsuba's active variant.

    Idempotent: a variant already registered is skipped unless ``force``.
    Returns the variant name. Raises :class:`LLVMUnusableError` with what to
    install when an ``llvm_*`` variant is active but Dr.Jit's LLVM is unusable.
    """
    variant = mi.variant()
    if variant is None:
        raise RuntimeError(
            "mi_ellipse.register(): no Mitsuba variant is set; call "
            "mi.set_variant('llvm_ad_rgb') (or another variant) first.")
    check_llvm(variant)
    if variant in _registered and not force:
        return variant
    # Plugin classes are bound to the variant active when their class
    # statement runs, so each plugin module builds its classes on demand.
    from .plugins import ellipse_bitmap, ellipse_path
    ellipse_bitmap.register()
    ellipse_path.register()
    _registered.add(variant)
    return variant


if mi.variant() is not None:
    register()
