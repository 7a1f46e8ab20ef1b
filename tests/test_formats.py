"""Storage formats and load errors: ``ellipse_bitmap`` as Mitsuba 3.9.1's ``bitmap``.

``bitmap`` resolves ``format`` per image (``auto``: 8-bit sources stay 8-bit
and are decoded per lookup, any 2-byte channel, 16-bit PNG included, becomes
float16, the rest the variant's floats; spectral variants always store the
variant's floats) and rounds the texels to it; ``ellipse_bitmap`` must store
the same values. Both are evaluated at texel centres and at random uv with
``nearest`` and ``bilinear``, where the two lookups must agree to 5e-7.
"""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

W, H = 7, 5                  # odd and not square: rows and columns are not swapped
WAVELENGTHS = (420.0, 510.0, 580.0, 650.0)
TOL = 5e-7
KINDS = ("uint8_png", "uint16_png", "half_exr", "float_exr")
CHANNELS = {1: "Y", 2: "YA", 3: "RGB", 4: "RGBA"}


@pytest.fixture(params=["variant_scalar_rgb", "variant_llvm_ad_rgb", "variant_scalar_spectral"])
def any_variant(request):
    return request.getfixturevalue(request.param)


def _pixels(kind, channels, seed):
    base = np.random.default_rng(seed).random((H, W, channels))
    if kind == "uint8_png":
        return (base * 255).round().astype(np.uint8)
    if kind == "uint16_png":
        return (base * 65535).round().astype(np.uint16)
    # Floats in [0, 0.99]: bitmap warns about values above 1.
    return (base * 0.99).astype(np.float16 if kind == "half_exr" else np.float32)


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    """One file per storage kind and pixel format, written with mi.Bitmap."""
    mi.set_variant("scalar_rgb")
    folder = tmp_path_factory.mktemp("formats")
    paths = {}
    for i, kind in enumerate(KINDS):
        for channels, name in CHANNELS.items():
            path = folder / f"{kind}_{name}.{'png' if kind.endswith('png') else 'exr'}"
            mi.Bitmap(_pixels(kind, channels, 10 * i + channels),
                      getattr(mi.Bitmap.PixelFormat, name)).write(str(path))
            paths[kind, channels] = str(path)
    return paths


def _uv():
    centres = [[(i + 0.5) / W, (j + 0.5) / H] for j in range(H) for i in range(W)]
    between = np.random.default_rng(7).uniform(-0.3, 1.3, (9, 2))  # wraps around too
    return np.concatenate([centres, between]).astype(np.float32)


def _evaluate(tex, method, uv):
    """``tex.<method>`` at every uv, (N, k) float64; in spectral variants at
    WAVELENGTHS."""
    fn = getattr(tex, method)
    if dr.is_jit_v(mi.Float):
        si = dr.zeros(mi.SurfaceInteraction3f, uv.shape[0])
        si.uv = mi.Point2f(uv[:, 0], uv[:, 1])
        if mi.is_spectral:
            si.wavelengths = type(si.wavelengths)(*WAVELENGTHS)
        out = np.array(fn(si), dtype=np.float64)
        return out.T if out.ndim == 2 else out[:, None]
    rows = []
    for u, v in uv:
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.uv = mi.Point2f(float(u), float(v))
        if mi.is_spectral:
            si.wavelengths = type(si.wavelengths)(*WAVELENGTHS)
        rows.append(np.atleast_1d(np.array(fn(si), dtype=np.float64)))
    return np.array(rows)


def _methods(channels, raw):
    """The queries bitmap answers for this texture in the active variant."""
    if mi.is_spectral and channels >= 3:
        # raw=false stores spectral coefficients (spectra only); raw=true RGB
        # cannot give a spectrum.
        return ["eval_3", "eval_1"] if raw else ["eval"]
    return ["eval", "eval_1"] + (["eval_3"] if channels >= 3 else [])


def _assert_like_bitmap(props, channels, raw, filter_types=("nearest", "bilinear")):
    uv = _uv()
    for ft in filter_types:
        ref = mi.load_dict({"type": "bitmap", "filter_type": ft, **props()})
        ours = mi.load_dict({"type": "ellipse_bitmap", "filter_type": ft, **props()})
        assert list(ours.resolution()) == list(ref.resolution())
        for method in _methods(channels, raw):
            a, b = _evaluate(ref, method, uv), _evaluate(ours, method, uv)
            err = np.abs(a - b).max()
            assert err <= TOL, (ft, method, err)


@pytest.mark.parametrize("raw", [False, True])
@pytest.mark.parametrize("channels", list(CHANNELS), ids=list(CHANNELS.values()))
@pytest.mark.parametrize("kind", KINDS)
def test01_default_format_stores_what_bitmap_stores(any_variant, images, kind, channels, raw):
    """format left at auto, every file kind and pixel format, raw or not."""
    _assert_like_bitmap(lambda: {"filename": images[kind, channels], "raw": raw}, channels, raw)


