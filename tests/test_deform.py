"""Virtual clay (thesis 4.4): derivatives, volume keeping, locality of local stiffness, CLI."""
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from estopmotion.deform import DeformOptions, deform
from estopmotion.deform import thinshell as ts
from estopmotion.errors import LandmarkError, OptionError
from estopmotion.geometry import signed_volume

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
SURVEY = DATA / "deformation-survey"


@pytest.mark.parametrize("per_face", [False, True])
def test_jacobian_matches_finite_differences(per_face):
    """Every residual block's analytic Jacobian against central differences; ``per_face``: the
    face-area floor and the per-face volume term with one weight per face (a coarse copy's
    :class:`estopmotion.deform.ResolutionScale`)."""
    m = trimesh.creation.icosphere(1)
    V0, F = m.vertices.copy(), m.faces.astype(np.int64)
    rng = np.random.default_rng(0)
    model = ts.shell_model(V0, F)
    X = V0 + 0.05 * rng.standard_normal(V0.shape)
    E = len(model.edges)
    collapse = rng.uniform(100, 1000, len(F)) if per_face else 500.0
    nu_faces = rng.uniform(0.2, 5.0, len(F)) if per_face else None
    # the face-area floor at 0.95 of the rest area: about half of the perturbed faces are below it
    w = ts.EnergyWeights(k_stretch=rng.uniform(1, 100, E), k_bend=rng.uniform(1, 100, E), nu=1000.0,
                         landmark=rng.uniform(10, 100, 3), volume_mode="both", collapse=collapse, collapse_floor=0.95,
                         nu_faces=nu_faces)
    h = np.array([0, 5, 9])
    t = V0[h] + 0.1
    r, J, terms = ts.residuals(model, X, w, h, t)
    assert terms["collapse"] > 0
    J = J.toarray()
    eps = 1e-6
    x = X.ravel()
    Jfd = np.empty_like(J)
    for j in range(len(x)):
        xp, xm = x.copy(), x.copy()
        xp[j] += eps
        xm[j] -= eps
        rp = ts.residuals(model, xp.reshape(-1, 3), w, h, t, jacobian=False)[0]
        rm = ts.residuals(model, xm.reshape(-1, 3), w, h, t, jacobian=False)[0]
        Jfd[:, j] = (rp - rm) / (2 * eps)
    assert np.abs(J - Jfd).max() <= 1e-6 * np.abs(Jfd).max()
    # each block separately (stretch, bend, volume, landmarks) relative to its own scale
    nE, nH, nF = E, len(model.hinges), len(F)
    nV = nE + nH + nF + 1  # per-face and global volume rows
    for lo, hi in ((0, nE), (nE, nE + nH), (nE + nH, nV), (nV, nV + nF), (nV + nF, len(r))):
        assert np.abs(J[lo:hi] - Jfd[lo:hi]).max() <= 1e-6 * np.abs(Jfd[lo:hi]).max()


@pytest.mark.parametrize("hard", [False, True])
def test_fixed_pattern_normal_matrix_equals_sparse_product(hard):
    """GNPattern fills J^T J (free columns, dense global-volume row kept apart) exactly like the
    sparse product it replaces."""
    m = trimesh.creation.icosphere(2)
    V0, F = m.vertices.copy(), m.faces.astype(np.int64)
    rng = np.random.default_rng(1)
    model = ts.shell_model(V0, F)
    E = len(model.edges)
    w = ts.EnergyWeights(k_stretch=rng.uniform(1, 100, E), k_bend=rng.uniform(1, 100, E), nu=1000.0,
                         landmark=50.0, volume_mode="both")
    h = np.array([0, 7, 30])
    X = V0 + 0.02 * rng.standard_normal(V0.shape)
    r, (rows, cols, vals, shape), terms = ts.residuals_coo(model, X, w, h, V0[h] + 0.1, hard=hard)
    free_v = np.setdiff1d(np.arange(len(V0)), h) if hard else np.arange(len(V0))
    free = (3 * free_v[:, None] + np.arange(3)).ravel()
    pat = ts.GNPattern(rows, cols, shape[1], free, terms["dense_row"])
    data, c = pat.normal_matrix(vals)
    J = ts.residuals(model, X, w, h, V0[h] + 0.1, hard=hard)[1][:, free].toarray()
    keep = np.ones(len(J), dtype=bool)
    keep[terms["dense_row"]] = False
    A = J[keep].T @ J[keep]
    assert np.allclose(pat.csr(data).toarray(), A, rtol=0, atol=1e-12 * np.abs(A).max())
    assert np.allclose(c, J[terms["dense_row"]])
    assert np.allclose(pat.gradient(rows, cols, vals, r), J.T @ r)


