"""Benchmark of `estopmotion.cleanup.clean_mesh` on the raw and broken meshes of issue 7.

Prints a table: input, method (surface repair or volumetric rebuild), faces before -> after (target), seconds, Hausdorff both ways as a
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

CASES = [  # (input, face budget or None for the input's count, method)
    ("thesis-scans/Rob_Obj_TPose_LowRes.obj", 2000, "surface"),
    ("thesis-scans/Rob_Obj_Frame2_LowRes.obj", 2000, "surface"),
    ("thesis-scans/Rob_Obj_TPose_LowRes.obj", None, "surface"),
    ("thesis-scans/Rob_Obj_TPose_LowRes.obj", 2000, "volume"),
    ("thesis-scans/Rob_Obj_Frame2_LowRes.obj", 2000, "volume"),
    ("trimesh-models/bunny.ply", 5000, "surface"),
    ("common-3d-test-models/beetle.obj", 3000, "surface"),
    ("common-3d-test-models/beetle.obj", 3000, "volume"),
    ("common-3d-test-models/stanford-bunny.obj", 5000, "surface"),
    ("common-3d-test-models/stanford-bunny.obj", 10000, "surface"),
    ("odedstein-meshes/lionstatue/lionstatue.obj", 5000, "surface"),
    ("odedstein-meshes/lionstatue/lionstatue.obj", 10000, "surface"),
]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--faces", type=int, default=None)
    ap.add_argument("--only", default=None, help="run only inputs whose path contains this")
    args = ap.parse_args()
    if not DATA.exists():
        print(f"shared data not found at {DATA}", file=sys.stderr)
        return 1
    from estopmotion.cleanup import CleanOptions, clean_mesh
    from estopmotion.io import load_mesh

    hdr = f"{'input':<44}{'method':>8}{'faces in':>9}{'target':>8}{'out':>7}{'s':>7}{'in->clean %':>12}{'clean->in %':>12}{'genus':>6}{'self-int':>9}  sound"
    print(hdr)
    print("-" * len(hdr))
    for rel, faces, method in CASES:
        if args.only and args.only not in rel:
            continue
        faces = args.faces or faces
        mesh = load_mesh(DATA / rel)
        t = time.perf_counter()
        out, rep = clean_mesh(mesh, CleanOptions(faces=faces, method=method))
        sec = time.perf_counter() - t
        d = rep.diagnosis
        sound = not d["problems"] and d["components"] == 1
        hd = rep.hausdorff
        print(f"{rel:<44}{method:>8}{mesh.n_faces:>9}{rep.target_faces:>8}{out.n_faces:>7}{sec:>7.1f}"
              f"{100 * hd['kept_to_clean_rel']:>12.2f}{100 * hd['clean_to_input_rel']:>12.2f}"
              f"{str(d['genus']):>6}{rep.self_intersections:>9}  {'yes' if sound else 'NO: ' + '; '.join(d['problems'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
