"""Fold and flatten guard, fit metrics and the fit map (issue 12): closed forms.

Every expected value comes from the construction: a vertex pushed across its neighbour folds
exactly the faces that now face the other way, a rigid motion folds nothing, a sphere measured
against itself is 0 away everywhere and against a 10 % larger one 0.1 / 2.2 of the unit box.
"""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from conftest import grid, icosphere
from estopmotion.metrics import (collapsed_faces, fit_report, flipped_faces, fold_guard, surface_distance_report,
                                 vertex_distances)


def _fold(V, F, v, by):
    """Move vertex ``v`` by ``by``; return the new positions and the faces whose z normal turned."""
    from estopmotion.geometry import face_cross

    V2 = V.copy()
    V2[v] += by
    turned = (face_cross(V, F)[:, 2] * face_cross(V2, F)[:, 2]) < 0
    return V2, turned


def test_a_fold_is_counted_and_a_rigid_motion_is_not():
    V, F = grid(7)
    v = 3 * 7 + 3  # an interior vertex, spacing 1/6
    V2, turned = _fold(V, F, v, np.array([2.5 / 6, 0.0, 0.0]))  # across its right-hand neighbour
    assert turned.sum() >= 2  # construction: those faces now face -z
    assert np.array_equal(flipped_faces(V, V2, F), turned)
    R = Rotation.from_euler("xyz", [150, 30, -70], degrees=True).as_matrix()
    assert not flipped_faces(V, V @ R.T * 3.0 + 1.0, F).any()
    assert np.array_equal(flipped_faces(V, V2 @ R.T, F), turned)  # a fold stays a fold when the part turns


def test_a_part_turned_150_degrees_is_not_a_fold():
    V, F = icosphere(3)
    R = Rotation.from_euler("z", 150, degrees=True).as_matrix()
    V2 = V.copy()
    top = V[:, 2] > 0.3
    V2[top] = V[top] @ R.T  # the cap turned rigidly (its seam faces stretch, none mirrors)
    inner = np.all(V[F][:, :, 2] > 0.55, axis=1)  # faces whose vertex 1-rings lie in the turned cap
    assert inner.sum() > 50 and not flipped_faces(V, V2, F)[inner].any()


def test_collapsed_faces_in_unit_box_terms():
    V, F = icosphere(2)
    assert not collapsed_faces(V, V * 7.0, F, scale0=1.0, scale=1 / 7.0).any()  # same shape, other units
    assert collapsed_faces(V * 7.0, V, F).all()  # without the unit boxes: 49x smaller, all collapsed
    Vf = V.copy()
    Vf[:, 2] *= 0.01  # the sphere flattened into a disk: faces near the equator collapse
    col = collapsed_faces(V, Vf, F)
    n = np.abs(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]))
    steep = n[:, 2] / np.linalg.norm(n, axis=1) < 0.04  # |cos| of the normal to z below 0.04: area * < 0.05
    assert col[steep].all() and not col[n[:, 2] / np.linalg.norm(n, axis=1) > 0.2].any()
    g = fold_guard(V, Vf, F)
    assert g["collapsed_faces"] == int(col.sum()) and g["flipped_faces"] == 0


def test_fold_guard_counts_and_area_share():
    V, F = grid(7)
    V2, turned = _fold(V, F, 24, np.array([2.5 / 6, 0.0, 0.0]))
    g = fold_guard(V, V2, F)
    assert g["flipped_faces"] == int(turned.sum())
    assert g["flipped_area"] == pytest.approx(turned.sum() / len(F))  # all faces of a grid have one area


def test_a_sphere_on_itself_has_no_far_area_and_a_larger_one_is_0_1_over_2_2_away():
    V, F = icosphere(4)
    r = fit_report(V, F, V, F, samples=4000)
    assert r["hausdorff_surface"] < 1e-9 and all(v == 0.0 for v in r["far_area"].values())
    big = fit_report(V, F, 1.1 * V, F, samples=4000)  # unit box of the scan: side 2.2
    assert big["far_area"] == {"0.01": 1.0, "0.02": 1.0, "0.05": 0.0}
    assert big["template_to_scan_p99"] == pytest.approx(0.1 / 2.2, abs=2e-3 / 2.2)
    assert big["hausdorff_vertex"] == pytest.approx(0.1 / 2.2, abs=1e-9)  # vertices exactly on the spheres