def test_solver_without_scikit_sparse_gives_the_same_pose(monkeypatch):
    """A fresh machine has cholespy but not scikit-sparse: the same steps with cholespy
    factorisations reach the same pose (to rounding) and keep the volume."""
    m = trimesh.creation.icosphere(3)
    V, F = m.vertices.copy(), m.faces.astype(np.int64)
    h = np.flatnonzero(V[:, 2] > 0.9)
    t = V[h] + [0.0, 0.0, 0.3]
    opts = DeformOptions(steps=2)
    r_fast = deform(V, F, h, t, options=opts)
    monkeypatch.setattr(ts, "_cholmod", lambda: None)
    r_fb = deform(V, F, h, t, options=opts)
    vol0 = signed_volume(V, F)
    for r in (r_fast, r_fb):
        assert abs(signed_volume(r.V, F) / vol0 - 1.0) < 1e-3
    assert np.abs(r_fast.V - r_fb.V).max() < 1e-9 * np.ptp(V, axis=0).max()
    assert [s.iterations for s in r_fast.steps] == [s.iterations for s in r_fb.steps]


def test_dihedral_angles_agree_with_geometry_kernel():
    from estopmotion.geometry import dihedral_angles, edge_topology

    m = trimesh.creation.icosphere(2)
    V, F = m.vertices * [1.0, 0.7, 1.3], m.faces.astype(np.int64)
    model = ts.shell_model(V, F)
    ref = dihedral_angles(V, F)
    topo = edge_topology(F)
    pos = {e: i for i, e in enumerate(topo.interior.tolist())}
    ref_h = ref[[pos[e] for e in model.hinge_edge.tolist()]]
    assert np.allclose(model.Theta, ref_h, atol=1e-10)
    assert (model.Theta > 0).all()  # convex everywhere


def _sphere_pull(options):
    m = trimesh.creation.icosphere(3)
    V, F = m.vertices.copy(), m.faces.astype(np.int64)
    top = np.flatnonzero(V[:, 2] > 0.9)
    bot = np.flatnonzero(V[:, 2] < -0.5)
    h = np.concatenate([top, bot])
    pull = 0.6
    t = V[h].copy()
    t[: len(top), 2] += pull
    r = deform(V, F, h, t, options=options)
    move = np.linalg.norm(r.V - V, axis=1) / pull
    far = V[:, 2] < 0
    return r, V, F, top, move, far


def test_sphere_pulled_at_its_top_deforms_locally_with_local_stiffness():
    base = dict(landmark_factor=100.0, distance="euclidean")
    r_g, V, F, top, mv_g, far = _sphere_pull(DeformOptions(stiffness="global", **base))
    r_l, _, _, _, mv_l, _ = _sphere_pull(DeformOptions(stiffness="gauss", **base))
    # the landmarks are (nearly) reached in both
    for r in (r_g, r_l):
        assert np.mean(r.V[top, 2] - V[top, 2]) > 0.9 * 0.6
        assert max(abs(v) for v in r.volume_change) < 0.01  # volume within 1 % at every step
        assert all(s.folded_edges == 0 and s.collapsed_faces == 0 for s in r.steps)
        assert len(r.history) == 5 and np.allclose(r.history[-1], r.V)
    # local stiffness: the far half moves less than 5 % of the pull (on average), global more
    assert mv_l[far].mean() < 0.05
    assert mv_g[far].mean() > 2 * mv_l[far].mean()
    assert mv_g[far].max() > 0.2
    # the stiffness map is soft at the pulled top and stiff at the fixed bottom
    k = r_l.stiffness[0]
    assert k[top].mean() < 5 and k[V[:, 2] < -0.5].mean() > 95


