"""Metrics, reference kernels and bookkeeping against hand-computed values."""
import math

import numpy as np
import pytest

from mi_ellipse.bench.compare import hardest_window
from mi_ellipse.images import linear_to_srgb
from mi_ellipse.metrics import equal_error, flip, loglog_interp, pareto_front, rmse
from mi_ellipse.bench.reference import (box_downsample, gaussian_downsample, gaussian_kernel,
                                  gaussian_name, _parse_gaussian)


# ------------------------------------------------------------------ RMSE
def test01_rmse_hand_computed():
    test = np.zeros((1, 2, 3))
    ref = np.array([[[3.0, 3.0, 3.0], [4.0, 4.0, 4.0]]])
    # mean of three 9s and three 16s is 12.5
    assert rmse(test, ref) == pytest.approx(math.sqrt(12.5), rel=1e-12)
    assert rmse(ref, ref) == 0.0
    assert rmse(test, ref, mask=np.array([[False, True]])) == pytest.approx(4.0)


def test02_rmse_errors():
    with pytest.raises(ValueError, match="shapes differ"):
        rmse(np.zeros((2, 2, 3)), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="selects no pixel"):
        rmse(np.zeros((1, 2, 3)), np.ones((1, 2, 3)), mask=np.zeros((1, 2), bool))
    with pytest.raises(ValueError, match="mask shape"):
        rmse(np.zeros((1, 2, 3)), np.ones((1, 2, 3)), mask=np.zeros((2, 2), bool))


# ------------------------------------------------------------------ FLIP
def test03_flip_bounds_and_order():
    rng = np.random.default_rng(1)
    ref = rng.uniform(0.05, 0.9, (48, 48, 3))
    assert flip(ref, ref) == 0.0
    black, white = np.zeros((32, 32, 3)), np.ones((32, 32, 3))
    assert 0.9 < flip(black, white) <= 1.0          # the largest difference there is
    small = flip(np.clip(ref + 0.01 * rng.standard_normal(ref.shape), 0, 1), ref)
    large = flip(np.clip(ref + 0.1 * rng.standard_normal(ref.shape), 0, 1), ref)
    assert 0.0 < small < large < 1.0
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        flip(np.zeros((4, 4)), np.zeros((4, 4)))


def test04_srgb_transfer():
    x = np.array([0.0, 0.0031308, 0.5, 1.0, 2.0, -1.0])
    expect = [0.0, 12.92 * 0.0031308, 1.055 * 0.5 ** (1 / 2.4) - 0.055, 1.0, 1.0, 0.0]
    assert np.allclose(linear_to_srgb(x), expect, atol=1e-12)


# ------------------------------------------------------------------ Pareto
def test05_pareto_front_hand_computed():
    seconds = [1, 2, 3, 4, 2]
    errors = [5, 3, 4, 1, 3]
    # (3 s, 4) is beaten by (2 s, 3); of the two (2 s, 3) the first is kept.
    assert pareto_front(seconds, errors) == [0, 1, 3]
    assert pareto_front([], []) == []
    assert pareto_front([1.0], [1.0]) == [0]
    with pytest.raises(ValueError):
        pareto_front([1, 2], [1])


def test06_loglog_interp():
    assert loglog_interp(10, [1, 100], [1, 0.01]) == pytest.approx(0.1)
    assert loglog_interp(1000, [1, 100], [1, 0.01]) == pytest.approx(0.001)  # extended
    assert loglog_interp(2, [1, 4, 16], [3, 12, 48]) == pytest.approx(6)
    with pytest.raises(ValueError, match="increase"):
        loglog_interp(2, [4, 1], [1, 2])


