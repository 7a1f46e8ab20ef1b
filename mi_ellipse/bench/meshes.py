"""Meshes for the scenes: a coarse, faceted cylinder with interpolated uv.

    python -m mi_ellipse.bench.meshes        # rewrites scenes/meshes/cylinder24.obj

The cylinder (axis z, radius 1, z in [0, 1]) has ``facets`` flat sides; its
vertex uv are the cylindrical projection at the vertices (u = angle / 2 pi,
v = z), so inside a facet the interpolated uv differ from the true projection
of the hit point, and their screen Jacobian (from the facet's plane) jumps
from facet to facet. ``ellipse_bitmap``'s ``projection="cylinder"`` computes
both analytically instead: the scene ``scenes/cylinder.xml`` compares them.
"""
from __future__ import annotations

import math
from pathlib import Path


def cylinder_obj(facets: int = 24) -> str:
    """Wavefront OBJ text of the open faceted cylinder (seam vertices doubled)."""
    lines = [f"# faceted cylinder, {facets} facets, written by mi_ellipse.bench.meshes"]
    for z in (0.0, 1.0):
        for j in range(facets + 1):  # j = facets duplicates j = 0 with u = 1
            # Start at angle pi, the projection's seam (u = 0 there).
            a = math.pi + 2 * math.pi * j / facets
            lines.append(f"v {math.cos(a):.7f} {math.sin(a):.7f} {z:.1f}")
    for z in (0.0, 1.0):
        for j in range(facets + 1):
            # u as the cylinder projection, 1/2 + atan2(y, x) / 2 pi, growing
            # by 1/facets per facet from the seam at angle pi.
            lines.append(f"vt {j / facets:.7f} {z:.1f}")
    n = facets + 1
    for j in range(facets):
        a, b, c, d = j + 1, j + 2, n + j + 2, n + j + 1  # OBJ indices are 1-based
        lines.append(f"f {a}/{a} {b}/{b} {c}/{c}")
        lines.append(f"f {a}/{a} {c}/{c} {d}/{d}")
    return "\n".join(lines) + "\n"


def write_cylinder(path: Path, facets: int = 24) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(cylinder_obj(facets))
    return path


if __name__ == "__main__":
    out = Path(__file__).resolve().parents[2] / "scenes" / "meshes" / "cylinder24.obj"
    print(write_cylinder(out))
