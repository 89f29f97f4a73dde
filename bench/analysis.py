"""Benchmark of the character analysis (issue 13, thesis 2.2): overlaps of real pose pairs.

Run: ``PYTHONPATH=src .venv/bin/python bench/analysis.py [--shared ../shared/data]``.  Prints
markdown rows: closed-form spheres, the demo character's template -> pose_k (shipped
landmarks, and without landmarks by principal axes + ICP), and the thesis' own scans
(Hellidropter1 -> 2, Rob T-pose -> frame 2), cleaned first with ``cleanup.clean_mesh`` when
they are not closed (cleanup time reported separately).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from estopmotion.analysis.overlap import measure_overlap as overlap  # noqa: E402
from estopmotion.errors import MeshError  # noqa: E402
from estopmotion.io import load_mesh  # noqa: E402
from estopmotion.mesh import Mesh  # noqa: E402
from estopmotion.validate import require  # noqa: E402


def closed(mesh: Mesh) -> tuple[Mesh, float, str]:
    try:
        require(mesh, closed=True, manifold=True)
        return mesh, 0.0, "closed as shipped"
    except MeshError as exc:
        from estopmotion.cleanup import CleanOptions, clean_mesh

        t = time.perf_counter()
        m, _ = clean_mesh(mesh, CleanOptions())
        return m, time.perf_counter() - t, f"cleaned ({exc.problem.split(';')[0][:60]}...)"


def row(label, r, extra=""):
    a = r.alignment
    print(f"| {label} | {a.method} ({a.start or '-'}) | {a.scale:.4f} | {a.rms:.4g} | {r.source_volume:.5g} | "
          f"{r.target_volume:.5g} | {r.intersection_volume:.5g} | **{r.overlap:.4f}** | {r.scale_class.value} | "
          f"{r.seconds:.2f} | {extra} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--analyse", action="store_true", help="only analyse() on the demo ground truth")
    args = ap.parse_args()
    if args.analyse:
        return
    print("| pair | alignment (start) | scale | rms | V source | V target | V intersection | overlap | class | s | note |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    demo = REPO / "src" / "estopmotion" / "data" / "demo"
    tpl = load_mesh(demo / "template.obj")
    for k in range(3):
        pose = load_mesh(demo / f"pose_{k}.obj")
        row(f"demo template -> pose_{k}", overlap(tpl, pose, demo / f"template_to_pose_{k}.landmarks.json"))
        row(f"demo template -> pose_{k}", overlap(tpl, pose), "no landmarks")
    for a, b in (("pose_1", "pose_0"), ("pose_0", "pose_2")):
        row(f"demo {a} -> {b}", overlap(load_mesh(demo / f"{a}.obj"), load_mesh(demo / f"{b}.obj")), "no landmarks")
    scans = Path(args.shared) / "thesis-scans"
    for a, b in (("Hellidropter1.obj", "Hellidropter2.obj"), ("Rob_Obj_TPose_LowRes.obj", "Rob_Obj_Frame2_LowRes.obj")):
        ma, ta, na = closed(load_mesh(scans / a))
        mb, tb, nb = closed(load_mesh(scans / b))
        note = f"{a}: {na}, {ta:.1f} s; {b}: {nb}, {tb:.1f} s; {ma.n_faces}/{mb.n_faces} faces"
        row(f"{a} -> {b}", overlap(ma, mb), note)
        row(f"{a} -> {b}", overlap(ma, mb, scale=False), note + "; rigid")


if __name__ == "__main__":
    main()


def demo_analysis() -> None:
    """analyse() on the demo's ground-truth poses (the template placed on each scan: one
    connectivity), parts body / tail (z < -0.35), alignment by principal axes + ICP."""
    import json

    from estopmotion.analysis import analyse

    demo = REPO / "src" / "estopmotion" / "data" / "demo"
    tpl = load_mesh(demo / "template.obj")
    gts = [tpl.with_vertices(np.load(demo / f"pose_{k}.gt.npy"), path=f"pose_{k}.gt") for k in range(3)]
    tail = np.flatnonzero(tpl.V[:, 2] < -0.35)
    body = np.setdiff1d(np.arange(tpl.n_vertices), tail)
    t = time.perf_counter()
    a = analyse(gts, parts={"body": body, "tail": tail}, name="blub")
    dt = time.perf_counter() - t
    d = a.to_dict()
    print(f"\nanalyse(demo ground-truth poses 0 -> 1 -> 2, parts body/tail): {dt:.2f} s")
    print("| transition | overlap (exact) | sampled | body overlap | tail overlap | body class | tail class |")
    print("|---|---|---|---|---|---|---|")
    for tr in a.transitions:
        m = {x.name: x for x in tr.motions}
        print(f"| {tr.source} -> {tr.target} | {tr.overlap.overlap:.4f} | {tr.sampled_overlap:.4f} | "
              f"{tr.part_overlaps[0]:.3f} | {tr.part_overlaps[1]:.3f} | {m['body'].animation_class.motion} "
              f"(rigid res {m['body'].rigid_residual:.3f}, affine res {m['body'].affine_residual:.3f}, stretches "
              f"{', '.join(f'{s:.3f}' for s in m['body'].stretches)}) | {m['tail'].animation_class.motion} "
              f"(net turn {m['tail'].net_bend_deg:.1f} deg, range {m['tail'].bend_deg:.1f}) |")
    print("parts:", json.dumps(d["parts"]))
    print("score:", json.dumps(d["score"]["scores"]), d["score"]["best_two"], d["score"]["category"],
          d["score"]["dominant_class"])
    for line in d["score"]["explanation"]:
        print("    ", line)


if __name__ == "__main__" and "--analyse" in sys.argv:
    demo_analysis()