def _survey(name, pct=None):
    """The survey benchmark ``name``: (V, F, handle vertices, their targets, fixed, moved);
    isotropically remeshed to ``pct`` % of the diagonal, or at full resolution (None)."""
    if not SURVEY.exists():
        pytest.skip("shared deformation-survey data not available")
    from scipy.spatial import cKDTree

    from estopmotion.mesh import load_mesh

    m = load_mesh(SURVEY / f"{name}.off")
    sel = np.array([int(s) for s in (SURVEY / f"{name}.sel").read_text().split("\n") if s.strip() and not s.startswith("#")])
    M = np.array([[float(x) for x in s.split()] for s in (SURVEY / f"{name}.def").read_text().split("\n")
                  if s.strip() and not s.startswith("#")])
    V, F, status = m.V, m.F, sel
    if pct is not None:
        # an isotropic remesh (~900 faces) keeps the tests quick and tests other triangles; the
        # .sel statuses transfer by nearest original vertex
        pymeshlab = pytest.importorskip("pymeshlab")
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(m.V, m.F))
        ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PercentageValue(pct), iterations=6)
        V = ms.current_mesh().vertex_matrix()
        F = ms.current_mesh().face_matrix().astype(np.int64)
        status = sel[cKDTree(m.V).query(V)[1]]
    fixed, handle = np.flatnonzero(status == 0), np.flatnonzero(status == 2)
    h = np.concatenate([fixed, handle])
    t = V[h].copy()
    t[len(fixed):] = V[handle] @ M[:3, :3].T + M[:3, 3]
    return V, F, h, t, fixed, handle


@pytest.mark.parametrize("name,pct", [("cylinder", 4.0), ("bar", 4.0), ("cylinder", None), ("bar", None)],
                         ids=["cylinder-remeshed", "bar-remeshed", "cylinder-9600", "bar-12106"])
def test_survey_benchmarks_run_and_keep_volume(name, pct):
    """Bar twist 135 deg and cylinder bend 120 deg (Botsch & Sorkine 2008) with their own
    selections, remeshed and at full resolution (10-12k faces, 20-30 s each)."""
    V, F, h, t, fixed, handle = _survey(name, pct)
    r = deform(V, F, h, t, options=DeformOptions(hard_handles=True))
    assert np.allclose(r.V[h], t, atol=1e-9)  # hard handles sit on the transformed selection
    assert max(abs(v) for v in r.volume_change) < 0.01  # volume within 1 % at every step
    assert all(s.folded_edges == 0 for s in r.steps)
    # no collapsed faces at any step (before the screw-interpolated handle steps and the area
    # floor, the full-resolution meshes collapsed 4-29 faces to < 1 % of their area)
    assert all(s.collapsed_faces == 0 for s in r.steps) and min(s.min_area_ratio for s in r.steps) > 0.15
    # the free region really bent / twisted: its centroid moved a good part of the handle's way
    free = np.setdiff1d(np.arange(len(V)), h)
    d_handle = np.linalg.norm(t[len(fixed):] - V[handle], axis=1).mean()
    assert np.linalg.norm(r.V[free] - V[free], axis=1).mean() > 0.2 * d_handle
    # edge lengths stay close to the rest lengths (thin shell, not a collapse)
    model = ts.shell_model(V, F)
    lr = np.linalg.norm(r.V[model.edges[:, 1]] - r.V[model.edges[:, 0]], axis=1) / model.L
    assert np.median(np.abs(lr - 1)) < 0.1


