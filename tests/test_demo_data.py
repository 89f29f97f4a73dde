"""The bundled demo character: what the pipeline and the other tests rely on.

Geometric facts checked: the template is a textured closed 2-manifold whose UVs still address
blub's texture where the original did; every scan is a closed 2-manifold with its own
connectivity; the ground truth lies on the scans; the landmarks click scan vertices next to
the ground truth; the poses are the documented ones (tail swung left/right, body squashed,
rigid turntable motions) and keep volume; the generator reproduces the shipped files.
"""
from __future__ import annotations

import importlib.util
import json
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from estopmotion import geometry as g
from estopmotion.closest import SurfaceIndex
from estopmotion.demo import demo_dir, demo_project, load_demo
from estopmotion.landmarks import load_landmarks
from estopmotion.mesh import load_mesh, require

REPO = Path(__file__).resolve().parents[1]
BLUB = Path(__file__).resolve().parents[2] / "shared" / "data" / "compute_rasterizer" / "blub"


@pytest.fixture(scope="module")
def demo():
    return load_demo()


def _fish_frame(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Undo a pose's rigid motion: scan coordinates -> the fish's own frame."""
    return (P - T[:3, 3]) @ T[:3, :3]


def test_demo_loads_three_poses_with_landmarks_and_ground_truth(demo):
    assert demo.project_file == demo_project() and demo.project_file.is_file()
    assert demo.pose_names == ("tail_left", "straight", "tail_right_squash")
    assert len(demo.poses) == len(demo.landmarks) == len(demo.ground_truth) == len(demo.rigid) == 3
    for lm, gt in zip(demo.landmarks, demo.ground_truth):
        assert 10 <= len(lm) <= 15
        assert gt.shape == demo.template.V.shape and np.isfinite(gt).all()
    assert len(demo.landmark_names) == len(demo.landmarks[0])


def test_load_demo_returns_independent_copies(demo):
    a = load_demo()
    a.template.V[:] = 0.0
    a.ground_truth[0][:] = 0.0
    b = load_demo()
    assert np.abs(b.template.V).max() > 0.5 and np.abs(b.ground_truth[0]).max() > 0.5


def test_character_toml_schema():
    cfg = tomllib.loads(demo_project().read_text())
    assert cfg["character"]["template"] == "template.obj"
    assert [p["scan"] for p in cfg["poses"]] == ["pose_0.obj", "pose_1.obj", "pose_2.obj"]
    assert [p["name"] for p in cfg["poses"]] == ["tail_left", "straight", "tail_right_squash"]
    for p in cfg["poses"]:
        assert (demo_dir() / p["scan"]).is_file() and (demo_dir() / p["landmarks"]).is_file()
    assert cfg["interpolate"] == {"method": "arap", "frames": 6}
    assert cfg["export"] == {"fps": 12, "hold": 2, "formats": ["glb", "obj", "usd"]}
    assert "register" in cfg


def test_project_loader_accepts_the_demo_project():
    project = pytest.importorskip("estopmotion.project")
    p = project.load_project(demo_project())
    assert [x.name for x in p.poses] == ["tail_left", "straight", "tail_right_squash"]
    assert all(x.scan.is_file() and x.landmarks.is_file() for x in p.poses)


def test_template_textured_closed_manifold_single_component(demo):
    t = demo.template
    require(t, closed=True, manifold=True, non_degenerate=True, single_component=True)
    assert 3000 <= t.n_faces <= 5000
    d = g.connected_components(t.F, t.n_vertices)
    assert d[0] == 1
    # genus 0 like blub: Euler characteristic 2
    assert t.n_vertices - len(g.unique_edges(t.F)) + t.n_faces == 2
    assert t.has_uv and t.FUV.shape == t.F.shape
    assert t.FUV.min() >= 0 and t.FUV.max() < len(t.UV)
    assert (t.UV >= 0).all() and (t.UV <= 1).all()
    tex = Path(t.material.texture)
    assert tex.is_file() and tex.parent == demo_dir()
    with Image.open(tex) as im:
        assert min(im.size) >= 256
    assert "map_Kd blub_texture.png" in (demo_dir() / "template.mtl").read_text()
    assert g.signed_volume(t.V, t.F) > 0  # outward


def test_template_uvs_address_the_texture_where_blub_did(demo):
    """Face centroid UV on the template vs the UV at the closest point of the original blub."""
    src = BLUB / "blub_triangulated.obj"
    if not src.exists():
        pytest.skip("shared data folder absent")
    o = load_mesh(src)
    t = demo.template
    C = t.V[t.F].mean(axis=1)
    q = SurfaceIndex(o.V, o.F).query(C)
    uv_src = np.einsum("ij,ijk->ik", q.barycentric, o.UV[o.FUV[q.faces]])
    err = np.linalg.norm(t.UV[t.FUV].mean(axis=1) - uv_src, axis=1)
    # (a few faces next to a seam find their closest point on the other side of it)
    assert np.median(err) < 0.002
    assert np.percentile(err, 99) < 0.02
    # the decimated surface stays within 0.5 % of the diagonal of blub
    diag = g.bounding_box_diagonal(o.V)
    assert SurfaceIndex(o.V, o.F).query(t.V).distances.max() < 0.005 * diag
    assert SurfaceIndex(t.V, t.F).query(o.V).distances.max() < 0.005 * diag


def test_scans_closed_manifold_with_their_own_connectivity(demo):
    counts = {demo.template.n_vertices}
    for scan in demo.poses:
        require(scan, closed=True, manifold=True, non_degenerate=True, single_component=True)
        assert 2500 <= scan.n_faces <= 6000
        assert scan.n_vertices not in counts  # differs from the template and the other scans
        counts.add(scan.n_vertices)
        assert g.signed_volume(scan.V, scan.F) > 0
        assert not scan.has_uv  # scans are untextured, the template carries the texture


def _self_intersecting_faces(V, F) -> int:
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    return int(ms.current_mesh().selected_face_number())


def test_no_self_intersections_in_template_scans_and_ground_truth(demo):
    """The bend and squash must not fold the clay through itself."""
    assert _self_intersecting_faces(demo.template.V, demo.template.F) == 0
    for scan, gt in zip(demo.poses, demo.ground_truth):
        assert _self_intersecting_faces(scan.V, scan.F) == 0
        assert _self_intersecting_faces(gt, demo.template.F) == 0


def test_landmarks_recover_the_rigid_motion_of_the_rest_pose(demo):
    """Kabsch on the 14 clicked pairs of the straight pose finds its turntable motion."""
    lm = demo.landmarks[1]
    A = demo.template.V[lm.source_vertex]
    B = lm.target_point
    ca, cb = A.mean(0), B.mean(0)
    U, _, Wt = np.linalg.svd((A - ca).T @ (B - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Wt.T @ U.T))])
    R = Wt.T @ D @ U.T
    t = cb - R @ ca
    T = demo.rigid[1]
    err_deg = np.degrees(np.arccos(np.clip((np.trace(R.T @ T[:3, :3]) - 1) / 2, -1, 1)))
    assert err_deg < 2.0
    diag = g.bounding_box_diagonal(demo.template.V)
    moved = demo.template.V @ R.T + t
    assert np.linalg.norm(moved - demo.ground_truth[1], axis=1).max() < 0.02 * diag


def test_ground_truth_lies_on_the_scans(demo):
    for k, (scan, gt) in enumerate(zip(demo.poses, demo.ground_truth)):
        diag = g.bounding_box_diagonal(scan.V)
        to_scan = SurfaceIndex(scan.V, scan.F).query(gt).distances
        assert to_scan.max() < 0.01 * diag, k
        assert to_scan.mean() < 0.002 * diag, k
        # and the scan is covered by the ground-truth surface (no part of the scan is missing)
        to_gt = SurfaceIndex(gt, demo.template.F).query(scan.V).distances
        assert to_gt.max() < 0.01 * diag, k


def test_landmarks_validate_and_sit_next_to_the_ground_truth(demo):
    cfg = demo.config
    for k, (scan, gt) in enumerate(zip(demo.poses, demo.ground_truth)):
        lm = load_landmarks(demo_dir() / cfg["poses"][k]["landmarks"], demo.template.n_vertices, scan.V)
        assert len(np.unique(lm.source_vertex)) == len(lm)
        assert (lm.target_vertex >= 0).all()  # clicked vertices, not free points
        diag = g.bounding_box_diagonal(scan.V)
        dist = np.linalg.norm(scan.V[lm.target_vertex] - gt[lm.source_vertex], axis=1)
        assert dist.max() < 0.02 * diag, k
        # the same template vertices in every pose (one set of named landmarks)
        assert np.array_equal(lm.source_vertex, demo.landmarks[0].source_vertex)
    # they are spread over the whole fish, not clustered: their extent is most of the bbox
    P = demo.template.V[demo.landmarks[0].source_vertex]
    ext = (P.max(0) - P.min(0)) / (demo.template.V.max(0) - demo.template.V.min(0))
    assert (ext > 0.8).all()


def test_rigid_motions_are_mild_turntable_motions(demo):
    for T in demo.rigid:
        R = T[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
        angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
        assert 5.0 <= angle <= 25.0
    # pose 1 is the rest shape: its ground truth is the template moved rigidly
    back = _fish_frame(demo.rigid[1], demo.ground_truth[1])
    assert np.abs(back - demo.template.V).max() < 1e-9


def test_poses_are_the_documented_clay_poses(demo):
    V = demo.template.V
    names = list(demo.landmark_names)
    tail = demo.landmarks[0].source_vertex[names.index("tail_end")]
    nose = demo.landmarks[0].source_vertex[names.index("nose")]
    P0 = _fish_frame(demo.rigid[0], demo.ground_truth[0])
    P2 = _fish_frame(demo.rigid[2], demo.ground_truth[2])
    # tail swung to the fish's left (+x) in pose 0, to its right in pose 2; nose stays put
    assert P0[tail, 0] > 0.4 and P2[tail, 0] < -0.4
    assert np.linalg.norm(P0[nose] - V[nose]) < 1e-9
    # the tail (stalk -> fin) turns by most of the 40 degrees about the vertical axis
    stalk, fin = (V[:, 2] > -1.1) & (V[:, 2] < -0.95), V[:, 2] < -1.7

    def tail_heading(P):
        d = P[fin].mean(0) - P[stalk].mean(0)
        return np.degrees(np.arctan2(d[0], -d[2]))

    rest = tail_heading(V)
    assert abs(rest) < 1.0  # blub is left/right symmetric (up to the decimation)
    assert 20.0 < tail_heading(P0) - rest < 42.0
    assert -42.0 < tail_heading(P2) - rest < -20.0
    # the body of pose 2 is squashed to ~0.85 of its height (front part, where the bend is 0)
    body = V[:, 2] > -0.4
    h0 = np.ptp(V[body, 1])
    h2 = np.ptp(P2[body, 1])
    assert abs(h2 / h0 - 0.85) < 0.01
    assert np.ptp(P2[body, 0]) / np.ptp(V[body, 0]) == pytest.approx(1 / np.sqrt(0.85), abs=0.01)


def test_poses_keep_volume(demo):
    t = demo.template
    vol_t = g.signed_volume(t.V, t.F)
    for scan, gt in zip(demo.poses, demo.ground_truth):
        assert abs(g.signed_volume(scan.V, scan.F) / vol_t - 1) < 0.05
        assert abs(g.signed_volume(gt, t.F) / vol_t - 1) < 0.005  # the deformation itself


def test_total_size_and_licence():
    files = [f for f in demo_dir().rglob("*") if f.is_file()]
    assert sum(f.stat().st_size for f in files) < 5_000_000
    readme = (demo_dir() / "README.md").read_text()
    assert "public domain" in readme and "Keenan Crane" in readme
    assert "As the sole author of this data, I hereby release it into the public domain." in readme
    if BLUB.exists():
        assert (demo_dir() / "BLUB_README.txt").read_bytes() == (BLUB / "README.txt").read_bytes()
        assert (demo_dir() / "blub_texture.png").read_bytes() == (BLUB / "blub_texture.png").read_bytes()
    info = json.loads((demo_dir() / "ground_truth.json").read_text())
    assert [p["name"] for p in info["poses"]] == ["tail_left", "straight", "tail_right_squash"]


def test_demo_command_exits_0_and_writes_into_out(tmp_path, capsys):
    """Whatever the command's body does (first: validate + summary; later: reconstruct)."""
    from estopmotion.cli import main

    out = tmp_path / "out"
    code = main(["demo", "--out", str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    assert out.is_dir() and any(out.iterdir())
    summary = out / "demo-summary.json"
    if summary.exists():  # the first version of the command
        data = json.loads(summary.read_text())
        assert [p["vertices"] for p in data["poses"]] == [m.n_vertices for m in load_demo().poses]
        assert all(abs(p["volume_change"]) < 0.05 for p in data["poses"])


def test_demo_command_rejects_a_file_as_out_dir(tmp_path, capsys):
    from estopmotion.cli import main

    f = tmp_path / "a_file"
    f.write_text("x")
    code = main(["demo", "--out", str(f)])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error:") and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_generator_reproduces_the_shipped_data(tmp_path, monkeypatch):
    if not BLUB.exists():
        pytest.skip("shared data folder absent")
    spec = importlib.util.spec_from_file_location("make_demo_character", REPO / "examples" / "make_demo_character.py")
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, mod)  # dataclasses look their module up
    monkeypatch.setattr(sys, "path", list(sys.path))  # the script prepends src/
    spec.loader.exec_module(mod)
    out = tmp_path / "demo"
    mod.build(BLUB, out)
    shipped = sorted(f.name for f in demo_dir().iterdir() if f.is_file())
    assert sorted(f.name for f in out.iterdir()) == shipped
    differ = [n for n in shipped if (out / n).read_bytes() != (demo_dir() / n).read_bytes()]
    # byte-identical here; on another CPU, libm/SIMD rounding may change the remesh, so
    # accept files that only differ in the last digits as long as the geometry is the same
    assert not {"template.obj", "template.mtl", "blub_texture.png", "character.toml", "README.md",
                "BLUB_README.txt"} & set(differ), differ
    for k in range(3):
        if {f"pose_{k}.obj", f"pose_{k}.gt.npy"} & set(differ):
            gt_new, gt_old = np.load(out / f"pose_{k}.gt.npy"), np.load(demo_dir() / f"pose_{k}.gt.npy")
            diag = g.bounding_box_diagonal(gt_old)
            assert np.abs(gt_new - gt_old).max() < 1e-9 * diag
            a, b = load_mesh(out / f"pose_{k}.obj"), load_mesh(demo_dir() / f"pose_{k}.obj")
            assert SurfaceIndex(b.V, b.F).query(a.V).distances.max() < 1e-3 * diag
            assert SurfaceIndex(a.V, a.F).query(b.V).distances.max() < 1e-3 * diag
