"""Registration benchmark: estopmotion NRICP against trimesh's nricp_amberg / nricp_sumner.

Run from the repository root::

    .venv/bin/python bench/register.py            # all cases
    .venv/bin/python bench/register.py --quick    # skip the 100k-face case
    .venv/bin/python bench/register.py --cases pcow-3.5k,tosca-horse
    .venv/bin/python bench/register.py --parts    # part-based registration (issue 12), see run_parts_bench
    .venv/bin/python bench/register.py --parts --parts-cases twist --parts-inits parts --parts-options '{"icp": true}'
    .venv/bin/python bench/register.py --quadruped    # TOSCA lying -> walking pairs (issue 12), see run_quadruped_bench
    .venv/bin/python bench/register.py --quadruped --parts-inits rigid --options '{"max_inner": 20}'

Cases (the meshes come from ``<repo>/../shared/data``, never copied into the repo):

* ``hellidropter``: the thesis scans Hellidropter1 -> Hellidropter2 (no ground truth, no
  landmarks shipped: 10 farthest-point samples on the template paired with their closest
  target points stand in for the thesis' 10 hand-picked ones; they are approximate, so this
  case runs with ``final_landmark_weight=0``).  Compared with thesis Table 5.4 (Hausdorff 0.0353).
* ``tosca-<shape>``: TOSCA 5k remeshes (each pose its own connectivity), ground truth from the
  ``.vts`` files (line k of A.vts corresponds to line k of B.vts, 1-based ids).
* ``cheburashka-3.5k``: cragl's cheburashka, pose 01 -> pose 11, built like the pcow cases.
* ``pcow-<size>``: the elastic cow, pose 1 -> pose 50 (same connectivity, so vertex i <-> i is
  ground truth).  The template is pose 1 decimated / subdivided to about 1k, 3.5k, 20k and 100k
  faces (ground truth of a resampled vertex: its barycentric position on pose 1 carried to
  pose 50); the target is pose 50 isotropically re-meshed, so connectivities differ.
  ``pcow-5.8k`` is pose 1 as shipped (5,804 faces, not resampled): issue 16's Fast_RNRR pair.
  (The pcow target pose is ``PCOW_POSE``, 25 unless set; the ``horse-<size>`` cases are the
  galloping horse's frames 1 -> 5 made the same way.)

Every method gets the same inputs and landmarks (15 farthest-point-sampled template vertices
with their ground-truth target positions) in the same run; trimesh gets the template already
aligned by the same landmark similarity (it has no initial alignment of its own) and its
default steps.  Fast_RNRR (Yao et al. CVPR 2020, research-only licence: never in this repo) runs
too when ``ESTOPMOTION_FAST_RNRR`` names its binary, built outside the repo as described in
docs/benchmarks.md ("Registration speed"): the same similarity start and landmarks, one OpenMP
thread like ours; otherwise one line on stderr says it was skipped.  "seconds" is wall time
(ours: ``register()``, alignment + NRICP; Fast_RNRR: its whole process, file I/O included),
"solver s" the sparse solver's (ours: factorisations + PCG, wall and CPU; Fast_RNRR: its own
"non-rigid run time", wall), "CPU s" the process CPU time, which a shared machine's load inflates far less than the
wall time.  Peak memory is the process' peak RSS (VmHWM, reset before each method through
/proc/self/clear_refs), so it includes the Python process and loaded libraries.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
# the shared data beside the repository; ESTOPMOTION_DATA for a worktree elsewhere
DATA = Path(os.environ.get("ESTOPMOTION_DATA", REPO.parent / "shared" / "data"))

from estopmotion.closest import SurfaceIndex  # noqa: E402
from estopmotion.geometry import UnitBox  # noqa: E402
from estopmotion.landmarks import farthest_point_sample as fps  # noqa: E402
from estopmotion.io import load_mesh  # noqa: E402
from estopmotion.metrics import correspondence_error, surface_distance_report  # noqa: E402
from estopmotion.register import NricpOptions, register  # noqa: E402
from estopmotion.register.rigid import apply_transform, similarity_transform  # noqa: E402

TRIMESH_MAX_FACES = 25000  # trimesh's SuperLU solve makes larger cases take many minutes
POSE = os.environ.get("PCOW_POSE", "25")  # pcow target pose
N_LANDMARKS = int(os.environ.get("N_LANDMARKS", "20"))
HORSE = ("cragl-hyperspectral-skinning/horse-gallop/0001.obj", "cragl-hyperspectral-skinning/horse-gallop/0005.obj")


def peak_reset() -> None:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


def peak_mb() -> float:
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ---------------------------------------------------------------------------------------
# cases: each returns dict(Vs, Fs, Vt, Ft, li, lt, gt_idx, gt)


def _remesh(V, F, faces: int):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    area = float(ms.get_geometric_measures()["surface_area"])
    edge = np.sqrt(4 * area / (np.sqrt(3) * faces))
    ms.meshing_isotropic_explicit_remeshing(iterations=6, targetlen=pymeshlab.PureValue(edge))
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int64)


def _resample(V, F, faces: int):
    """Decimate or midpoint-subdivide (then decimate) to about ``faces`` triangles."""
    import fast_simplification
    import trimesh

    V, F = np.asarray(V), np.asarray(F)
    while len(F) < faces:
        V, F = trimesh.remesh.subdivide(V, F)
    if len(F) > 1.02 * faces:
        V, F = fast_simplification.simplify(V, F, target_reduction=1.0 - faces / len(F))
    return np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)


def case_pair(a_path: str, b_path: str, faces: int) -> dict:
    a = load_mesh(DATA / a_path)
    b = load_mesh(DATA / b_path)
    Vs, Fs = _resample(a.V, a.F, faces)
    cp = SurfaceIndex(a.V, a.F).query(Vs)  # ground truth: same barycentric spot on pose 50
    gt = (b.V[a.F[cp.faces]] * cp.barycentric[:, :, None]).sum(axis=1)
    Vt, Ft = _remesh(b.V, b.F, min(max(faces, 3000), 30000))
    li = fps(Vs, N_LANDMARKS)
    return dict(Vs=Vs, Fs=Fs, Vt=Vt, Ft=Ft, li=li, lt=gt[li], gt_idx=np.arange(len(Vs)), gt=gt)


def case_tosca(shape: str, a: str, b: str) -> dict:
    base = DATA / "tosca-bcicp-remeshed/vtx_5k"
    A, B = load_mesh(base / f"{a}.off"), load_mesh(base / f"{b}.off")
    ia = np.loadtxt(base / "corres" / f"{a}.vts", dtype=np.int64) - 1
    ib = np.loadtxt(base / "corres" / f"{b}.vts", dtype=np.int64) - 1
    ia_u, first = np.unique(ia, return_index=True)  # a template vertex may repeat: keep its first line
    gt_idx, gt = ia_u, B.V[ib[first]]
    li = gt_idx[fps(A.V[gt_idx], N_LANDMARKS)]
    lt = B.V[ib[first]][np.searchsorted(gt_idx, li)]
    return dict(Vs=A.V, Fs=A.F, Vt=B.V, Ft=B.F, li=li, lt=lt, gt_idx=gt_idx, gt=gt)


def case_hellidropter() -> dict:
    a = load_mesh(DATA / "thesis-scans/Hellidropter1.obj")
    b = load_mesh(DATA / "thesis-scans/Hellidropter2.obj")
    # stand-in for the thesis' 10 hand-picked landmarks: farthest-point samples on the template,
    # each paired with its closest target point (the scans share a frame).  Where the pose moved a
    # part (the rotated blades) such a pair is wrong, so the landmark weight fades to 0 here.
    li = fps(a.V, 10)
    lt = SurfaceIndex(b.V, b.F).query(a.V[li]).points
    return dict(Vs=a.V, Fs=a.F, Vt=b.V, Ft=b.F, li=li, lt=lt, gt_idx=None, gt=None,
                options={"final_landmark_weight": 0.0, "landmark_weight": 1.0})


THESIS_LANDMARKS: list = []  # folder with the thesis prototype's landmark logs, if given


def case_hellidropter_thesis() -> dict:
    """Hellidropter1 -> Hellidropter2 with the thesis prototype's own 23 landmark pairs.

    The prototype (anamariaciucanu/StopMotion3D-NRICP-v1.0, ``logs/landmarks_template.txt`` and
    ``logs/landmarks_target.txt``, 0-based) registered Hellidropter2 (its "template", ids < 297)
    onto Hellidropter1; the pairs are used here the other way round.  That repository carries no
    licence, so the files are not copied into this one: pass their folder with
    ``--thesis-landmarks DIR``.
    """
    a = load_mesh(DATA / "thesis-scans/Hellidropter1.obj")
    b = load_mesh(DATA / "thesis-scans/Hellidropter2.obj")
    d = Path(THESIS_LANDMARKS[0])
    on_b = np.loadtxt(d / "landmarks_template.txt", dtype=np.int64)
    on_a = np.loadtxt(d / "landmarks_target.txt", dtype=np.int64)
    return dict(Vs=a.V, Fs=a.F, Vt=b.V, Ft=b.F, li=on_a, lt=b.V[on_b], gt_idx=None, gt=None)


CASES = {
    "hellidropter": case_hellidropter,
    "hellidropter-thesis-landmarks": case_hellidropter_thesis,
    "tosca-horse": lambda: case_tosca("horse", "horse0", "horse7"),
    "tosca-cat": lambda: case_tosca("cat", "cat0", "cat2"),
    "tosca-centaur": lambda: case_tosca("centaur", "centaur0", "centaur2"),
    "pcow-3.5k": lambda: case_pair("cragl-hyperspectral-skinning/pcow/1.obj",
                                   f"cragl-hyperspectral-skinning/pcow/{POSE}.obj", 3500),
    # the cow as shipped (5804 faces, no resampling) onto its re-meshed pose: issue 16's Fast_RNRR pair
    "pcow-5.8k": lambda: case_pair("cragl-hyperspectral-skinning/pcow/1.obj",
                                   f"cragl-hyperspectral-skinning/pcow/{POSE}.obj", 5804),
    "cheburashka-3.5k": lambda: case_pair("cragl-hyperspectral-skinning/cheburashka/cheburashka-01.obj",
                                          "cragl-hyperspectral-skinning/cheburashka/cheburashka-11.obj", 3500),
    "horse-1k": lambda: case_pair(*HORSE, 1000),
    "horse-3.5k": lambda: case_pair(*HORSE, 3500),
    "horse-20k": lambda: case_pair(*HORSE, 20000),
    "horse-100k": lambda: case_pair(*HORSE, 100000),
}


# ---------------------------------------------------------------------------------------
# methods


OPTIONS: dict = {}


def run_ours(c: dict):
    opts = {**c.get("options", {}), **OPTIONS}
    cpu = time.process_time()
    res = register(c["Vs"], c["Fs"], c["Vt"], c["Ft"], c["li"], c["lt"], options=NricpOptions(**opts),
                   compute_metrics=False)
    res.solver["cpu_seconds"] = time.process_time() - cpu
    return res.V, res.seconds, res


def solver_seconds(stats: dict, key: str = "solve_seconds") -> float:
    """Seconds in the sparse solver (factorisations + PCG) of a run, over its coarse / graph / full passes."""
    return float(stats.get(key, 0.0)) + sum(solver_seconds(v, key) for v in stats.values() if isinstance(v, dict))


def run_init(c: dict, name: str):
    """The registration initialisation ``name`` of the INITS table (rigid, deform, auto, ...), as the
    pipeline runs it; returns what auto picked (or the init's name) as the third value."""
    from estopmotion.inits import get_init
    from estopmotion.landmarks import LandmarkPairs
    from estopmotion.mesh import Mesh

    opts = {"register": NricpOptions(**{**c.get("options", {}), **OPTIONS}), "deform": None}
    pairs = LandmarkPairs(np.asarray(c["li"]), np.asarray(c["lt"], dtype=float), np.full(len(c["li"]), -1), None)
    t = time.perf_counter()
    mesh, res = get_init(name).load()(Mesh(c["Vs"], c["Fs"]), Mesh(c["Vt"], c["Ft"]), pairs, opts, None)
    if "auto" in res.solver:  # what auto measured and why it picked what it did
        print(f"<!-- auto: {' | '.join(res.solver['auto']['why'])} -->", flush=True)
    return mesh.V, time.perf_counter() - t, res.solver.get("auto", {}).get("picked", name)


def run_trimesh(c: dict, which: str):
    import trimesh
    from trimesh import registration

    T = similarity_transform(c["Vs"][c["li"]], c["lt"])
    src = trimesh.Trimesh(apply_transform(T, c["Vs"]), c["Fs"], process=False)
    tgt = trimesh.Trimesh(c["Vt"], c["Ft"], process=False)
    fn = registration.nricp_amberg if which == "amberg" else registration.nricp_sumner
    t = time.perf_counter()
    V = fn(src, tgt, source_landmarks=c["li"], target_positions=c["lt"])
    return np.asarray(V, dtype=np.float64), time.perf_counter() - t, None


FAST_RNRR_ENV = "ESTOPMOTION_FAST_RNRR"
# Fast_RNRR's node sampling / graph set-up took over 3 minutes and 12 GB of RAM on horse-20k
# here before it was stopped: run it only on templates up to this size
FAST_RNRR_MAX_FACES = 12000


def _write_obj(path: Path, V: np.ndarray, F: np.ndarray) -> None:
    with open(path, "w") as fh:
        fh.write("".join(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in V))
        fh.write("".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F))


