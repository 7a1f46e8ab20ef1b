"""Shared fixtures: Mitsuba variants (as Mitsuba's own test suite does).

``variant_scalar_rgb`` / ``variant_llvm_ad_rgb`` set the variant and register
the mi_ellipse plugins for it; ``variants_rgb`` runs a test in both.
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