def test_screw_motion_follows_the_arc_of_a_turn():
    from estopmotion.register.rigid import apply_transform, screw_motion

    # 120 deg about the y axis through (0, 0, 6) plus 2 along the axis (the survey cylinder's
    # bend, with a slide)
    ang = np.radians(120.0)
    R = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]])
    pivot = np.array([0.0, 0.0, 6.0])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = pivot - R @ pivot + [0, 2.0, 0]
    motion = screw_motion(T)
    assert np.allclose(motion(1.0), T, atol=1e-12) and np.allclose(motion(0.0), np.eye(4), atol=1e-12)
    p = np.array([[0.0, 0.0, 11.75], [0.5, -1.0, 12.0]])
    for alpha in (0.25, 0.5, 0.8):
        q = apply_transform(motion(alpha), p)
        # the same distance from the axis (an arc, not the chord) and alpha of the slide
        d0 = np.linalg.norm((p - pivot)[:, [0, 2]], axis=1)
        assert np.allclose(np.linalg.norm((q - pivot)[:, [0, 2]], axis=1), d0, atol=1e-12)
        assert np.allclose(q[:, 1] - p[:, 1], alpha * 2.0, atol=1e-12)
        a = np.arctan2(*(q - pivot)[0, [0, 2]]) - np.arctan2(*(p - pivot)[0, [0, 2]])
        assert np.isclose(np.degrees(a) % 360, alpha * 120.0, atol=1e-9)
    # a pure translation stays a straight line
    Tt = np.eye(4)
    Tt[:3, 3] = [1.0, 2.0, 3.0]
    assert np.allclose(screw_motion(Tt)(0.3)[:3, 3], [0.3, 0.6, 0.9])


def test_turning_handle_regions_stay_rigid_between_steps():
    """A handle region that turns is moved rigidly along its screw at every step; isolated
    landmarks and translated regions go straight (the thesis' split)."""
    from estopmotion.deform import _step_goals

    m = trimesh.creation.icosphere(3)
    V, F = m.vertices.copy(), m.faces.astype(np.int64)
    cap = np.flatnonzero(V[:, 2] > 0.8)  # one connected region
    base = np.flatnonzero(V[:, 2] < -0.9)
    lone = np.array([int(np.argmax(V[:, 0]))])  # a single landmark on the equator
    h = np.concatenate([cap, base, lone])
    ang = np.radians(150.0)
    R = np.array([[1, 0, 0], [0, np.cos(ang), -np.sin(ang)], [0, np.sin(ang), np.cos(ang)]])
    T = V[h].copy()
    T[: len(cap)] = V[cap] @ R.T  # the cap turns 150 deg about the x axis
    T[len(cap): len(cap) + len(base)] += [0.0, 0.0, -0.3]  # the base translates
    T[-1] += [0.2, 0.1, 0.0]
    goal = _step_goals(V, F, h, T)
    assert np.allclose(goal(1.0), T, atol=1e-12)
    for alpha in (0.2, 0.5):
        G = goal(alpha)
        gc = G[: len(cap)]
        d_rest = np.linalg.norm(V[cap][:, None] - V[cap][None], axis=2)
        assert np.allclose(np.linalg.norm(gc[:, None] - gc[None], axis=2), d_rest, atol=1e-12)
        assert np.allclose(np.linalg.norm(gc, axis=1), 1.0, atol=1e-6)  # on the sphere: a turn about the centre
        assert np.allclose(G[len(cap):], V[h[len(cap):]] + alpha * (T[len(cap):] - V[h[len(cap):]]), atol=1e-12)
    # the straight split would have crushed the cap halfway: 150 deg chord midpoint at cos(75 deg)
    straight = 0.5 * (V[cap] + T[: len(cap)])
    assert np.linalg.norm(straight, axis=1).min() < 0.4