def run_fast_rnrr(c: dict, binary: str):
    """Fast_RNRR (Yao et al. CVPR 2020; built outside the repo, see docs/benchmarks.md) on the same
    pair: the template after the same landmark similarity as ours, the same landmarks (each target
    point as its nearest target vertex: Fast_RNRR takes vertex ids on both sides).  Returns
    ``(V, whole-process wall seconds, info)`` with its own non-rigid time and the child's CPU time."""
    import re
    import resource
    import subprocess
    import tempfile

    from scipy.spatial import cKDTree

    T = similarity_transform(c["Vs"][c["li"]], c["lt"])
    with tempfile.TemporaryDirectory(prefix="bench-fast-rnrr-") as d:
        d = Path(d)
        _write_obj(d / "src.obj", apply_transform(T, c["Vs"]), c["Fs"])
        _write_obj(d / "tgt.obj", c["Vt"], c["Ft"])
        lt_v = cKDTree(c["Vt"]).query(c["lt"])[1]
        (d / "landmarks.txt").write_text("".join(f"{a} {b}\n" for a, b in zip(c["li"], lt_v)))
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        p = subprocess.run([binary, str(d / "src.obj"), str(d / "tgt.obj"), str(d / "out_"), str(d / "landmarks.txt")],
                           capture_output=True, text=True, cwd=d, env={**os.environ, "OMP_NUM_THREADS": "1"})
        sec = time.perf_counter() - t
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        out = d / "out_res.obj"
        if p.returncode != 0 or not out.is_file():
            raise RuntimeError(f"exit {p.returncode}: {(p.stdout + p.stderr).strip().splitlines()[-1:]} ")
        V = load_mesh(out).V
    m = re.search(r"non-rigid run time = ([0-9.eE+-]+)", p.stdout)
    info = {"solver_seconds": float(m.group(1)) if m else float("nan"),
            "cpu_seconds": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)}
    if V.shape != c["Vs"].shape:
        raise RuntimeError(f"wrote {len(V)} vertices for {len(c['Vs'])}")
    return V, sec, info


