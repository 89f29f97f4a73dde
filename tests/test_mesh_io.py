"""Mesh reading, writing and validation (estopmotion.mesh)."""
from __future__ import annotations

import os

import numpy as np
import pytest

from conftest import THESIS_SCAN_VERTICES, as_mesh, bowtie, cube, fin, grid, icosphere, open_cylinder
from estopmotion import geometry as G
from estopmotion import metrics as M
from estopmotion.errors import MeshError
from estopmotion.mesh import Material, diagnose, load_mesh, require, save_mesh, split_at_seams


def obj_v_lines(path):
    return sum(1 for line in open(path, encoding="utf-8", errors="replace") if line.startswith("v "))


def obj_triangles(path):
    n = 0
    for line in open(path, encoding="utf-8", errors="replace"):
        if line.startswith("f "):
            n += len(line.split()) - 3  # a k-gon is k - 2 triangles
    return n


# ----------------------------------------------------------------------------------------
# real data


@pytest.mark.parametrize("name", sorted(THESIS_SCAN_VERTICES))
def test_thesis_scans_load_with_file_vertex_identity(thesis_scans, name):
    p = thesis_scans / name
    m = load_mesh(p)
    # the OBJ's `v` lines in order, not split at normal/uv seams
    assert m.n_vertices == THESIS_SCAN_VERTICES[name] == obj_v_lines(p)
    assert m.n_faces == obj_triangles(p)  # polygons (the Hellidropters have quads) triangulated
    raw = np.array([line.split()[1:4] for line in open(p) if line.startswith("v ")], dtype=float)
    assert np.array_equal(m.V, raw)
    assert m.path == str(p)
    assert np.array_equal(m.transform, np.eye(4)) and m.units is None


def test_thesis_scan_states(thesis_scans):
    # README: the Hellidropters are watertight genus 0, Rob's frames are open raw scans with UVs
    for name in ("Hellidropter1.obj", "Hellidropter2.obj"):
        m = load_mesh(thesis_scans / name)
        require(m, closed=True)
        d = diagnose(m)
        assert d["genus"] == 0 and d["volume"] > 0
    for name in ("Rob_Obj_TPose_LowRes.obj", "Rob_Obj_Frame2_LowRes.obj"):
        m = load_mesh(thesis_scans / name)
        assert m.has_uv and m.FUV.shape == m.F.shape
        assert diagnose(m)["boundary_edges"] > 0
        with pytest.raises(MeshError, match="not closed|non-manifold"):
            require(m, closed=True)


def test_textured_obj_with_space_in_texture_name(shared_data):
    p = shared_data / "trimesh-models" / "fuze.obj"
    m = load_mesh(p)
    assert m.n_vertices == obj_v_lines(p) == 502
    assert m.has_uv and m.UV.shape[1] == 2
    assert m.material is not None and m.material.texture is not None
    assert m.material.texture.name == "fuze uv.jpg"  # `map_Kd fuze uv.jpg`
    assert m.material.diffuse == (1.0, 1.0, 1.0)


@pytest.mark.parametrize("rel", ["trimesh-models/bunny.ply", "libigl-tutorial-data/bunny.off",
                                 "deformation-survey/bar.off"])
def test_other_formats_from_shared_data(shared_data, rel):
    import trimesh

    p = shared_data / rel
    m = load_mesh(p)
    ref = trimesh.load(str(p), process=False)
    assert m.n_vertices == len(ref.vertices)
    assert np.array_equal(m.V, np.asarray(ref.vertices, dtype=np.float64))
    assert np.array_equal(m.F, ref.faces)


# ----------------------------------------------------------------------------------------
# OBJ parsing


def test_obj_polygons_negative_indices_and_uv_corners(write_text):
    p = write_text("poly.obj", """# a quad and a triangle with relative (negative) indices, per-corner uv
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 2 0.5 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
f 1/1/1 2/2/1 3/3/1 4/4/1
f -4/-4/1 -1/-2/1 -3/-3/1
""")
    m = load_mesh(p)
    assert m.n_vertices == 5
    assert m.F.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 2]]
    assert m.FUV.tolist() == [[0, 1, 2], [0, 2, 3], [0, 2, 1]]
    assert G.face_areas(m.V, m.F).sum() == pytest.approx(1.0 + 0.5)


def test_obj_without_uv_on_some_faces_drops_uv_keeps_geometry(write_text):
    p = write_text("mix.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
                              "f 1/1 2/2 3/3\nf 2 4 3\n")
    m = load_mesh(p)
    assert m.n_faces == 2 and not m.has_uv


