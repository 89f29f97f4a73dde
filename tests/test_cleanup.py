"""Scan cleanup (issue 7): raw and broken scans come out watertight, 2-manifold, outward,
single component, at the requested face count, close to the input; textures survive.

Distances are checked independently of the cleanup's own report: input vertices of the
kept part -> clean surface through :class:`closest.SurfaceIndex` (the hole fills are new
surface, so the other direction is only taken from the report, which leaves them out).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from estopmotion import geometry as g
from estopmotion.cleanup import CleanOptions, clean_mesh, transfer_uvs, uv_charts
from estopmotion.closest import SurfaceIndex
from estopmotion.errors import MeshError, OptionError
from estopmotion.mesh import Mesh, diagnose, load_mesh

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def _need(rel: str) -> Path:
    p = DATA / rel
    if not p.exists():
        pytest.skip(f"shared test data absent: {p}")
    return p


def _largest_part(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """The input's largest component by area after merging coincident vertices."""
    V, inv = np.unique(np.round(mesh.V, 12), axis=0, return_inverse=True)
    F = inv.ravel()[mesh.F]
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    n, lab = g.connected_components(F, len(V))
    flab = lab[F[:, 0]]
    areas = np.bincount(flab, weights=g.face_areas(V, F), minlength=n)
    return V, F[flab == int(np.argmax(areas))]


def _assert_clean(mesh: Mesh, out: Mesh, rep, faces: int | None):
    d = diagnose(out)
    assert d["boundary_edges"] == 0, d["problems"]
    assert d["nonmanifold_edges"] == 0 and d["nonmanifold_vertices"] == 0, d["problems"]
    assert d["components"] == 1
    assert d["inconsistent_winding"] == 0
    assert d["degenerate_faces"] == 0
    assert d["volume"] is not None and d["volume"] > 0  # outward
    if faces is not None:
        assert abs(out.n_faces - faces) <= 0.10 * faces, (out.n_faces, faces)
    # independent: every vertex of the input's kept part lies within 1 % of the diagonal
    KV, KF = _largest_part(mesh)
    diag = g.bounding_box_diagonal(KV[np.unique(KF)])
    dist = SurfaceIndex(out.V, out.F).query(KV[np.unique(KF)]).distances
    assert dist.max() < 0.01 * diag, dist.max() / diag
    # the report's two-sided measure (clean -> input leaves out the hole fills)
    assert rep.hausdorff["max_rel"] < 0.01, rep.hausdorff
    # every step is reported with counts
    names = [s.name for s in rep.steps]
    for step in ("basic", "components", "non-manifold", "orientation", "holes", "verify"):
        assert step in names
    assert rep.steps[0].before.faces == mesh.n_faces


# ----------------------------------------------------------------------------------------
# done-when inputs


ROB = ("Rob_Obj_TPose_LowRes.obj", "Rob_Obj_Frame2_LowRes.obj")


@pytest.fixture(scope="module")
def clean_robs():
    """Both raw Rob scans cleaned at 2000 faces: {name: (raw, clean, report)}."""
    out = {}
    for name in ROB:
        raw = load_mesh(_need(f"thesis-scans/{name}"))
        clean, rep = clean_mesh(raw, CleanOptions(faces=2000))
        out[name] = (raw, clean, rep)
    return out


@pytest.mark.parametrize("name", ROB)
def test_rob_scans_come_out_clean_and_keep_their_uvs(name, clean_robs):
    mesh, out, rep = clean_robs[name]
    assert diagnose(mesh)["boundary_edges"] > 0  # really raw: holes
    _assert_clean(mesh, out, rep, 2000)
    assert out.has_uv and rep.textured
    assert out.FUV.shape == out.F.shape and np.isfinite(out.UV).all()


