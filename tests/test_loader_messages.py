"""Loader messages an artist can act on (issue 17 item 5): BOMs accepted, binary data in a
text format named as such, OBJ numbering as the file counts, unreadable paths, deep JSON."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import fin, tetrahedron
from estopmotion.cli import main
from estopmotion.errors import LandmarkError, MeshError
from estopmotion.io import FORMATS, READ_FORMATS, WRITE_FORMATS, load_mesh
from estopmotion.landmarks import FORMAT, load_landmarks
from estopmotion.mesh import Mesh
from estopmotion.validate import require

BOM = b"\xef\xbb\xbf"
SRC = Path(__file__).resolve().parents[1] / "src" / "estopmotion"
TET_V, TET_F = tetrahedron()


def tet_files() -> dict[str, bytes]:
    """The unit right-corner tetrahedron in every text format (closed form: 4 vertices)."""
    import trimesh

    tm = trimesh.Trimesh(TET_V, TET_F, process=False)
    v = "".join("v %r %r %r\n" % tuple(p) for p in TET_V.tolist())
    off = "OFF\n4 4 0\n" + "".join("%r %r %r\n" % tuple(p) for p in TET_V.tolist()) \
        + "".join("3 %d %d %d\n" % tuple(f) for f in TET_F.tolist())
    return {
        "t.obj": (v + "".join("f %d %d %d\n" % tuple(f) for f in (TET_F + 1).tolist())).encode(),
        "t.off": off.encode(),
        "t.ply": trimesh.exchange.ply.export_ply(tm, encoding="ascii"),
        "t.stl": trimesh.exchange.stl.export_stl_ascii(tm).encode(),
    }


def problem(path, **require_kw) -> str:
    with pytest.raises(MeshError) as ei:
        m = load_mesh(path)
        require(m, **require_kw)
    assert ei.value.path == str(path)
    return ei.value.problem


# ----------------------------------------------------------------------------------------
# one table of formats


def test_one_table_of_formats():
    assert READ_FORMATS == (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
    assert WRITE_FORMATS == (".obj", ".ply", ".glb")
    assert set(READ_FORMATS) == {s for s, f in FORMATS.items() if f.read}
    from estopmotion.cli import clean, deform, register

    assert clean.WRITE_FORMATS is deform.WRITE_FORMATS is register.WRITE_FORMATS is WRITE_FORMATS


def test_old_names_still_import_from_mesh_lazily():
    import estopmotion.io
    import estopmotion.mesh as mesh_mod
    import estopmotion.validate

    assert mesh_mod.load_mesh is estopmotion.io.load_mesh
    assert mesh_mod.require is estopmotion.validate.require
    assert mesh_mod.WRITE_FORMATS is estopmotion.io.WRITE_FORMATS
    assert "save_mesh" in dir(mesh_mod) and "save_mesh" not in vars(mesh_mod)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        mesh_mod.nope  # noqa: B018


def _package_imports(path) -> set[str]:
    """The estopmotion modules a source file imports, at any depth (relative names resolved)."""
    import ast
    from pathlib import Path

    path = Path(path)
    parts = ["estopmotion"] + list(path.relative_to(SRC).with_suffix("").parts)
    pkg = parts[:-1]  # the package a relative import of level 1 names
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = pkg[: len(pkg) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            names = [mod] if node.module else [f"{mod}.{a.name}" for a in node.names]
            found.update(n for n in names if n.startswith("estopmotion"))
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("estopmotion"))
    return found


def test_layering_of_mesh_validate_and_io():
    """mesh imports no other module of the package but errors; validate and io import only
    the foundation below them (never a stage, the pipeline or the CLI)."""
    assert _package_imports(SRC / "mesh.py") == {"estopmotion.errors"}
    assert _package_imports(SRC / "validate.py") <= {"estopmotion.errors", "estopmotion.mesh", "estopmotion.geometry"}
    allowed = {"estopmotion.errors", "estopmotion.mesh", "estopmotion.geometry", "estopmotion.fileio",
               "estopmotion.validate"}
    for f in sorted((SRC / "io").glob("*.py")):
        assert {m for m in _package_imports(f) if not m.startswith("estopmotion.io")} <= allowed, f.name


# ----------------------------------------------------------------------------------------
# byte-order marks


@pytest.mark.parametrize("name", ["t.obj", "t.off", "t.ply", "t.stl"])
def test_utf8_bom_is_accepted_with_the_same_mesh(tmp_path, name):
    data = tet_files()[name]
    (tmp_path / "plain").mkdir()
    (tmp_path / "bom").mkdir()
    (tmp_path / "plain" / name).write_bytes(data)
    (tmp_path / "bom" / name).write_bytes(BOM + data)
    a, b = load_mesh(tmp_path / "plain" / name), load_mesh(tmp_path / "bom" / name)
    assert b.n_vertices == 4 and b.n_faces == 4
    assert np.array_equal(a.V, b.V) and np.array_equal(a.F, b.F)
    if name == "t.stl":  # a triangle soup merged by position: same points, its own order
        assert np.array_equal(np.unique(b.V, axis=0), np.unique(TET_V, axis=0))
    else:
        assert np.array_equal(b.V, TET_V) and np.array_equal(b.F, TET_F)


def test_bom_in_gltf_and_mtl(tmp_path):
    import trimesh

    files = trimesh.Scene(trimesh.Trimesh(TET_V, TET_F, process=False)).export(file_type="gltf")
    for fname, data in files.items():
        (tmp_path / fname).write_bytes(BOM + data if fname.endswith(".gltf") else data)
    assert np.allclose(load_mesh(tmp_path / "model.gltf").V, TET_V)
    (tmp_path / "m.mtl").write_bytes(BOM + b"newmtl clay\nKd 0.5 0.25 1\n")
    (tmp_path / "m.obj").write_bytes(BOM + b"mtllib m.mtl\nusemtl clay\n" + tet_files()["t.obj"])
    m = load_mesh(tmp_path / "m.obj")
    assert m.material.name == "clay" and m.material.diffuse == (0.5, 0.25, 1.0)


def test_bom_in_landmark_json(tmp_path):
    p = tmp_path / "lm.json"
    pairs = [{"source_vertex": i, "target_vertex": i} for i in range(3)]
    p.write_bytes(BOM + json.dumps({"format": FORMAT, "pairs": pairs}).encode())
    lm = load_landmarks(p, 4, TET_V)
    assert lm.source_vertex.tolist() == [0, 1, 2] and np.array_equal(lm.target_point, TET_V[:3])


def test_bom_in_character_toml(tmp_path):
    from estopmotion.project import load_project

    p = tmp_path / "character.toml"
    p.write_bytes(BOM + b'[character]\nname = "x"\ntemplate = "t.obj"\n')
    with pytest.raises(Exception) as ei:  # past the TOML parse: now it is about the content
        load_project(p)
    assert "TOML" not in str(ei.value)


# ----------------------------------------------------------------------------------------
# binary data where text is expected


@pytest.mark.parametrize("content", [
    b"\xff\xd8\xff\xe0\x00\x10JFIF\x00\x01\x01" + bytes(range(256)),  # a JPEG renamed .obj
    b"v 0 0 0\nv 1 0 0\nv 0 1 0\n\0f 1 2 3\n",  # one NUL byte
    bytes(range(1, 32)) * 40 + b"v 0 0 0\n",  # control characters
])
def test_binary_file_named_obj(tmp_path, content):
    p = tmp_path / "scan.obj"
    p.write_bytes(content)
    assert problem(p).startswith("is a binary file, not a text OBJ")


def test_text_that_is_not_utf8(tmp_path):
    p = tmp_path / "latin1.obj"  # a Latin-1 comment: the numbers are ASCII, the scan loads
    p.write_bytes(b"# caf\xe9\n" + tet_files()["t.obj"])
    assert np.array_equal(load_mesh(p).V, TET_V)
    q = tmp_path / "lm.json"
    q.write_bytes(b'{"format": "caf\xe9"}')
    with pytest.raises(LandmarkError, match=r"is not UTF-8 text \(byte 0xe9 on line 1\).*save it as UTF-8"):
        load_landmarks(q, 4, TET_V)
    q.write_bytes("{}".encode("utf-16"))
    with pytest.raises(LandmarkError, match="is UTF-16 text.*save it as UTF-8"):
        load_landmarks(q, 4, TET_V)
    q.write_bytes(b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR")
    with pytest.raises(LandmarkError, match="is a binary file, not a text landmark JSON"):
        load_landmarks(q, 4, TET_V)


# ----------------------------------------------------------------------------------------
# OBJ numbering as the file counts


def test_repeated_vertex_names_face_line_and_1_based_vertex(tmp_path):
    p = tmp_path / "rep.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n# a comment\nf 1 2 3\nf 1 3 4\nf 1 1 2\nf 2 3 4\n")
    msg = problem(p, closed=True)
    assert msg.startswith("1 face repeats a vertex")
    assert "face 3 (line 8: 'f 1 1 2') repeats vertex 1" in msg and "1-based" in msg
    msg = problem(p, non_degenerate=True)
    assert "1 degenerate (zero-area) face" in msg and "face 3 (line 8: 'f 1 1 2') repeats vertex 1" in msg


def test_polygon_faces_are_numbered_as_in_the_file(tmp_path):
    p = tmp_path / "quads.obj"  # face 2 is a quad (triangles 1, 2) repeating vertex 4
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4 4\n")
    msg = problem(p, non_degenerate=True)
    assert "first [2]" in msg and "face 2 (line 6: 'f 1 3 4 4') repeats vertex 4" in msg


def test_out_of_range_index_quotes_the_line(tmp_path):
    p = tmp_path / "range.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\nf 1 -7 2\n")
    msg = problem(p)
    assert "face 2 (line 5: 'f 1 2 9') refers to a vertex outside 1..3" in msg
    assert "face 3 (line 6: 'f 1 -7 2') refers to a vertex outside 1..3" in msg
    z = tmp_path / "zero.obj"
    z.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 0 2\n")
    assert problem(z).startswith("line 5: OBJ vertex index 0 is invalid (OBJ indices start at 1")


def test_vertex_ids_in_topology_messages_are_1_based_for_obj(tmp_path):
    V, F = fin()  # edge (0, 1) has three faces
    p = tmp_path / "fin.obj"
    p.write_text("".join("v %r %r %r\n" % tuple(v) for v in V.tolist())
                 + "".join("f %d %d %d\n" % tuple(f) for f in (F + 1).tolist()))
    msg = problem(p, manifold=True)
    assert "first [(0, 1)] (as the file numbers vertices, from 1: [(1, 2)])" in msg
    msg = problem(p, closed=True)
    assert "1 non-manifold edge" in msg and "from 1: [(1, 2)]" in msg


def test_no_file_numbering_for_a_mesh_that_is_no_longer_its_file(tmp_path):
    p = tmp_path / "rep.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    edited = Mesh(TET_V[:3], [[0, 0, 1]], path=str(p))  # same path, other faces (e.g. cleaned)
    with pytest.raises(MeshError) as ei:
        require(edited, closed=True)
    assert "repeats" not in ei.value.problem.split("first")[1] and "line" not in ei.value.problem


# ----------------------------------------------------------------------------------------
# paths the operating system refuses


@pytest.mark.skipif(os.name != "posix", reason="symbolic links")
def test_symlink_loop_and_dangling_link(tmp_path):
    (tmp_path / "a.obj").symlink_to(tmp_path / "b.obj")
    (tmp_path / "b.obj").symlink_to(tmp_path / "a.obj")
    assert problem(tmp_path / "a.obj").startswith("cannot read: ")
    (tmp_path / "a.json").symlink_to(tmp_path / "b.json")
    (tmp_path / "b.json").symlink_to(tmp_path / "a.json")
    with pytest.raises(LandmarkError, match="^.*: cannot read: ") as ei:
        load_landmarks(tmp_path / "a.json", 4, TET_V)
    assert ei.value.path == str(tmp_path / "a.json")
    (tmp_path / "gone.obj").symlink_to(tmp_path / "nowhere.obj")
    assert problem(tmp_path / "gone.obj").startswith("file not found: the symbolic link points to")


@pytest.mark.skipif(os.name != "posix", reason="symbolic links")
def test_symlink_loop_through_the_cli(tmp_path, capsys):
    (tmp_path / "a.obj").symlink_to(tmp_path / "b.obj")
    (tmp_path / "b.obj").symlink_to(tmp_path / "a.obj")
    for command in ("check", "info"):
        assert main([command, str(tmp_path / "a.obj")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: {tmp_path / 'a.obj'}: cannot read: ")


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_device_is_not_read_forever(tmp_path):
    (tmp_path / "zero.obj").symlink_to("/dev/zero")
    assert problem(tmp_path / "zero.obj").startswith("is not a regular file")


def test_directory_as_landmark_file(tmp_path):
    with pytest.raises(LandmarkError, match="is a directory, not a landmark file"):
        load_landmarks(tmp_path, 4, TET_V)


# ----------------------------------------------------------------------------------------
# deep JSON


@pytest.mark.parametrize("text", ["[" * 100000, "[" * 100000 + "]" * 100000, '{"a":' * 50000 + "1" + "}" * 50000])
def test_deeply_nested_landmark_json(tmp_path, text):
    p = tmp_path / "deep.json"
    p.write_text(text)
    with pytest.raises(LandmarkError) as ei:
        load_landmarks(p, 4, TET_V)
    assert ei.value.path == str(p)


# ----------------------------------------------------------------------------------------
# found by tests/test_fuzz_loaders.py


def test_huge_landmark_indices(tmp_path):
    p = tmp_path / "lm.json"
    for value in ("1e400", "18446744073709551616", "1" + "0" * 400):
        p.write_text('{"format": "%s", "pairs": [{"source_vertex": %s, "target_vertex": 1}, '
                     '{"source_vertex": 1, "target_vertex": 2}, {"source_vertex": 2, "target_vertex": 3}]}'
                     % (FORMAT, value))
        with pytest.raises(LandmarkError, match="source_vertex"):
            load_landmarks(p, 4, TET_V)


def test_trimesh_fallback_log_does_not_reach_stderr(tmp_path):
    """Under the real executable (pytest's own log capture hides this in-process): an ASCII
    STL with a malformed normal makes trimesh log a traceback; stderr must stay empty."""
    p = tmp_path / "n.stl"
    p.write_text("solid x\nfacet normal 0 0 1x\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
                 "endloop\nendfacet\nendsolid x\n")
    r = subprocess.run([sys.executable, "-c", "from estopmotion.cli import entry; entry()", "info", str(p)],
                       capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert r.returncode == 0 and r.stderr == "", r.stderr