def test_obj_zero_index_is_rejected(write_text):
    p = write_text("zero.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n")
    with pytest.raises(MeshError, match="index 0"):
        load_mesh(p)


OBJ_CASES = {
    "relative": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 1 1 0\nf -3 -1 -2\n",
    "relative_uv": "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf -3/-3 -2/-2 -1/-1\n"
                   "v 1 1 0\nvt 1 1\nf 2/2 4/-1 3/3\n",
    "polygons": "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 2 0\nf 1 2 3 4 5\nf 1 2 3\nf 3 4 5 1\n",
    "v//vn": "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n",
    "crlf_v/vt/vn": "mtllib a b.mtl\r\nv 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nvt 0 0 0\r\nvt 1 0 0\r\n"
                    "vt 0 1 0\r\nvn 0 0 1\r\nusemtl skin\r\nf 1/1/1 2/2/1 3/3/1\r\n",
    "vertex_colours": "v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 1\nf 1 2 3\n",
    "uv_out_of_range": "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/5 3/1\n",
}


@pytest.mark.parametrize("name", sorted(OBJ_CASES))
def test_fast_obj_parser_matches_line_parser(name):
    """The vectorised parser must give exactly what the reference line parser gives."""
    from pathlib import Path

    from estopmotion.io.obj import _parse_obj_fast, _parse_obj_lines

    text = OBJ_CASES[name]
    fast = _parse_obj_fast(text)
    assert fast is not None, "regular file expected on the fast path"
    ref = _parse_obj_lines(text.replace("\r\n", "\n"), Path(name))
    for a, b in zip(fast, ref):
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            assert a is not None and b is not None and np.array_equal(a, b)
        else:
            assert a == b


def test_fast_obj_parser_matches_on_real_files(shared_data, thesis_scans):
    from estopmotion.io.obj import _parse_obj_fast, _parse_obj_lines

    files = sorted(thesis_scans.glob("*.obj")) + [shared_data / "trimesh-models" / "fuze.obj",
                                                  shared_data / "nvdiffrec" / "spot" / "spot.obj"]
    for p in files:
        text = p.read_text(encoding="utf-8", errors="replace")
        fast, ref = _parse_obj_fast(text), _parse_obj_lines(text, p)
        assert fast is not None, p
        for a, b in zip(fast, ref):
            assert (np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b), p


def test_irregular_obj_falls_back_to_line_parser(write_text):
    from estopmotion.io.obj import _parse_obj_fast

    for text in ("v 0 0 0 # comment\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",  # trailing comment
                 "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\nf 1 2 3\n",  # mixed corners
                 "v 0 0\nv 1 0 0 0\nv 0 1 0\nf 1 2 3\n",  # ragged vertex rows
                 "v\t0 0 0\nv 1 0 0\nv 0 1 0\n  f 1 2 3\n"):  # tabs, indentation
        assert _parse_obj_fast(text) is None
    m = load_mesh(write_text("c.obj", "v 0 0 0 # c\nv 1 0 0\n\tv 0 1 0\nf 1 2 3 # tri\n"))
    assert m.n_vertices == 3 and m.F.tolist() == [[0, 1, 2]]
    tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n"
    for faces in ("f 1/ 2/ 3/\n", "f 1//1 2/1/1 3//1\n", "f +1 2 3\n", "f 1 2 3\nf\n"):
        assert _parse_obj_fast(tri + faces) is None, faces
    # the line parser then gives the answer or the precise error
    assert not load_mesh(write_text("t.obj", tri + "f 1/ 2/ 3/\n")).has_uv
    assert load_mesh(write_text("p.obj", tri + "f +1 2 3\n")).F.tolist() == [[0, 1, 2]]
    with pytest.raises(MeshError, match="line 6: malformed face 'f 1-2 2 3'"):
        load_mesh(write_text("d.obj", tri + "f 1-2 2 3\n"))
    with pytest.raises(MeshError, match="line 7: face with fewer than 3 vertices"):
        load_mesh(write_text("e.obj", tri + "f 1 2 3\nf\n"))


# ----------------------------------------------------------------------------------------
# round trips


