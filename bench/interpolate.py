"""Benchmark of the in-between stage (issue 4): ARAP against linear, and the thesis' Tables 3.1/3.2.

Run: ``.venv/bin/python bench/interpolate.py`` (about a minute on a quiet 2-core machine).
Needs ``<repo>/../shared/data``.  Prints markdown tables:

1. Timing, 10 in-betweens per pair at 3.5k, 20k and 100k faces: ARAP setup (tetrahedra,
   normal matrix, Cholesky factor, polar decompositions, consistent rotations), seconds per
   frame and in all, against linear in the same run.  The thesis' MATLAB code took 120 s for
   3490 triangles (section 3.3.2, "Performance").
2. Factorisation backends for the normal matrix (3.3): cholespy (CHOLMOD) against SciPy's
   SuperLU, factor once + one solve of the three right-hand sides.
3. The rigged-limb experiment ("Party Onion Rigged", 3600 faces): a real human mesh decimated
   to 3600 faces, one forearm rotated 120 degrees by a one-joint rig with smooth skinning
   weights (a twist about the forearm axis, and a bend at the elbow), 10 in-betweens; the mean
   over the in-betweens of the per-frame average relative area and volume distortion (3.6)
   and their standard deviations, next to the thesis' numbers.  Also the worst frame's
   enclosed-volume change.  And a real captured pair (crane, Vlasic et al.), 20k faces.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
DATA = REPO.parent / "shared" / "data"

from estopmotion.geometry import signed_volume  # noqa: E402
from estopmotion.interpolate import (  # noqa: E402
    ArapInterpolator,
    interpolate_sequence,
    linear_frames,
    rig_rotate,
    smooth_weights,
)
from estopmotion.io import load_mesh  # noqa: E402
from estopmotion.sparse import SPDFactor  # noqa: E402

FRAMES = 10

# thesis Tables 3.1 / 3.2, row "Party Onion Rigged" (3600 faces): (linear, linear sigma, ARAP, ARAP sigma)
THESIS_AREA = (-0.0299, 0.0208, 9.2850e-05, 1.3018e-04)
THESIS_VOLUME = (-0.0134, 0.0077, 8.7708e-04, 5.6068e-04)


def human(faces: int):
    import igl

    m = load_mesh(DATA / "odedstein-meshes" / "human" / "human_man.obj")
    V, F = igl.decimate(m.V, m.F, faces)[:2]
    return np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)


def forearm_twist(V, deg=120.0):
    arm = (V[:, 0] > 0.25) & (V[:, 1] > 1.2)
    w = np.where(arm, smooth_weights(V[:, 0], 0.3, 0.7), 0.0)
    return rig_rotate(V, [0.5, 1.442, -0.037], [1, 0, 0], w, deg)


def elbow_bend(V, deg=120.0):
    arm = (V[:, 0] > 0.25) & (V[:, 1] > 1.2)
    w = np.where(arm, smooth_weights(V[:, 0], 0.35, 0.55), 0.0)
    return rig_rotate(V, [0.45, 1.45, 0.0], [0, 0, 1], w, deg)


def armadillo_100k():
    import igl

    m = load_mesh(DATA / "odedstein-meshes" / "armadillo" / "armadillo.obj")
    U, G = igl.upsample(m.V, m.F)[:2]
    V, F = igl.decimate(U, G, 100000)[:2]
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    # upper body bent forward 90 degrees about a horizontal axis through the waist
    w = smooth_weights(V[:, 1], -0.1, 0.15)
    return V, F, rig_rotate(V, [0.0, 0.0, 0.0], [1, 0, 0], w, 90.0)


def crane_pair():
    a = load_mesh(DATA / "cragl-hyperspectral-skinning" / "crane" / "mesh_0000.obj")
    b = load_mesh(DATA / "cragl-hyperspectral-skinning" / "crane" / "mesh_0020.obj")
    return a.V, a.F, b.V


def time_pair(V0, F, V1, frames=FRAMES):
    ts = np.arange(1, frames + 1) / (frames + 1)
    c0 = time.perf_counter()
    interp = ArapInterpolator(V0, F)
    c1 = time.perf_counter()
    path = interp.path(V1)
    c2 = time.perf_counter()
    for t in ts:
        path.at(t)
    c3 = time.perf_counter()
    linear_frames(V0, V1, ts)
    c4 = time.perf_counter()
    return {"factor": c1 - c0, "path": c2 - c1, "setup": c2 - c0, "per_frame": (c3 - c2) / frames,
            "total": c3 - c0, "linear": c4 - c3, "backend": interp.backend}


def experiment(V0, F, V1):
    """Mean over the in-betweens of per-frame (3.6) stats, per method; worst enclosed-volume change."""
    vol0 = signed_volume(V0, F)
    out = {}
    for method in ("linear", "arap"):
        res = interpolate_sequence([V0, V1], F, FRAMES, method=method)
        mids = res.stats[1:-1]
        out[method] = {
            "area": np.mean([s["area_mean"] for s in mids]),
            "area_sd": np.mean([s["area_std"] for s in mids]),
            "area_abs_worst": max(s["area_abs_mean"] for s in mids),
            "area_mean_worst": max(abs(s["area_mean"]) for s in mids),
            "volume": np.mean([s["volume_mean"] for s in mids]),
            "volume_sd": np.mean([s["volume_std"] for s in mids]),
            "enclosed_worst": max(abs(s["volume"] / vol0 - 1) for s in mids) if mids[0]["volume"] is not None else None,
            "enclosed_mid": mids[len(mids) // 2]["volume"] / vol0 - 1 if mids[0]["volume"] is not None else None,
        }
    key = interpolate_sequence([V0, V1], F, 0, method="linear").stats[-1]
    out["key"] = key
    return out


def main() -> int:
    if not DATA.is_dir():
        print(f"shared data not found at {DATA}")
        return 1
    import os

    load = os.getloadavg()[0]
    print(f"# Interpolation benchmark ({FRAMES} in-betweens per pair; load average {load:.1f} on {os.cpu_count()} cores)\n")
    # warm-up (imports, first-call overheads)
    Vw, Fw = human(500)
    time_pair(Vw, Fw, forearm_twist(Vw))

    V35, F35 = human(3500)
    Vc, Fc, Vc1 = crane_pair()
    Va, Fa, Va1 = armadillo_100k()
    cases = [("human_man (decimated), forearm twist 120 deg", V35, F35, forearm_twist(V35)),
             ("crane mesh_0000 -> mesh_0020 (captured)", Vc, Fc, Vc1),
             ("armadillo (upsampled+decimated), bend 90 deg", Va, Fa, Va1)]
    print("## Timing (seconds; ARAP setup = init: tetrahedra, normal matrix, factor; path prep: polar decompositions, consistent rotations)\n")
    print("| mesh | faces | vertices | init (3.3 + factor) | path prep | setup | per frame | ARAP total | linear total | solver |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, V, F, V1 in cases:
        r = min((time_pair(V, F, V1) for _ in range(2)), key=lambda d: d["total"])
        print(f"| {name} | {len(F)} | {len(V)} | {r['factor']:.3f} | {r['path']:.3f} | {r['setup']:.3f} | "
              f"{r['per_frame']:.4f} | {r['total']:.3f} | {r['linear']:.4f} | {r['backend']} |")
    print("\nThesis (MATLAB, i7-4710HQ): 120.065 s for 3490 triangles.\n")

    print("## Normal-matrix factorisation (3.3): factor once, then one 3-column solve per frame (seconds)\n")
    print("| faces | unknowns | cholespy factor | cholespy solve | SuperLU (symmetric mode) factor | SuperLU solve |")
    print("|---|---|---|---|---|---|")
    for V, F in ((V35, F35), (Vc, Fc), (Va, Fa)):
        interp = ArapInterpolator(V, F)
        A = interp._L[interp._keep][:, interp._keep].tocsr()
        B = np.ones((A.shape[0], 3))
        row = []
        for be in ("cholespy", "superlu"):
            c0 = time.perf_counter()
            fac = SPDFactor(A, be)
            c1 = time.perf_counter()
            for _ in range(5):
                fac.solve(B)
            row += [c1 - c0, (time.perf_counter() - c1) / 5]
        print(f"| {len(F)} | {A.shape[0]} | {row[0]:.3f} | {row[1]:.4f} | {row[2]:.3f} | {row[3]:.4f} |")
    print()

    V36, F36 = human(3600)
    print("## Rigged limb, 3600 faces (thesis Tables 3.1/3.2, \"Party Onion Rigged\")\n")
    print("Mean over the 10 in-betweens of the per-frame mean relative distortion (3.6) and its sigma;")
    print("volume (3.6) is per-face surface-tetrahedron volume as in Table 3.2; 'enclosed' is the closed")
    print("mesh's volume change at the worst in-between.\n")
    print("| case | method | area mean | area sigma | worst mean abs area | volume mean | volume sigma | enclosed worst |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| thesis Party Onion Rigged | linear | {THESIS_AREA[0]:.4g} | {THESIS_AREA[1]:.4g} | - | "
          f"{THESIS_VOLUME[0]:.4g} | {THESIS_VOLUME[1]:.4g} | - |")
    print(f"| thesis Party Onion Rigged | ARAP | {THESIS_AREA[2]:.4g} | {THESIS_AREA[3]:.4g} | - | "
          f"{THESIS_VOLUME[2]:.4g} | {THESIS_VOLUME[3]:.4g} | - |")
    for name, V1 in (("forearm twist 120 deg", forearm_twist(V36)), ("elbow bend 120 deg", elbow_bend(V36))):
        e = experiment(V36, F36, V1)
        for method in ("linear", "arap"):
            d = e[method]
            print(f"| {name} | {method} | {d['area']:.4g} | {d['area_sd']:.4g} | {d['area_abs_worst']:.4g} | "
                  f"{d['volume']:.4g} | {d['volume_sd']:.4g} | {d['enclosed_worst']:.3%} |")
        k = e["key"]
        print(f"| {name} | (target key itself) | {k['area_mean']:.4g} | {k['area_std']:.4g} | "
              f"{k['area_abs_mean']:.4g} | {k['volume_mean']:.4g} | {k['volume_std']:.4g} | - |")
    e = experiment(Vc, Fc, Vc1)
    for method in ("linear", "arap"):
        d = e[method]
        print(f"| crane 0000->0020 (20k, captured) | {method} | {d['area']:.4g} | {d['area_sd']:.4g} | "
              f"{d['area_abs_worst']:.4g} | {d['volume']:.4g} | {d['volume_sd']:.4g} | {d['enclosed_worst']:.3%} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
