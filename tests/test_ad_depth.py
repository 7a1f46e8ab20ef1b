"""The AD replay of ``ellipse_path`` at every depth, and its geometry terms.

``mi.render(scene, params, ...)`` differentiates by path replay: a primal
pass for the radiance each path still has to collect (skipped at max_depth
1), then the replay in reverse or forward mode. These tests check the
replay at max_depth 1, 2, 3 and 5 against central finite differences of
renders with the gradient pass's seed, and the primal pass's image against
``render()``'s.

Texels and BSDF values: every image is a polynomial in them (diffuse
sampling does not depend on the reflectance, Russian roulette is off, and
scaling an emitter's texels leaves its sampling by brightness as it is), so
the replay and the finite differences agree to float32 rounding.

Geometry: a receiver plane translated along its normal, filling the view,
nothing occluding anything that moves (interior motion only: no
silhouette moves; the replay, like Mitsuba's ``prb``, has no visibility
gradients). The replay holds emitter samples
and the next vertex of a BSDF sample fixed on their surfaces (area
measure, the terms ``dr.relative_grad(J)``), while a finite difference with
the same seed holds the BSDF-sampled directions fixed: the two agree per
sample only where no BSDF-sampled vertex follows the moving one, and in
expectation otherwise. Those checks compare against the expectation, with
bounds from the measured noise.
"""
import gc

import drjit as dr
import mitsuba as mi

import numpy as np
import pytest

from test_ellipse_path_ad import SEED, SEED_GRAD, T, _film, _loss, _texels, _weights

DEPTHS = (1, 2, 3, 5)
MODES = ("backward", "forward")
SPP = 4
FLOOR = "floor.bsdf.reflectance.data"      # ellipse_bitmap (trilinear) texels
WALL = "wall.bsdf.reflectance.value"       # a diffuse BSDF's value
LIGHT = "light.emitter.radiance.data"      # ellipse_bitmap (trilinear) emitter texels
KEYS = (FLOOR, WALL, LIGHT)


# ------------------------------------------------------------------ scenes
def _texture(filter_type, seed, repeat, gain=1.0):
    return {"type": "ellipse_bitmap", "filter_type": filter_type,
            "data": mi.TensorXf(gain * _texels(seed, (8, 8, 3))),
            "to_uv": T().scale([repeat, repeat, 1])}


def _box(depth, res=(16, 16)):
    """A textured floor, a back wall and a textured area light facing the
    camera and the floor, down and away from the wall: the camera sees the
    light (max_depth 1), the floor lit by it (2) and the wall, lit only by
    the floor (3; 5 for longer chains). Both textures filter with the
    footprint (``trilinear``: the replay traces differentials and forward
    mode runs evaluated; EWA lookups would double the replay kernels'
    compile time, and tests/test_ellipse_path_ad.py differentiates EWA).
    Russian roulette off: its decisions depend on the throughput, hence on
    the reflectances."""
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ellipse_path", "max_depth": depth, "rr_depth": 100},
        "sensor": {"type": "perspective", "fov": 55,
                   "to_world": T().look_at(origin=[0, 1.2, 3.2], target=[0, 0.6, 0],
                                           up=[0, 1, 0]),
                   "film": _film(res)},
        "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(1.5),
                  "bsdf": {"type": "diffuse", "reflectance": _texture("trilinear", 1, 4)}},
        "wall": {"type": "rectangle", "to_world": T().translate([0, 1.5, -1.5]).scale(1.5),
                 "bsdf": {"type": "diffuse",
                          "reflectance": {"type": "rgb", "value": [0.7, 0.6, 0.5]}}},
        "light": {"type": "rectangle",
                  "to_world": T().translate([0, 1.4, -0.6]).rotate([1, 0, 0], 45).scale(0.4),
                  "emitter": {"type": "area", "radiance": _texture("trilinear", 2, 2, 8.0)}}})


_CACHE = {}


