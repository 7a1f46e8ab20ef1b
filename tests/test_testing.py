"""mi_ellipse.testing: image-diff assertions against images that differ by known amounts."""
import re

import mitsuba as mi
import numpy as np
import pytest

from mi_ellipse.metrics import flip
from mi_ellipse.testing import as_image, assert_images_close, images_close  # noqa: F401

H, W = 12, 16


@pytest.fixture
def pair():
    """A reference with values in [0, 0.5] on a 1/64 grid and the same image
    + 0.25 everywhere: every difference is exactly 0.25, so RMSE = 0.25 exactly."""
    rng = np.random.default_rng(3)
    ref = rng.integers(0, 33, (H, W, 3)) / 64.0
    return ref + 0.25, ref


def test01_rmse_bound_met_and_missed(pair):
    actual, ref = pair
    assert assert_images_close(actual, ref, rmse=0.25) == {"rmse": 0.25}  # just met
    with pytest.raises(AssertionError) as e:
        assert_images_close(actual, ref, rmse=0.2499)  # just missed
    msg = str(e.value)
    assert "RMSE 0.25 exceeds the bound 0.2499 by 0.0001" in msg
    assert "(0.0%)" in msg and f"{W}x{H}" in msg and f"{H * W} pixel(s)" in msg
    assert assert_images_close(ref, ref, rmse=0) == {"rmse": 0.0}


def test02_flip_bound_met_and_missed(pair):
    actual, ref = pair
    f = flip(actual, ref)
    assert 0.05 < f < 1
    got = assert_images_close(actual, ref, flip=f * (1 + 1e-6))
    assert got["flip"] == pytest.approx(f, rel=1e-5)
    with pytest.raises(AssertionError, match=r"FLIP [0-9.]+ exceeds the bound") as e:
        assert_images_close(actual, ref, flip=f * 0.99, rmse=1.0)
    # Each bound gets its verdict: RMSE met, FLIP missed by about 1%.
    assert "RMSE 0.25 is within the bound 1" in str(e.value)
    assert re.search(r"by [0-9.e-]+ \(1\.0%\)", str(e.value))
    assert assert_images_close(ref, ref, flip=0.0) == {"flip": 0.0}


def test03_mask_selects_the_pixels(pair):
    _, ref = pair
    actual = ref.copy()
    actual[5, 7] += 0.5  # one bad pixel: RMSE over all = 0.5 / sqrt(H W)
    mask = np.ones((H, W), bool)
    mask[5, 7] = False
    assert assert_images_close(actual, ref, rmse=0, mask=mask) == {"rmse": 0.0}
    expected = 0.5 / np.sqrt(H * W)
    assert assert_images_close(actual, ref, rmse=expected * (1 + 1e-9))["rmse"] == \
        pytest.approx(expected, rel=1e-12)
    with pytest.raises(AssertionError, match=f"RMSE {expected:.6g} exceeds"):
        assert_images_close(actual, ref, rmse=expected * 0.999)
    with pytest.raises(ValueError, match=r"mask has shape \(16, 12\)"):
        assert_images_close(actual, ref, rmse=1, mask=mask.T)
    with pytest.raises(ValueError, match="selects no pixel"):
        assert_images_close(actual, ref, rmse=1, mask=np.zeros((H, W), bool))


def test04_shape_mismatch(pair):
    actual, ref = pair
    with pytest.raises(AssertionError, match=r"shapes differ: actual \(12, 16, 3\), "
                                             r"reference \(12, 15, 3\)"):
        assert_images_close(actual, ref[:, :15], rmse=1)
    with pytest.raises(AssertionError, match=r"actual \(12, 16, 3\), reference \(12, 16, 4\)"):
        assert_images_close(actual, np.dstack([ref, ref[..., :1]]), rmse=1)
    with pytest.raises(ValueError, match=r"shape \(H, W\) or \(H, W, C\), got \(2, 12, 16, 3\)"):
        assert_images_close(np.stack([actual, actual]), ref, rmse=1)