def test_obj_round_trip_with_texture(tmp_path, shared_data):
    src = load_mesh(shared_data / "trimesh-models" / "fuze.obj")
    (tmp_path / "a").mkdir()
    out = save_mesh(src, tmp_path / "a" / "fuze_copy.obj")
    back = load_mesh(out)
    assert np.array_equal(back.V, src.V)  # %.10g of values written by a scanner with < 10 digits
    assert np.array_equal(back.F, src.F)
    assert np.array_equal(back.UV[back.FUV], src.UV[src.FUV])  # same uv at every corner
    assert back.material.texture is not None and back.material.texture.parent == tmp_path / "a"
    assert back.material.texture.read_bytes() == src.material.texture.read_bytes()
    # a mesh with the template's connectivity writes back textured
    moved = src.with_vertices(src.V * 2.0)
    back2 = load_mesh(save_mesh(moved, tmp_path / "a" / "moved.obj"))
    assert np.allclose(back2.V, 2.0 * src.V) and np.array_equal(back2.UV[back2.FUV], src.UV[src.FUV])


def test_obj_round_trip_full_precision(tmp_path):
    rng = np.random.default_rng(0)
    V, F = icosphere(2)
    V = V * 123.456 + rng.normal(size=V.shape) * 1e-3
    back = load_mesh(save_mesh(as_mesh(V, F), tmp_path / "s.obj"))
    assert np.allclose(back.V, V, rtol=1e-9, atol=0)
    assert np.array_equal(back.F, F)
    assert not (tmp_path / "s.mtl").exists()  # no material, no MTL


def test_ply_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(1)
    V, F = icosphere(2)
    V = V + rng.normal(size=V.shape) * 1e-7
    back = load_mesh(save_mesh(as_mesh(V, F), tmp_path / "s.ply"))
    assert np.array_equal(back.V, V) and np.array_equal(back.F, F)


def test_glb_round_trip_same_surface(tmp_path, shared_data):
    src = load_mesh(shared_data / "trimesh-models" / "fuze.obj")
    back = load_mesh(save_mesh(src, tmp_path / "f.glb"))
    assert back.units == "m"
    assert back.n_faces == src.n_faces
    # glTF splits vertices at UV seams: same surface, same per-corner positions and uvs
    V2, F2, UV2, vmap = split_at_seams(src)
    assert back.n_vertices == len(V2)
    assert np.allclose(back.V[back.F], src.V[src.F], atol=1e-6)
    assert np.allclose(back.UV[back.FUV], src.UV[src.FUV], atol=1e-6)
    assert M.hausdorff(src.V, src.F, back.V, back.F, samples=2000) < 1e-6 * G.bounding_box_diagonal(src.V)
    assert back.material is not None and back.material.image is not None
    # and writes back to a textured OBJ
    again = load_mesh(save_mesh(back, tmp_path / "f.obj"))
    assert again.has_uv and again.material.texture is not None and again.material.texture.exists()


def test_glb_node_transform_and_units_recorded(tmp_path):
    import trimesh

    T = trimesh.transformations.translation_matrix([1.0, 2.0, 3.0]) @ trimesh.transformations.rotation_matrix(0.5, [0, 0, 1])
    sc = trimesh.Scene()
    sc.add_geometry(trimesh.creation.box(extents=(1, 1, 1)), transform=T)
    p = tmp_path / "t.glb"
    p.write_bytes(sc.export(file_type="glb"))
    m = load_mesh(p)
    assert np.allclose(m.transform, T)
    assert m.units == "m"
    assert np.allclose(m.V.mean(axis=0), [1.0, 2.0, 3.0])
    assert G.signed_volume(m.V, m.F) == pytest.approx(1.0)


def test_gltf_with_external_buffers(tmp_path):
    import trimesh

    V, F = icosphere(2)
    files = trimesh.Scene(trimesh.Trimesh(V, F, process=False)).export(file_type="gltf")
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    m = load_mesh(tmp_path / "model.gltf")
    assert m.units == "m"
    assert np.allclose(m.V, V) and np.array_equal(m.F, F)
    # a missing buffer file is an error naming the glTF file
    next(p for p in tmp_path.glob("*.bin")).unlink()
    with pytest.raises(MeshError, match="refers to is missing: gltf_buffer") as ei:
        load_mesh(tmp_path / "model.gltf")
    assert ei.value.path == str(tmp_path / "model.gltf")