def test_deform_then_register_beats_plain_nricp_on_a_large_pose_change():
    """Thesis Table 5.4 vs 5.6: cheburashka pose 01 -> 11 (the arms and ears move by up to a
    quarter of the diagonal), template remeshed to ~1700 faces, 12 farthest-point landmarks with
    their ground-truth targets; the pair is built by bench/deform.py's own code."""
    import importlib.util

    pytest.importorskip("pymeshlab")
    if not (DATA / "cragl-hyperspectral-skinning").exists():
        pytest.skip("shared ground-truth pairs not available")
    spec = importlib.util.spec_from_file_location("bench_deform", Path(__file__).resolve().parents[1] / "bench" / "deform.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    from estopmotion.clayreg import deform_then_register
    from estopmotion.geometry import UnitBox
    from estopmotion.landmarks import LandmarkPairs
    from estopmotion.metrics import correspondence_error, surface_distance_report
    from estopmotion.register import register

    src, tgt, lm, lt, gt = bench.make_pair("cheburashka", 1500, 12)
    plain = register(src.V, src.F, tgt.V, tgt.F, lm, lt).V
    _, res = deform_then_register(src, tgt, LandmarkPairs(lm, lt, np.full(len(lm), -1), None), hausdorff_threshold=0.0)
    box = UnitBox.of(tgt.V)
    hd = [surface_distance_report(V, src.F, tgt.V, tgt.F, unit=box, samples=10000)["hausdorff"] for V in (plain, res.V)]
    ce = [correspondence_error(V, gt)["mean"] for V in (plain, res.V)]
    # measured: Hausdorff 0.0275 -> 0.0249, correspondence error 0.0182 -> 0.0158
    assert hd[1] < 0.95 * hd[0] and ce[1] < 0.92 * ce[0]
    assert max(abs(v) for v in res.solver["clay"]["volume_change"]) < 0.01


def test_bad_inputs_are_rejected():
    m = trimesh.creation.icosphere(1)
    V, F = m.vertices, m.faces
    with pytest.raises(LandmarkError):
        deform(V, F, np.array([0, 999]), np.zeros((2, 3)))
    with pytest.raises(LandmarkError):
        deform(V, F, np.array([0, 0]), np.zeros((2, 3)))
    with pytest.raises(LandmarkError):
        deform(V, F, np.array([0, 1]), np.full((2, 3), np.nan))
    with pytest.raises(OptionError):
        DeformOptions(steps=0)
    with pytest.raises(OptionError):
        DeformOptions(stiffness="elastic")
    with pytest.raises(OptionError):
        DeformOptions(material="clay")
    with pytest.raises(OptionError):
        DeformOptions(collapse_floor=1.5)
    with pytest.raises(OptionError):
        DeformOptions(coarse_faces=50)
    # character.toml gives the material as a preset name or a table of constants
    assert DeformOptions(material="plasticine").material.m == 5.0
    assert DeformOptions(material={"E": 2.0, "sigma0": 1.0, "alpha": 1.0, "m": 4.0}).material.n == 0.25


def test_cli_deform_writes_output_steps_and_report(tmp_path, capsys):
    from estopmotion.cli import main
    from estopmotion.landmarks import save_landmarks
    from estopmotion.mesh import Mesh, load_mesh, save_mesh

    m = trimesh.creation.icosphere(2)
    V, F = m.vertices.copy(), m.faces.astype(np.int64)
    src = tmp_path / "ball.obj"
    save_mesh(Mesh(V=V, F=F), src)
    top = np.flatnonzero(V[:, 2] > 0.9)
    bot = np.flatnonzero(V[:, 2] < -0.9)
    pts = np.concatenate([V[top] + [0, 0, 0.3], V[bot]])
    lm = tmp_path / "pull.landmarks.json"
    save_landmarks(lm, np.concatenate([top, bot]), target_point=pts)
    out = tmp_path / "out.obj"
    code = main(["deform", str(src), "--landmarks", str(lm), "--out", str(out), "--report", str(tmp_path / "r.json"),
                 "--steps", "3", "--save-steps", str(tmp_path / "steps"), "--quiet"])
    assert code == 0
    res = load_mesh(out)
    assert res.n_vertices == len(V) and np.array_equal(res.F, F)
    assert res.V[top, 2].mean() - V[top, 2].mean() > 0.2
    assert abs(signed_volume(res.V, res.F) / signed_volume(V, F) - 1) < 0.01
    steps = sorted(p.name for p in (tmp_path / "steps").iterdir())
    assert [s for s in steps if not s.startswith(".")] == [f"step_{k:04d}.obj" for k in range(4)]
    assert (tmp_path / "steps" / ".estopmotion-output").is_file()  # the folder is marked as ours (issue 17)
    rep = json.loads((tmp_path / "r.json").read_text())
    assert len(rep["steps"]) == 3 and rep["frame"] == "source"
    # a bad option value: one error line, exit 2, no output
    bad = tmp_path / "bad.obj"
    code = main(["deform", str(src), "--landmarks", str(lm), "--out", str(bad), "--steps", "0"])
    assert code == 2 and not bad.exists()
    assert "error:" in capsys.readouterr().err
    # landmarks out of range
    save_landmarks(tmp_path / "oor.json", [0, 1, 10_000], target_point=np.zeros((3, 3)) + np.eye(3))
    code = main(["deform", str(src), "--landmarks", str(tmp_path / "oor.json"), "--out", str(bad)])
    assert code == 2 and not bad.exists()


def test_deform_then_register_keeps_both_phases_and_lands_on_the_target():
    from estopmotion.clayreg import deform_then_register
    from estopmotion.landmarks import LandmarkPairs
    from estopmotion.mesh import Mesh
    from estopmotion.metrics import correspondence_error
    from estopmotion.register import register

    def bulge(P):  # a clay-like pose change: the top half drawn up and narrowed
        z = P[:, 2]
        up = np.clip(z, 0, None)
        Q = P.copy()
        Q[:, 2] = z + 0.6 * up ** 2
        Q[:, :2] *= (1.0 - 0.25 * up ** 2)[:, None]
        return Q

    # the target is in another frame (scale 2, rotated, moved) and has other triangles
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])

    def frame(P):
        return 2.0 * P @ R.T + [3.0, -1.0, 0.5]

    src_t = trimesh.creation.icosphere(3)
    tgt_t = trimesh.creation.icosphere(4)
    source = Mesh(V=src_t.vertices.copy(), F=src_t.faces.astype(np.int64))
    target = Mesh(V=frame(bulge(tgt_t.vertices)), F=tgt_t.faces.astype(np.int64))
    gt = frame(bulge(source.V))
    rng = np.random.default_rng(1)
    lm = np.sort(rng.choice(len(source.V), 12, replace=False))
    pairs = LandmarkPairs(lm, gt[lm], np.full(len(lm), -1), None)
    mesh, res = deform_then_register(source, target, pairs, deform_options=DeformOptions(steps=3),
                                     hausdorff_threshold=0.0)
    clay = res.solver["clay"]
    assert clay["steps"] == 3 and len(clay["hausdorff"]) == 3
    assert max(abs(v) for v in clay["volume_change"]) < 0.01
    # the history holds the clay steps (in the target's frame) and then the NRICP steps
    assert len(res.history) > 3
    assert np.allclose(res.history[-1], res.V)
    hd0 = clay["hausdorff"][0]
    assert clay["hausdorff"][-1] < hd0  # the clay steps approach the target
    assert mesh.n_vertices == len(source.V) and np.array_equal(mesh.F, source.F)
    assert res.hausdorff < 0.03
    err = correspondence_error(res.V, gt)["mean"]
    plain = register(source.V, source.F, target.V, target.F, lm, gt[lm])
    assert err < 0.03
    # on this small, smooth bulge plain NRICP is as good as clay + NRICP; since NRICP's embedded-
    # deformation regulariser (8c1e20f) it is ~25 % better here (0.0105 vs 0.0131, the same with
    # the thin-shell solver before the fixed-pattern / CHOLMOD rewrite), so the bound is loose
    assert err <= 1.35 * correspondence_error(plain.V, gt)["mean"]


