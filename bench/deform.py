"""Virtual clay benchmark: global vs local stiffness, alone and as NRICP initialisation.

Ground-truth pairs from ``../shared/data`` (same character, two poses, shared connectivity in
the originals): the source pose is isotropically remeshed to about ``--faces`` faces (so the
template and the scan have different triangles, as real scans do), its vertices' ground truth
in the target pose is the same (face, barycentric) point of the original connectivity.  The
landmarks are ``--landmarks`` farthest-point samples of the template with their ground-truth
target points (the thesis used 10-13 hand-picked ones).

Methods: plain NRICP (thesis Table 5.4), clay deformation alone with global stiffness
(lambda = mu = 10, nu = 1000), local IDW and local Gauss (Tables 4.11-4.14), and each of
those followed by NRICP (Algorithm 3; Tables 5.5/5.6).  Columns: Hausdorff (target unit box),
correspondence error (mean, fraction of the bounding-box diagonal), mean relative face
area / volume distortion (3.6) against the template, seconds.

    .venv/bin/python bench/deform.py [--faces 3500] [--pairs pcow,cheburashka] [--survey]
    .venv/bin/python bench/deform.py --timing [--repeats 3]   # seconds per stiffness mode only,
                                                              # against BASELINE in the same process
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
DATA = ROOT.parent / "shared" / "data"

PAIRS = {
    "pcow": ("cragl-hyperspectral-skinning/pcow/1.obj", "cragl-hyperspectral-skinning/pcow/50.obj"),
    "cheburashka": ("cragl-hyperspectral-skinning/cheburashka/cheburashka-01.obj",
                    "cragl-hyperspectral-skinning/cheburashka/cheburashka-11.obj"),
    "horse": ("cragl-hyperspectral-skinning/horse-gallop/0001.obj",
              "cragl-hyperspectral-skinning/horse-gallop/0009.obj"),
}

THESIS = """Thesis, for scale (Blob Fish 3482 faces / Party Onion 3600 / Tick 2750 / Hellidropter 1454; unit box):
  Table 4.11 global deformation Hausdorff min 0.103 / 0.180 / 0.302 / 0.088, 92-172 s
  Table 4.12 local IDW deformation Hausdorff min 0.084 / 0.161 / 0.275 / 0.086, 12-441 s
  Table 4.13 global area / volume distortion 0.258 / 0.326 / 0.326 / 0.103 ; 0.618 / 0.796 / 0.796 / 0.218
  Table 4.14 local IDW area / volume distortion 0.147 / 0.320 / 0.305 / 0.102 ; 0.326 / 0.780 / 0.752 / 0.215
  Table 5.4 NRICP Hausdorff 0.062 / 0.066 / 0.119 / 0.035, 44-356 s
  Table 5.5 local IDW deformation + NRICP 0.024 / 0.034 / 0.104 / 0.022, 53-379 s
  Table 5.6 global deformation + NRICP 0.019 / 0.032 / 0.110 / 0.022, 51-360 s"""


def remesh(V, F, faces):
    import pymeshlab

    from estopmotion.geometry import face_areas

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    area = face_areas(V, F).sum()
    L = float(np.sqrt(4.0 * area / (np.sqrt(3.0) * faces)))
    ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PureValue(L), iterations=8)
    return ms.current_mesh().vertex_matrix(), ms.current_mesh().face_matrix().astype(np.int64)


def fps(V, k, seed=0):
    from estopmotion.landmarks import farthest_point_sample

    return farthest_point_sample(V, k, seed)


def make_pair(name, faces, n_landmarks):
    from estopmotion.closest import SurfaceIndex
    from estopmotion.io import load_mesh
    from estopmotion.mesh import Mesh

    if name == "hellidropter":
        # the thesis scans: no ground truth and no landmarks shipped; 10 farthest-point samples
        # of the template paired with their closest target points stand in for the thesis' 10
        # hand-picked ones (as in bench/register.py); they are approximate where the pose moved
        a = load_mesh(DATA / "thesis-scans/Hellidropter1.obj")
        b = load_mesh(DATA / "thesis-scans/Hellidropter2.obj")
        lm = fps(a.V, 10)
        return Mesh(V=a.V, F=a.F), b, lm, SurfaceIndex(b.V, b.F).query(a.V[lm]).points, None

    a, b = (load_mesh(DATA / p) for p in PAIRS[name])
    Vs, Fs = remesh(a.V, a.F, faces)
    cp = SurfaceIndex(a.V, a.F).query(Vs)
    gt = np.einsum("ij,ijk->ik", cp.barycentric, b.V[a.F[cp.faces]])
    lm = fps(Vs, n_landmarks)
    return Mesh(V=Vs, F=Fs), b, lm, gt[lm], gt


def run_pair(name, faces, n_landmarks, methods):
    from estopmotion.clayreg import deform_then_register
    from estopmotion.deform import DeformOptions, deform
    from estopmotion.geometry import UnitBox
    from estopmotion.landmarks import LandmarkPairs
    from estopmotion.metrics import correspondence_error, distortion_stats, surface_distance_report
    from estopmotion.register import register
    from estopmotion.register.rigid import apply_transform, similarity_transform

    from estopmotion.register import NricpOptions

    src, tgt, lm, lt, gt = make_pair(name, faces, n_landmarks)
    ropt = NricpOptions(final_landmark_weight=0.0, landmark_weight=1.0) if gt is None else NricpOptions()
    pairs = LandmarkPairs(lm, lt, np.full(len(lm), -1), None)
    box = UnitBox.of(tgt.V)
    T = similarity_transform(src.V[lm], lt)
    rows = []

    def metrics(V, sec, bad=None):
        d = surface_distance_report(V, src.F, tgt.V, tgt.F, unit=box, samples=10000)
        ce = correspondence_error(V, gt)["mean"] if gt is not None else float("nan")
        ds = distortion_stats(apply_transform(T, src.V), V, src.F)
        return dict(hausdorff=d["hausdorff"], corr=ce, area=ds["area_abs_mean"], volume=ds["volume_abs_mean"], seconds=sec,
                    bad=bad)

    opts = {"global": DeformOptions(stiffness="global"), "idw": DeformOptions(stiffness="idw"),
            "gauss": DeformOptions(stiffness="gauss")}
    for m in methods:
        t0 = time.perf_counter()
        if m == "rigid":
            V = apply_transform(T, src.V)
            rows.append((m, metrics(V, time.perf_counter() - t0)))
        elif m == "nricp":
            res = register(src.V, src.F, tgt.V, tgt.F, lm, lt, options=ropt)
            rows.append((m, metrics(res.V, time.perf_counter() - t0)))
        elif m.startswith("clay-"):
            o = opts[m[5:]]
            r = deform(src.V, src.F, lm, apply_transform(np.linalg.inv(T), lt), options=o)
            bad = (max(s.folded_edges for s in r.steps), max(s.collapsed_faces for s in r.steps),
                   max(abs(v) for v in r.volume_change))
            rows.append((m, metrics(apply_transform(T, r.V), time.perf_counter() - t0, bad)))
        elif m.startswith("init-"):  # an INITS entry as the pipeline runs it (rigid, deform, auto)
            from estopmotion.inits import get_init

            try:
                _, res = get_init(m[5:]).load()(src, tgt, pairs, {"register": ropt, "deform": None}, None)
            except Exception as exc:  # noqa: BLE001 - e.g. parts without a landmark on every part
                print(f"{name} {m}: failed: {type(exc).__name__}: {exc}", flush=True)
                continue
            picked = res.solver.get("auto", {}).get("picked")
            if picked:
                print(f"<!-- {name} auto: {' | '.join(res.solver['auto']['why'])} -->", flush=True)
            rows.append((m + (f"->{picked}" if picked else ""), metrics(res.V, time.perf_counter() - t0)))
        elif m.startswith("clay+nricp-"):
            o = opts[m[11:]]
            _, res = deform_then_register(src, tgt, pairs, deform_options=o, register_options=ropt,
                                          hausdorff_threshold=0.0)
            c = res.solver["clay"]
            bad = (max(c["folded_edges"]), max(c["collapsed_faces"]), max(abs(v) for v in c["volume_change"]))
            rows.append((m, metrics(res.V, time.perf_counter() - t0, bad)))
    return src, rows


def survey(names=("bar", "cylinder")):
    from estopmotion.deform import DeformOptions, deform
    from estopmotion.io import load_mesh

    root = DATA / "deformation-survey"
    out = []
    for name in names:
        m = load_mesh(root / f"{name}.off")
        sel = np.array([int(s) for s in (root / f"{name}.sel").read_text().split("\n") if s.strip() and not s.startswith("#")])
        M = np.array([[float(x) for x in s.split()] for s in (root / f"{name}.def").read_text().split("\n")
                      if s.strip() and not s.startswith("#")])
        fixed, handle = np.flatnonzero(sel == 0), np.flatnonzero(sel == 2)
        h = np.concatenate([fixed, handle])
        t = m.V[h].copy()
        t[len(fixed):] = m.V[handle] @ M[:3, :3].T + M[:3, 3]
        r = deform(m.V, m.F, h, t, options=DeformOptions(hard_handles=True))
        out.append((name, len(m.F), max(abs(v) for v in r.volume_change), max(s.folded_edges for s in r.steps),
                    max(s.collapsed_faces for s in r.steps), min(s.min_area_ratio for s in r.steps),
                    sum(s.iterations for s in r.steps), r.seconds))
    return out


#: The settings before commit bf5e1d5 (tolerance 1e-5, no face-area floor), run in the
#: same process as the baseline of the timing table.
BASELINE = dict(tolerance=1e-5, collapse=0.0)


def timing(names, faces, n_landmarks, steps, repeats):
    """Seconds of ``deform`` alone per stiffness mode on each pair's remeshed template (the best
    of ``repeats`` runs, imports and the first call's warm-up excluded), and of the same call
    with the :data:`BASELINE` settings, interleaved so that both see the same machine load."""
    import scipy.spatial  # noqa: F401  (import time out of the first measurement)

    from estopmotion.deform import DeformOptions, deform
    from estopmotion.register.rigid import apply_transform, similarity_transform

    rows = []
    for name in names:
        src, tgt, lm, lt, gt = make_pair(name, faces, n_landmarks)
        T = similarity_transform(src.V[lm], lt)
        t_src = apply_transform(np.linalg.inv(T), lt)
        deform(src.V, src.F, lm, t_src, options=DeformOptions(steps=1, max_iterations=1))  # warm-up
        for mode in ("global", "idw", "gauss"):
            best, base, r = float("inf"), float("inf"), None
            for _ in range(repeats):
                t0 = time.perf_counter()
                deform(src.V, src.F, lm, t_src, options=DeformOptions(stiffness=mode, steps=steps, **BASELINE))
                base = min(base, time.perf_counter() - t0)
                t0 = time.perf_counter()
                r = deform(src.V, src.F, lm, t_src, options=DeformOptions(stiffness=mode, steps=steps))
                best = min(best, time.perf_counter() - t0)
            rows.append((name, len(src.F), steps, mode, best, base, sum(s.iterations for s in r.steps),
                         sum(s.factorisations for s in r.steps), max(abs(v) for v in r.volume_change)))
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--faces", type=int, default=3500)
    ap.add_argument("--landmarks", type=int, default=12)
    ap.add_argument("--pairs", default="hellidropter,pcow,cheburashka")
    ap.add_argument("--methods", default="rigid,nricp,clay-global,clay-idw,clay-gauss,clay+nricp-global,clay+nricp-idw,clay+nricp-gauss")
    ap.add_argument("--survey", action="store_true", help="also the full-resolution bar / cylinder benchmarks")
    ap.add_argument("--timing", action="store_true",
                    help="only the timing table: deform() seconds per stiffness mode (faces, steps, seconds)")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=1)
    a = ap.parse_args()
    if not DATA.exists():
        print(f"no data at {DATA}")
        return 1
    if a.timing:
        import os

        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        print(f"deform() timing, best of {a.repeats}, machine load {load:.2f}")
        print(f"{'pair':12s} {'faces':>6s} {'steps':>5s} {'stiffness':9s} {'seconds':>8s} {'baseline':>8s} {'ratio':>6s} "
              f"{'LM it':>6s} {'factor':>6s} {'max|dV|':>9s}")
        for name, nf, st, mode, sec, base, it, fa, dv in timing(a.pairs.split(","), a.faces, a.landmarks, a.steps, a.repeats):
            print(f"{name:12s} {nf:6d} {st:5d} {mode:9s} {sec:8.2f} {base:8.2f} {base / sec:6.2f} {it:6d} {fa:6d} "
                  f"{100 * dv:8.5f}%", flush=True)
        return 0
    print(f"{'pair':12s} {'method':20s} {'Hausdorff':>9s} {'corr.err':>9s} {'area':>7s} {'volume':>7s} {'s':>7s}"
          "  clay: folds collapsed max|dV|")
    for name in a.pairs.split(","):
        src, rows = run_pair(name, a.faces, a.landmarks, a.methods.split(","))
        for m, r in rows:
            print(f"{name + ' ' + str(len(src.F)):12s} {m:20s} {r['hausdorff']:9.4f} {r['corr']:9.4f} {r['area']:7.3f} "
                  f"{r['volume']:7.3f} {r['seconds']:7.2f}"
                  + (f"  {r['bad'][0]:5d} {r['bad'][1]:9d} {100 * r['bad'][2]:.4f} %" if r["bad"] else ""), flush=True)
    if a.survey:
        print("\nsurvey (hard handles, 5 steps): mesh faces max|dV| folded collapsed min-area-ratio LM-it seconds")
        for row in survey():
            print(f"  {row[0]:9s} {row[1]:6d} {100 * row[2]:7.4f} % {row[3]:4d} {row[4]:4d} {row[5]:6.3f} {row[6]:4d} {row[7]:7.1f}",
                  flush=True)
    print("\n" + THESIS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
