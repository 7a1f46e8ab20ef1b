"""Frozen renders (``dr.freeze``) with ``ellipse_bitmap`` and ``ellipse_path``.

The oracle is the same render unfrozen: a replay must give it to 1e-6, follow
texel data changed through ``mi.SceneParameters``, and take the same gradient
step as the unfrozen optimisation loop."""
import gc

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest


# (dr.freeze records in every test here: see conftest.no_gc.)
pytestmark = pytest.mark.usefixtures("no_gc")

def _scene(rfilter="box", n=3, spp=4):
    rng = np.random.default_rng(7)
    d = {"type": "scene",
         "integrator": {"type": "ellipse_path", "max_depth": 3},
         "sensor": {"type": "perspective", "fov": 50,
                    "to_world": mi.ScalarTransform4f().look_at(origin=[0, -4, 1.2],
                                                               target=[0, 0, 0], up=[0, 0, 1]),
                    "film": {"type": "hdrfilm", "width": 48, "height": 32,
                             "rfilter": rfilter if isinstance(rfilter, dict)
                             else {"type": rfilter}},
                    "sampler": {"type": "independent", "sample_count": spp}},
         "env": {"type": "constant"}}
    sizes = [(16, 16), (20, 9), (7, 30)]
    for i in range(n):
        w, h = sizes[i % len(sizes)]
        d[f"plane{i}"] = {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f().translate([2.0 * i - (n - 1), 0, 0]).scale(0.95),
            "bsdf": {"type": "diffuse", "reflectance": {
                "type": "ellipse_bitmap", "raw": True,
                "data": mi.TensorXf(rng.random((h, w, 3)).astype(np.float32))}}}
    gc.collect()  # (a collection inside a recording would free JIT memory there)
    return mi.load_dict(d)


def _frozen_render(spp=4):
    return dr.freeze(lambda scene, seed: mi.render(scene, spp=spp, seed=seed))


@pytest.mark.parametrize("rfilter", ["box", "gaussian"])
def test01_replay_equals_unfrozen(variant_llvm_ad_rgb, rfilter):
    scene = _scene(rfilter)
    # (A smooth film kernel's tables are uploaded by a first, unfrozen render.)
    mi.render(scene, spp=4, seed=0)
    f = _frozen_render()
    for seed in (1, 2, 3, 4):
        img = f(scene, mi.UInt32(seed))
        ref = mi.render(scene, spp=4, seed=seed)
        assert dr.max(dr.abs(img - ref)).array[0] <= 1e-6
        assert dr.mean(img, axis=None).array[0] > 0.05   # (the planes are in view)
    assert f.n_recordings <= 2     # replays, not a recording per call


def test02_texel_changes_reach_the_replay(variant_llvm_ad_rgb):
    scene = _scene()
    params = mi.traverse(scene)
    key = "plane1.bsdf.reflectance.data"
    mi.render(scene, spp=4, seed=0)
    f = _frozen_render()
    before = f(scene, mi.UInt32(5))
    f(scene, mi.UInt32(6))
    params[key] = mi.TensorXf(np.full((9, 20, 3), 0.9, np.float32))
    params.update()
    after = f(scene, mi.UInt32(5))
    ref = mi.render(scene, spp=4, seed=5)
    assert dr.max(dr.abs(after - ref)).array[0] <= 1e-6
    # The change is visible (the plane's pixels brightened).
    assert dr.max(dr.abs(after - before)).array[0] > 0.1


def _step_loop(scene, frozen, steps=3):
    params = mi.traverse(scene)
    key = "plane0.bsdf.reflectance.data"
    opt = mi.ad.Adam(lr=0.05)
    opt[key] = params[key]
    params.update(opt)
    target = mi.TensorXf(0.5)

    def step(scene, params, opt, seed):
        img = mi.render(scene, params, spp=2, seed=seed)
        loss = dr.mean(dr.square(img - target), axis=None)
        dr.backward(loss)
        opt.step()
        opt[key] = dr.clip(opt[key], 0.0, 1.0)
        params.update(opt)
        return loss

    run = dr.freeze(step) if frozen else step
    losses = [run(scene, params, opt, mi.UInt32(10 + i)) for i in range(steps)]
    return np.array(params[key].numpy()), [float(l.array[0]) for l in losses]


def test03_frozen_gradient_step(variant_llvm_ad_rgb):
    tex_ref, loss_ref = _step_loop(_scene(), frozen=False)
    tex, loss = _step_loop(_scene(), frozen=True)
    np.testing.assert_allclose(loss, loss_ref, rtol=1e-5)
    np.testing.assert_allclose(tex, tex_ref, atol=1e-5)
    assert np.abs(tex - tex_ref).max() <= 1e-5
    # The steps moved the texture (the gradient reached the frozen replay).
    start = np.array(mi.traverse(_scene())["plane0.bsdf.reflectance.data"].numpy())
    assert np.abs(tex - start).max() > 1e-3


def test04_unready_kernel_is_a_clear_error(variant_llvm_ad_rgb):
    # A gaussian of an unusual width: its kernel is built nowhere else.
    scene = _scene({"type": "gaussian", "stddev": 0.4321}, n=1)
    f = _frozen_render(spp=3)
    with pytest.raises(RuntimeError) as info:
        f(scene, mi.UInt32(1))
    # (Dr.Jit's recording error carries ours as its cause.)
    causes, e = [], info.value
    while e is not None:
        causes.append(str(e))
        e = e.__cause__ or e.__context__
    assert any("Render the scene once unfrozen" in c and "ellipse_path" in c for c in causes)
    mi.render(scene, spp=3, seed=1)
    gc.collect()
    g = _frozen_render(spp=3)
    img = g(scene, mi.UInt32(2))
    assert dr.max(dr.abs(img - mi.render(scene, spp=3, seed=2))).array[0] <= 1e-6