def _scene(depth):
    """One scene alive at a time (every loaded scene's emitters take part in
    every scene's emitter dispatch), with its loss weights and the finite
    differences already rendered for it."""
    if _CACHE.get("depth") != depth:
        _CACHE.clear()
        scene = _box(depth)
        _CACHE.update(depth=depth, scene=scene, weights=_weights(scene), fd={})
    return _CACHE["scene"], _CACHE["weights"]


@pytest.fixture(autouse=True, scope="module")
def _release_scene():
    """The cached scene released after this file: a scene left alive keeps
    its emitters in every later scene's emitter dispatch, and a later
    dr.freeze recording (tests/test_freeze.py) then aborted the process."""
    yield
    _CACHE.clear()
    gc.collect()


def _directions(params, depth):
    """Random directions over the floor's texels and the wall's value. The
    light's texels: a random direction at max_depth 1 (no emitter sampling),
    else the texels themselves (their sampling by brightness stays as it
    is; a random direction would move the emitter samples)."""
    rng = np.random.default_rng(7)
    out = {}
    for key in KEYS:
        base = np.array(params[key])
        if key == LIGHT and depth > 1:
            out[key] = base.copy()
        else:
            out[key] = rng.normal(size=base.shape).astype(np.float32)
    return out


def _render_loss(scene, weights):
    with dr.suspend_grad():
        image = mi.render(scene, spp=SPP, seed=SEED_GRAD)
    return float(np.sum(np.array(image, np.float64) * np.array(weights)))


def _finite_difference(depth, key):
    """Central difference of the loss along the key's direction (cached).
    The image is linear in the light's texels (one emission a path): a
    step of 0.1 keeps float32 rounding of the loss small against a
    derivative that a random direction leaves small. Quadratic at most in
    the floor's texels and the wall's value (floor and wall alternate
    along a path, two of each at max_depth 5; a central difference is
    exact for a quadratic): 1e-2 keeps the reflectances positive."""
    eps = 0.1 if key == LIGHT else 1e-2
    scene, weights = _scene(depth)
    if key not in _CACHE["fd"]:
        params = mi.traverse(scene)
        d = _directions(params, depth)[key]
        base = np.array(params[key]).copy()
        kind = type(params[key])
        losses = []
        for s in (1.0, -1.0):
            params[key] = kind(base + s * eps * d)
            params.update()
            losses.append(_render_loss(scene, weights))
        params[key] = kind(base)
        params.update()
        _CACHE["fd"][key] = (losses[0] - losses[1]) / (2 * eps)
    return _CACHE["fd"][key]


def _untrack(params, keys):
    for key in keys:
        dr.disable_grad(params[key])
        params.set_dirty(key)
    params.update()


# ------------------------------------------------------------------ primal
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("depth", DEPTHS)
def test01_primal_pass_is_the_rendered_image(variant_llvm_ad_rgb, depth, mode):
    """The replay's primal pass (``primal_image=True``), with every checked
    parameter tracked, is render()'s image for the same seed at every
    depth (measured: bit-identical; bound 1e-6)."""
    scene, _ = _scene(depth)
    image = np.array(mi.render(scene, spp=SPP, seed=SEED))
    params = mi.traverse(scene)
    for key in KEYS:
        dr.enable_grad(params[key])
    params.update()
    ad_mode = dr.ADMode.Backward if mode == "backward" else dr.ADMode.Forward
    replayed = np.array(scene.integrator()._render_ad(scene, 0, SEED, SPP, ad_mode,
                                                      primal_image=True))
    _untrack(params, KEYS)
    assert image.max() > 1.0   # the light is in view
    assert np.abs(replayed - image).max() <= 1e-6


