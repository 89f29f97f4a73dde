"""Every bad input through ``estopmotion check`` / ``info``: exit code 2, one ``error:`` line
on stderr naming the file, no traceback, nothing on stdout."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from estopmotion.cli import main

REPO = Path(__file__).resolve().parents[1]

# name -> (file content or None, problem words the message must contain)
BAD_INPUTS = {
    "missing.obj": (None, "file not found"),
    "empty.obj": ("", "file is empty"),
    "garbage.ply": (bytes(range(256)) * 8, "cannot parse PLY"),
    "garbage.stl": (bytes(range(256)) * 8 + b"x", "not an STL file"),
    "garbage.glb": (bytes(range(256)) * 8, "cannot parse GLB"),
    "garbage.off": (bytes(range(256)) * 8, "not an OFF file"),
    "garbage.obj": (bytes(range(256)) * 8, "is a binary file, not a text OBJ"),
    "mesh.xyz": ("v 0 0 0\n", "unknown mesh format"),
    "nan.obj": ("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "NaN"),
    "inf.obj": ("v 0 0 0\nv 1 0 0\nv 0 1e999 0\nf 1 2 3\n", "infinite"),
    "range.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\n", "out of range"),
    "nofaces.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    "malformed.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", "malformed face"),
}


def make(tmp_path: Path, name: str) -> Path:
    content, _ = BAD_INPUTS[name]
    p = tmp_path / name
    if content is not None:
        p.write_bytes(content if isinstance(content, bytes) else content.encode())
    return p


def assert_one_error_line(err: str, out: str, *words: str):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ")
    for w in words:
        assert w in lines[0], lines[0]
    assert "Traceback" not in err
    assert out == ""


@pytest.mark.parametrize("command", ["check", "info"])
@pytest.mark.parametrize("name", sorted(BAD_INPUTS))
def test_bad_mesh_input(tmp_path, capsys, command, name):
    p = make(tmp_path, name)
    before = sorted(tmp_path.iterdir())
    code = main([command, str(p)])
    cap = capsys.readouterr()
    assert code == 2
    assert_one_error_line(cap.err, cap.out, str(p), BAD_INPUTS[name][1])
    assert sorted(tmp_path.iterdir()) == before  # nothing written


@pytest.mark.parametrize("command", ["check", "info"])
def test_directory_instead_of_file(tmp_path, capsys, command):
    d = tmp_path / "scan.obj"
    d.mkdir()
    code = main([command, str(d)])
    cap = capsys.readouterr()
    assert code == 2
    assert_one_error_line(cap.err, cap.out, str(d), "directory")


@pytest.mark.parametrize("command", ["check", "info"])
def test_missing_argument_and_bad_option(capsys, command):
    assert main([command]) == 2
    cap = capsys.readouterr()
    assert_one_error_line(cap.err, cap.out, "Missing argument")
    assert main([command, "--no-such-option", "x.obj"]) == 2
    cap = capsys.readouterr()
    assert_one_error_line(cap.err, cap.out, "no-such-option")


def test_good_mesh_passes_and_problems_exit_1(tmp_path, capsys):
    from conftest import cube, open_cylinder
    from estopmotion.mesh import Mesh, save_mesh

    V, F = cube()
    good = save_mesh(Mesh(V, F), tmp_path / "cube.obj")
    assert main(["check", str(good)]) == 0
    assert main(["info", str(good)]) == 0
    out = capsys.readouterr().out
    assert "8 vertices, 12 faces" in out and "genus 0" in out
    V, F = open_cylinder(8, 3)
    tube = save_mesh(Mesh(V, F), tmp_path / "tube.ply")
    assert main(["check", str(tube)]) == 1  # a diagnosis, not a usage error
    assert "open boundary: 16 boundary edges in 2 holes" in capsys.readouterr().out
    assert main(["check", "--json", str(tube)]) == 1
    import json

    d = json.loads(capsys.readouterr().out)
    assert d["holes"] == 2 and d["file"] == str(tube)


def test_real_executable_prints_one_line(tmp_path):
    """The installed console script, not just main(): same one line, exit code 2."""
    exe = Path(sys.executable).with_name("estopmotion")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-c", "from estopmotion.cli import entry; entry()"]
    p = make(tmp_path, "nan.obj")
    r = subprocess.run(cmd + ["check", str(p)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert_one_error_line(r.stderr, r.stdout, str(p), "NaN")
    q = tmp_path / "nope.stl"
    r = subprocess.run(cmd + ["info", str(q)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert_one_error_line(r.stderr, r.stdout, str(q), "file not found")


def test_face_index_error_lists_first_offenders(tmp_path, capsys):
    V = np.zeros((3, 3))
    lines = [f"v {x} {y} {z}" for x, y, z in V + np.eye(3)]
    lines += ["f 1 2 3"] * 2 + [f"f 1 2 {k}" for k in range(10, 17)]
    p = tmp_path / "many.obj"
    p.write_text("\n".join(lines) + "\n")
    assert main(["check", str(p)]) == 2
    err = capsys.readouterr().err
    assert "7 faces index vertices out of range 0..2, first [2, 3, 4, 5, 6, ...]" in err


# ----------------------------------------------------------------------------------------
# landmarks for another scan (issue 17): every command that reads landmarks checks the fit


def _demo_files():
    from estopmotion.demo import demo_dir

    d = demo_dir()
    return d / "template.obj", d / "pose_2.obj", d / "template_to_pose_0.landmarks.json"


@pytest.mark.parametrize("command", ["register", "deform"])
def test_landmarks_for_another_scan_are_rejected(tmp_path, capsys, command):
    """pose_0's landmark file on pose_2: the indices are in range, the layout is not pose_2's."""
    import json

    from estopmotion.mesh import load_mesh

    template, scan, lm = _demo_files()
    n = load_mesh(scan).n_vertices
    data = json.loads(lm.read_text())
    if not all(p.get("target_vertex", 0) < n for p in data["pairs"]):
        pytest.skip("pose_0's landmark indices do not fit pose_2 (the range check catches it already)")
    out = tmp_path / "out.obj"
    args = ([command, str(template), str(scan), "--landmarks", str(lm)] if command == "register"
            else [command, str(template), "--target", str(scan), "--landmarks", str(lm)])
    code = main(args + ["--out", str(out), "--quiet"])
    cap = capsys.readouterr()
    assert code == 2
    assert_one_error_line(cap.err, cap.out, lm.name, "another scan")
    assert not out.exists()


def test_register_help_lists_the_inits_from_the_table(capsys):
    from estopmotion.inits import INITS

    assert main(["register", "--help"]) == 0
    text = "".join(capsys.readouterr().out.split())  # click re-wraps the help text
    for name, init in INITS.items():
        assert name in text and "".join(init.description.split()) in text
    assert "procrustes" in text  # the old spelling, accepted for one release