def test_coarse_copy_carries_the_clay_back_to_full_resolution():
    """``coarse_faces``: the steps run on a decimated copy; the full-resolution poses keep the
    volume, follow the pull like a full-resolution run and keep every face."""
    m = trimesh.creation.icosphere(5)  # 20480 faces
    V, F = m.vertices.copy(), m.faces.astype(np.int64)
    top = np.flatnonzero(V[:, 2] > 0.95)
    bot = np.flatnonzero(V[:, 2] < -0.95)
    h = np.concatenate([top, bot])
    t = V[h].copy()
    t[: len(top)] += [0.2, 0.0, 0.3]
    opts = DeformOptions(steps=3, coarse_faces=2000, coarse_scale=False, coarse_polish=0)
    r = deform(V, F, h, t, options=opts)
    assert len(r.history) == 3 and r.V.shape == V.shape and len(r.stiffness[0]) == len(V)
    vol0 = signed_volume(V, F)
    for P, s in zip(r.history, r.steps):
        assert abs(signed_volume(P, F) / vol0 - 1) < 1e-4 and abs(s.volume_change) < 1e-4
        assert s.collapsed_faces == 0 and s.folded_edges == 0
    # the pulled cap moved most of the way, the held base stayed
    assert np.linalg.norm(r.V[top] - t[: len(top)], axis=1).mean() < 0.25 * 0.36
    assert np.linalg.norm(r.V[bot] - V[bot], axis=1).max() < 0.05
    # the copy's own pose, carried over: the volume restoration moves it by < 2 % of the size
    from estopmotion.coarse import CoarseProxy

    proxy = CoarseProxy.of(V, F, 2000)
    lc, tc, _ = proxy.landmarks(h, t)
    rc = deform(proxy.Vc, proxy.Fc, lc, tc, options=DeformOptions(steps=3))
    assert np.abs(proxy.to_full(rc.V) - r.V).max() < 0.02 * 2.0