def test_stl_soup_is_merged_to_shared_vertices(tmp_path):
    import trimesh

    V, F = icosphere(2)
    p = tmp_path / "s.stl"
    trimesh.Trimesh(V, F, process=False).export(str(p))
    m = load_mesh(p)
    assert m.n_vertices == len(V) and m.n_faces == len(F)
    require(m, closed=True)
    assert G.signed_volume(m.V, m.F) == pytest.approx(G.signed_volume(V, F), rel=1e-6)
    a = tmp_path / "ascii.stl"
    a.write_text(trimesh.exchange.stl.export_stl_ascii(trimesh.Trimesh(V, F, process=False)))
    m = load_mesh(a)
    assert m.n_vertices == len(V) and m.n_faces == len(F)


def test_off_polygons_are_triangulated(write_text):
    p = write_text("q.off", "OFF\n5 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0.5 2 0\n4 0 1 2 3\n3 3 2 4\n")
    m = load_mesh(p)
    assert m.n_vertices == 5 and m.n_faces == 3
    assert G.face_areas(m.V, m.F).sum() == pytest.approx(1.5)


def test_in_memory_texture_written_as_png(tmp_path):
    from PIL import Image

    V, F = grid(3)
    img = Image.new("RGB", (4, 4), (200, 10, 10))
    m = as_mesh(V, F, UV=V[:, :2], FUV=F, material=Material(name="clay", image=img))
    out = save_mesh(m, tmp_path / "g.obj")
    back = load_mesh(out)
    assert back.material.name == "clay"
    assert back.material.texture is not None
    assert Image.open(back.material.texture).getpixel((0, 0)) == (200, 10, 10)