def measure(c: dict, V: np.ndarray) -> dict:
    box = UnitBox.of(c["Vt"])
    d = surface_distance_report(V, c["Fs"], c["Vt"], c["Ft"], unit=box)
    out = {"hausdorff": d["hausdorff"], "chamfer": d["chamfer"], "h_ab": d["a_to_b_max_units"] * d["unit_scale"],
           "landmark": float(np.linalg.norm(box.to_unit(V[c["li"]]) - box.to_unit(c["lt"]), axis=1).mean())}
    if c["gt"] is not None:
        e = correspondence_error(V[c["gt_idx"]], c["gt"])
        out["gt_mean"], out["gt_p95"] = e["mean"], e["p95"]
    return out


def machine() -> str:
    cpu = "?"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    la = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    from estopmotion.register.solve import available_backends

    return (f"{platform.machine()}, {os.cpu_count()} cores ({cpu}), Python {platform.python_version()}, "
            f"sparse backend {available_backends()[0]}; load average at start {la[0]:.1f}")


# ---------------------------------------------------------------------------------------
# parts (issue 12): --parts runs these instead of the cases above


def _blade_tips(V, top_frac=0.2, n=4):
    """The ``n`` propeller tips: vertices of the top ``top_frac`` of the height farthest from its
    axis in the ground plane (x, z), at least 50 degrees apart; with their angles."""
    y = V[:, 1]
    top = np.flatnonzero(y > y.max() - top_frac * np.ptp(y))
    d = V[top][:, [0, 2]] - V[top][:, [0, 2]].mean(0)
    r, ang = np.linalg.norm(d, axis=1), np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    out = []
    for i in np.argsort(-r):
        if all(abs((ang[i] - ang[j] + 180) % 360 - 180) > 50 for j in out):
            out.append(i)
        if len(out) == n:
            break
    return top[out], ang[out]