def test_resolution_scale_gives_a_coarse_copy_the_full_templates_stretch_and_volume_energy():
    """:class:`ResolutionScale`: the factors count the full-resolution elements (they sum to the
    full template's edges, faces and vertices), and with them a decimated sphere's stretch and
    per-face volume energies under one smooth deformation match the full sphere's to a few per
    cent, where the copy's own energy is ten times lower; bending needs no factor (the
    ``L^2 / A_e`` form is the same integral at every resolution of a uniform mesh)."""
    from estopmotion.coarse import CoarseProxy
    from estopmotion.deform import ResolutionScale

    m = trimesh.creation.icosphere(5)
    V, F = m.vertices.copy(), m.faces.astype(np.int64)
    proxy = CoarseProxy.of(V, F, 2000, method="manifold")
    fine, coarse = ts.shell_model(V, F), ts.shell_model(proxy.Vc, proxy.Fc)
    sc = ResolutionScale.of(proxy.Vc, proxy.Fc, len(V), len(F), len(fine.edges), 0.1)
    assert np.isclose(sc.edge.sum(), len(fine.edges)) and np.isclose(sc.face.sum(), len(F))
    assert np.isclose(sc.vertex.sum(), len(V))

    def warp(X):
        Y = X * [1.15, 1.0, 1.0]
        Y[:, 2] += 0.15 * np.sin(2 * X[:, 0])
        return Y

    def terms(model, X, k_stretch, nu_faces=None):
        E = len(model.edges)
        w = ts.EnergyWeights(k_stretch=k_stretch, k_bend=np.full(E, 10.0), nu=1000.0, landmark=0.0,
                             volume_mode="faces", nu_faces=nu_faces)
        return ts.residuals(model, warp(X), w, np.array([0]), X[:1], jacobian=False)[2]

    full = terms(fine, V, np.full(len(fine.edges), 10.0))
    own = terms(coarse, proxy.Vc, np.full(len(coarse.edges), 10.0))
    scaled = terms(coarse, proxy.Vc, 10.0 * sc.edge, np.full(len(proxy.Fc), sc.volume_faces))
    for name in ("stretch", "volume_faces"):
        assert abs(scaled[name] / full[name] - 1) < 0.1
        assert own[name] / full[name] < 0.2 or own[name] / full[name] > 5
    for k in (3, 4):  # uniform meshes: the bending energy of the same deformation barely changes
        s = trimesh.creation.icosphere(k)
        mk = ts.shell_model(s.vertices, s.faces.astype(np.int64))
        assert abs(terms(mk, s.vertices, np.full(len(mk.edges), 10.0))["bend"] / full["bend"] - 1) < 0.05


def test_carried_offsets_turn_with_the_coarse_faces():
    """``CoarseProxy.to_full(turn=True)`` moves the full template exactly with a rigid motion of
    the copy (the plain displacement blend leaves the offsets from the copy's surface behind)."""
    from scipy.spatial.transform import Rotation

    from estopmotion.coarse import CoarseProxy
    from estopmotion.transforms import apply_transform

    m = trimesh.creation.icosphere(4)
    V = m.vertices * [1.0, 0.6, 0.4] + 0.02 * np.sin(7 * m.vertices)
    proxy = CoarseProxy.of(V, m.faces.astype(np.int64), 500, method="manifold")
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec([0.3, 1.2, 0.4]).as_matrix()
    M[:3, 3] = [1.0, 2.0, 3.0]
    moved = proxy.to_full(apply_transform(M, proxy.Vc), turn=True)
    assert np.abs(moved - apply_transform(M, V)).max() < 1e-12
    assert np.abs(proxy.to_full(proxy.Vc, turn=True) - V).max() < 1e-12
    plain = proxy.to_full(apply_transform(M, proxy.Vc))
    assert np.abs(plain - apply_transform(M, V)).max() > 1e-3