@pytest.mark.parametrize("bad, kind", [(np.nan, "1 NaN, 0 inf"), (np.inf, "0 NaN, 1 inf")])
@pytest.mark.parametrize("where", ["actual", "reference"])
def test05_nan_is_a_clear_error(pair, bad, kind, where):
    actual, ref = (a.copy() for a in pair)
    (actual if where == "actual" else ref)[4, 9, 2] = bad
    with pytest.raises(AssertionError) as e:
        assert_images_close(actual, ref, rmse=10, flip=1)
    assert (f"{where} has 1 non-finite value(s) ({kind}), the first at pixel (x=9, y=4), "
            "channel 2") in str(e.value)


def test06_bad_arguments(pair):
    actual, ref = pair
    with pytest.raises(ValueError, match="no bound given"):
        assert_images_close(actual, ref)
    with pytest.raises(ValueError, match="rmse=-0.1 must be finite and >= 0"):
        assert_images_close(actual, ref, rmse=-0.1)
    with pytest.raises(TypeError, match="reference must be a numpy array, an mi.Bitmap"):
        assert_images_close(actual, ref.tolist(), rmse=1)
    with pytest.raises(ValueError, match="actual file not found"):
        assert_images_close("/nonexistent/x.exr", ref, rmse=1)


def test07_inputs_of_every_kind(pair, tmp_path, variant_llvm_ad_rgb):
    """Bitmap, TensorXf, EXR and PNG paths give the same linear values."""
    actual, ref = pair
    ref32 = ref.astype(np.float32)
    exr = tmp_path / "ref.exr"
    mi.Bitmap(ref32, mi.Bitmap.PixelFormat.RGB).write(str(exr))
    for image in (mi.Bitmap(ref32, mi.Bitmap.PixelFormat.RGB), mi.TensorXf(ref32), exr, str(exr)):
        assert np.array_equal(as_image(image), ref32.astype(np.float64))
        assert assert_images_close(image, ref, rmse=0) == {"rmse": 0.0}
    # An 8-bit sRGB PNG is decoded to linear values (to 8-bit precision).
    png = tmp_path / "ref.png"
    srgb = np.round(255 * np.where(ref <= 0.0031308, 12.92 * ref,
                                   1.055 * ref ** (1 / 2.4) - 0.055)).astype(np.uint8)
    mi.Bitmap(srgb, mi.Bitmap.PixelFormat.RGB).write(str(png))
    assert np.abs(as_image(png) - ref).max() < 4e-3
    assert_images_close(png, ref, rmse=2e-3)
    # One channel: (H, W) arrays are one-channel images; FLIP sees them as grey.
    assert assert_images_close(ref[..., 0], ref[..., 0], rmse=0, flip=0) == {"rmse": 0.0,
                                                                            "flip": 0.0}


def test08_failure_writes_the_pictures(pair, tmp_path):
    actual, ref = pair
    mask = np.ones((H, W), bool)
    mask[0] = False
    with pytest.raises(AssertionError) as e:
        assert_images_close(actual, ref, rmse=0.1, mask=mask, out_dir=tmp_path / "out",
                            name="plane")
    names = {"plane_side_by_side.png", "plane_error.png", "plane_flip.png",
             "plane_actual.exr", "plane_reference.exr"}
    assert {p.name for p in (tmp_path / "out").iterdir()} == names
    for n in names:
        assert str(tmp_path / "out" / n) in str(e.value)
    assert np.array_equal(as_image(tmp_path / "out" / "plane_actual.exr"),
                          actual.astype(np.float32))
    # Nothing is written when the images pass.
    assert_images_close(actual, ref, rmse=0.3, out_dir=tmp_path / "pass")
    assert not (tmp_path / "pass").exists()


def test09_fixture_writes_into_tmp_path(pair, images_close, tmp_path):
    actual, ref = pair
    assert images_close(actual, ref, rmse=0.25) == {"rmse": 0.25}
    with pytest.raises(AssertionError, match=re.escape(str(tmp_path / "image_error.png"))):
        images_close(actual, ref, flip=0.01)
    assert (tmp_path / "image_side_by_side.png").stat().st_size > 0