def _body_points(V):
    """Bottom, four extremes (+-x, +-z) of the body at 15-35 % of the height, the hub's top and the
    stalk's front and back at 60 % of the height: 8 vertices found the same way on both scans."""
    y = V[:, 1]
    lo, h = y.min(), np.ptp(y)
    band = np.flatnonzero((y > lo + 0.15 * h) & (y < lo + 0.35 * h))
    out = [int(np.argmin(y))]
    for ax, sgn in ((0, 1), (0, -1), (2, 1), (2, -1)):
        out.append(int(band[np.argmax(sgn * V[band, ax])]))
    hub = np.flatnonzero(y > y.max() - 0.25 * h)
    rr = np.linalg.norm(V[hub][:, [0, 2]] - V[hub][:, [0, 2]].mean(0), axis=1)
    out.append(int(hub[np.argmax(V[hub, 1] - 2 * rr)]))
    mid = np.flatnonzero(np.abs(y - (lo + 0.6 * h)) < 0.04 * h)
    out += [int(mid[np.argmax(V[mid, 2])]), int(mid[np.argmin(V[mid, 2])])]
    return out


def _front_shoulder(V, frac=0.4):
    """The body's extreme in the (-x, +z) direction at ``frac`` of the height."""
    y = V[:, 1]
    band = np.flatnonzero(np.abs(y - (y.min() + frac * np.ptp(y))) < 0.04 * np.ptp(y))
    return int(band[np.argmax(V[band][:, [0, 2]] @ np.array([-1.0, 1.0]))])


def hellidropter_12(a_V, b_V, shoulder: bool = False):
    """12 landmark pairs on Hellidropter1 -> 2: the four blade tips (matched cyclically with the
    smallest turn: 33.7 degrees) and eight body/stalk/hub points (:func:`_body_points`).

    ``shoulder``: the stalk's front landmark moved to the body's front-left shoulder
    (:func:`_front_shoulder`), where the fit map of the first set showed the template off the scan.
    """
    ta, aa = _blade_tips(a_V)
    tb, ab = _blade_tips(b_V)
    oa, ob = np.argsort(aa), np.argsort(ab)
    turns = [np.mean([(ab[ob[(i + s) % 4]] - aa[oa[i]] + 180) % 360 - 180 for i in range(4)]) for s in range(4)]
    s = int(np.argmin(np.abs(turns)))
    src = np.array(list(ta[oa]) + _body_points(a_V))
    tgt = np.array([tb[ob[(i + s) % 4]] for i in range(4)] + _body_points(b_V))
    if shoulder:
        src[10], tgt[10] = _front_shoulder(a_V), _front_shoulder(b_V)
    return src, tgt, float(turns[s])


def lobed(nz=60, nt=48):
    """Two unit spheres joined by a neck (surface of revolution), egg-shaped cross-sections
    (``1 + 0.3 cos theta``) and a lobe on the upper sphere, so a twist about z shows."""
    s = np.linspace(0, np.pi, nz + 1)[1:-1]
    z = -2.1 * np.cos(s)
    rs = np.sqrt(np.clip(1 - (np.abs(z) - 1.1) ** 2, 0, None))
    r = (rs ** 4 + (0.3 * np.exp(-(z / 0.5) ** 2)) ** 4) ** 0.25
    t = np.linspace(0, 2 * np.pi, nt, endpoint=False)
    ring = np.stack([np.outer(r, np.cos(t)).ravel(), np.outer(r, np.sin(t)).ravel(), np.repeat(z, nt)], 1)
    V = np.vstack([[0, 0, -2.1], ring, [0, 0, 2.1]])
    m = len(z)
    vid = lambda i, j: 1 + i * nt + (j % nt)  # noqa: E731
    F = [[0, vid(0, j + 1), vid(0, j)] for j in range(nt)] + \
        [[len(V) - 1, vid(m - 1, j), vid(m - 1, j + 1)] for j in range(nt)]
    for i in range(m - 1):
        for j in range(nt):
            a, b, c, d = vid(i, j), vid(i, j + 1), vid(i + 1, j), vid(i + 1, j + 1)
            F += [[a, b, d], [a, d, c]]
    th = np.arctan2(V[:, 1], V[:, 0])
    w = np.clip((V[:, 2] - 0.5) / 0.5, 0, 1)
    V[:, :2] *= (1 + 0.3 * np.cos(th) + 0.3 * np.cos(th) * w * w * (3 - 2 * w))[:, None]
    return V, np.array(F)