# ---------------------------------------------------------- texel gradients
@pytest.mark.parametrize("depth", DEPTHS)
def test02_reverse_mode_against_finite_differences(variant_llvm_ad_rgb, depth):
    """Directional derivatives of sum(weights * image) along the floor's
    texels, the wall's reflectance and the light's texels, each against a
    central difference (seed_grad; steps in _finite_difference). At
    max_depth 1 only the light is seen (the others' gradients must be
    exactly 0). Measured relative error <= 2.1e-5 at every depth; the bound
    is 1e-3. Skipping the primal pass at max_depth 2 replays the floor's
    and the wall's reflected light from a zero radiance: their gradients
    become 0 (an error of 1)."""
    scene, weights = _scene(depth)
    params = mi.traverse(scene)
    directions = _directions(params, depth)
    for key in KEYS:
        dr.enable_grad(params[key])
    params.update()
    image = mi.render(scene, params, spp=SPP, seed=SEED, seed_grad=SEED_GRAD)
    dr.backward(_loss(image, weights))
    ad = {key: float(np.sum(np.array(dr.grad(params[key])) * directions[key])) for key in KEYS}
    _untrack(params, KEYS)
    for key in KEYS:
        fd = _finite_difference(depth, key)
        if depth == 1 and key != LIGHT:
            assert fd == 0.0 and ad[key] == 0.0, key
        else:
            assert abs(fd) > 0.05, key
            assert ad[key] == pytest.approx(fd, rel=1e-3), key


@pytest.mark.parametrize("depth", DEPTHS)
def test03_forward_mode_against_finite_differences(variant_llvm_ad_rgb, depth):
    """The same parameters, their tangents set together: the tangent
    image's loss against the sum of the three central differences
    (measured relative error <= 5.4e-6; bound 1e-3; a primal pass skipped
    at max_depth 2 gives 5.2e-2). Forward mode with footprint textures
    runs in Dr.Jit's evaluated mode, a separate trace from reverse mode."""
    scene, weights = _scene(depth)
    params = mi.traverse(scene)
    directions = _directions(params, depth)
    for key in KEYS:
        dr.enable_grad(params[key])
        dr.set_grad(params[key], type(params[key])(directions[key]))
    params.update()
    for key in KEYS:
        dr.enqueue(dr.ADMode.Forward, params[key])
    dr.traverse(dr.ADMode.Forward, dr.ADFlag.ClearEdges)
    image = mi.render(scene, params, spp=SPP, seed=SEED, seed_grad=SEED_GRAD)
    ad = float(np.sum(np.array(dr.forward_to(image)) * np.array(weights)))
    _untrack(params, KEYS)
    fd = sum(_finite_difference(depth, key) for key in KEYS)
    assert abs(fd) > 0.05
    assert ad == pytest.approx(fd, rel=1e-3)


# ---------------------------------------------------------------- geometry
RECEIVER = "receiver.vertex_positions"
NORMAL = np.array([0.0, 1.0, 0.0], np.float32)   # the receiver's normal


def _receiver(x_range, half_z, **children):
    """A rectangle in the plane y = 0 facing +y, as a mesh (its
    ``vertex_positions`` are differentiable; a ``rectangle``'s are not
    parameters), uv along x and z. ``children``: ``bsdf`` / ``emitter``
    dicts."""
    props = mi.Properties()
    for name, d in children.items():
        props[name] = mi.load_dict(d)
    mesh = mi.Mesh("receiver", 4, 2, props, has_vertex_texcoords=True)
    (x0, x1), z = x_range, half_z
    p = mi.traverse(mesh)
    p["vertex_positions"] = mi.Float(np.array(
        [[x0, 0, -z], [x1, 0, -z], [x1, 0, z], [x0, 0, z]], np.float32).ravel())
    p["faces"] = mi.UInt32(np.array([0, 2, 1, 0, 3, 2], np.uint32))
    p["vertex_texcoords"] = mi.Float(np.array([0, 0, 1, 0, 1, 1, 0, 1], np.float32))
    p.update()
    return mesh


