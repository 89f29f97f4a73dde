"""Benchmark of the character analysis (issue 13, thesis 2.2): overlaps of real pose pairs.

Run: ``PYTHONPATH=src .venv/bin/python bench/analysis.py [--shared ../shared/data]``;
``--classes [--thesis-landmarks DIR]``: the animation classes of real pairs (Hellidropter with
the thesis prototype's landmarks, see bench/register.py; pcow; the horse gallop).  Prints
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
    ap.add_argument("--classes", action="store_true", help="only the animation classes of real pairs")
    ap.add_argument("--thesis-landmarks", default=None, help="folder with the thesis prototype's landmark logs")
    args = ap.parse_args()
    if args.analyse or args.classes:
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


def _fan_closed(F: np.ndarray) -> np.ndarray:
    """Close every boundary loop by a fan from its first vertex (no new vertex, so the same
    faces fit every pose of a shared-connectivity sequence)."""
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]).tolist()
    key = {tuple(e) for e in E}
    nxt = {a: b for a, b in E if (b, a) not in key}
    loops, seen = [], set()
    for a in list(nxt):
        if a in seen:
            continue
        loop, b = [a], nxt[a]
        seen.add(a)
        while b != a:
            loop.append(b)
            seen.add(b)
            b = nxt[b]
        loops.append(loop[::-1])
    new = [[lp[0], lp[i + 1], lp[i]] for lp in loops for i in range(1, len(lp) - 1)]
    return np.vstack([F, np.asarray(new, dtype=np.int64)]) if new else F


def carried(a_path: Path, b_path: Path) -> tuple[Mesh, Mesh]:
    """Pose A cleaned (closed 2-manifold, its own connectivity); its vertices carried to pose B by
    their (face, barycentric) point on A -- both poses in the cleaned connectivity, as a
    registration would give them, with exact correspondence."""
    from estopmotion.cleanup import CleanOptions, clean_mesh
    from estopmotion.closest import SurfaceIndex

    A, B = load_mesh(a_path), load_mesh(b_path)
    C, _ = clean_mesh(A, CleanOptions())
    cp = SurfaceIndex(A.V, A.F).query(C.V)
    VB = np.einsum("ij,ijk->ik", cp.barycentric, B.V[A.F[cp.faces]])
    return Mesh(C.V, C.F, path=str(a_path)), Mesh(VB, C.F, path=str(b_path))


def _motion_rows(label: str, a, dt: float) -> None:
    for tr in a.transitions:
        for m in tr.motions:
            vol = "-" if m.volume_ratio is None else f"{m.volume_ratio:.3f}"
            print(f"| {label} | {m.name} ({a.volume_ratios[[k for k, n in a.part_names.items() if n == m.name][0]]:.2f})"
                  f" | {tr.overlap.overlap:.3f} {tr.overlap.scale_class.value} | {m.rigid_residual:.3f} | "
                  f"{m.affine_residual:.3f} | {m.rotation_deg:.1f} | {m.scale:.3f} | {vol} / {m.area_ratio:.3f} | "
                  f"{', '.join(f'{x:.3f}' for x in m.stretches)} | {m.bend_deg:.0f} ({m.net_bend_deg:.0f}) | "
                  f"**{m.animation_class.motion}** (rigid tol. {m.tolerances['rigid']:.3g}, bend tol. "
                  f"{m.tolerances['bend']:.3g}, axis share {m.bend_axis_share:.2f}) | {dt:.1f} |")
    if a.score is not None:
        s = a.score
        print(f"|  | score U/N/E/I {' / '.join(f'{v:.3g}' for v in s.row())} -> {s.best_two[0].value} + "
              f"{s.best_two[1].value}, {s.category or 'no category'}, dominant {s.dominant.motion if s.dominant else '-'} "
              "| | | | | | | | | | |")


def class_evidence(shared: Path, thesis_landmarks: str | None) -> None:
    """Animation classes measured on real pairs (issue 13): Hellidropter parts, pcow, horse gallop."""
    from estopmotion.analysis import analyse
    from estopmotion.landmarks import LandmarkPairs
    from estopmotion.register import register_meshes

    print("| pair | part (volume share) | overlap | rigid res. | affine res. | rotation deg | scale | volume / area "
          "ratio | stretches | bend range (net) deg | class | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    sc = shared / "thesis-scans"
    A, B = load_mesh(sc / "Hellidropter1.obj"), load_mesh(sc / "Hellidropter2.obj")
    if thesis_landmarks:  # the thesis prototype's 23 pairs (see bench/register.py); not in this repository
        d = Path(thesis_landmarks)
        on_b = np.loadtxt(d / "landmarks_template.txt", dtype=np.int64).ravel()
        on_a = np.loadtxt(d / "landmarks_target.txt", dtype=np.int64).ravel()
        lp, how = LandmarkPairs(on_a, B.V[on_b], on_b, None), "thesis' 23 landmarks"
    else:
        from estopmotion.closest import SurfaceIndex
        from estopmotion.landmarks import farthest_point_sample

        li = farthest_point_sample(A.V, 10, 0)
        lp = LandmarkPairs(li, SurfaceIndex(B.V, B.F).query(A.V[li]).points, np.full(10, -1), None)
        how = "10 stand-in landmarks"
    from estopmotion.analysis.motion import sampling_resolution
    from estopmotion.segment import segment_motion

    R, res = register_meshes(A, B, lp)
    prop = np.flatnonzero(A.V[:, 1] >= 1.0)  # the rotor above the mast (plane y = 1.0 of Hellidropter1)
    body = np.setdiff1d(np.arange(A.n_vertices), prop)
    seg = segment_motion(A.V, R.V, A.F)  # is the plane the propeller the motion finds?
    best = max(range(seg.count), key=lambda k: np.isin(np.flatnonzero(seg.labels == k), prop).sum())
    got = np.flatnonzero(seg.labels == best)
    print(f"<!-- motion segmentation: {seg.count} parts; the propeller's: {len(got)} vertices, "
          f"{np.isin(got, prop).mean():.2f} of them above y = 1, {np.isin(prop, got).mean():.2f} of those -->")
    noise = sampling_resolution(B.V, B.F)  # H1 is the template itself (exact), H2 a coarse scan
    for label, nz in (("exact-correspondence tolerances", None), (f"noise {noise:.4f} (H2's resolution)", [0, noise])):
        t = time.perf_counter()
        a = analyse([A, R.with_vertices(R.V, path="H1 registered onto H2")], parts={"propeller": prop, "body": body},
                    noise=nz)
        _motion_rows(f"Hellidropter1 -> registered onto 2 ({how}, Hausdorff {res.hausdorff:.3f}), {label}", a,
                     time.perf_counter() - t)
    cr = shared / "cragl-hyperspectral-skinning"
    P, Q = load_mesh(cr / "pcow/1.obj"), load_mesh(cr / "pcow/50.obj")
    t = time.perf_counter()
    a = analyse([P, Q])
    _motion_rows("pcow 1 -> 50 (shared connectivity)", a, time.perf_counter() - t)
    H0, H1 = carried(cr / "horse-gallop/0001.obj", cr / "horse-gallop/0009.obj")
    t = time.perf_counter()
    a = analyse([H0, H1])
    _motion_rows(f"horse gallop 1 -> 9 (cleaned, {H0.n_faces} faces, carried)", a, time.perf_counter() - t)


if __name__ == "__main__" and "--analyse" in sys.argv:
    demo_analysis()
if __name__ == "__main__" and "--classes" in sys.argv:
    i = sys.argv.index("--thesis-landmarks") if "--thesis-landmarks" in sys.argv else None
    j = sys.argv.index("--shared") if "--shared" in sys.argv else None
    class_evidence(Path(sys.argv[j + 1]) if j else REPO.parent / "shared" / "data", sys.argv[i + 1] if i else None)
