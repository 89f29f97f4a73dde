"""Registration (issue 3): Procrustes alignment, Amberg NRICP, local stiffness, solver, CLI.

Geometric facts only: a known smooth deformation of a re-meshed sphere is recovered, a rotated
and shifted target registers as well as the original, pinned landmarks land on their targets,
uniform local stiffness equals a scaled global schedule, and bad input gives one error line.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from estopmotion.metrics import correspondence_error
from estopmotion.landmarks import farthest_point_sample as fps
from estopmotion.register import NricpOptions, register, similarity_transform
from estopmotion.register.nricp import _TargetSurface
from estopmotion.register.rigid import apply_transform


def bend(X: np.ndarray, amp: float = 0.25) -> np.ndarray:
    """A smooth non-rigid map: taper, shear-free bend and a ripple."""
    x, y, z = X.T
    return np.c_[x * (1 + amp * 0.3 * z), y * (1 - amp * 0.2 * x), z + amp * 0.35 * x ** 2 + amp * 0.1 * np.sin(2 * y)]


@pytest.fixture(scope="module")
def sphere_case():
    """Icosphere template; target = the bent *UV sphere* (another tessellation)."""
    src = trimesh.creation.icosphere(3)
    tgt = trimesh.creation.uv_sphere(count=[40, 40])
    Vs, Fs = np.asarray(src.vertices), np.asarray(src.faces)
    Vt, Ft = bend(np.asarray(tgt.vertices)), np.asarray(tgt.faces)
    gt = bend(Vs)  # where every template vertex belongs on the target surface
    li = fps(Vs, 12)
    return Vs, Fs, Vt, Ft, gt, li


def test_similarity_transform_recovers_rotation_scale_translation():
    rng = np.random.default_rng(3)
    P = rng.standard_normal((10, 3))
    R = Rotation.from_euler("xyz", [120, -35, 70], degrees=True).as_matrix()
    Q = 2.5 * P @ R.T + [4.0, -1.0, 7.0]
    T = similarity_transform(P, Q)
    assert np.allclose(apply_transform(T, P), Q, atol=1e-10)
    assert np.isclose(np.linalg.det(T[:3, :3]), 2.5 ** 3)


def test_smooth_deformation_of_remeshed_sphere_recovered(sphere_case):
    Vs, Fs, Vt, Ft, gt, li = sphere_case
    res = register(Vs, Fs, Vt, Ft, li, gt[li])
    err = correspondence_error(res.V, gt)
    init = correspondence_error(apply_transform(res.alignment, Vs), gt)
    assert err["mean"] < 0.01  # under 1 % of the bounding-box diagonal
    assert err["mean"] < 0.6 * init["mean"]  # NRICP does the work, not the alignment
    assert res.hausdorff < 0.01 and res.chamfer < 0.003
    assert len(res.history) == len(NricpOptions().stiffness) and res.iterations == len(res.energies)
    assert all(h.shape == Vs.shape for h in res.history)
    again = register(Vs, Fs, Vt, Ft, li, gt[li], compute_metrics=False)
    assert np.array_equal(again.V, res.V)  # deterministic, bit for bit


def test_reverse_term_keeps_accuracy_and_tightens_the_fit(sphere_case):
    Vs, Fs, Vt, Ft, gt, li = sphere_case
    base = register(Vs, Fs, Vt, Ft, li, gt[li], options=NricpOptions(reverse_weight=0.0))  # no reverse term
    rev = register(Vs, Fs, Vt, Ft, li, gt[li])  # default: with the reverse term
    assert correspondence_error(rev.V, gt)["mean"] < 0.01
    assert rev.chamfer <= 1.05 * base.chamfer


def test_prebend_starts_at_the_landmarks(sphere_case):
    Vs, Fs, Vt, Ft, gt, li = sphere_case
    res = register(Vs, Fs, Vt, Ft, li, gt[li], options=NricpOptions(prebend=1.0), compute_metrics=False)
    assert correspondence_error(res.V, gt)["mean"] < 0.01
    # the first in-between pose already has the landmarks (nearly) on their targets
    first = np.linalg.norm(res.history[0][li] - gt[li], axis=1).mean() / np.ptp(gt, axis=0).max()
    assert first < 0.005


def test_coarse_to_fine_matches_full_resolution():
    src = trimesh.creation.icosphere(4)  # 5120 faces
    tgt = trimesh.creation.uv_sphere(count=[48, 48])
    Vs, Fs = np.asarray(src.vertices), np.asarray(src.faces)
    Vt, Ft = bend(np.asarray(tgt.vertices)), np.asarray(tgt.faces)
    gt = bend(Vs)
    li = fps(Vs, 12)
    full = register(Vs, Fs, Vt, Ft, li, gt[li], options=NricpOptions(coarse_faces=None), compute_metrics=False)
    fast = register(Vs, Fs, Vt, Ft, li, gt[li], options=NricpOptions(coarse_faces=1200), compute_metrics=False)
    e_full = correspondence_error(full.V, gt)["mean"]
    e_fast = correspondence_error(fast.V, gt)["mean"]
    assert fast.solver["coarse_faces"] <= 1300 and len(fast.history) == len(NricpOptions().stiffness)
    # within 20 % of full resolution, or 0.05 % of the diagonal: with the embedded smoothness
    # both are near 0.1 % (measured 0.134 vs 0.115 %; Amberg stiffness: 0.46 vs 0.48 %)
    assert e_fast < 0.01 and e_fast < 1.2 * e_full + 5e-4


def test_graph_stiff_levels_keep_the_accuracy(sphere_case):
    """``graph_fraction``: the stiff levels on an embedded deformation graph of half the faces,
    the soft ones per vertex; as accurate as per-vertex affines throughout."""
    Vs, Fs, Vt, Ft, gt, li = sphere_case
    base = register(Vs, Fs, Vt, Ft, li, gt[li], compute_metrics=False)
    res = register(Vs, Fs, Vt, Ft, li, gt[li], options=NricpOptions(graph_fraction=0.5), compute_metrics=False)
    assert res.solver["graph"]["nodes"] < 0.6 * len(Vs)
    assert len(res.history) == len(NricpOptions().stiffness) and res.iterations == len(res.energies)
    e, e_base = correspondence_error(res.V, gt)["mean"], correspondence_error(base.V, gt)["mean"]
    assert e < 0.01 and e < 1.2 * e_base + 5e-4
    small = register(Vs, Fs, Vt, Ft, li, gt[li], compute_metrics=False,
                     options=NricpOptions(graph_fraction=0.1))  # a graph under GRAPH_MIN_FACES: not built
    assert "graph" not in small.solver and np.array_equal(small.V, base.V)


def test_settled_levels_end_early(sphere_case):
    """``settle``: a level ends once an inner iteration lowers the energy by less than that
    fraction; 0.9 ends every level after its second iteration (unless the energy fell tenfold)."""
    Vs, Fs, Vt, Ft, gt, li = sphere_case
    res = register(Vs, Fs, Vt, Ft, li, gt[li], options=NricpOptions(settle=0.9), compute_metrics=False)
    e = np.asarray(res.energies)
    ends = np.cumsum(res.level_iterations)
    for end, its in zip(ends, res.level_iterations):
        if its == NricpOptions().max_inner:  # ran to the end: every step lowered E at least tenfold
            assert all(e[k] < 0.1 * e[k - 1] for k in range(end - its + 1, end))
        else:
            assert its == 2 and e[end - 1] >= 0.1 * e[end - 2]
    assert correspondence_error(res.V, gt)["mean"] < 0.01


def test_rotated_and_translated_target_registers_as_well(sphere_case):
    Vs, Fs, Vt, Ft, gt, li = sphere_case
    R = Rotation.from_euler("zyx", [120, 40, -25], degrees=True).as_matrix()
    shift = np.array([30.0, -12.0, 5.0])
    base = register(Vs, Fs, Vt, Ft, li, gt[li], compute_metrics=False)
    rot = register(Vs, Fs, Vt @ R.T + shift, Ft, li, gt[li] @ R.T + shift, compute_metrics=False)
    e0 = correspondence_error(base.V, gt)["mean"]
    e1 = correspondence_error(rot.V, gt @ R.T + shift)["mean"]
    assert e1 < 0.01 and abs(e1 - e0) < 0.1 * e0
    # and the result really is in the rotated target's coordinates
    assert np.allclose((rot.V - shift) @ R, base.V, atol=0.01 * np.ptp(Vt, axis=0).max())


def test_high_final_landmark_weight_pins_landmarks(sphere_case):
    Vs, Fs, Vt, Ft, gt, li = sphere_case
    # landmark targets off the true answer: only the landmark term pulls them there
    tgt = gt[li] * 1.02
    free = register(Vs, Fs, Vt, Ft, li, tgt, options=NricpOptions(final_landmark_weight=0.0), compute_metrics=False)
    pinned = register(Vs, Fs, Vt, Ft, li, tgt, options=NricpOptions(final_landmark_weight=1000.0),
                      compute_metrics=False)
    assert pinned.landmark_residual < 1e-3
    assert pinned.landmark_residual < 0.2 * free.landmark_residual


def test_uniform_local_stiffness_equals_scaled_global_schedule(sphere_case):
    Vs, Fs, Vt, Ft, gt, li = sphere_case
    opts = NricpOptions(stiffness=(20.0, 5.0, 1.0), landmark_weight=(20.0, 5.0, 1.0))
    a = register(Vs, Fs, Vt, Ft, li, gt[li], options=opts, vertex_stiffness=np.full(len(Vs), 2.0),
                 compute_metrics=False)
    b = register(Vs, Fs, Vt, Ft, li, gt[li], options=NricpOptions(stiffness=(40.0, 10.0, 2.0),
                 landmark_weight=(20.0, 5.0, 1.0)), compute_metrics=False)
    c = register(Vs, Fs, Vt, Ft, li, gt[li], options=opts, compute_metrics=False)
    # equal up to the inexact inner solves (PCG stops at a 10x residual reduction per iteration)
    assert np.abs(a.V - b.V).max() < 1e-3 < np.abs(a.V - c.V).max()


def test_stiff_region_keeps_its_shape(sphere_case):
    """Enhancement 2: a 20x stiffer cap deforms less (closer to affine) than with global alpha."""
    Vs, Fs, Vt, Ft, gt, li = sphere_case
    cap = Vs[:, 0] > 0.5
    ks = np.where(cap, 20.0, 1.0)
    glob = register(Vs, Fs, Vt, Ft, li, gt[li], compute_metrics=False)
    loc = register(Vs, Fs, Vt, Ft, li, gt[li], vertex_stiffness=ks, compute_metrics=False)

    def affine_misfit(V):  # how far the cap's motion is from one affine map
        A = np.c_[Vs[cap], np.ones(cap.sum())]
        X, *_ = np.linalg.lstsq(A, V[cap], rcond=None)
        return np.linalg.norm(A @ X - V[cap], axis=1).mean()

    assert affine_misfit(loc.V) < 0.7 * affine_misfit(glob.V)


def test_boundary_points_are_detected(meshes):
    V, F = meshes.grid(6)
    surf = _TargetSurface(V, F)
    inside = np.array([[0.5, 0.5, 0.3], [0.31, 0.62, -0.2]])
    outside = np.array([[1.4, 0.5, 0.0], [-0.3, -0.3, 0.1], [0.5, 1.2, 0.4]])
    cp_in, _ = surf.query(inside)
    cp_out, _ = surf.query(outside)
    assert not surf.on_boundary(cp_in.faces, cp_in.barycentric).any()
    assert surf.on_boundary(cp_out.faces, cp_out.barycentric).all()


def test_open_target_boundary_rejection_keeps_overhang_smooth(meshes):
    """A template larger than an open target: rejected overhang is carried by stiffness only."""
    Vs, Fs = meshes.grid(15, size=1.4)
    Vs = Vs - [0.2, 0.2, 0]
    Vt, Ft = meshes.grid(12)
    Vt = Vt.copy()
    Vt[:, 2] = 0.1 * np.sin(3 * Vt[:, 0])
    inside = (Vs[:, 0] > 0.05) & (Vs[:, 0] < 0.95) & (Vs[:, 1] > 0.05) & (Vs[:, 1] < 0.95)
    li = np.flatnonzero(inside)[fps(Vs[inside], 6)]
    gt_pts = np.c_[Vs[li, :2], 0.1 * np.sin(3 * Vs[li, 0])]
    on = register(Vs, Fs, Vt, Ft, li, gt_pts, compute_metrics=False)
    off = register(Vs, Fs, Vt, Ft, li, gt_pts, options=NricpOptions(reject_boundary=False), compute_metrics=False)
    outside = ~((Vs[:, 0] >= -1e-9) & (Vs[:, 0] <= 1 + 1e-9) & (Vs[:, 1] >= -1e-9) & (Vs[:, 1] <= 1 + 1e-9))

    def squashed(V):  # overhang vertices pulled onto the target's border edge
        return np.mean(np.abs(V[outside, :2] - np.clip(V[outside, :2], 0, 1)).max(axis=1) < 0.02)

    assert squashed(off.V) > 0.5 and squashed(on.V) < 0.2


def test_crossing_segments_are_detected(meshes):
    from estopmotion.register.nricp import _crossing

    Vg, Fg = meshes.grid(6)
    P = np.concatenate([Vg, Vg + [0, 0, 1.0]])  # two parallel sheets, z = 0 and z = 1
    F = np.concatenate([Fg, Fg + len(Vg)])
    upper = np.arange(len(Vg), 2 * len(Vg))
    inner = upper[(np.abs(P[upper, 0] - 0.5) < 0.3) & (np.abs(P[upper, 1] - 0.5) < 0.3)]
    U = P.copy()
    U[inner, 2] = -1.0  # through the lower sheet
    ok = np.zeros(len(P), dtype=bool)
    ok[inner] = True
    assert _crossing(P, F, U, ok)[inner].all()
    U[inner, 2] = 2.0  # away from it
    assert not _crossing(P, F, U, ok).any()


def test_reused_factor_solver_matches_direct_solve():
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    from estopmotion.register.solve import ReusedFactorSolver, available_backends

    rng = np.random.default_rng(0)
    n = 300
    A = sp.random(n, n, density=0.02, random_state=1)
    base = (A @ A.T + sp.eye(n)).tocsr()
    for backend in available_backends():
        s = ReusedFactorSolver(backend, rtol=1e-12, reduction=1e-12)
        X = None
        for k in range(4):  # a drifting sequence of SPD matrices, as in the NRICP levels
            K = (base * (1.0 / (k + 1)) + sp.diags(rng.random(n))).tocsr()
            B = rng.standard_normal((n, 3))
            X = s.solve(K, B, X)
            assert np.allclose(X, sla.spsolve(K.tocsc(), B), atol=1e-8), backend


# ---------------------------------------------------------------------------------------
# CLI


@pytest.fixture
def cli_files(tmp_path, sphere_case):
    from estopmotion.landmarks import save_landmarks
    from estopmotion.mesh import Mesh, save_mesh

    Vs, Fs, Vt, Ft, gt, li = sphere_case
    save_mesh(Mesh(Vs, Fs), tmp_path / "template.obj")
    save_mesh(Mesh(Vt * 10.0 + 3.0, Ft), tmp_path / "scan.obj")  # other units and offset
    save_landmarks(tmp_path / "pairs.json", li, target_point=gt[li] * 10.0 + 3.0)
    return tmp_path, gt * 10.0 + 3.0


def _run(args, capsys):
    from estopmotion.cli import main

    code = main(args)
    return code, capsys.readouterr().err


def test_cli_register_writes_mesh_and_report(cli_files, capsys):
    from estopmotion.mesh import load_mesh

    d, gt = cli_files
    code, err = _run(["register", str(d / "template.obj"), str(d / "scan.obj"), "--landmarks",
                      str(d / "pairs.json"), "--out", str(d / "out.obj"), "--report", str(d / "rep.json"),
                      "--quiet"], capsys)
    assert code == 0, err
    out = load_mesh(d / "out.obj")
    tpl = load_mesh(d / "template.obj")
    assert np.array_equal(out.F, tpl.F) and out.V.shape == tpl.V.shape
    assert correspondence_error(out.V, gt)["mean"] < 0.01  # placed on the scan, in its units
    rep = json.loads((d / "rep.json").read_text())
    for key in ("hausdorff", "chamfer", "landmark_residual", "seconds", "iterations", "energies"):
        assert key in rep
    assert len(rep["energies"]) == rep["iterations"] and rep["hausdorff"] < 0.01


def test_cli_register_runs_at_one_blas_thread(cli_files, capsys, monkeypatch):
    # as reconstruct does (estopmotion.threads): CHOLMOD's sums, and so the result, do not
    # depend on the machine's core count
    from threadpoolctl import threadpool_info

    import estopmotion.inits.rigid as rigid

    seen, run = [], rigid.run

    def probe(*args, **kw):
        seen.extend(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")
        return run(*args, **kw)

    monkeypatch.setattr(rigid, "run", probe)
    d, _ = cli_files
    code, err = _run(["register", str(d / "template.obj"), str(d / "scan.obj"), "--landmarks", str(d / "pairs.json"),
                      "--out", str(d / "out.obj"), "--quiet"], capsys)
    assert code == 0, err
    assert seen and set(seen) == {1}


def _error_case(capsys, d, args):
    code, err = _run(["register", *args, "--out", str(d / "bad.obj"), "--quiet"], capsys)
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error:"), err
    assert not (d / "bad.obj").exists()
    return lines[0]


@pytest.mark.parametrize("pairs,needle", [
    ({"pairs": [{"source_vertex": 0, "target_point": [0, 0, 0]}, {"source_vertex": 1, "target_point": [1, 0, 0]}]},
     "at least 3"),
    ({"pairs": [{"source_vertex": i, "target_point": [float(i), 0, 0]} for i in range(4)]}, "collinear"),
    ({"pairs": [{"source_vertex": i, "target_point": [float(i), float(i * i), 1.0]} for i in (0, 1, 99999)]},
     "out of range"),
])
def test_cli_rejects_bad_landmarks(cli_files, capsys, pairs, needle):
    d, _ = cli_files
    (d / "bad.json").write_text(json.dumps({"format": "estopmotion.landmarks/1", **pairs}))
    line = _error_case(capsys, d, [str(d / "template.obj"), str(d / "scan.obj"), "--landmarks", str(d / "bad.json")])
    assert needle in line and "bad.json" in line


def test_cli_rejects_empty_target_and_bad_options(cli_files, capsys):
    d, _ = cli_files
    (d / "empty.obj").write_text("")
    line = _error_case(capsys, d, [str(d / "template.obj"), str(d / "empty.obj"), "--landmarks", str(d / "pairs.json")])
    assert "empty.obj" in line
    line = _error_case(capsys, d, [str(d / "template.obj"), str(d / "scan.obj"), "--landmarks", str(d / "pairs.json"),
                                   "--stiffness-schedule", "1,5,abc"])
    assert "stiffness" in line
    line = _error_case(capsys, d, [str(d / "template.obj"), str(d / "scan.obj"), "--landmarks", str(d / "pairs.json"),
                                   "--stiffness-schedule", "1,5,10"])
    assert "increase" in line


def test_cross_matrix_is_the_cross_product_and_exponentiates_to_the_rotation():
    """``[w]x v = w x v`` for a stack of vectors, skew-symmetric, and ``expm([w]x)`` is the rotation
    by ``|w|`` about ``w`` (Rodrigues)."""
    from scipy.linalg import expm

    from estopmotion.transforms import cross_matrix

    rng = np.random.default_rng(3)
    w, v = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    K = cross_matrix(w)
    assert np.allclose(np.einsum("nij,nj->ni", K, v), np.cross(w, v), atol=1e-14)
    assert np.array_equal(K, -np.transpose(K, (0, 2, 1)))
    assert np.allclose(expm(K[0]), Rotation.from_rotvec(w[0]).as_matrix(), atol=1e-12)


def test_nearest_rotations_recover_known_rotations_and_flip_reflections():
    """Kabsch for a stack: a rotation times an SPD stretch gives back the rotation; a reflection
    gives a proper rotation (det +1)."""
    from estopmotion.transforms import nearest_rotations

    R = Rotation.from_euler("xyz", [[10, 20, 30], [90, 0, -45], [170, 5, 60]], degrees=True).as_matrix()
    S = np.array([np.diag([1.5, 1.0, 0.7]), np.diag([1, 2, 3.0]), np.eye(3)])
    assert np.allclose(nearest_rotations(R @ S), R, atol=1e-12)
    out = nearest_rotations(np.diag([1.0, 1.0, -1.0])[None])
    assert np.isclose(np.linalg.det(out[0]), 1.0) and np.allclose(out[0] @ out[0].T, np.eye(3))