def _ramp():
    """8x8 texels linear in i (red) and j (green): bilinear interpolation
    is linear in uv between the outer texel centres, so the image is
    linear in the plane's offset and a finite difference is exact."""
    i = np.arange(8, dtype=np.float32) / 7.0
    data = np.empty((8, 8, 3), np.float32)
    data[..., 0] = 0.2 + 0.6 * i[None, :]
    data[..., 1] = 0.2 + 0.6 * i[:, None]
    data[..., 2] = 0.5
    return data


def _emissive_plane(res=(16, 16)):
    """An emissive plane with a bilinear ``ellipse_bitmap`` ramp, seen
    obliquely (max_depth 1; the uv under each pixel follow the plane
    along the camera ray). The view stays between the ramp's outer texel
    centres and inside the plane."""
    radiance = {"type": "ellipse_bitmap", "filter_type": "bilinear",
                "data": mi.TensorXf(_ramp())}
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ellipse_path", "max_depth": 1},
        "sensor": {"type": "perspective", "fov": 30,
                   "to_world": T().look_at(origin=[0, 2, 1], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": _film(res)},
        "receiver": _receiver((-3, 3), 3, emitter={"type": "area", "radiance": radiance})})


def _lit_receiver(res=(16, 16)):
    """A diffuse receiver lit by a small area light above it, out of view
    (max_depth 2: next-event estimation, and the light reached by BSDF
    sampling with its MIS weight)."""
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ellipse_path", "max_depth": 2},
        "sensor": {"type": "perspective", "fov": 20,
                   "to_world": T().look_at(origin=[0, 3, 0], target=[0, 0, 0], up=[0, 0, -1]),
                   "film": _film(res)},
        "receiver": _receiver((-3, 3), 3, bsdf={"type": "diffuse",
                                                "reflectance": {"type": "rgb", "value": 0.6}}),
        "light": {"type": "rectangle",
                  "to_world": T().translate([0.6, 1.0, 0]).rotate([1, 0, 0], 90).scale(0.15),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 20.0}}}})


def _indirect_receiver(res=(16, 16)):
    """The receiver lit only through a wall (max_depth 3): the light sits
    below the receiver's plane beyond its edge (x = 0.9), facing up and
    towards the wall (x = 1.8), so no point of the receiver's top side sees
    its front; nothing lies between the receiver and the wall or between
    the light and the wall, and the wall extends below the receiver's
    plane (its bottom edge is under every receiver point's horizon)."""
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ellipse_path", "max_depth": 3, "rr_depth": 100},
        "sensor": {"type": "perspective", "fov": 22,
                   "to_world": T().look_at(origin=[0.4, 2, 0], target=[0.4, 0, 0],
                                           up=[0, 0, -1]),
                   "film": _film(res)},
        "receiver": _receiver((-3, 0.9), 3, bsdf={"type": "diffuse",
                                                  "reflectance": {"type": "rgb", "value": 0.6}}),
        "wall": {"type": "rectangle",
                 "to_world": T().translate([1.8, 1.0, 0]).rotate([0, 1, 0], -90)
                                .scale([2.5, 1.5, 1]),
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.8}}},
        "light": {"type": "rectangle",
                  "to_world": T().translate([1.1, -0.6, 0]).rotate([0, 0, 1], -50)
                                 .rotate([1, 0, 0], -90).scale([0.25, 0.5, 1]),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 30.0}}}})


