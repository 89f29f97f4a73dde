"""Benchmark of `estopmotion.cleanup.clean_mesh` on the raw and broken meshes of issue 7.

Prints a table: input, faces before -> after (target), seconds, Hausdorff both ways as a
percentage of the kept part's bounding-box diagonal (input kept part -> clean; clean ->
input off the hole fills), genus, self-intersecting faces left, and whether the result is
closed, 2-manifold, outward and single-component.  Inputs are read from <repo>/../shared/data.

    .venv/bin/python bench/cleanup.py [--faces N]   # N overrides every row's budget
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

CASES = [
    ("thesis-scans/Rob_Obj_TPose_LowRes.obj", 2000),
    ("thesis-scans/Rob_Obj_Frame2_LowRes.obj", 2000),
    ("thesis-scans/Rob_Obj_TPose_LowRes.obj", None),
    ("trimesh-models/bunny.ply", 5000),
    ("common-3d-test-models/beetle.obj", 3000),
    ("common-3d-test-models/stanford-bunny.obj", 5000),
    ("common-3d-test-models/stanford-bunny.obj", 10000),
    ("odedstein-meshes/lionstatue/lionstatue.obj", 5000),
    ("odedstein-meshes/lionstatue/lionstatue.obj", 10000),
]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--faces", type=int, default=None)
    args = ap.parse_args()
    if not DATA.exists():
        print(f"shared data not found at {DATA}", file=sys.stderr)
        return 1
    from estopmotion.cleanup import CleanOptions, clean_mesh
    from estopmotion.mesh import load_mesh

    hdr = f"{'input':<44}{'faces in':>9}{'target':>8}{'out':>7}{'s':>7}{'in->clean %':>12}{'clean->in %':>12}{'genus':>6}{'self-int':>9}  sound"
    print(hdr)
    print("-" * len(hdr))
    for rel, faces in CASES:
        faces = args.faces or faces
        mesh = load_mesh(DATA / rel)
        t = time.perf_counter()
        out, rep = clean_mesh(mesh, CleanOptions(faces=faces))
        sec = time.perf_counter() - t
        d = rep.diagnosis
        sound = not d["problems"] and d["components"] == 1
        hd = rep.hausdorff
        print(f"{rel:<44}{mesh.n_faces:>9}{rep.target_faces:>8}{out.n_faces:>7}{sec:>7.1f}"
              f"{100 * hd['kept_to_clean_rel']:>12.2f}{100 * hd['clean_to_input_rel']:>12.2f}"
              f"{str(d['genus']):>6}{rep.self_intersections:>9}  {'yes' if sound else 'NO: ' + '; '.join(d['problems'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