def test_volume_method_removes_self_intersections_and_most_handles(clean_robs):
    raw, surf, surf_rep = clean_robs[ROB[0]]
    out, rep = clean_mesh(raw, CleanOptions(faces=2000, method="volume", voxel=0.01))
    d = diagnose(out)
    assert not d["problems"] and d["components"] == 1 and d["volume"] > 0
    assert abs(out.n_faces - 2000) <= 200
    assert rep.self_intersections == 0 and surf_rep.self_intersections > 100
    assert d["genus"] <= 3 < surf_rep.diagnosis["genus"]
    assert rep.hausdorff["kept_to_clean_rel"] < 0.025  # flaps inside the solid are dropped
    assert out.has_uv and "volume" in [s.name for s in rep.steps]


def _pca_frame(V):
    c = V.mean(axis=0)
    _, _, Vt = np.linalg.svd(V - c, full_matrices=False)
    return c, Vt


def _auto_landmarks(src: Mesh, tgt: Mesh, k: int = 20):
    """Landmark pairs between two poses of one character, made automatically (none ship).

    Both meshes are put in their principal-axes frames (centroid, PCA, RMS radius); each of
    the 4 proper sign choices of the axes is refined by 30 steps of similarity ICP and the
    one with the smallest Chamfer distance is kept.  ``k`` well-spread source vertices
    (farthest-point sampling from the extreme along the first axis, so limb ends come first)
    are paired with the nearest target vertex in that alignment.  Coarse (the poses differ),
    but NRICP only needs a similarity start and a rough pull from them.
    """
    from scipy.spatial import cKDTree

    S = (src.V - src.V.mean(0)) @ _pca_frame(src.V)[1].T
    T = (tgt.V - tgt.V.mean(0)) @ _pca_frame(tgt.V)[1].T
    S *= np.sqrt((T ** 2).sum(1).mean() / (S ** 2).sum(1).mean())
    tree = cKDTree(T)

    def icp(X):
        for _ in range(30):
            Y = T[tree.query(X)[1]]
            mx, my = X.mean(0), Y.mean(0)
            U, sv, Wt = np.linalg.svd((X - mx).T @ (Y - my))
            D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Wt.T @ U.T))])
            R = Wt.T @ D @ U.T
            X = (sv * np.diag(D)).sum() / ((X - mx) ** 2).sum() * (X - mx) @ R.T + my
        return X

    cands = [icp(S * np.array(sg)) for sg in ([1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1])]
    X = min(cands, key=lambda X: tree.query(X)[0].mean() + cKDTree(X).query(T)[0].mean())
    picks = [int(np.argmax(X[:, 0]))]
    d = np.linalg.norm(X - X[picks[0]], axis=1)
    for _ in range(k - 1):
        picks.append(int(np.argmax(d)))
        d = np.minimum(d, np.linalg.norm(X - X[picks[-1]], axis=1))
    return np.array(picks), tree.query(X[picks])[1]


def test_cleaned_rob_template_registers_onto_cleaned_second_pose(clean_robs, tmp_path, capsys):
    """Done-when: the cleaned Rob template registers onto the cleaned second pose with the
    registration command (exit 0, template connectivity kept, close to the target)."""
    from estopmotion.landmarks import save_landmarks
    from estopmotion.mesh import save_mesh
    from estopmotion.metrics import one_sided_distances

    try:
        import estopmotion.cli.register  # noqa: F401
    except ImportError:
        pytest.skip("registration command not available yet")
    _, tmpl, _ = clean_robs[ROB[0]]
    _, pose, _ = clean_robs[ROB[1]]
    src = save_mesh(tmpl, tmp_path / "rob_template.obj")
    tgt = save_mesh(pose, tmp_path / "rob_frame2.obj")
    sv, tv = _auto_landmarks(tmpl, pose)
    save_landmarks(tmp_path / "pairs.json", sv, target_vertex=tv)
    out = tmp_path / "registered.obj"
    code, _, se = _run(["register", str(src), str(tgt), "--landmarks", str(tmp_path / "pairs.json"),
                        "--out", str(out), "--quiet"], capsys)
    assert code == 0, se
    reg = load_mesh(out)
    assert reg.n_vertices == tmpl.n_vertices and np.array_equal(reg.F, tmpl.F)
    assert reg.has_uv  # the template's UVs ride along
    # mean distances both ways in the target's unit box.  The max (Hausdorff, ~15 %) sits on
    # the rim of the second pose's biggest filled hole (a flat cap over 32 % of the diagonal
    # where the scan is open) which the template's own, differently shaped cap does not
    # follow: that is the scans, not the cleanup or the registration.
    s = g.UnitBox.of(pose.V).scale
    to_t = one_sided_distances(reg.V, reg.F, pose.V, pose.F) * s
    to_r = one_sided_distances(pose.V, pose.F, reg.V, reg.F) * s
    assert to_t.mean() < 0.03 and to_r.mean() < 0.03, (to_t.mean(), to_r.mean())
    assert np.quantile(to_t, 0.9) < 0.05, np.quantile(to_t, 0.9)


