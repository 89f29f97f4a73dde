"""Init ``parts`` (issue 12): closed forms of the weights and the blend, a turned part, bad input.

The synthetic case: a lobed dumbbell (egg-shaped cross-sections, so a twist is visible in the
geometry) whose upper half is twisted about its own axis with a smooth transition; the target is
the same analytic shape at another resolution, twisted the same way, so the ground truth of every
template vertex is the analytic twist of its position.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from test_segment import dumbbell
from estopmotion.errors import LandmarkError
from estopmotion.inits.parts import (PartsOptions, blend_similarities, check_part_landmarks, part_transforms,
                                     skinning_weights)
from estopmotion.landmarks import LandmarkPairs, farthest_point_sample
from estopmotion.mesh import Mesh
from estopmotion.segment import make_parts, save_parts


def lobed(nz=40, nt=32):
    V, F = dumbbell(nz, nt)
    th = np.arctan2(V[:, 1], V[:, 0])
    s = np.clip((V[:, 2] - 0.5) / 0.5, 0, 1)
    V = V.copy()
    V[:, :2] *= (1 + 0.3 * np.cos(th) + 0.3 * np.cos(th) * s * s * (3 - 2 * s))[:, None]
    return V, F


def twist(V, angle, z0=-0.5, z1=1.0):
    t = np.clip((V[:, 2] - z0) / (z1 - z0), 0, 1)
    R = Rotation.from_rotvec(np.outer(t * t * (3 - 2 * t) * np.radians(angle), [0, 0, 1.0])).as_matrix()
    return np.einsum("nij,nj->ni", R, V)


def _similarity(angle, axis, s, t):
    T = np.eye(4)
    T[:3, :3] = s * Rotation.from_rotvec(np.radians(angle) * np.asarray(axis, float)).as_matrix()
    T[:3, 3] = t
    return T


def test_weights_sum_to_one_and_are_one_hot_far_from_the_border():
    V, F = dumbbell(31, 24)  # an even number of rings: none at z = 0
    lab = (V[:, 2] > 0).astype(int)
    W = skinning_weights(V, F, lab, 2, 0.05)
    assert np.allclose(W.sum(1), 1.0) and (W >= 0).all()
    far = np.abs(V[:, 2]) > 1.0
    assert np.allclose(W[far, lab[far]], 1.0, atol=0.01)
    # the dumbbell is symmetric under z -> -z: vertex (x, y, z)'s body weight is (x, y, -z)'s top weight
    key = {tuple(np.round(v, 9)): i for i, v in enumerate(V)}
    mirror = np.array([key[tuple(np.round(v * [1, 1, -1], 9))] for v in V])
    assert np.allclose(W[:, 0], W[mirror, 1], atol=1e-9)
    assert ((W[:, 1] > 0.05) & (W[:, 1] < 0.95) & (np.abs(V[:, 2]) < 0.5)).any()  # a blend, not a seam


def test_blend_is_exact_for_one_similarity_and_for_each_part_alone():
    V, F = dumbbell(20, 16)
    T = _similarity(150, [0.3, 0.5, 0.8] / np.linalg.norm([0.3, 0.5, 0.8]), 2.5, [1.0, -2, 3])
    W = np.full((len(V), 2), 0.5)
    out = blend_similarities(V, np.stack([T, T]), W)
    assert np.allclose(out, V @ T[:3, :3].T + T[:3, 3])
    T2 = _similarity(-100, [1, 0, 0], 2.5, [0, 4, 0])
    one_hot = np.zeros((len(V), 2))
    one_hot[:, 1] = 1.0
    assert np.allclose(blend_similarities(V, np.stack([T, T2]), one_hot), V @ T2[:3, :3].T + T2[:3, 3])


def test_part_transforms_from_the_landmarks_on_each_part():
    V, _ = dumbbell(20, 16)
    lab = (V[:, 2] > 0).astype(int)
    T0, T1 = _similarity(10, [0, 0, 1], 1.5, [0, 0, 0]), _similarity(120, [0, 1, 0], 1.5, [1, 1, 1])
    src = np.concatenate([np.flatnonzero(lab == 0)[::40][:4], np.flatnonzero(lab == 1)[::40][:4]])
    tgt = np.where((lab[src] == 0)[:, None], V[src] @ T0[:3, :3].T + T0[:3, 3], V[src] @ T1[:3, :3].T + T1[:3, 3])
    T = part_transforms(V, lab, 2, src, tgt)
    assert np.allclose(T[0], T0, atol=1e-9) and np.allclose(T[1], T1, atol=1e-9)


def test_a_part_without_landmarks_is_named():
    parts = make_parts(np.array([0, 0, 1, 1, 2]), ["body", "head", "tail"])
    pairs = LandmarkPairs(np.array([0, 2]), np.zeros((2, 3)), np.array([-1, -1]), "lm.json")
    with pytest.raises(LandmarkError, match="part 'tail' has no landmark .* add a landmark on 'tail'"):
        check_part_landmarks(parts, pairs, "p.json")


def test_options_validate():
    PartsOptions().validate()
    with pytest.raises(Exception, match="transition"):
        PartsOptions(transition=0).validate()
    with pytest.raises(Exception, match="profile"):
        PartsOptions(profile="yes").validate()


@pytest.mark.parametrize("angle", [60, 90, 150])
def test_a_twisted_part_is_registered_better_than_by_whole_body_nricp(angle, tmp_path):
    from estopmotion.inits import get_init
    from estopmotion.metrics import correspondence_error

    V, F = lobed(30, 24)
    Vt, Ft = lobed(41, 29)  # the target: another tessellation of the same shape
    gt, Vt = twist(V, angle), twist(Vt, angle)
    parts = make_parts((V[:, 2] > 0.25).astype(int), ["body", "top"])
    save_parts(tmp_path / "p.json", parts, F)
    li = farthest_point_sample(V, 12)
    pairs = LandmarkPairs(li, gt[li], np.full(len(li), -1))
    src, tgt = Mesh(V, F), Mesh(Vt, Ft)
    m_p, r_p = get_init("parts").load()(src, tgt, pairs, {"parts": PartsOptions(parts=str(tmp_path / "p.json"))},
                                        None)
    m_r, _ = get_init("rigid").load()(src, tgt, pairs, {}, None)
    e_p, e_r = correspondence_error(m_p.V, gt), correspondence_error(m_r.V, gt)
    # at 150 degrees on this coarse mesh NRICP's last stiffness level folds one face at the neck (the
    # start has none; the bench's finer mesh has none after the finish either)
    assert r_p.guard["flipped_faces"] <= (angle == 150) and r_p.solver["parts"]["start_guard"]["flipped_faces"] == 0
    assert r_p.solver["parts"]["sizes"] == [int(x) for x in parts.sizes()]
    # the targets (mean < 0.5 %, max < 3 % of the diagonal) at every angle, with the joint's
    # profile fitted to the scan (PartsOptions.profile; bench/register.py --parts)
    assert r_p.solver["parts"]["profile"]["kept"]
    assert e_p["mean"] < 0.005 and e_p["mean"] < 0.5 * e_r["mean"]  # fractions of the diagonal
    assert e_p["max"] < 0.03 and e_p["max"] < 0.6 * e_r["max"]


def test_cli_register_with_parts_and_its_bad_input(tmp_path, capsys):
    import json

    from estopmotion.cli import main
    from estopmotion.io import save_mesh
    from estopmotion.landmarks import save_landmarks

    V, F = lobed(16, 12)
    Vt = twist(V, 60)
    save_mesh(Mesh(V, F), tmp_path / "a.obj")
    save_mesh(Mesh(Vt, F), tmp_path / "b.obj")
    li = farthest_point_sample(V, 10)
    save_landmarks(tmp_path / "lm.json", li, target_vertex=li)
    parts = make_parts((V[:, 2] > 0.25).astype(int), ["body", "top"])
    save_parts(tmp_path / "p.json", parts, F)
    base = ["register", str(tmp_path / "a.obj"), str(tmp_path / "b.obj"), "--landmarks", str(tmp_path / "lm.json"),
            "--out", str(tmp_path / "r.obj"), "-q"]
    assert main(base + ["--parts", str(tmp_path / "p.json")]) == 2
    assert "--parts is for --init parts" in capsys.readouterr().err
    save_parts(tmp_path / "other.json", make_parts(np.zeros(len(V) + 1, int)), np.array([[0, 1, 2]]))
    assert main(base + ["--init", "parts", "--parts", str(tmp_path / "other.json")]) == 2
    assert "another mesh" in capsys.readouterr().err and not (tmp_path / "r.obj").exists()
    lab = parts.labels.copy()
    lab[np.argmax(V[:, 2] * (lab == 1) - 10 * np.isin(np.arange(len(V)), li))] = 2  # a part no landmark is on
    save_parts(tmp_path / "three.json", make_parts(lab, ["body", "top", "tip"]), F)
    assert main(base + ["--init", "parts", "--parts", str(tmp_path / "three.json")]) == 2
    err = capsys.readouterr().err
    assert "part 'tip' has no landmark" in err and err.count("\n") == 1 and not (tmp_path / "r.obj").exists()
    save_parts(tmp_path / "sp.json", make_parts((Vt[:, 2] > 0.25).astype(int), ["body", "head"]), F)
    assert main(base + ["--init", "parts", "--parts", str(tmp_path / "p.json"), "--scan-parts",
                        str(tmp_path / "sp.json")]) == 2
    assert "scan part 'head' is not a part of the template" in capsys.readouterr().err
    save_parts(tmp_path / "sp.json", make_parts((Vt[:, 2] > 0.25).astype(int), ["body", "top"]), F)
    assert main(base + ["--init", "parts", "--parts", str(tmp_path / "p.json"), "--scan-parts",
                        str(tmp_path / "sp.json"), "--report", str(tmp_path / "r.json")]) == 0
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["init"] == "parts" and rep["solver"]["parts"]["parts"] == ["body", "top"]
    assert rep["solver"]["parts"]["scan_parts"] == ["body", "top"]


def test_project_parts_key_is_checked_before_any_work(tmp_path):
    import shutil

    from estopmotion.errors import ProjectError
    from estopmotion.pipeline.validate import prepare

    from test_pipeline import demo_dir

    shutil.copytree(demo_dir(), tmp_path / "p")
    toml = tmp_path / "p" / "character.toml"
    text = toml.read_text()
    toml.write_text(text.replace('init = "deform"', 'init = "rigid"\nparts = "parts.json"'))
    with pytest.raises(ProjectError, match="parts is for init"):
        prepare(toml)
    toml.write_text(text.replace('init = "deform"', 'init = "parts"\nparts = "parts.json"'))
    with pytest.raises(ProjectError, match="does not exist"):
        prepare(toml)
    V, F = dumbbell(10, 8)
    save_parts(tmp_path / "p" / "parts.json", make_parts(np.zeros(len(V), int)), F)
    from estopmotion.segment import PartsError

    with pytest.raises(PartsError, match="another mesh"):
        prepare(toml)
    from estopmotion.io import load_mesh

    tm = load_mesh(tmp_path / "p" / "template.obj")
    lab = np.zeros(tm.n_vertices, int)
    lab[np.argmax(tm.V[:, 0])] = 1  # one vertex alone: no landmark on it
    save_parts(tmp_path / "p" / "parts.json", make_parts(lab, ["fish", "nose"]), tm.F)
    with pytest.raises(LandmarkError, match="part 'nose' has no landmark"):
        prepare(toml)
    toml.write_text(text.replace('init = "deform"', 'init = "parts"\nparts = "auto"'))
    assert prepare(toml).options["parts"].parts == "auto"


def test_part_rejection_cancels_exactly_the_pairs_on_other_parts():
    """Every scan face labelled with the other part: all data pairs are rejected, which is what
    ``max_distance`` = 1e-12 does (the reverse term is left in both)."""
    from estopmotion.inits.parts import part_rejection_term
    from estopmotion.register import NricpOptions, register
    from estopmotion.register import nricp as nr

    V, F = lobed(16, 12)
    Vt = twist(V, 30) * 1.05
    li = farthest_point_sample(V, 8)
    opts = NricpOptions(coarse_faces=None)
    nr.EXTRA_TERMS["part_rejection"] = part_rejection_term(np.zeros(len(V), int), np.ones(len(F), int))
    try:
        rejected = register(V, F, Vt, F, li, Vt[li], options=opts, compute_metrics=False)
    finally:
        nr.EXTRA_TERMS.pop("part_rejection")
    alone = register(V, F, Vt, F, li, Vt[li], options=NricpOptions(coarse_faces=None, max_distance=1e-12),
                     compute_metrics=False)
    free = register(V, F, Vt, F, li, Vt[li], options=opts, compute_metrics=False)
    assert np.allclose(rejected.V, alone.V, atol=1e-7)
    assert not np.allclose(free.V, alone.V, atol=1e-4)
    nr.EXTRA_TERMS["part_rejection"] = part_rejection_term(np.zeros(len(V), int), np.zeros(len(F), int))
    try:  # every pair on its own part: nothing rejected
        same = register(V, F, Vt, F, li, Vt[li], options=opts, compute_metrics=False)
    finally:
        nr.EXTRA_TERMS.pop("part_rejection")
    assert np.allclose(same.V, free.V, atol=1e-10)


def test_the_screw_blend_turns_a_joint_vertex_by_its_weight_times_the_angle():
    """Two parts turned 0 and 150 degrees about the same axis (through a point off the origin):
    the log-linear blend (Alexa 2002) turns a vertex of weight w by exactly w * 150 degrees about
    that axis; dual quaternions do not (they are 10-15 degrees off at this angle)."""
    from estopmotion.inits.parts import blend_rigid_log

    rng = np.random.default_rng(0)
    Y = rng.normal(size=(50, 3))
    w = rng.uniform(0, 1, 50)
    W = np.stack([1 - w, w], 1)
    p = np.array([0.5, -1.0, 2.0])
    R1 = Rotation.from_rotvec(np.radians(150) * np.array([0, 0, 1.0])).as_matrix()
    R = np.stack([np.eye(3), R1])
    t = np.stack([np.zeros(3), p - R1 @ p])  # the turn about the axis through p
    out = blend_rigid_log(R, t, W, Y)
    want = np.einsum("nij,nj->ni", Rotation.from_rotvec(np.outer(np.radians(150) * w, [0, 0, 1])).as_matrix(), Y - p) + p
    assert np.allclose(out, want, atol=1e-9)
    T = np.stack([np.eye(4), np.eye(4)])
    T[1, :3, :3], T[1, :3, 3] = R1, t[1]
    dq = blend_similarities(Y, T, W, center=np.zeros(3), blend="dq")
    assert np.abs(dq - want).max() > 0.05  # the case the screw blend is for


def test_a_landmark_in_a_joint_asks_for_the_weight_that_placed_it():
    """A landmark moved by the blend of its part (identity) and the other part (90 degrees) with
    weight 0.3 gets 0.3 back; one moved by its own part alone gets no anchor."""
    from estopmotion.inits.parts import landmark_weights

    V, _ = dumbbell(20, 16)
    lab = (V[:, 2] > 0).astype(int)
    T = np.stack([np.eye(4), _similarity(90, [0, 0, 1], 1.0, [0, 0, 0])])
    v_joint = int(np.flatnonzero(lab == 0)[np.argmax(V[lab == 0, 0] + V[lab == 0, 2])])
    v_rigid = int(np.flatnonzero(lab == 0)[0])
    src = np.array([v_joint, v_rigid])
    W = np.zeros((2, 2))
    W[0] = [0.7, 0.3]
    W[1] = [1.0, 0.0]
    tgt = blend_similarities(V[src], T, W, center=V.mean(0), blend="log")
    ids, vals = landmark_weights(V, lab, T, src, tgt, blend="log")
    assert list(ids) == [v_joint] and np.allclose(vals, [[0.7, 0.3]], atol=1e-9)


def test_a_part_with_one_landmark_swings_about_its_joint():
    """A two-part bar bent 90 degrees at its middle, one landmark on the moved end: the moved
    part is hinged at the joint (its border ring stays on the fixed part's motion) and its
    landmark is met, where a translation alone would pull the joint apart."""
    from estopmotion.inits.parts import part_transforms

    V, F = dumbbell(24, 16)
    lab = (V[:, 2] > 0).astype(int)
    ring = np.unique(F[(lab[F] == 1).any(1) & (lab[F] == 0).any(1)])
    ring = ring[lab[ring] == 1]
    c = V[ring].mean(0)  # the joint: the centre of part 1's border ring
    R = Rotation.from_rotvec(np.radians(60) * np.array([1.0, 0, 0])).as_matrix()
    moved = np.where((lab == 1)[:, None], (V - c) @ R.T + c, V)  # part 1 turned 60 degrees about the joint
    base = np.flatnonzero(lab == 0)
    src = np.concatenate([base[farthest_point_sample(V[base], 6)], [int(np.argmax(V[:, 2]))]])
    T = part_transforms(V, lab, 2, src, moved[src], F=F)
    tip = src[-1]
    assert np.linalg.norm(V[tip] @ T[1, :3, :3].T + T[1, :3, 3] - moved[tip]) < 0.02
    assert np.linalg.norm(c @ T[1, :3, :3].T + T[1, :3, 3] - c) < 0.02  # the joint stays where it was
    T_old = part_transforms(V, lab, 2, src, moved[src])  # without the faces: translated only
    assert np.abs(V[ring] @ T_old[1, :3, :3].T + T_old[1, :3, 3] - moved[ring]).max() > 0.5


def test_project_scan_parts_per_pose_are_checked_and_reach_the_init(tmp_path):
    """``[[poses]] scan_parts``: only with init parts and a template parts file; a scan parts file
    naming a part the template lacks is refused before any work; a good one is an input of the run."""
    import shutil

    from estopmotion.errors import ProjectError
    from estopmotion.io import load_mesh
    from estopmotion.pipeline.validate import prepare
    from estopmotion.segment import PartsError

    from test_pipeline import demo_dir

    shutil.copytree(demo_dir(), tmp_path / "p")
    d = tmp_path / "p"
    toml = d / "character.toml"
    text = toml.read_text()
    tm, scan = load_mesh(d / "template.obj"), load_mesh(d / "pose_1.obj")
    save_parts(d / "parts.json", make_parts((tm.V[:, 0] > np.median(tm.V[:, 0])).astype(int), ["back", "front"]), tm.F)
    with_sp = text.replace('landmarks = "template_to_pose_1.landmarks.json"',
                           'landmarks = "template_to_pose_1.landmarks.json"\nscan_parts = "pose_1.parts.json"')
    assert with_sp != text
    toml.write_text(with_sp)
    with pytest.raises(ProjectError, match="scan_parts, which needs .*init = \"parts\""):
        prepare(toml)
    toml.write_text(with_sp.replace('init = "deform"', 'init = "parts"\nparts = "parts.json"'))
    lab = (scan.V[:, 0] > np.median(scan.V[:, 0])).astype(int)
    save_parts(d / "pose_1.parts.json", make_parts(lab, ["back", "nose"]), scan.F)
    with pytest.raises(PartsError, match="scan part 'nose' is not a part of the template"):
        prepare(toml)
    save_parts(d / "pose_1.parts.json", make_parts(lab, ["back", "front"]), scan.F)
    inputs = prepare(toml)
    assert inputs.project.poses[1].scan_parts == d / "pose_1.parts.json"
    assert str(d / "pose_1.parts.json") in inputs.digests


def test_icp_of_a_part_core_recovers_its_rigid_motion():
    """Part 1 of a lobed dumbbell turned 40 degrees about a tilted axis; its similarity started
    5 degrees off: ICP of the part's core on the moved surface brings it within a seventh of that
    (point-to-point ICP converges slowly along a nearly round surface)."""
    from estopmotion.closest import SurfaceIndex
    from estopmotion.geometry import vertex_normals
    from estopmotion.inits.parts import icp_parts

    V, F = lobed(30, 24)
    lab = (V[:, 2] > 0.25).astype(int)
    T1 = _similarity(40, np.array([0.2, 0.3, 1.0]) / np.linalg.norm([0.2, 0.3, 1.0]), 1.0, [0.1, -0.2, 0.3])
    moved = np.where((lab == 1)[:, None], V @ T1[:3, :3].T + T1[:3, 3], V)
    W = np.stack([1.0 - lab, lab], 1).astype(float)
    T = np.stack([np.eye(4), _similarity(5, [1, 0, 0], 1.0, [0, 0, 0]) @ T1])
    src = farthest_point_sample(V, 8)
    out = icp_parts(V, F, T, W, SurfaceIndex(moved, F), vertex_normals(moved, F), src, moved[src])
    core = lab == 1
    err_before = np.abs(V[core] @ T[1, :3, :3].T + T[1, :3, 3] - moved[core]).max()
    err_after = np.abs(V[core] @ out[1, :3, :3].T + out[1, :3, 3] - moved[core]).max()
    assert err_before > 0.1 and err_after < 0.15 * err_before and np.allclose(out[0], np.eye(4), atol=1e-6)


def test_arap_to_landmarks_turns_the_start_with_landmarks_turned_rigidly():
    """Landmarks all turned 70 degrees about a tilted axis and moved: the start turns and moves
    with them (a rigid motion is the zero of the ARAP energy and the only one that meets landmarks
    off a line; from the unturned start the local/global iteration needs ~100 steps to get there
    with 12 landmarks, 400 with 4)."""
    from estopmotion.inits.parts import arap_to_landmarks

    V, F = lobed(30, 24)
    T = _similarity(70, np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0]), 1.0, [0.5, 1.0, -2.0])
    moved = V @ T[:3, :3].T + T[:3, 3]
    src = farthest_point_sample(V, 12)
    out = arap_to_landmarks(V, F, V, src, moved[src], iters=100, tol=1e-12)
    assert np.abs(out[src] - moved[src]).max() < 1e-9  # handles exact
    assert np.abs(out - moved).max() < 1e-3 * np.ptp(V, axis=0).max()


def test_arap_to_landmarks_bends_a_blended_start_onto_its_landmarks_keeping_its_edges():
    """A dumbbell's blended start turned 70 degrees at its waist where the landmarks on the upper
    end say 90: they land exactly, no face flips, and the start's edges keep their lengths far
    better than with a harmonic interpolation of the landmarks' residuals (which shears the bar)."""
    import scipy.sparse as sp

    from estopmotion.geometry import UnitBox, cotangent_laplacian, unique_edges
    from estopmotion.inits.parts import arap_to_landmarks
    from estopmotion.metrics import fold_guard
    from estopmotion.sparse import SPDFactor

    V, F = dumbbell(40, 16)
    lab = (V[:, 2] > 0).astype(int)
    W = skinning_weights(V, F, lab, 2, 0.05)
    turn = lambda a: np.stack([np.eye(4), _similarity(a, [1, 0, 0], 1.0, [0, 0, 0])])  # noqa: E731
    X = blend_similarities(V, turn(70), W, blend="log")
    top, bottom = np.flatnonzero(V[:, 2] > 1.5), np.flatnonzero(V[:, 2] < -1.5)
    src = np.concatenate([bottom[::7], top[::7]])
    tgt = blend_similarities(V, turn(90), W, blend="log")[src]
    out = arap_to_landmarks(V, F, X, src, tgt)
    E = unique_edges(F)
    stretch = lambda Y: np.abs(np.linalg.norm(Y[E[:, 0]] - Y[E[:, 1]], axis=1)  # noqa: E731
                               / np.linalg.norm(X[E[:, 0]] - X[E[:, 1]], axis=1) - 1).mean()
    L = -cotangent_laplacian(V, F)
    free = np.setdiff1d(np.arange(len(V)), src)
    harmonic = X.copy()
    harmonic[src] = tgt
    harmonic[free] += SPDFactor(sp.csr_matrix(L[free][:, free])).solve(-(L[free][:, src] @ (tgt - X[src])))
    assert np.abs(out[src] - tgt).max() < 1e-12
    assert fold_guard(V, out, F, scale0=UnitBox.of(V).scale, scale=UnitBox.of(out).scale)["flipped_faces"] == 0
    assert stretch(out) < 0.5 * stretch(harmonic), (stretch(out), stretch(harmonic))


def test_the_blended_finish_is_kept_unless_another_is_clearly_closer():
    from types import SimpleNamespace

    from estopmotion.inits.parts import FINISH_MARGIN, _closest_finish

    r = lambda c: SimpleNamespace(fit={"chamfer": c})  # noqa: E731
    assert _closest_finish([r(1.0), r(0.5 * (1 + FINISH_MARGIN))]) == 0  # a little closer: not enough
    assert _closest_finish([r(1.0), r(0.9 * FINISH_MARGIN), r(0.5)]) == 2
    assert _closest_finish([SimpleNamespace(fit={}), r(0.1)]) == 0  # without metrics: the first
    with pytest.raises(Exception, match="arap_inner"):
        PartsOptions(arap_inner=0).validate()


def test_arap_to_landmarks_leaves_a_shell_without_landmarks_where_it_was():
    """A second, separate shell with no landmark on it (an eye, a button): the system stays
    solvable and that shell stays at its start while the landmarks on the first are met."""
    from estopmotion.inits.parts import arap_to_landmarks

    V, F = dumbbell(20, 16)
    V2, F2 = np.vstack([V, 0.2 * V + [3.0, 0, 0]]), np.vstack([F, F + len(V)])
    src = farthest_point_sample(V, 6)
    tgt = V[src] + [0.0, 0.0, 0.3]
    out = arap_to_landmarks(V2, F2, V2, src, tgt)
    assert np.abs(out[src] - tgt).max() < 1e-12 and np.isfinite(out).all()
    assert np.abs(out[len(V):] - V2[len(V):]).max() < 1e-6
    assert np.abs(out[:len(V)] - (V + [0.0, 0.0, 0.3])).max() < 1e-3  # a translation: met rigidly


def test_profile_values_rise_from_zero_to_one_and_zero_parameters_are_the_identity():
    from estopmotion.inits.parts import PROFILE_KNOTS, profile_values

    rng = np.random.default_rng(3)
    for x in rng.normal(0, 3, (20, len(PROFILE_KNOTS) - 1)):
        G = profile_values(x)
        assert G[0] == 0 and np.isclose(G[-1], 1) and (np.diff(G) >= 0).all()
    assert np.allclose(profile_values(np.zeros(len(PROFILE_KNOTS) - 1)), PROFILE_KNOTS)


def test_the_axis_of_a_joint_of_a_surface_of_revolution_is_its_axis():
    """Dumbbell cut at z = 0.25: the border loop is a ring about z, so the joint's axis is +z
    (towards the upper part) through a point on it."""
    from estopmotion.inits.parts import joint_axis

    V, F = dumbbell(30, 24)
    lab = (V[:, 2] > 0.25).astype(int)
    c, d = joint_axis(V, F, lab, 0, 1)
    assert np.allclose(d, [0, 0, 1], atol=1e-9) and np.allclose(c[:2], 0, atol=1e-9) and 0.1 < c[2] < 0.4
    c2, d2 = joint_axis(V, F, lab, 1, 0)
    assert np.allclose(d2, -d) and np.allclose(c2, c)
    assert joint_axis(V, F, np.zeros(len(V), dtype=int), 0, 1) is None


def test_profile_weights_keep_the_sum_and_zero_parameters_grow_linearly_along_the_axis():
    from estopmotion.inits.parts import PROFILE_KNOTS, joint_coordinates, profile_weights

    V, F = dumbbell(30, 24)
    lab = (V[:, 2] > 0.25).astype(int)
    W = skinning_weights(V, F, lab, 2, 0.05)
    joints = joint_coordinates(V, F, lab, W)
    ids, u = joints[0], joints[3]
    Wp = profile_weights(W, joints, np.zeros((1, len(PROFILE_KNOTS) - 1)))
    assert np.allclose(Wp.sum(1), 1) and np.allclose(Wp[ids, 1], u)
    z = V[ids, 2]
    assert np.allclose(u, (z - z.min()) / (z.max() - z.min()))  # the axial coordinate is z, scaled
    out = np.setdiff1d(np.arange(len(V)), ids)
    assert np.array_equal(Wp[out], W[out])


def test_a_fitted_profile_recovers_the_transition_that_made_the_scan():
    """The scan is the template blended with a smoothstep profile along the joint (upper part
    turned 120 degrees about z): fitted from the linear profile, the weights come within a few
    hundredths of the smoothstep's and the blend onto the scan within 0.2 % of the diagonal."""
    from estopmotion.closest import SurfaceIndex
    from estopmotion.geometry import bounding_box_diagonal, vertex_normals
    from estopmotion.inits.parts import PROFILE_KNOTS, fit_profiles, joint_coordinates, profile_weights

    V, F = lobed(30, 24)
    lab = (V[:, 2] > 0.25).astype(int)
    W = skinning_weights(V, F, lab, 2, 0.05)
    T = np.stack([np.eye(4), _similarity(120, [0, 0, 1], 1.0, [0, 0, 0])])
    joints = joint_coordinates(V, F, lab, W)
    G = PROFILE_KNOTS ** 2 * (3 - 2 * PROFILE_KNOTS)
    W_true = profile_weights(W, joints, np.log(np.diff(G))[None])
    scan = blend_similarities(V, T, W_true, blend="log")
    src = farthest_point_sample(V, 12)
    Wf = fit_profiles(V, F, lab, T, W, SurfaceIndex(scan, F), vertex_normals(scan, F), src, scan[src])
    assert np.allclose(Wf.sum(1), 1)
    assert np.abs(Wf - W_true).max() < 0.05 < np.abs(W - W_true).max()
    err = np.linalg.norm(blend_similarities(V, T, Wf, blend="log") - scan, axis=1).max()
    assert err < 0.002 * bounding_box_diagonal(V)


def test_a_start_already_on_its_scan_keeps_its_own_profile():
    """The guard of the profile start: when the scan is the blended start itself (distance 0), no
    fit can bring it closer, so the given start, weights and fold guard come back unchanged."""
    from estopmotion.closest import SurfaceIndex
    from estopmotion.geometry import vertex_normals
    from estopmotion.inits.parts import _profile_start
    from estopmotion.metrics import fold_guard

    V, F = lobed(30, 24)
    parts = make_parts((V[:, 2] > 0.25).astype(int), ["body", "top"])
    W = skinning_weights(V, F, parts.labels, 2, 0.05)
    T = np.stack([np.eye(4), _similarity(90, [0, 0, 1], 1.0, [0, 0, 0])])
    X = blend_similarities(V, T, W, blend="log")
    src = farthest_point_sample(V, 12)
    guard = fold_guard(V, X, F)
    out, Wo, go, info = _profile_start(Mesh(V, F), parts, src, X[src], (SurfaceIndex(X, F), vertex_normals(X, F)),
                                       "log", X, W, guard, T, W)
    assert not info["kept"] and info["distance"][0] < 1e-12
    assert out is X and Wo is W and go is guard


def test_a_fitted_axis_recovers_a_transition_across_a_slanted_border():
    """The parts split by a slanted plane (z + 0.4 x = 0.25), the scan blended with a smoothstep
    along z: the border loop's normal is 22 degrees off z, so a profile on that axis cannot
    match, and fitting the axis too (``fit_axis``) recovers the weights; with a zero tilt the
    tilted coordinate is the border-normal one."""
    from estopmotion.closest import SurfaceIndex
    from estopmotion.geometry import bounding_box_diagonal, vertex_normals
    from estopmotion.inits.parts import (PROFILE_KNOTS, _profile_rows, _tilted_coordinate, fit_profiles,
                                         joint_axis, joint_coordinates)

    V, F = lobed(30, 24)
    lab = (V[:, 2] + 0.4 * V[:, 0] > 0.25).astype(int)
    W = skinning_weights(V, F, lab, 2, 0.05)
    ids, lo, hi, u, pair = joint_coordinates(V, F, lab, W)
    c, d = joint_axis(V, F, lab, 0, 1)
    assert 15 < np.degrees(np.arccos(d[2])) < 30
    e1 = np.linalg.svd(d[None])[2][1]
    assert np.allclose(_tilted_coordinate(V, ids, pair, [(c, d, e1, np.cross(d, e1))], np.zeros((1, 2))), u)
    z = V[ids, 2]
    uz = (z - z.min()) / (z.max() - z.min())
    G = PROFILE_KNOTS ** 2 * (3 - 2 * PROFILE_KNOTS)
    W_true = W.copy()
    W_true[ids] = _profile_rows(W[ids], lo, hi, uz, pair, np.log(np.diff(G))[None])
    T = np.stack([np.eye(4), _similarity(120, [0, 0, 1], 1.0, [0, 0, 0])])
    scan = blend_similarities(V, T, W_true, blend="log")
    src = farthest_point_sample(V, 12)
    index, nrm = SurfaceIndex(scan, F), vertex_normals(scan, F)
    err = {}
    for fit_axis in (False, True):
        Wf = fit_profiles(V, F, lab, T, W, index, nrm, src, scan[src], fit_axis=fit_axis)
        err[fit_axis] = np.linalg.norm(blend_similarities(V, T, Wf, blend="log") - scan, axis=1).max()
    diag = bounding_box_diagonal(V)
    assert err[True] < 0.005 * diag < 0.02 * diag < err[False]
def test_the_continuation_schedule_is_geometric_between_the_default_ends():
    """Every level lowers the stiffness by the same factor, from NricpOptions' first to its last
    level; the part init's options and NRICP's accept it, and an increasing one is refused."""
    from estopmotion.inits.parts import ARAP_STIFFNESS, continuation_schedule
    from estopmotion.register import NricpOptions

    a = np.asarray(continuation_schedule(50.0, 0.4, 16))
    assert len(a) == 16 and a[0] == 50.0 and abs(a[-1] - 0.4) < 1e-12
    ratio = a[1:] / a[:-1]
    assert np.allclose(ratio, (0.4 / 50.0) ** (1 / 15), rtol=1e-12, atol=0) and (ratio < 1).all()
    assert ARAP_STIFFNESS == continuation_schedule() and ARAP_STIFFNESS[-1] == pytest.approx(NricpOptions().stiffness[-1])
    assert continuation_schedule(3.0, 3.0, 1) == (3.0,)
    NricpOptions(stiffness=ARAP_STIFFNESS).validate()
    PartsOptions().validate()
    PartsOptions(arap_stiffness=None).validate()
    for bad in ((1.0, 2.0), (), (1.0, -1.0)):
        with pytest.raises(Exception, match="arap_stiffness"):
            PartsOptions(arap_stiffness=bad).validate()
    with pytest.raises(Exception, match="schedule"):
        continuation_schedule(0.4, 50.0)


def _twisted_top(tmp_path):
    """A lobed template and its re-meshed copy with the top turned 90 degrees, the parts file
    ``p.json`` (body / top) in ``tmp_path`` and 12 farthest-point landmarks on the ground truth:
    ``(V, F, Vt, Ft, gt, li, pairs)``."""
    V, F = lobed(24, 20)
    Vt, Ft = lobed(31, 23)
    gt, Vt = twist(V, 90), twist(Vt, 90)
    save_parts(tmp_path / "p.json", make_parts((V[:, 2] > 0.25).astype(int), ["body", "top"]), F)
    li = farthest_point_sample(V, 12)
    pairs = LandmarkPairs(li, gt[li], np.full(len(li), -1))
    return V, F, Vt, Ft, gt, li, pairs


def test_the_arap_finish_runs_the_continuation_schedule(tmp_path, monkeypatch):
    """On a large pose (``large_pose`` 0 makes every pose one) the ARAP start's finish runs one
    NRICP level per entry of ``arap_stiffness`` (else the registration options' six), and lands
    its landmarks as the other does."""
    import estopmotion.inits.parts as parts_mod
    from estopmotion.inits import get_init
    from estopmotion.register import NricpOptions

    V, F, Vt, Ft, gt, li, pairs = _twisted_top(tmp_path)
    monkeypatch.setattr(parts_mod, "_closest_finish", lambda results, margin=0.9: 1)  # keep the ARAP finish
    six = len(NricpOptions().stiffness)
    for sched, large, levels in ((parts_mod.continuation_schedule(50.0, 0.4, 9), 0.0, 9), (None, 0.0, six),
                                 (parts_mod.continuation_schedule(50.0, 0.4, 9), 0.5, six)):
        opt = {"parts": PartsOptions(parts=str(tmp_path / "p.json"), arap_stiffness=sched, large_pose=large,
                                     arap_dense_weight=0.0)}  # (the schedule alone)
        mesh, res = get_init("parts").load()(Mesh(V, F), Mesh(Vt, Ft), pairs, opt, None)
        info = res.solver["parts"]
        assert info["start"] == "arap" and info["large_pose"] == (large == 0.0) and 0 < info["landmark_miss"] < 0.5
        assert len(res.level_iterations) == levels
        assert np.linalg.norm(mesh.V[li] - gt[li], axis=1).max() < 1e-2 * np.linalg.norm(np.ptp(Vt, axis=0))


def test_landmark_miss_is_the_mean_landmark_distance_over_the_scan_diagonal():
    """0 for a start on its landmarks; a start moved by ``d`` misses by ``d`` over the scan's diagonal."""
    from estopmotion.geometry import bounding_box_diagonal
    from estopmotion.inits.parts import landmark_miss

    V, _ = lobed(12, 10)
    ids = np.array([0, 5, 17, 40])
    scan = 2.0 * V
    assert landmark_miss(V, ids, V[ids], scan) == 0.0
    shift = np.array([0.3, -0.4, 0.0])  # |shift| = 0.5
    assert landmark_miss(V + shift, ids, V[ids], scan) == pytest.approx(0.5 / bounding_box_diagonal(scan), rel=1e-12)
    assert landmark_miss(V, ids[:0], V[ids[:0]], scan) == 0.0
    with pytest.raises(Exception, match="large_pose"):
        PartsOptions(large_pose=-1.0).validate()
    with pytest.raises(Exception, match="arap_dense_weight"):
        PartsOptions(arap_dense_weight=float("nan")).validate()


def _strip(m: int):
    """A strip of ``2 (m + 1)`` vertices ``(i, 0, 0)`` and ``(i, 1, 0)``, ``i = 0..m``, two
    triangles per unit square (the diagonal from ``(i, 0)`` to ``(i + 1, 1)``)."""
    V = np.array([(i, j, 0.0) for i in range(m + 1) for j in (0, 1)], dtype=float)
    F = np.array([f for i in range(m) for f in ((2 * i, 2 * i + 2, 2 * i + 3), (2 * i, 2 * i + 3, 2 * i + 1))])
    return V, F


def test_landmark_gap_is_the_farthest_edge_path_to_a_landmark_over_the_diagonal():
    """On a strip of ``m`` unit squares, a landmark at one bottom corner is ``m - 1 + sqrt 2``
    edges' length from the far top corner (one diagonal, then along the top row); a second
    landmark at the far end leaves the middle of the strip farthest; more landmarks never lengthen
    the gap; a piece without a landmark is infinitely far."""
    from estopmotion.inits.parts import landmark_gap

    m = 10
    V, F = _strip(m)
    diag = np.sqrt(m ** 2 + 1.0)
    assert landmark_gap(V, F, [0]) == pytest.approx((m - 1 + np.sqrt(2)) / diag, rel=1e-12)
    both = landmark_gap(V, F, [0, 2 * m])  # (0, 0) and (m, 0): the top vertex (5, 1) is 4 + sqrt 2 from either
    assert both == pytest.approx((m / 2 - 1 + np.sqrt(2)) / diag, rel=1e-12)
    assert landmark_gap(V, F, [0, 2 * m, m]) <= both < landmark_gap(V, F, [0])
    assert landmark_gap(2.5 * V, F, [0]) == pytest.approx(landmark_gap(V, F, [0]), rel=1e-12)  # scale-free
    V2, F2 = np.vstack([V, V + [0, 0, 5.0]]), np.vstack([F, F + len(V)])
    assert landmark_gap(V2, F2, [0]) == np.inf


def test_a_large_pose_far_from_its_landmarks_gets_the_gap_dense_weight(tmp_path, monkeypatch):
    """The ARAP finish of a large pose pulls towards the dense matches with ``gap_dense_weight``
    when the landmark gap exceeds ``landmark_gap``, else with ``arap_dense_weight``; the blended
    start's finish keeps the registration options' weight, and the gap is recorded."""
    import importlib

    import estopmotion.inits.parts as parts_mod
    from estopmotion.inits import get_init

    reg = importlib.import_module("estopmotion.register")  # the package (``estopmotion.register`` is also its function)

    V, F, Vt, Ft, gt, li, pairs = _twisted_top(tmp_path)
    gap = parts_mod.landmark_gap(V, F, li)
    assert 0 < gap < 1
    seen, register = [], reg.register

    def spy(*a, options, **kw):
        seen.append(options.dense_weight)
        return register(*a, options=options, **kw)

    monkeypatch.setattr(reg, "register", spy)
    for limit, want in ((0.5 * gap, 2.0), (2.0 * gap, 0.5)):
        seen.clear()
        opt = {"parts": PartsOptions(parts=str(tmp_path / "p.json"), large_pose=0.0, arap_dense_weight=0.5,
                                     gap_dense_weight=2.0, landmark_gap=limit)}
        _, res = get_init("parts").load()(Mesh(V, F), Mesh(Vt, Ft), pairs, opt, None)
        assert seen == [0.0, want] and res.solver["parts"]["landmark_gap"] == pytest.approx(gap, rel=1e-12)
    for bad in ({"gap_dense_weight": -1.0}, {"landmark_gap": 0.0}):
        with pytest.raises(Exception, match=next(iter(bad))):
            PartsOptions(**bad).validate()