def twist(V, angle, z0=-0.5, z1=1.0):
    """The upper half turned ``angle`` degrees about its own axis (z), smoothstep from z0 to z1."""
    from scipy.spatial.transform import Rotation

    t = np.clip((V[:, 2] - z0) / (z1 - z0), 0, 1)
    R = Rotation.from_rotvec(np.outer(t * t * (3 - 2 * t) * np.radians(angle), [0, 0, 1.0])).as_matrix()
    return np.einsum("nij,nj->ni", R, V)


PARTS_OPTIONS: dict = {}  # --parts-options: PartsOptions fields for every parts run
PARTS_FILTER: list = []  # --parts-cases: run only the cases whose name contains one of these
RUN_FILTER: list = []  # --parts-inits: run only these inits (rigid, deform, parts, parts auto, ...)
SCAN_PARTS: dict = {}  # case name prefix -> the scan's parts file (the twists: the analytic split)


def parts_cases():
    """(name, template Mesh, target Mesh, pairs, parts file or None, ground truth or None)."""
    import tempfile

    from estopmotion.landmarks import LandmarkPairs
    from estopmotion.mesh import Mesh
    from estopmotion.segment import make_parts, save_parts

    tmp = Path(tempfile.mkdtemp(prefix="bench-parts-"))
    a = load_mesh(DATA / "thesis-scans/Hellidropter1.obj")
    b = load_mesh(DATA / "thesis-scans/Hellidropter2.obj")
    for shoulder in (False, True):
        src, tgt, turn = hellidropter_12(a.V, b.V, shoulder)
        yield (f"Hellidropter1->2, 12 landmarks{' (one moved to the shoulder)' if shoulder else ''}, blades turned "
               f"{turn:.1f} deg", a, b, LandmarkPairs(src, b.V[tgt], tgt), None, None)
    V, F = lobed(60, 48)
    Vt, Ft = lobed(79, 57)  # the target: another tessellation of the same shape
    pf = tmp / "twist.parts.json"
    save_parts(pf, make_parts((V[:, 2] > 0.25).astype(int), ["body", "top"]), F)
    for shape, x, y in (("horse", "horse0", "horse7"), ("cat", "cat0", "cat2")):
        c = case_tosca(shape, x, y)  # N_LANDMARKS farthest-point landmarks (default 20) with ground truth
        gt = np.full((len(c["Vs"]), 3), np.nan)
        gt[c["gt_idx"]] = c["gt"]
        yield (f"TOSCA {x}->{y} ({len(c['Fs'])}/{len(c['Ft'])} faces, {len(c['li'])} FPS landmarks)",
               Mesh(c["Vs"], c["Fs"]), Mesh(c["Vt"], c["Ft"]),
               LandmarkPairs(c["li"], c["lt"], np.full(len(c["li"]), -1)), "auto-only", gt)
    li = fps(V, 12)
    spf = tmp / "twist-scan.parts.json"
    save_parts(spf, make_parts((Vt[:, 2] > 0.25).astype(int), ["body", "top"]), Ft)  # a twist about z keeps z
    for ang in (60, 90, 150):
        gt = twist(V, ang)
        SCAN_PARTS[f"twist {ang}"] = spf
        yield (f"twist {ang} deg ({len(F)}/{len(Ft)} faces, 12 FPS landmarks)", Mesh(V, F), Mesh(twist(Vt, ang), Ft),
               LandmarkPairs(li, gt[li], np.full(len(li), -1)), pf, gt)


QUADRUPEDS = (("cat0", "cat2"), ("horse15", "horse0"))  # lying/crouching -> walking-like pairs of TOSCA


