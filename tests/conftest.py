"""Shared fixtures: Mitsuba variants (as Mitsuba's own test suite does).

``variant_scalar_rgb`` / ``variant_llvm_ad_rgb`` set the variant and register
the mi_ellipse plugins for it; ``variants_rgb`` runs a test in both.
``variant_scalar_spectral`` / ``variant_llvm_ad_spectral`` / ``variants_spectral``
do the same for the spectral variants, skipping where Mitsuba lacks them.
"""
import mitsuba as mi
import pytest

import mi_ellipse


def pytest_configure(config):
    config.addinivalue_line("markers", "stability: adversarial / numerical-stability suite")
    config.addinivalue_line("markers", "slow: takes more than a few seconds")


def _set(variant):
    mi.set_variant(variant)
    mi_ellipse.register()
    return variant


@pytest.fixture
def variant_scalar_rgb():
    return _set("scalar_rgb")


@pytest.fixture
def variant_llvm_ad_rgb():
    return _set("llvm_ad_rgb")


@pytest.fixture(params=["scalar_rgb", "llvm_ad_rgb"])
def variants_rgb(request):
    return _set(request.param)


def _set_if_built(variant):
    if variant not in mi.variants():
        pytest.skip(f"this Mitsuba build has no {variant} variant")
    return _set(variant)


@pytest.fixture
def variant_scalar_spectral():
    return _set_if_built("scalar_spectral")


@pytest.fixture
def variant_llvm_ad_spectral():
    return _set_if_built("llvm_ad_spectral")


@pytest.fixture(params=["scalar_spectral", "llvm_ad_spectral"])
def variants_spectral(request):
    return _set_if_built(request.param)


@pytest.fixture(autouse=True)
def _collect_garbage():
    """Collect reference cycles after every test. Observed: after the
    stability suite's film-kernel tests (test26, test27), test_upgrade's
    scenes with an ellipse_bitmap nested in a bumpmap crashed (SIGSEGV in
    Mitsuba's BumpMap::eval_pdf during the BSDF dispatch of a later render)
    when Python's cycle collector ran at its own moment; with the collector
    disabled, or run here between tests, they pass. Suspected: a collection
    clearing a Python texture that a C++ plugin still holds (not root-caused)."""
    yield
    import gc
    gc.collect()


@pytest.fixture
def no_gc():
    """Python's cyclic garbage collector off for the test, after one
    collection: a collection while dr.freeze records would free JIT
    variables inside the recording, which aborts the process (seen once the
    suite had grown to leave cycles behind)."""
    import gc
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
