"""The Blender extension zip (`estopmotion blender-addon`): what Blender 4.2+ needs to install it.

Installing and running it needs Blender itself: tests/test_blender.py (opt-in) does that.
"""
from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
import zipfile

from estopmotion.blender import addon_file_name, build_addon, manifest


def test_zip_has_the_manifest_at_its_root_and_an_importer(tmp_path):
    z = zipfile.ZipFile(build_addon(tmp_path))
    assert sorted(z.namelist()) == ["__init__.py", "blender_manifest.toml"]
    m = tomllib.loads(z.read("blender_manifest.toml").decode())
    assert m["schema_version"] == "1.0.0" and m["type"] == "add-on"
    assert tuple(int(x) for x in m["blender_version_min"].split(".")) >= (4, 2, 0)
    for key in ("id", "version", "name", "tagline", "maintainer", "license"):
        assert m[key]
    tree = ast.parse(z.read("__init__.py").decode())
    names = {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    assert {"register", "unregister", "IMPORT_SCENE_OT_estopmotion", "retime", "import_animation"} <= names
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert "estopmotion" not in imported  # runs inside Blender's Python, where the package is not installed


def test_cli_builds_the_zip_and_rejects_a_file_as_out(tmp_path):
    run = [sys.executable, "-m", "estopmotion.cli", "blender-addon", "-q", "--out"]
    r = subprocess.run(run + [str(tmp_path / "addon")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "addon" / addon_file_name()).is_file()
    assert addon_file_name() == f"{manifest()['id']}-{manifest()['version']}.zip"
    (tmp_path / "file").write_text("x")
    r = subprocess.run(run + [str(tmp_path / "file")], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("error: ") and r.stderr.count("\n") == 1, r.stderr
    assert "file" in r.stderr and "Traceback" not in r.stderr
    assert (tmp_path / "file").read_text() == "x"


def test_blend_without_a_bpy_python_is_one_error_line_and_writes_nothing(tmp_path):
    import os

    env = {k: v for k, v in os.environ.items() if k != "ESTOPMOTION_BPY_PYTHON"}
    (tmp_path / "out").mkdir()
    for extra, words in (([], "ESTOPMOTION_BPY_PYTHON"), (["--bpy", str(tmp_path / "no-python")], "not an executable")):
        r = subprocess.run([sys.executable, "-m", "estopmotion.cli", "blend", str(tmp_path / "out"), "--out",
                            str(tmp_path / "x.blend"), *extra], capture_output=True, text=True, env=env)
        assert r.returncode == 2 and r.stderr.startswith("error: ") and r.stderr.count("\n") == 1, r.stderr
        assert words in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