def test02_16bit_png_is_kept_as_half(variants_rgb, images):
    """bitmap stores a 16-bit PNG's 2-byte channels as float16 under auto (the
    bytes per channel decide, not the float type), so a uint16 value is
    rounded to half after sRGB decoding: ours holds the same values, which
    differ from the float32 decoding (by up to 1.8e-4 on this image)."""
    path = images["uint16_png", 3]
    assert mi.Bitmap(path).component_format() == mi.Struct.Type.UInt16
    ref = mi.load_dict({"type": "bitmap", "filename": path})
    assert ref.class_name() == "BitmapTextureImpl[float16]"
    ours = mi.load_dict({"type": "ellipse_bitmap", "filename": path, "filter_type": "nearest"})
    as_float = mi.load_dict({"type": "bitmap", "filename": path, "format": "variant",
                             "filter_type": "nearest"})
    uv = _uv()[:W * H]
    assert np.abs(_evaluate(ours, "eval_3", uv) - _evaluate(ref, "eval_3", uv)).max() <= TOL
    assert np.abs(_evaluate(ours, "eval_3", uv) - _evaluate(as_float, "eval_3", uv)).max() > 1e-5


@pytest.mark.parametrize("fmt", ["variant", "float16", "uint8", "fp16"])
@pytest.mark.parametrize("kind", KINDS)
def test03_explicit_format_stores_what_bitmap_stores(variants_rgb, images, kind, fmt):
    """Each format on each kind, Y and RGB, raw or not (uint8 of a float EXR
    quantises the linear values; of a 16-bit PNG its sRGB-encoded ones).
    ``fp16`` is bitmap's older spelling of float16."""
    for channels in (1, 3):
        for raw in (False, True):
            _assert_like_bitmap(lambda: {"filename": images[kind, channels], "raw": raw,
                                         "format": fmt}, channels, raw, ("bilinear",))


@pytest.mark.parametrize("fmt", ["variant", "float16"])
def test04_spectral_explicit_format(variant_scalar_spectral, images, fmt):
    """Spectral variants, format given: with float16, bitmap stores the sRGB
    model's coefficients of the half texels in half precision too."""
    for kind in ("uint8_png", "float_exr"):
        _assert_like_bitmap(lambda: {"filename": images[kind, 3], "format": fmt}, 3, False,
                            ("bilinear",))


def test05_bitmap_object_source(variants_rgb, images):
    """A mi.Bitmap passed as ``bitmap`` resolves its format as a file does
    (a fresh object per texture: raw=true changes the object's gamma flag)."""
    for kind in KINDS:
        for raw in (False, True):
            _assert_like_bitmap(lambda: {"bitmap": mi.Bitmap(images[kind, 3]), "raw": raw},
                                3, raw, ("bilinear",))


def test06_data_tensor_ignores_format(variants_rgb):
    """bitmap keeps a ``data`` tensor in the variant's floats whatever
    ``format`` says."""
    data = np.random.default_rng(3).random((H, W, 3)).astype(np.float32)
    for fmt in ("auto", "float16", "uint8"):
        _assert_like_bitmap(lambda: {"data": mi.TensorXf(data), "raw": True, "format": fmt},
                            3, True, ("bilinear",))


def _message(err):
    return str(err.value).strip().splitlines()[-1]


def test07_uint8_rejected_in_spectral_variants(variants_spectral, images):
    """bitmap's error and wording, after our prefix, naming the legal values."""
    props = {"filename": images["uint8_png", 3], "format": "uint8"}
    with pytest.raises(RuntimeError) as ref:
        mi.load_dict({"type": "bitmap", **props})
    theirs = str(ref.value).split("[BitmapTexture] ")[-1].strip()
    assert theirs == ('format="uint8" is not supported in spectral variants (8-bit storage '
                      'cannot hold spectral upsampling coefficients).')
    for source in (props, {"data": mi.TensorXf(np.zeros((2, 2, 1), np.float32)),
                           "format": "uint8"}):
        with pytest.raises(RuntimeError) as ours:     # load_dict's wrapper of the ValueError
            mi.load_dict({"type": "ellipse_bitmap", **source})
        msg = _message(ours)
        assert msg.startswith("ValueError: ellipse_bitmap: " + theirs), msg
        assert "parameter 'format' must be one of: \"auto\", \"variant\", or \"float16\"" in msg


def test08_uint8_accepted_in_rgb_variants(variants_rgb, images):
    mi.load_dict({"type": "ellipse_bitmap", "filename": images["uint8_png", 3],
                  "format": "uint8"})


@pytest.mark.parametrize("relative", [False, True])
def test09_missing_file_reported_as_mitsuba_does(variants_rgb, tmp_path, relative):
    """bitmap reports its FileStream's error: the resolved path, then "I/O
    error while attempting to open file: No such file or directory". Ours
    says the same after naming the parameter, as a ValueError."""
    name = "no_such_texture.png" if relative else str(tmp_path / "no_such_texture.png")
    with pytest.raises(RuntimeError) as ref:
        mi.load_dict({"type": "bitmap", "filename": name})
    theirs = str(ref.value).split("[FileStream] ")[-1].strip()
    assert theirs.endswith("I/O error while attempting to open file: No such file or directory")
    assert theirs.startswith(f'"{name}"')
    with pytest.raises(RuntimeError) as ours:
        mi.load_dict({"type": "ellipse_bitmap", "filename": name})
    assert _message(ours) == f"ValueError: ellipse_bitmap: parameter 'filename': {theirs}"
