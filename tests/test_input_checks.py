"""Checks everywhere (issue 17 item 4): wrong inputs are refused up front, right ones need nothing extra."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from conftest import one_error
from estopmotion import pipeline
from estopmotion.cli import main
from estopmotion.demo import demo_dir
from estopmotion.errors import EStopMotionError
from estopmotion.io import load_mesh, save_mesh


def _demo(root: Path, frames: int = 0) -> Path:
    shutil.copytree(demo_dir(), root)
    toml = root / "character.toml"
    toml.write_text(toml.read_text().replace("frames = 6", f"frames = {frames}").replace('init = "deform"',
                                                                                         'init = "rigid"'))
    return toml


def test_open_template_is_rejected_as_documented(tmp_path, capsys):
    """Audit: a template with one face removed passed reconstruct."""
    toml = _demo(tmp_path / "p")
    t = load_mesh(tmp_path / "p" / "template.obj")
    save_mesh(t.__class__(t.V, t.F[1:], t.UV, t.FUV[1:] if t.FUV is not None else None, t.material),
              tmp_path / "p" / "template.obj")
    assert main(["reconstruct", str(toml), "--out", str(tmp_path / "out"), "-q"]) == 2
    one_error(capsys, "template.obj", "closed", "estopmotion clean")
    assert not (tmp_path / "out").exists()


def test_a_pose_in_centimetres_is_an_error_naming_the_ratio(tmp_path, capsys):
    """Audit: a pose scanned in centimetres (x100) ran without a word; the character grew 100x mid-film."""
    toml = _demo(tmp_path / "p")
    scan = tmp_path / "p" / "pose_1.obj"
    m = load_mesh(scan)
    save_mesh(m.with_vertices(m.V * 100.0), scan)
    assert main(["reconstruct", str(toml), "--out", str(tmp_path / "out"), "-q"]) == 2
    line = one_error(capsys, "pose_1.obj", "align = \"similarity\"")
    assert "100x" in line or "99." in line or "100." in line
    # with align = "similarity" the same project is accepted (every pose is scaled onto the first)
    toml.write_text(toml.read_text().replace('method = "arap"', 'method = "arap"\nalign = "similarity"'))
    pipeline.prepare(toml)


def test_a_pose_that_is_the_template_needs_no_landmarks(tmp_path):
    """Audit: a template that is also one of the poses needed a landmark file onto itself."""
    toml = _demo(tmp_path / "p")
    toml.write_text(toml.read_text() + '\n[[poses]]\nname = "rest"\nscan = "template.obj"\n')
    inputs = pipeline.prepare(toml)
    assert inputs.pairs[-1] is None
    anim = pipeline.reconstruct(inputs, tmp_path / "out")
    rest = anim.poses[-1]
    assert rest.hausdorff == 0.0 and np.array_equal(rest.V, inputs.template.V)  # exactly the template


@pytest.mark.parametrize("bad", ["empty", "garbage", "nan", "nofaces"])
def test_init_loads_and_checks_what_it_is_given(tmp_path, capsys, bad):
    """Audit: init wrote a character.toml for 16 unusable meshes (empty, garbage, NaN, 0 faces...)."""
    content = {"empty": b"", "garbage": bytes(range(256)) * 4, "nan": b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n",
               "nofaces": b"v 0 0 0\nv 1 0 0\nv 0 1 0\n"}[bad]
    p = tmp_path / f"{bad}.obj"
    p.write_bytes(content)
    d = tmp_path / "proj"
    assert main(["init", str(d), "--template", str(demo_dir() / "template.obj"), "--poses", str(p)]) == 2
    one_error(capsys, str(p))
    assert not (d / "character.toml").exists()
    # an open template too: the message says to clean it
    t = load_mesh(demo_dir() / "template.obj")
    open_t = tmp_path / "open.obj"
    save_mesh(t.__class__(t.V, t.F[1:]), open_t)
    assert main(["init", str(d), "--template", str(open_t), "--poses", str(demo_dir() / "pose_0.obj")]) == 2
    one_error(capsys, "open.obj", "clean")


def test_registration_api_refuses_another_scans_landmarks(tmp_path):
    """Audit: landmarks for another scan with indices in range ran (Hausdorff 0.172 vs 0.0055)."""
    from estopmotion.landmarks import check_fit, load_landmarks

    t = load_mesh(demo_dir() / "template.obj")
    s2 = load_mesh(demo_dir() / "pose_2.obj")
    wrong = load_landmarks(demo_dir() / "template_to_pose_0.landmarks.json", t.n_vertices, s2.V)
    with pytest.raises(EStopMotionError, match="another scan"):
        check_fit(wrong, t, s2, wrong.path)


def test_a_glb_template_split_at_uv_seams_gets_a_message_that_says_so(tmp_path, capsys):
    """glTF keeps one vertex per UV: the demo template saved as GLB is open exactly along its seams.
    The refusal says that and how to get a closed template, instead of a bare 'not closed'."""
    toml = _demo(tmp_path / "p")
    t = load_mesh(tmp_path / "p" / "template.obj")
    save_mesh(t, tmp_path / "p" / "template.glb")
    toml.write_text(toml.read_text().replace('template = "template.obj"', 'template = "template.glb"'))
    assert main(["reconstruct", str(toml), "--out", str(tmp_path / "out"), "-q"]) == 2
    one_error(capsys, "template.glb", "UV seams", "OBJ")
    # a genuinely open template still gets the plain message
    save_mesh(t.__class__(t.V, t.F[1:]), tmp_path / "p" / "template.glb")
    assert main(["reconstruct", str(toml), "--out", str(tmp_path / "out"), "-q"]) == 2
    line = one_error(capsys, "template.glb", "closed")
    assert "UV seams" not in line