def _offset(params, base, t):
    """The receiver translated by t along its normal."""
    params[RECEIVER] = mi.Float(base) + mi.Float(np.tile(NORMAL, len(base) // 3)) * t
    params.update()


def _geometry_ad(scene, mode, spp, seed=SEED, seed_grad=SEED_GRAD):
    """d sum(image) / dt through the replay, t the receiver's offset."""
    params = mi.traverse(scene)
    base = np.array(params[RECEIVER]).copy()
    t = mi.Float(0.0)
    dr.enable_grad(t)
    if mode == "forward":
        dr.set_grad(t, 1.0)
    _offset(params, base, t)
    if mode == "forward":
        dr.enqueue(dr.ADMode.Forward, t)
        dr.traverse(dr.ADMode.Forward, dr.ADFlag.ClearEdges)
    image = mi.render(scene, params, spp=spp, seed=seed, seed_grad=seed_grad)
    if mode == "forward":
        ad = float(np.sum(np.array(dr.forward_to(image), np.float64)))
    else:
        dr.backward(dr.sum(image, axis=None))
        ad = float(dr.grad(t)[0])
    _offset(params, base, 0.0)
    return ad


def _geometry_fd(scene, spp, eps, seed=SEED_GRAD):
    """Central difference of sum(image) in the receiver's offset."""
    params = mi.traverse(scene)
    base = np.array(params[RECEIVER]).copy()
    sums = []
    for s in (1.0, -1.0):
        _offset(params, base, s * eps)
        with dr.suspend_grad():
            sums.append(float(np.sum(np.array(mi.render(scene, spp=spp, seed=seed), np.float64))))
    _offset(params, base, 0.0)
    return (sums[0] - sums[1]) / (2 * eps)


@pytest.mark.parametrize("mode", MODES)
def test04_moving_emissive_plane(variant_llvm_ad_rgb, mode):
    """max_depth 1: the uv under each pixel follow the plane along the
    fixed camera ray (si.p and si.uv attached to the vertex positions). The
    image is linear in the offset, so the central difference is exact:
    measured relative error 2e-6 in both modes; bound 1e-3 (uv that did
    not follow the plane would give a zero gradient)."""
    scene = _emissive_plane()
    ad = _geometry_ad(scene, mode, SPP)
    fd = _geometry_fd(scene, SPP, 1e-2)
    assert abs(fd) > 1.0
    assert ad == pytest.approx(fd, rel=1e-3)


@pytest.mark.parametrize("mode", MODES)
def test05_moving_receiver_direct_light(variant_llvm_ad_rgb, mode):
    """max_depth 2: the receiver moved towards a small light above it. The
    emitter sample stays fixed on the light, as in the finite difference
    with the same seed; the gradient comes from the direction to it (the
    receiver's cosine) and its Jacobian cos / distance^2. Only the light's
    MIS-weighted BSDF hits (fixed directions in the finite difference)
    differ per sample. Measured relative error 2.3e-4 here, |error| <= 9e-4
    over 8 seeds; bound 5e-3. Dropping the emitter sample's Jacobian gives
    -1.20 (the wrong sign), the direction to the emitter detached +0.21."""
    scene = _lit_receiver()
    ad = _geometry_ad(scene, mode, 16)
    fd = _geometry_fd(scene, 16, 1e-2)
    assert abs(fd) > 10.0
    assert ad == pytest.approx(fd, rel=5e-3)


def test06_moving_receiver_indirect_light(variant_llvm_ad_rgb):
    """max_depth 3: light reaches the receiver only through the wall, by
    the BSDF sample from the receiver; the replay holds its vertex on the
    wall fixed, the segment's Jacobian and the direction to the vertex
    carrying the change. The finite difference holds the sampled
    directions fixed instead: the two agree in expectation only (64 x 8192
    spp of the replay: -56.45 +- 0.10 against a finite difference of
    -56.437 +- 0.011 over 8 x 32768 spp). At 2048 spp: measured relative
    error 1.1e-2 here, mean -0.8e-2 and std 3.0e-2 (|error| <= 7.7e-2) over
    10 seeds; bound 0.2. Dropping the BSDF sample's Jacobian gives -0.43
    here (-0.45 +- 0.03 over 10 seeds), the direction to the next vertex
    detached +1.45."""
    scene = _indirect_receiver()
    ad = _geometry_ad(scene, "forward", 2048)
    fd = _geometry_fd(scene, 2048, 2e-2)
    assert abs(fd) > 10.0
    assert ad == pytest.approx(fd, rel=0.2)
