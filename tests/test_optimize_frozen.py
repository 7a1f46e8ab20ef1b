"""examples/optimize_texture.py --frozen: the optimisation step under
``dr.freeze`` (render, loss, ``dr.backward``, Adam, ``params.update``) with
ellipse_bitmap + ellipse_path gives the texture the unfrozen loop gives."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "optimize_texture.py"

# (dr.freeze records in every test here: see conftest.no_gc.)
pytestmark = pytest.mark.usefixtures("no_gc")


@pytest.fixture
def example(variant_llvm_ad_rgb):
    spec = importlib.util.spec_from_file_location("optimize_texture", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("filter_type", ["ewa", "bilinear"])
def test01_frozen_step_matches_unfrozen(example, filter_type):
    truth, target = example.converged_target(32, 16)
    out = {}
    for frozen in (False, True):
        scene = example.load(filter_type, 32)
        out[frozen] = example.optimise(scene, truth, target, 5, 0.02, frozen=frozen)
        del scene
    (tex0, err0, loss0, _, rec0), (tex1, err1, loss1, _, rec1) = out[False], out[True]
    assert rec0 == 0 and 1 <= rec1 <= 3  # replays at the last iterations
    assert err1[-1] < err1[0]            # it optimises
    np.testing.assert_allclose(loss1, loss0, rtol=1e-5, atol=1e-7)
    assert np.max(np.abs(tex1 - tex0)) < 1e-5
