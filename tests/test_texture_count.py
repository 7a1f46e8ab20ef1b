"""``mi-ellipse bench --texture-count`` (mi_ellipse.bench.texture_count): the
sweep's plumbing on tiny films, and that frozen renders equal unfrozen ones.
No timing thresholds: the numbers depend on the machine."""
import json

import pytest

from mi_ellipse.bench.cli import main
from mi_ellipse.bench import texture_count as tc

TINY = tc.Plan(counts=(1, 2), runs=1, width=32, height=24, spp=4, films=("box", "gaussian"))


def test01_tiny_sweep_writes_tables_and_frozen_matches(variant_llvm_ad_rgb, tmp_path):
    result = tc.run_texture_count(tmp_path, TINY, progress=False, command="test")
    data = json.loads((tmp_path / "texture_count.json").read_text())
    assert data["plan"]["counts"] == [1, 2] and data["machine"]["variant"] == "llvm_ad_rgb"
    assert {"cpu", "cores", "mitsuba", "drjit"} <= set(data["machine"])
    keys = [(r["film"], r["n"], r["setup"]) for r in data["records"]]
    assert keys == [(f, n, s) for f in TINY.films for n in TINY.counts for s in tc.SETUPS]
    for r in data["records"]:
        assert r["frozen"]["error"] is None, r["frozen"]["error"]
        # Frozen image = unfrozen image of the same seed, for every frozen call.
        assert r["frozen"]["max_abs_diff"] <= 1e-6
        # auto_opaque: the second call re-records once the seed literal changed.
        assert 1 <= r["frozen"]["recordings"] <= 2
        assert len(r["frozen"]["replay_ms"]["all"]) == TINY.runs
        assert r["first"]["kernels"] >= 1 and r["first"]["total_ms"] > 0
        for q in ("trace_ms", "execution_ms", "total_ms"):
            assert len(r["unfrozen"][q]["all"]) == TINY.runs
    summary = data["summary"]
    assert [(r["film"], r["n"]) for r in summary["ratios"]] == [
        (f, n) for f in TINY.films for n in TINY.counts]
    assert all(v > 0 for r in summary["ratios"] for q, v in r.items() if q.endswith("_ms"))
    assert [(r["film"], r["setup"]) for r in summary["per_texture"]] == [
        (f, s) for f in TINY.films for s in tc.SETUPS]
    md = (tmp_path / "texture_count.md").read_text()
    assert md.startswith("# Render time against the number of textures: 32x24")
    assert "AMD" in md or data["machine"]["cpu"] in md
    assert md.count("\n| box | ") == 4 + 2 + 2 and "(t(2) - t(1)) / 1" in md
    assert result["records"] == data["records"]


def test02_scene_dict_sizes_and_setups(variant_llvm_ad_rgb):
    d = tc.scene_dict(7, "ellipse", "gaussian", 16, 12)
    rects = sorted(k for k in d if k.startswith("rect"))
    assert len(rects) == 7
    shapes = [tuple(d[k]["bsdf"]["reflectance"]["data"].shape[:2][::-1]) for k in rects]
    assert shapes == [tc.SIZES[i % 5] for i in range(7)]
    assert d["integrator"]["type"] == "ellipse_path"
    assert "filter_type" not in d["rect000"]["bsdf"]["reflectance"]  # our defaults
    ref = tc.scene_dict(1, "bitmap")
    assert ref["rect000"]["bsdf"]["reflectance"]["filter_type"] == "bilinear"
    with pytest.raises(ValueError, match="must be one of: box, gaussian"):
        tc.scene_dict(1, "bitmap", "tent")


@pytest.mark.parametrize("argv, message", [
    (["bench", "--texture-count", "--scene", "scenes/plane.xml", "--out", "x"],
     "leave out --scene"),
    (["bench", "--texture-count", "--variant", "scalar_rgb", "--out", "x"], "JIT variant"),
    (["bench", "--film", "box", "--out", "x"], "--film applies to --texture-count"),
    (["bench", "--texture-count", "--film", "tent", "--out", "x"], "invalid choice"),
])
def test03_cli_errors(capsys, argv, message):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err
