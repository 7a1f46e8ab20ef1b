"""ellipse_path's ``rough`` modes against a numpy version of the documented
camera approximation.

After a rough bounce the differentials are lost; ``rough="camera"`` gives
textures pbrt-v4's approximation: the footprint the point would have if the
camera saw it directly. Oracle: the ray from the camera to the point, its
direction turned by the camera's per-pixel direction change (one pixel of
the image plane at distance 1, along the two directions perpendicular to
the ray), intersected with the hit's tangent plane; the uv change of that
position change by least squares on dp_du, dp_dv. Compared as the footprint
J J^T (invariant to which two perpendicular directions are taken).

``rec_probe`` is an emissive texture that records, per call, the partials it
sees and the geometry (scalar_rgb: Python runs per sample). The camera has
a 5x5 film cropped to its corner pixel and renders pixel centres, so every
path starts on the same ray, off the optical axis (where the per-pixel
direction change per unit direction differs from the image plane's); the
emitter is out of the camera's view, so every footprint it sees comes after
one bounce on the floor."""
import math

import mitsuba as mi
import numpy as np
import pytest

import mi_ellipse
from probes import register_probe

FOV = 40.0
NEAR = 1e-4
FILM = 5  # pixels across; only the corner pixel (FILM - 1, FILM - 1) is rendered
CAM_O = np.array([0.0, -4.0, 3.0])
TARGET = np.array([0.0, 0.0, 0.0])
_instances = []  # every probe loaded (its calls are read after a render)


def _record(self, si):
    self.calls.append([list(map(float, v)) for v in (
        si.p, si.n, si.dp_du, si.dp_dv, si.duv_dx, si.duv_dy)] + [float(si.t)])
    return mi.Color3f(1.0)


def _start_recording(self, props):
    self.calls = []
    _instances.append(self)


def _register_probe():
    register_probe("rec_probe", _record, init=_start_recording, needs_footprint=False)


@pytest.fixture
def scalar_probe(variant_scalar_rgb):
    _register_probe()


def _scene(rough, floor_bsdf, spp, **integrator):
    T = mi.ScalarTransform4f
    bsdf = ({"type": "roughconductor", "material": "none", "alpha": 0.15}
            if floor_bsdf == "glossy" else {"type": "diffuse", "reflectance": 0.5})
    return mi.load_dict({
        "type": "scene",
        "integrator": dict(type="ellipse_path", rough=rough, max_depth=2, differentials="on",
                           jitter=False, **integrator),
        "sensor": {"type": "perspective", "fov": FOV, "near_clip": NEAR,
                   "to_world": T().look_at(origin=CAM_O.tolist(), target=TARGET.tolist(),
                                           up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": spp},
                   "film": {"type": "hdrfilm", "width": FILM, "height": FILM,
                            "crop_offset_x": FILM - 1, "crop_offset_y": FILM - 1,
                            "crop_width": 1, "crop_height": 1, "rfilter": {"type": "box"}}},
        "floor": {"type": "rectangle", "to_world": T().scale(10), "bsdf": bsdf},
        # Facing down, above the floor, behind and above the camera's view.
        "light": {"type": "rectangle",
                  "to_world": T().translate([0, 2.5, 3.5]).rotate([1, 0, 0], 180).scale(4),
                  "emitter": {"type": "area", "radiance": {"type": "rec_probe"}}},
    })


def _records(scene, spp, seed=3):
    """(every probe call, the calls at traced hits) of one render."""
    tex = _instances[-1]  # the scene's probe: the last one loaded
    tex.calls.clear()
    mi.render(scene, spp=spp, seed=seed)
    # Emitter samples of next-event estimation are built from a position
    # sample, with t = 0; traced hits have t > 0.
    hits = [r for r in tex.calls if math.isfinite(r[6]) and r[6] > 0]
    return tex.calls, hits


def camera_footprint(p, n, dp_du, dp_dv, scale=1.0):
    """The oracle's J J^T (2x2) at hit ``p``. One pixel moves the camera
    ray on the image plane at distance 1 by 2 tan(fov/2) / FILM; per unit
    direction that is cos(theta) times less for the pixel's ray at theta
    from the axis (the corner pixel's centre is 0.8 of the half-width out in
    x and in y)."""
    axis = (TARGET - CAM_O) / np.linalg.norm(TARGET - CAM_O)
    cam_o = CAM_O + NEAR * axis  # rays start at near_clip (its tilt: < 1e-5 here)
    half = math.tan(math.radians(FOV) / 2.0)
    off = (2.0 * (FILM - 0.5) / FILM - 1.0) * half
    cos_theta = 1.0 / math.sqrt(1.0 + 2.0 * off * off)
    step = 2.0 * half / FILM * cos_theta * scale
    v = p - cam_o
    dist = np.linalg.norm(v)
    d = v / dist
    e1 = np.cross(d, axis)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    B = np.column_stack([dp_du, dp_dv])
    J = []
    for e in (e1, e2):
        # d/ds of the plane hit of cam_o + t (d + s e), times one pixel's s
        dp = dist * e - d * dist * np.dot(n, e) / np.dot(n, d)
        J.append(np.linalg.lstsq(B, dp * step, rcond=None)[0])
    J = np.column_stack(J)
    return J @ J.T


@pytest.mark.parametrize("rough,floor,exponent", [
    ("camera", "diffuse", 0.0), ("camera", "glossy", 0.0), ("glossy", "glossy", 0.0),
    ("camera", "diffuse", 0.5)])
def test01_rough_footprints_are_the_camera_approximation(scalar_probe, rough, floor, exponent):
    """Every footprint seen after the rough floor bounce equals the oracle's
    (relative 1e-3 on J J^T), times spp^-spp_exponent. Doubled camera
    partials (4x J J^T) or a missing spp factor fail."""
    spp = 64
    scene = _scene(rough, floor, spp, spp_exponent=exponent)
    rec, hits = _records(scene, spp)
    assert len(hits) > 10, len(hits)
    scale = spp ** -exponent
    for p, n, dp_du, dp_dv, dx, dy, t in hits:
        J = np.column_stack([dx, dy])
        got = J @ J.T
        want = camera_footprint(np.array(p), np.array(n), np.array(dp_du), np.array(dp_dv), scale)
        np.testing.assert_allclose(got, want, rtol=1e-3, atol=1e-3 * np.abs(want).max())


@pytest.mark.parametrize("rough,floor", [("none", "glossy"), ("none", "diffuse"),
                                         ("glossy", "diffuse")])
def test02_no_footprint_where_documented(scalar_probe, rough, floor):
    """``none``: zero partials after any rough bounce; ``glossy``: zero
    once a diffuse bounce happened (textures fall back to bilinear)."""
    spp = 32
    rec, hits = _records(_scene(rough, floor, spp), spp)
    assert len(hits) > 5, len(hits)
    for r in rec:
        assert r[4] == [0.0, 0.0] and r[5] == [0.0, 0.0], r