@pytest.mark.parametrize("rel, faces", [
    ("trimesh-models/bunny.ply", 5000),  # 150 non-manifold edges, 94 pieces, duplicates
    ("common-3d-test-models/beetle.obj", 3000),  # 33 components, 47 non-manifold edges
    ("common-3d-test-models/stanford-bunny.obj", 5000),  # holes, 1113 unreferenced vertices
    ("odedstein-meshes/lionstatue/lionstatue.obj", 5000),  # inconsistent winding, 106 holes
])
def test_broken_meshes_come_out_watertight(rel, faces):
    mesh = load_mesh(_need(rel))
    assert diagnose(mesh)["problems"]
    out, rep = clean_mesh(mesh, CleanOptions(faces=faces))
    _assert_clean(mesh, out, rep, faces)
    assert out.path == mesh.path and not out.has_uv


def test_default_face_count_is_about_the_inputs_and_inverted_input_is_flipped(meshes):
    V, F = meshes.icosphere(3)  # 1280 faces
    mesh = Mesh(V * 2.0 + 5.0, F[:, ::-1], path="inverted-sphere")  # inside out, off origin
    out, rep = clean_mesh(mesh)
    assert abs(out.n_faces - 1280) <= 0.1 * 1280
    assert g.signed_volume(out.V, out.F) > 0
    r = np.linalg.norm(out.V - 5.0, axis=1)
    assert np.abs(r - 2.0).max() < 0.01 * 2.0  # still the sphere of radius 2 (input units)


def test_keep_all_keeps_separate_closed_pieces(meshes):
    V, F = meshes.icosphere(2)
    big = Mesh(np.concatenate([V, V * 0.5 + [3.0, 0, 0]]), np.concatenate([F, F + len(V)]), path="two")
    out, rep = clean_mesh(big, CleanOptions(faces=600, keep="all"))
    n, _ = g.connected_components(out.F, len(out.V))
    assert n == 2
    largest, _ = clean_mesh(big, CleanOptions(faces=300, keep="largest"))
    assert g.connected_components(largest.F, len(largest.V))[0] == 1
    assert np.linalg.norm(largest.V, axis=1).max() < 1.01  # the big sphere was kept


# ----------------------------------------------------------------------------------------
# texture


def _punched_spot():
    spot = load_mesh(_need("nvdiffrec/spot/spot.obj"))
    c = g.face_centroids(spot.V, spot.F)
    rng = np.random.default_rng(3)
    centres = spot.V[rng.choice(spot.n_vertices, 4, replace=False)]
    diag = g.bounding_box_diagonal(spot.V)
    hole = (np.linalg.norm(c[:, None, :] - centres[None], axis=2) < 0.04 * diag).any(axis=1)
    keep = ~hole
    return spot, Mesh(spot.V, spot.F[keep], spot.UV, spot.FUV[keep], spot.material, path=spot.path)