def test07_equal_error():
    spp = [1, 4, 16, 64]
    errors = [0.4 / math.sqrt(s) for s in spp]          # Monte Carlo: 1/sqrt(spp)
    seconds = [0.01 * s for s in spp]                   # linear in spp
    m = equal_error(0.4 / math.sqrt(32), spp, errors, seconds)
    assert m["status"] == "interpolated" and m["bracket"] == (16, 64)
    assert m["spp"] == pytest.approx(32)
    assert m["seconds"] == pytest.approx(0.32)
    assert equal_error(0.5, spp, errors, seconds)["status"] == "below"
    far = equal_error(0.01, spp, errors, seconds)
    assert far["status"] == "beyond" and far["spp"] == 64 and far["seconds"] == 0.64


# ------------------------------------------------------------------ reference kernels
def test08_box_downsample():
    sup = np.arange(16, dtype=float).reshape(4, 4, 1)
    out = box_downsample(sup, 2)
    assert out.shape == (2, 2, 1)
    assert out[0, 0, 0] == (0 + 1 + 4 + 5) / 4
    assert out[1, 1, 0] == (10 + 11 + 14 + 15) / 4
    with pytest.raises(ValueError, match="multiple"):
        box_downsample(np.zeros((5, 4, 1)), 2)


def test09_gaussian_kernel_k2_is_the_box():
    # k = 2, radius 0.5: sub-pixel centres at ±0.25 px lie inside (d² = 0.125 <
    # 0.25), those at 0.75 px outside, so the kernel is the pixel's 4 sub-pixels
    # with weight exp(-2·0.125/0.25) - exp(-2) = e^-1 - e^-2 each.
    kern, q0 = gaussian_kernel(2, 0.5, 2.0)
    assert q0 == -1 and kern.shape == (4, 4)
    inner = math.exp(-1) - math.exp(-2)
    expect = np.zeros((4, 4))
    expect[1:3, 1:3] = inner
    assert np.allclose(kern, expect)
    rng = np.random.default_rng(3)
    sup = rng.uniform(size=(6, 8, 3))
    assert np.allclose(gaussian_downsample(sup, 2, 0.5, 2.0), box_downsample(sup, 2), atol=1e-6)


def test10_gaussian_downsample_impulse_hand_computed():
    # k = 1, radius 1.5, alpha 2: the 3x3 neighbourhood with weights
    # w(d²) = exp(-2 d²/2.25) - exp(-2) at d² = 0 (centre), 1 (edges), 2 (corners).
    w = lambda d2: math.exp(-2 * d2 / 2.25) - math.exp(-2)
    total = w(0) + 4 * w(1) + 4 * w(2)
    img = np.zeros((5, 5, 1))
    img[2, 2] = 1.0
    out = gaussian_downsample(img, 1, 1.5, 2.0)[..., 0]
    assert out[2, 2] == pytest.approx(w(0) / total, rel=1e-5)
    assert out[2, 3] == pytest.approx(w(1) / total, rel=1e-5)
    assert out[3, 3] == pytest.approx(w(2) / total, rel=1e-5)
    assert out[0, 0] == 0.0
    # A corner pixel sees only its 4 in-film neighbours: normalised by those.
    corner = np.zeros((5, 5, 1))
    corner[0, 0] = 1.0
    c = gaussian_downsample(corner, 1, 1.5, 2.0)[0, 0, 0]
    assert c == pytest.approx(w(0) / (w(0) + 2 * w(1) + w(2)), rel=1e-5)


def test11_gaussian_downsample_constant_and_names():
    sup = np.full((24, 32, 3), 0.25)
    for k, r in [(1, 0.8), (4, 0.5), (8, 0.9)]:
        h, w = 24 // k, 32 // k
        out = gaussian_downsample(sup[:h * k, :w * k], k, r, 2.0)
        assert np.allclose(out, 0.25, atol=1e-6)
    assert _parse_gaussian(gaussian_name(0.7, 2.0)) == (0.7, 2.0)
    with pytest.raises(ValueError):
        gaussian_kernel(4, 0.0, 2.0)


def test12_hardest_window():
    err2 = np.zeros((10, 12))
    err2[6:8, 3:5] = 1.0
    assert hardest_window(err2, 2, 2) == (3, 6, 2, 2)
    assert hardest_window(err2, 20, 20) == (0, 0, 12, 10)  # clamped to the image