def test_obj_frames_share_one_material_file(tmp_path, shared_data):
    src = load_mesh(shared_data / "trimesh-models" / "fuze.obj")
    save_mesh(src, tmp_path / "f0.obj", mtl_name="shared.mtl")
    save_mesh(src.with_vertices(src.V + 1.0), tmp_path / "f1.obj", mtl_name="shared.mtl", write_material=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f0.obj", "f1.obj", "fuze uv.jpg", "shared.mtl"]
    f1 = load_mesh(tmp_path / "f1.obj")
    assert f1.material.texture == (tmp_path / "fuze uv.jpg").resolve()
    assert np.allclose(f1.V, src.V + 1.0) and np.array_equal(f1.UV[f1.FUV], src.UV[src.FUV])


def test_unwritable_format_rejected_and_nothing_written(tmp_path):
    V, F = cube()
    with pytest.raises(MeshError, match="cannot write format"):
        save_mesh(as_mesh(V, F), tmp_path / "c.stl")
    assert list(tmp_path.iterdir()) == []


def test_failed_write_leaves_no_partial_file(tmp_path, monkeypatch):
    import estopmotion.io.ply as mesh_mod

    V, F = cube()

    def boom(_mesh):
        raise RuntimeError("disk full")

    monkeypatch.setattr(mesh_mod, "_ply_bytes", boom)
    with pytest.raises(RuntimeError):
        save_mesh(as_mesh(V, F), tmp_path / "c.ply")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------------------
# validation


def expect_mesh_error(path, *words):
    with pytest.raises(MeshError) as ei:
        load_mesh(path)
    e = ei.value
    assert e.path == str(path)
    for w in words:
        assert w in e.problem
    return e


def test_load_errors_name_file_and_problem(tmp_path, write_text):
    expect_mesh_error(tmp_path / "missing.obj", "not found")
    expect_mesh_error(tmp_path, "directory")
    expect_mesh_error(write_text("empty.obj", ""), "empty")
    expect_mesh_error(write_text("x.xyz", "1 2 3\n"), "unknown mesh format", ".obj")
    expect_mesh_error(write_text("noext", "v 0 0 0\n"), "unknown mesh format")
    expect_mesh_error(write_text("nofaces.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"), "no faces")
    expect_mesh_error(write_text("novert.obj", "# nothing\n\n"), "no vertices")
    e = expect_mesh_error(write_text("nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nv 0 0 inf\nf 1 2 3\nf 1 3 4\n"), "NaN")
    assert "2 vertices" in e.problem and "[1, 3]" in e.problem
    e = expect_mesh_error(write_text("range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\nf 1 -7 2\n"),
                          "out of range")
    assert "2 faces" in e.problem and "[1, 2]" in e.problem
    expect_mesh_error(write_text("bad.obj", "v 0 0 x\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"), "non-numeric")
    expect_mesh_error(write_text("short.obj", "v 0 0\n"), "fewer than 3")
    expect_mesh_error(write_text("f2.obj", "v 0 0 0\nv 1 0 0\nf 1 2\n"), "fewer than 3")
    expect_mesh_error(write_text("garbage.ply", bytes(range(256)) * 4), "cannot parse")
    expect_mesh_error(write_text("garbage.off", "not an off file\n1 2 3\n"), "not an OFF file")
    expect_mesh_error(write_text("binary.off", bytes(range(256)) * 4), "not an OFF file", "binary")
    expect_mesh_error(write_text("short.off", "OFF\n3 1 0\n0 0 0\n"), "cannot parse OFF")
    expect_mesh_error(write_text("garbage.glb", b"glTF\x02\x00\x00\x00garbage" * 3), "cannot parse")
    expect_mesh_error(write_text("garbage.gltf", bytes(range(256)) * 4), "not a glTF file")
    expect_mesh_error(write_text("text.gltf", "hello"), "not a glTF file")
    expect_mesh_error(write_text("empty.gltf", '{"asset": {"version": "2.0"}}'), "no triangles")
    expect_mesh_error(write_text("garbage.stl", bytes(range(256)) * 4 + b"x"), "not an STL file")
    expect_mesh_error(write_text("empty.stl", "solid x\nendsolid x\n"), "no triangles")


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root can read any file")
def test_unreadable_file(write_text):
    p = write_text("locked.obj", "v 0 0 0\n")
    p.chmod(0)
    try:
        expect_mesh_error(p, "cannot read")
    finally:
        p.chmod(0o644)


def test_require_closed_manifold_nondegenerate_single_component():
    V, F = icosphere(1)
    require(as_mesh(V, F, path="ok.obj"), closed=True, manifold=True, non_degenerate=True, single_component=True)

    V, F = open_cylinder(12, 3)
    with pytest.raises(MeshError, match=r"not closed: 24 boundary edges in 2 holes") as ei:
        require(as_mesh(V, F, path="tube.obj"), closed=True)
    assert ei.value.path == "tube.obj"
    require(as_mesh(V, F), manifold=True)  # open but manifold is fine

    V, F = fin()
    with pytest.raises(MeshError, match=r"1 non-manifold edge .*\(0, 1\)"):
        require(as_mesh(V, F, path="fin.obj"), manifold=True)

    V, F = bowtie()
    with pytest.raises(MeshError, match=r"1 non-manifold vertex \(bow-tie\), first \[0\]"):
        require(as_mesh(V, F, path="bowtie.obj"), manifold=True)

    V, F = cube()
    V = np.concatenate([V, [[0.5, 0.5, 0.5]]])
    F = np.concatenate([F, [[0, 0, 8], [1, 2, 2]]])
    with pytest.raises(MeshError, match=r"2 degenerate .*\[12, 13\]"):
        require(as_mesh(V, F, path="deg.obj"), non_degenerate=True)
    Vz, Fz = grid(3)
    Vz = np.concatenate([Vz, [[5, 5, 0], [6, 5, 0], [7, 5, 0]]])  # collinear: zero area
    Fz = np.concatenate([Fz, [[9, 10, 11]]])
    with pytest.raises(MeshError, match="degenerate"):
        require(as_mesh(Vz, Fz), non_degenerate=True)

    V, F = cube()
    V2, F2 = np.concatenate([V, V + 3]), np.concatenate([F, F + 8])
    with pytest.raises(MeshError, match="2 separate components"):
        require(as_mesh(V2, F2), single_component=True)


def test_diagnose_reports_problems():
    V, F = cube()
    d = diagnose(as_mesh(V, F))
    assert d["problems"] == [] and d["genus"] == 0 and d["volume"] == pytest.approx(1.0)
    d = diagnose(as_mesh(V, F[:, ::-1]))
    assert d["inverted"] and any("inwards" in p for p in d["problems"])
    dupl = np.concatenate([F, F[:2], F[5:6, ::-1]])  # two copies and one reversed copy
    assert diagnose(as_mesh(V, dupl))["duplicate_faces"] == 3
    Fw = F.copy()
    Fw[0] = Fw[0, ::-1]
    assert diagnose(as_mesh(V, Fw))["inconsistent_winding"] == 3
    V, F = open_cylinder(10, 3)
    d = diagnose(as_mesh(V, F))
    assert d["holes"] == 2 and d["boundary_edges"] == 20 and d["genus"] is None
    import trimesh

    tor = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3)
    assert diagnose(as_mesh(tor.vertices, tor.faces))["genus"] == 1