def geodesic_fps(V, F, candidates, k: int) -> np.ndarray:
    """``k`` vertices of ``candidates`` by farthest-point sampling of the geodesic (edge-graph)
    distance, started at the candidate farthest from the first one: on a quadruped the first
    picks are the extremities (paws, tail tip, nose, ears), the next ones knees and hips -- a
    reproducible stand-in for landmarks placed on the limbs by hand."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    from estopmotion.geometry import unique_edges

    E = unique_edges(F)
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    G = sp.coo_matrix((np.r_[w, w], (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(len(V),) * 2).tocsr()
    cand = np.asarray(candidates)
    out = [int(cand[np.argmax(dijkstra(G, indices=int(cand[0]))[cand])])]
    dmin = dijkstra(G, indices=out[0])
    for _ in range(k - 1):
        out.append(int(cand[np.argmax(dmin[cand])]))
        dmin = np.minimum(dmin, dijkstra(G, indices=out[-1]))
    return np.array(out)


def quadruped_cases():
    """(name, template, target, pairs, parts file, ground truth) for :data:`QUADRUPEDS`, each with
    12 farthest-point (Euclidean) landmarks and 16 geodesic farthest-point ("limb") landmarks.

    The parts file stands in for one an artist paints once on the template: motion segmentation
    (:func:`estopmotion.segment.segment_motion`, 8 parts at most) of the template carried to the
    target by the ground truth, then every part without a landmark merged into its neighbours
    (what the init's error message asks for)."""
    import tempfile

    from scipy.spatial import cKDTree

    from estopmotion.landmarks import LandmarkPairs
    from estopmotion.mesh import Mesh
    from estopmotion.segment import grow_labels, make_parts, save_parts, segment_motion

    tmp = Path(tempfile.mkdtemp(prefix="bench-quad-"))
    for a, b in QUADRUPEDS:
        c = case_tosca(a, a, b)
        A, Bm = Mesh(c["Vs"], c["Fs"]), Mesh(c["Vt"], c["Ft"])
        gt = np.full((len(A.V), 3), np.nan)
        gt[c["gt_idx"]] = c["gt"]
        _, nn = cKDTree(A.V[c["gt_idx"]]).query(A.V)
        carried = A.V + (c["gt"] - A.V[c["gt_idx"]])[nn]
        motion = segment_motion(A.V, carried, A.F, k=8)
        diag = float(np.linalg.norm(np.ptp(Bm.V, axis=0)))
        disp = 100 * float(np.nanmean(np.linalg.norm(A.V - gt, axis=1))) / diag
        for label, li in (("12 FPS", c["gt_idx"][fps(A.V[c["gt_idx"]], 12)]),
                          ("16 geodesic-FPS (limbs)", geodesic_fps(A.V, A.F, c["gt_idx"], 16))):
            have = np.bincount(motion.labels[li], minlength=motion.count) > 0
            parts = make_parts(grow_labels(A.F, np.where(have[motion.labels], motion.labels, -1)))
            pf = tmp / f"{a}-{len(li)}.parts.json"
            save_parts(pf, parts, A.F)
            yield (f"TOSCA {a}->{b} (mean displacement {disp:.0f} % diag), {label} landmarks, {parts.count} parts",
                   A, Bm, LandmarkPairs(li, gt[li], np.full(len(li), -1)), pf, gt)


def run_quadruped_bench() -> int:
    """Inits rigid, parts (the parts file of :func:`quadruped_cases`) and parts auto on the TOSCA
    quadruped pose pairs; the same columns as :func:`run_parts_bench`.  ``--options``: the
    NricpOptions of every run; ``--parts-inits`` / ``--parts-cases`` filter as with ``--parts``."""
    from estopmotion.inits import get_init
    from estopmotion.inits.parts import PartsOptions

    print(machine())
    print("| case | init | seconds | GT mean % diag | GT max % diag | surface Hausdorff | vertex Hausdorff | "
          "area > 2 % | flipped | collapsed |")
    print("|" + "---|" * 10)
    for name, a, b, pairs, pf, gt in quadruped_cases():
        if PARTS_FILTER and not any(f in name for f in PARTS_FILTER):
            continue
        runs = [("rigid", {}), ("parts", {"parts": PartsOptions(parts=str(pf), **PARTS_OPTIONS)}),
                ("parts auto", {"parts": PartsOptions(**PARTS_OPTIONS)})]
        for init, opt in runs:
            if RUN_FILTER and init not in RUN_FILTER:
                continue
            if OPTIONS:  # --options: NricpOptions of every run (e.g. '{"max_inner": 20}')
                opt = {**opt, "register": NricpOptions(**OPTIONS)}
            t = time.perf_counter()
            mesh, res = get_init(init.split()[0]).load()(a, b, pairs, opt, None)
            _parts_row(name, init, time.perf_counter() - t, mesh, res, gt, False)
    return 0


def run_parts_bench(unfold: bool = False) -> int:
    """Inits rigid, deform, parts (a parts file: motion segmentation of the rigid result for
    Hellidropter, the analytic split for the twists) and parts auto, on :func:`parts_cases`.

    ``unfold``: every run twice, ``NricpOptions(unfold=False)`` then ``unfold=True``, in this
    process (the TOSCA cases are skipped), with the far-area fractions at 1, 2 and 5 %."""
    from estopmotion.register import NricpOptions
    from estopmotion.inits import get_init
    from estopmotion.inits.parts import PartsOptions
    from estopmotion.segment import save_parts, segment_motion

    print(machine())
    print("| case | init | seconds | GT mean % diag | GT max % diag | surface Hausdorff | vertex Hausdorff | "
          + ("area > 1 / 2 / 5 % | " if unfold else "area > 2 % | ") + "flipped | collapsed |")
    print("|" + "---|" * 10)
    for name, a, b, pairs, pf, gt in parts_cases():
        if unfold and pf == "auto-only":
            continue
        if PARTS_FILTER and not any(f in name for f in PARTS_FILTER):
            continue
        runs = [("rigid", {}), ("deform", {}), ("parts", None), ("parts auto", {"parts": PartsOptions(**PARTS_OPTIONS)})]
        if pf == "auto-only":
            runs = [runs[0], runs[3]]
        spf = next((v for k, v in SCAN_PARTS.items() if name.startswith(k + " ")), None)
        if spf is not None:
            runs.append(("parts + scan parts", {"parts": PartsOptions(parts=str(pf), scan_parts=str(spf), **PARTS_OPTIONS)}))
        first = None
        if RUN_FILTER:
            runs = [r for r in runs if r[0] in RUN_FILTER or (r[0] == "rigid" and pf is None and "parts" in RUN_FILTER)]
        for init, opt in runs:
            if init == "parts":
                if pf is None:  # motion segmentation of the whole-body result
                    import tempfile

                    pf = Path(tempfile.mkdtemp(prefix="bench-parts-")) / "h.parts.json"
                    save_parts(pf, segment_motion(a.V, first.V, a.F), a.F)
                opt = {"parts": PartsOptions(parts=str(pf), **PARTS_OPTIONS)}
            for uf in ((False, True) if unfold else (False,)):
                o = {**opt, "register": NricpOptions(unfold=True)} if uf else opt
                label = init + (" + unfold" if uf else "")
                t = time.perf_counter()
                mesh, res = get_init(init.split()[0]).load()(a, b, pairs, o, None)
                sec = time.perf_counter() - t
                if init == "rigid" and not uf:
                    first = mesh
                _parts_row(name, label, sec, mesh, res, gt, unfold)
                if uf:
                    u = res.solver.get("unfold", {})
                    print(f"<!-- unfold: {u}, landmark residual {res.landmark_residual:.2e} -->", flush=True)
    return 0


def _parts_row(name, init, sec, mesh, res, gt, all_far: bool) -> None:
    """One markdown row of :func:`run_parts_bench`."""
    f, g = res.fit, res.guard
    if gt is not None:
        ok = np.isfinite(gt[:, 0])  # TOSCA: the vertices with a ground-truth correspondence
        e = correspondence_error(mesh.V[ok], gt[ok])
        gm, gx = f"{100 * e['mean']:.2f}", f"{100 * e['max']:.2f}"
    else:
        gm = gx = "n/a"
    far = " / ".join(f"{100 * f['far_area'][k]:.2f}" for k in (("0.01", "0.02", "0.05") if all_far else ("0.02",)))
    print(f"| {name} | {init} | {sec:.2f} | {gm} | {gx} | {f['hausdorff_surface']:.4f} | "
          f"{f['hausdorff_vertex']:.4f} | {far} % | {g['flipped_faces']} | "
          f"{g['collapsed_faces']} |", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=None, help="comma-separated case names (default: all)")
    ap.add_argument("--quick", action="store_true", help="skip the 100k-face case")
    ap.add_argument("--repeat", type=int, default=1,
                    help="run ours and Fast_RNRR this many times each and report the best times")
    ap.add_argument("--no-trimesh", action="store_true")
    ap.add_argument("--inits", default=None,
                    help="comma-separated INITS entries to compare instead of ours/trimesh, e.g. rigid,deform,auto")
    ap.add_argument("--thesis-landmarks", default=None,
                    help="folder with the thesis prototype's landmarks_template.txt / landmarks_target.txt")
    ap.add_argument("--options", default="{}", help="NricpOptions fields as JSON, e.g. '{\"tol\": 1e-4}'")
    ap.add_argument("--unfold", action="store_true",
                    help="with --parts: every run without and with NricpOptions(unfold=True) (no TOSCA cases)")
    ap.add_argument("--parts", action="store_true",
                    help="the part-based registration cases instead (issue 12): Hellidropter1->2 with 12 landmarks "
                         "and a synthetic part twisted 60/90/150 degrees, inits rigid/deform/parts/parts auto")
    ap.add_argument("--quadruped", action="store_true",
                    help="TOSCA quadruped pose pairs (issue 12): 12 FPS and 16 limb landmarks, inits rigid/parts/parts auto")
    ap.add_argument("--parts-options", default="{}", help="with --parts: PartsOptions fields as JSON")
    ap.add_argument("--parts-cases", default=None, help="with --parts: comma-separated substrings of case names")
    ap.add_argument("--parts-inits", default=None, help="with --parts: comma-separated inits (e.g. 'parts,parts auto')")
    args = ap.parse_args(argv)
    import json

    PARTS_OPTIONS.update(json.loads(args.parts_options))
    PARTS_FILTER.extend(args.parts_cases.split(",") if args.parts_cases else [])
    RUN_FILTER.extend(args.parts_inits.split(",") if args.parts_inits else [])
    OPTIONS.update(json.loads(args.options))
    if not DATA.is_dir():
        print(f"shared data not found at {DATA}", file=sys.stderr)
        return 1
    if args.quadruped:
        return run_quadruped_bench()
    if args.parts:
        return run_parts_bench(unfold=args.unfold)
    if args.thesis_landmarks:
        THESIS_LANDMARKS.append(args.thesis_landmarks)
    names = args.cases.split(",") if args.cases else [n for n in CASES if n != "hellidropter-thesis-landmarks"
                                                       or args.thesis_landmarks]
    if args.quick:
        names = [n for n in names if not n.endswith("100k")]
    print(machine())
    hdr = ("| case | faces (template/target) | method | seconds | solver s | CPU s | GT error mean % diag | GT p95 % | "
           "Hausdorff (unit box; one-sided result->target) | landmark residual | peak RSS MB | time / ours |")
    print(hdr)
    print("|" + "---|" * 12)
    fast_rnrr = os.environ.get(FAST_RNRR_ENV)
    if not fast_rnrr and not args.inits:
        print(f"Fast_RNRR comparison skipped: set {FAST_RNRR_ENV}=/path/to/Fast_RNRR (built outside the repo, "
              "see docs/benchmarks.md)", file=sys.stderr)
    for name in names:
        c = CASES[name]()
        methods = ["ours"]
        if args.inits:
            for m in args.inits.split(","):
                peak_reset()
                try:
                    V, sec, picked = run_init(c, m)
                except Exception as exc:  # noqa: BLE001 - e.g. parts without a landmark on every part
                    print(f"| {name} | {len(c['Fs'])}/{len(c['Ft'])} | init {m} | failed: {type(exc).__name__}: "
                          f"{exc} | | | | | | |", flush=True)
                    continue
                r = measure(c, V)
                gt = f"{100 * r['gt_mean']:.2f}" if "gt_mean" in r else "n/a"
                gt95 = f"{100 * r['gt_p95']:.2f}" if "gt_p95" in r else "n/a"
                label = f"init {m}" + (f" -> {picked}" if picked != m else "")
                print(f"| {name} | {len(c['Fs'])}/{len(c['Ft'])} | {label} | {sec:.2f} | | | {gt} | {gt95} | "
                      f"{r['hausdorff']:.4f} ({r['h_ab']:.4f}) | {r['landmark']:.4f} | {peak_mb():.0f} | |", flush=True)
            continue
        try:
            import rtree  # noqa: F401  (trimesh's closest points on faces need it)
        except ImportError:
            if not args.no_trimesh:
                print("trimesh comparison skipped: pip install rtree (the 'bench' extra)", file=sys.stderr)
            args.no_trimesh = True
        if not args.no_trimesh:
            if len(c["Fs"]) <= TRIMESH_MAX_FACES:
                methods += ["amberg", "sumner"]
        if fast_rnrr and len(c["Fs"]) <= FAST_RNRR_MAX_FACES:
            methods.append("fast_rnrr")
        t_ours = None
        for m in methods:
            peak_reset()
            solver_s = cpu_s = ""
            if m == "ours":
                # --repeat: best wall / solver / CPU time of that many runs (a shared machine's load
                # only ever adds time); the result is deterministic, so any run's V will do
                runs = [run_ours(c) for _ in range(args.repeat)]
                V, res = runs[0][0], runs[0][2]
                sec = t_ours = min(r[1] for r in runs)
                solver_s = (f"{min(solver_seconds(r[2].solver) for r in runs):.2f} "
                            f"(CPU {min(solver_seconds(r[2].solver, 'solve_cpu_seconds') for r in runs):.2f})")
                cpu_s = f"{min(r[2].solver['cpu_seconds'] for r in runs):.2f}"
            elif m == "fast_rnrr":
                try:
                    runs = [run_fast_rnrr(c, fast_rnrr) for _ in range(args.repeat)]
                except Exception as exc:  # e.g. its graph radius on an uneven template (docs/benchmarks.md)
                    print(f"| {name} | {len(c['Fs'])}/{len(c['Ft'])} | Fast_RNRR | failed: {exc} | | | | | | | | |",
                          flush=True)
                    continue
                V, sec = runs[0][0], min(r[1] for r in runs)
                solver_s = f"{min(r[2]['solver_seconds'] for r in runs):.2f}"
                cpu_s = f"{min(r[2]['cpu_seconds'] for r in runs):.2f}"
            else:
                try:
                    V, sec, res = run_trimesh(c, m)
                except Exception as exc:  # e.g. sumner's tetrahedra on a degenerate sliver
                    print(f"| {name} | {len(c['Fs'])}/{len(c['Ft'])} | trimesh nricp_{m} | failed: "
                          f"{type(exc).__name__}: {exc} | | | | | | | | |", flush=True)
                    continue
            mem = peak_mb()
            r = measure(c, V)
            gt = f"{100 * r['gt_mean']:.2f}" if "gt_mean" in r else "n/a"
            gt95 = f"{100 * r['gt_p95']:.2f}" if "gt_p95" in r else "n/a"
            ratio = "1" if m == "ours" else f"{sec / t_ours:.2f}x"
            label = {"ours": "estopmotion", "fast_rnrr": "Fast_RNRR (whole process)"}.get(m, f"trimesh nricp_{m}")
            print(f"| {name} | {len(c['Fs'])}/{len(c['Ft'])} | {label} | {sec:.2f} | {solver_s} | {cpu_s} | {gt} | {gt95} | "
                  f"{r['hausdorff']:.4f} ({r['h_ab']:.4f}) | {r['landmark']:.4f} | {mem:.0f} | {ratio} |", flush=True)
        if fast_rnrr and len(c["Fs"]) > FAST_RNRR_MAX_FACES:
            print(f"| {name} | {len(c['Fs'])}/{len(c['Ft'])} | Fast_RNRR | skipped: > {FAST_RNRR_MAX_FACES} faces "
                  f"(at 20k it ran > 3 min with 12 GB here) | | | | | | | | |", flush=True)
        if len(c["Fs"]) > TRIMESH_MAX_FACES and not args.no_trimesh:
            print(f"| {name} | {len(c['Fs'])}/{len(c['Ft'])} | trimesh (both) | skipped: > {TRIMESH_MAX_FACES} "
                  f"faces would take many minutes | | | | | | | | |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