def test_embedding_keeps_each_vertex_on_its_own_side():
    """Where the copy's surface lies nearer the other sheet (a thin plate whose copy is shifted
    up by more than half the plate's thickness), the top's vertices are embedded on the copy's
    top faces, not on the bottom ones that happen to be closer."""
    from estopmotion.closest import SurfaceIndex
    from estopmotion.coarse import _same_side
    from estopmotion.geometry import face_normals, vertex_normals

    fine = trimesh.creation.icosphere(4)
    V, F = fine.vertices * [1.0, 1.0, 0.05], fine.faces.astype(np.int64)
    c = trimesh.creation.icosphere(2)
    Vc, Fc = c.vertices * [1.0, 1.0, 0.05] + [0.0, 0.0, 0.08], c.faces.astype(np.int64)
    n = vertex_normals(V, F)
    top = np.flatnonzero(n[:, 2] > 0.9)
    plain = SurfaceIndex(Vc, Fc).query(V)
    nc = face_normals(Vc, Fc)
    assert (nc[plain.faces[top], 2] < 0).sum() > len(top) // 4  # the bottom sheet is closer
    fixed = _same_side(V, F, Vc, Fc, plain)
    assert (np.einsum("ij,ij->i", n, nc[fixed.faces]) >= 0).all()  # every vertex on a face facing its way
    assert (nc[fixed.faces[top], 2] >= -1e-9).all()  # none on the bottom sheet (the rim is vertical)
    assert np.allclose(np.linalg.norm(fixed.points - V, axis=1), fixed.distances)


def test_scaled_coarse_copy_lands_nearer_the_full_resolution_pose():
    """With :class:`ResolutionScale` the coarse copy minimises (an approximation of) the full
    template's energy, so its carried-back pose is nearer the full-resolution run's than the
    unscaled copy's, and the carried-back poses keep the volume and every face."""
    m = trimesh.creation.icosphere(4)  # 5120 faces
    V, F = m.vertices * [1.0, 0.8, 1.2], m.faces.astype(np.int64)
    top = np.flatnonzero(V[:, 2] > 1.1)
    side = np.flatnonzero(V[:, 0] > 0.95)
    h = np.concatenate([top, side])
    t = V[h].copy()
    t[: len(top)] += [0.3, 0.0, 0.25]
    t[len(top):] += [0.2, 0.1, 0.0]
    full = deform(V, F, h, t, options=DeformOptions(steps=2, coarse_faces=None)).V
    diag = np.linalg.norm(np.ptp(V, axis=0))
    dist = {}
    for scale in (False, True):
        r = deform(V, F, h, t, options=DeformOptions(steps=2, coarse_faces=1000, coarse_scale=scale))
        dist[scale] = np.linalg.norm(r.V - full, axis=1).mean() / diag
        if scale:
            assert all(s.collapsed_faces == 0 and s.folded_edges == 0 and abs(s.volume_change) < 1e-4 for s in r.steps)
    assert dist[True] < 0.5 * dist[False], dist  # measured: 0.0022 against 0.011 of the diagonal


def test_step_hausdorff_is_the_metrics_number():
    """Algorithm 3's per-step test with the target's probes and AABB made once gives exactly
    :func:`estopmotion.metrics.surface_distance_report`'s Hausdorff distance."""
    from estopmotion.geometry import UnitBox
    from estopmotion.inits.deform import StepHausdorff
    from estopmotion.metrics import surface_distance_report

    t = trimesh.creation.icosphere(3)
    VT, FT = t.vertices * [1.0, 0.7, 1.3] + 0.5, t.faces.astype(np.int64)
    box = UnitBox.of(VT)
    test = StepHausdorff(VT, FT, box, 2000)
    s = trimesh.creation.icosphere(2)
    for k in range(3):
        V = s.vertices * (1.0 + 0.1 * k) + [0.4, 0.5, 0.6 + 0.05 * k]
        ref = surface_distance_report(V, s.faces, VT, FT, unit=box, samples=2000)["hausdorff"]
        assert test(V, s.faces.astype(np.int64)) == ref