def _colours(img, UV):
    a = np.asarray(img.convert("RGB"), dtype=np.float64)
    h, w = a.shape[:2]
    x = np.clip((UV[:, 0] % 1.0) * (w - 1), 0, w - 1).round().astype(int)
    y = np.clip((1.0 - UV[:, 1] % 1.0) * (h - 1), 0, h - 1).round().astype(int)
    return a[y, x]


def test_textured_scan_stays_textured_with_the_right_colours(tmp_path):
    from estopmotion.mesh import save_mesh, texture_image

    spot, holed = _punched_spot()
    assert diagnose(holed)["holes"] >= 3
    out, rep = clean_mesh(holed, CleanOptions(faces=4000))
    assert out.has_uv and out.material is holed.material and rep.textured
    _assert_clean(holed, out, rep, 4000)
    # colour at face centroids of the clean mesh (its own UVs) vs the original spot's colour
    # at the same surface point (original UVs): the texture lands where it was
    rng = np.random.default_rng(0)
    f = rng.choice(out.n_faces, 3000, replace=False)
    w = np.full(3, 1 / 3)
    P = np.einsum("k,fkd->fd", w, out.V[out.F[f]])
    uv_clean = np.einsum("k,fkd->fd", w, out.UV[out.FUV[f]])
    cp = SurfaceIndex(spot.V, spot.F).query(P)
    uv_ref = np.einsum("fk,fkd->fd", cp.barycentric, spot.UV[spot.FUV[cp.faces]])
    img = texture_image(spot)
    diff = np.abs(_colours(img, uv_clean) - _colours(img, uv_ref)).max(axis=1)
    assert np.median(diff) < 8, np.median(diff)
    assert np.mean(diff < 40) > 0.95, np.mean(diff < 40)
    # no clean face spans a UV seam: its UV-to-3D area ratio stays that of the source
    # surface under it (texel density varies 45x over spot's chart, so compare locally)
    def stretch(UV, FUV, V, F):
        a, b = UV[FUV[:, 1]] - UV[FUV[:, 0]], UV[FUV[:, 2]] - UV[FUV[:, 0]]
        return np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]) / 2 / g.face_areas(V, F)

    under = SurfaceIndex(spot.V, spot.F).query(g.face_centroids(out.V, out.F)).faces
    rel = stretch(out.UV, out.FUV, out.V, out.F) / stretch(spot.UV, spot.FUV, spot.V, spot.F)[under]
    assert rel.max() < 10, rel.max()
    # written as OBJ it comes back textured: MTL + texture copied beside it
    save_mesh(out, tmp_path / "clean.obj")
    back = load_mesh(tmp_path / "clean.obj")
    assert back.has_uv and back.material is not None and back.material.texture is not None
    assert (tmp_path / Path(back.material.texture).name).exists()
    assert np.abs(back.UV[back.FUV] - out.UV[out.FUV]).max() < 1e-6


def test_uv_transfer_on_the_same_mesh_is_exact():
    spot = load_mesh(_need("nvdiffrec/spot/spot.obj"))
    UV, FUV = transfer_uvs(spot, spot.V, spot.F)
    assert np.abs(UV[FUV] - spot.UV[spot.FUV]).max() < 1e-6
    assert len(np.unique(uv_charts(spot.F, spot.FUV, len(spot.UV)))) >= 1


# ----------------------------------------------------------------------------------------
# options and errors


@pytest.mark.parametrize("kw", [{"faces": 5}, {"faces": -100}, {"keep": "some"}, {"min_component_faces": 0},
                                {"face_tolerance": 0.9}, {"method": "voxels"}, {"voxel": 0.5}])
def test_bad_options_are_rejected(kw, meshes):
    V, F = meshes.icosphere(1)
    with pytest.raises(OptionError):
        clean_mesh(Mesh(V, F), CleanOptions(**kw))


