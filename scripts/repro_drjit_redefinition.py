"""Reproducer of a Dr.Jit 1.5.0 abort seen while writing tests/test_ad_depth.py
(not part of ``make test``: it kills the process).

    .venv/bin/python scripts/repro_drjit_redefinition.py [FLOOR_FILTER LIGHT_FILTER]

The scene of tests/test_ad_depth.py (llvm_ad_rgb) with a ``trilinear``
ellipse_bitmap on the floor and an ``ewa`` one on the area light (the
defaults), rendered with ``ellipse_path`` in reverse and then forward mode at
max_depth 1, 2, 3 in one process, aborts with
``jit_llvm_compile(): parsing failed ... invalid redefinition of function
'func_...'``: one kernel holds the same ``Emitter::pdf_direction()`` callable
twice (with ``dr.JitFlag.MergeFunctions`` off it aborts sooner, on
``func_000...03``). ewa/ewa, trilinear/trilinear and ewa/trilinear did not
abort, nor reverse-only or forward-only runs; the textures' lookup reuse
switched off changed nothing. tests/test_ad_depth.py uses trilinear for both.
It prints "no abort" where the bug is gone."""
import sys
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

mi.set_variant("llvm_ad_rgb")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
import mi_ellipse  # noqa: E402

mi_ellipse.register()
import test_ad_depth as t  # noqa: E402

floor_filter, light_filter = (sys.argv[1:3] + ["trilinear", "ewa"][len(sys.argv[1:3]):])
plain = t._texture
t._texture = lambda ft, seed, *a, **k: plain(floor_filter if seed == 1 else light_filter,
                                             seed, *a, **k)
for depth in (1, 2, 3):
    scene = t._box(depth)
    params = mi.traverse(scene)
    for mode in ("backward", "forward"):
        for k in t.KEYS:
            dr.enable_grad(params[k])
            if mode == "forward":
                dr.set_grad(params[k], type(params[k])(np.ones_like(np.array(params[k]))))
        params.update()
        if mode == "forward":
            for k in t.KEYS:
                dr.enqueue(dr.ADMode.Forward, params[k])
            dr.traverse(dr.ADMode.Forward, dr.ADFlag.ClearEdges)
        img = mi.render(scene, params, spp=4, seed=3, seed_grad=9)
        if mode == "backward":
            dr.backward(dr.sum(img, axis=None))
        else:
            dr.eval(dr.forward_to(img))
        for k in t.KEYS:
            dr.disable_grad(params[k])
            params.set_dirty(k)
        params.update()
        print(f"max_depth {depth}, {mode}: ok", flush=True)
    del scene, params
print("no abort")
