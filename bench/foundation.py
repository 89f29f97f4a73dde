"""Benchmark of the foundation (issue 2): mesh I/O, geometry kernels, metrics.

Run: ``.venv/bin/python bench/foundation.py [--max-level 7]`` (under a minute on a quiet
2-core machine).  Prints one markdown table: seconds per operation on icospheres of 20k, 82k
and 327k faces (subdivision levels 5, 6, 7), with per-corner UVs for the OBJ rows.  No data
files needed.

Accuracy is the tests' business; the ``hausdorff`` column of the last row is a sanity check:
the distance between a sphere and the same sphere scaled by 1.01 must be 0.01 (radius 1).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))


def timed(fn, repeat: int = 1):
    best = float("inf")
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    import trimesh

    from estopmotion import geometry as G
    from estopmotion import metrics as M
    from estopmotion.io import load_mesh, save_mesh
    from estopmotion.mesh import Mesh

    ap = argparse.ArgumentParser()
    ap.add_argument("--max-level", type=int, default=7)
    args = ap.parse_args()
    levels = [lv for lv in (5, 6, 7) if lv <= args.max_level]
    rows: dict[str, list[str]] = {}
    sizes = []
    tmp = Path(tempfile.mkdtemp())
    for lv in levels:
        s = trimesh.creation.icosphere(subdivisions=lv)
        V, F = np.asarray(s.vertices, float), np.asarray(s.faces, np.int64)
        sizes.append(f"{len(F) / 1000:.0f}k faces")
        mesh = Mesh(V, F, UV=V[:, :2] * 0.5 + 0.5, FUV=F)
        ops = {
            "save OBJ (v, vt, f v/vt)": lambda: save_mesh(mesh, tmp / f"s{lv}.obj"),
            "load OBJ": lambda: load_mesh(tmp / f"s{lv}.obj"),
            "save PLY (double)": lambda: save_mesh(mesh, tmp / f"s{lv}.ply"),
            "load PLY": lambda: load_mesh(tmp / f"s{lv}.ply"),
            "save GLB": lambda: save_mesh(mesh, tmp / f"s{lv}.glb"),
            "edge_topology": lambda: G.edge_topology(F),
            "vertex_normals": lambda: G.vertex_normals(V, F),
            "dihedral_angles": lambda: G.dihedral_angles(V, F),
            "nonmanifold_vertices": lambda: G.nonmanifold_vertices(F, len(V)),
            "gaussian_curvature (5.8)": lambda: G.gaussian_curvature(V, F),
            "cotangent_laplacian": lambda: G.cotangent_laplacian(V, F),
            "surface_tet_volumes (3.1)": lambda: G.surface_tet_volumes(V, F),
            "distortion_stats (3.6)": lambda: M.distortion_stats(V, 1.01 * V, F),
            "surface_distances (20k samples)": lambda: M.surface_distances(V, F, 1.01 * V, F),
        }
        for name, fn in ops.items():
            t, out = timed(fn)
            cell = f"{t:.3f}"
            if name.startswith("surface_distances"):
                cell += f" (h={out['hausdorff']:.4f})"
            rows.setdefault(name, []).append(cell)
    print("| operation | " + " | ".join(sizes) + " |")
    print("|---|" + "---|" * len(sizes))
    for name, cells in rows.items():
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("\nseconds, best of one run; timings on a shared machine are inflated by its load")


if __name__ == "__main__":
    main()