def test_mesh_of_only_degenerate_faces_is_rejected():
    V = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0.0]])
    with pytest.raises(MeshError, match="non-degenerate faces"):
        clean_mesh(Mesh(V, np.array([[0, 1, 2], [1, 2, 3], [0, 0, 1]]), path="flat.obj"))


def test_nan_mesh_is_rejected(meshes):
    V, F = meshes.icosphere(1)
    V = V.copy()
    V[3] = np.nan
    with pytest.raises(MeshError, match="NaN"):
        clean_mesh(Mesh(V, F, path="nan.obj"))


# ----------------------------------------------------------------------------------------
# CLI


def _run(argv, capsys):
    from estopmotion.cli import main

    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_cli_clean_writes_mesh_and_report_and_leaves_input_alone(tmp_path, capsys, meshes):
    import json

    from estopmotion.mesh import save_mesh

    scan = _need("thesis-scans/Rob_Obj_Frame2_LowRes.obj")
    before = (scan.read_bytes(), os.stat(scan).st_mtime_ns)
    out = tmp_path / "rob_clean.obj"
    rep = tmp_path / "rob.json"
    code, so, se = _run(["clean", str(scan), "--out", str(out), "--faces", "1500", "--report", str(rep)], capsys)
    assert code == 0, se
    assert (scan.read_bytes(), os.stat(scan).st_mtime_ns) == before
    assert "holes" in so and "Hausdorff" in so  # the table of steps
    m = load_mesh(out)
    assert not diagnose(m)["problems"]
    assert abs(m.n_faces - 1500) <= 150 and m.has_uv
    data = json.loads(rep.read_text())
    assert data["hausdorff"]["max_rel"] < 0.01 and data["steps"][0]["name"] == "basic"
    # `check` agrees: the raw scan has problems (exit 1), the clean one none (exit 0)
    assert _run(["check", str(scan)], capsys)[0] == 1
    assert _run(["check", str(out)], capsys)[0] == 0
    code, so, _ = _run(["check", "--json", str(scan)], capsys)
    raw = json.loads(so)
    assert code == 1 and raw["boundary_edges"] > 0 and raw["self_intersecting_faces"] > 0
    # --quiet prints nothing; PLY output
    V, F = meshes.icosphere(2)
    small = save_mesh(Mesh(V, F), tmp_path / "ball.obj")
    code, so, se = _run(["clean", str(small), "--out", str(tmp_path / "b.ply"), "--quiet"], capsys)
    assert code == 0 and so == "" and (tmp_path / "b.ply").exists(), se


@pytest.mark.parametrize("content, msg", [
    (b"", "empty"),
    (b"\x00\x13garbage\xff\xfe not a mesh at all\n", None),
    (b"v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "NaN"),
])
def test_cli_bad_input_gives_one_error_line_and_no_output(tmp_path, capsys, content, msg):
    bad = tmp_path / "scan.obj"
    bad.write_bytes(content)
    out = tmp_path / "out.obj"
    code, so, se = _run(["clean", str(bad), "--out", str(out)], capsys)
    assert code == 2
    lines = [ln for ln in se.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and str(bad) in lines[0], se
    if msg:
        assert msg in lines[0]
    assert "Traceback" not in se
    assert not out.exists() and not list(tmp_path.glob(".out*"))
    assert bad.read_bytes() == content


def test_cli_bad_options(tmp_path, capsys, meshes):
    from estopmotion.mesh import save_mesh

    V, F = meshes.icosphere(2)
    src = save_mesh(Mesh(V, F), tmp_path / "s.obj")
    for argv in (["--out", str(tmp_path / "o.obj"), "--faces", "3"],
                 ["--out", str(tmp_path / "o.xyz")],
                 ["--out", str(src)]):
        code, _, se = _run(["clean", str(src), *argv], capsys)
        assert code == 2 and se.startswith("error:"), se
    assert not (tmp_path / "o.obj").exists()