def test_fit_report_matches_the_surface_distance_report():
    V, F = icosphere(3)
    Vt = V * np.array([1.2, 1.0, 0.8])
    r = fit_report(V, F, Vt, F, samples=3000, seed=4)
    d = surface_distance_report(V, F, Vt, F, samples=3000, seed=4)
    assert r["hausdorff_surface"] == pytest.approx(d["hausdorff"], rel=1e-12)
    assert r["chamfer"] == pytest.approx(d["chamfer"], rel=1e-12)


def test_face_distances_see_a_face_that_spans_air():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    tgt_F = np.array([[0, 1, 2], [1, 3, 2]])
    # the scan: two far-apart triangles sharing the test face's corners only
    Vt = np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [1, 0, 0], [0.9, 0, 0], [1, 0.1, 0],
                   [0, 1, 0], [0.1, 1, 0], [0, 0.9, 0]])
    Ft = np.array([[0, 1, 2], [3, 5, 4], [6, 8, 7]])
    dv, df = vertex_distances(V[:3], tgt_F[:1], Vt, Ft)
    assert np.allclose(dv, 0.0)  # every corner on the scan
    c = np.array([1 / 3, 1 / 3, 0])  # its centroid: nearest scan point is a corner region
    expect = np.min(np.linalg.norm(Vt[[1, 2, 4, 8]] - c, axis=1))  # nearest of the three small triangles' edges
    assert df[0] > 0.2 and df[0] <= expect + 1e-12


def test_register_reports_the_fit_and_the_guard():
    from estopmotion.register import register

    V, F = icosphere(3)
    idx = np.array([0, 5, 17, 40, 90])
    res = register(V, F, V, F, idx, V[idx])
    assert res.guard["flipped_faces"] == 0 and res.guard["collapsed_faces"] == 0
    assert all(v == 0.0 for v in res.fit["far_area"].values())
    assert res.face_distance.shape == (len(F),) and res.face_distance.max() < 1e-3
    rep = res.report()
    assert rep["fit"]["hausdorff_surface"] == res.hausdorff and rep["guard"] == res.guard
    assert "flipped" in res.summary()


def test_cli_writes_the_fit_map_and_rejects_a_bad_one(tmp_path, capsys):
    import json

    from estopmotion.cli import main
    from estopmotion.io import save_mesh
    from estopmotion.landmarks import save_landmarks
    from estopmotion.mesh import Mesh

    V, F = icosphere(2)
    save_mesh(Mesh(V, F), tmp_path / "a.obj")
    save_mesh(Mesh(V * np.array([1.3, 1, 1]), F), tmp_path / "b.obj")
    idx = [0, 3, 7, 11, 20]
    save_landmarks(tmp_path / "lm.json", idx, target_vertex=idx)
    args = ["register", str(tmp_path / "a.obj"), str(tmp_path / "b.obj"), "--landmarks", str(tmp_path / "lm.json"),
            "--out", str(tmp_path / "r.obj"), "--report", str(tmp_path / "r.json")]
    assert main(args + ["--fit-map", str(tmp_path / "fit.jpg")]) == 2
    assert "fit map must be a .png" in capsys.readouterr().err and not (tmp_path / "r.obj").exists()
    assert main(args + ["--fit-map", str(tmp_path / "fit.png")]) == 0
    out = capsys.readouterr().out
    assert "flipped" in out and "area farther" in out
    w, h = Image.open(tmp_path / "fit.png").size
    assert w > 400 and h > 200
    assert json.loads((tmp_path / "r.json").read_text())["guard"]["flipped_faces"] == 0


def test_report_has_the_fit_section_with_a_map():
    from estopmotion.animation import Animation, PoseResult
    from estopmotion.export.fitmap import section
    from estopmotion.mesh import Mesh

    V, F = icosphere(2)
    pose = PoseResult(name="<p1>", scan="s.obj", V=V, V_aligned=V, alignment={}, hausdorff=0.0, chamfer=0.0,
                      landmark_residual=0.0, energies=[], iterations=1, seconds=0.1, scan_vertices=len(V),
                      scan_faces=len(F), fit={"hausdorff_surface": 0.01, "far_area": {"0.01": 0.25}},
                      guard={"flipped_faces": 3, "collapsed_faces": 0}, face_distance=np.linspace(0, 0.06, len(F)))
    anim = Animation(name="s", template=Mesh(V, F), frames=np.stack([V]), key_index=np.array([0]),
                     times=np.array([0.0]), poses=(pose,), stats=[{}], method="linear", timings={}, cached={},
                     align="none")
    h = section(anim, None, None)
    assert "&lt;p1&gt;" in h and "<p1>" not in h and "25.00" in h and "data:image/png;base64," in h
