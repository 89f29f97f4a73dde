"""`estopmotion analyse`, the pipeline's analyse stage and its report.html section (issue 13)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import icosphere, open_cylinder

from estopmotion.cli import main
from estopmotion.io import save_mesh
from estopmotion.landmarks import save_landmarks
from estopmotion.mesh import Mesh

STRETCH = 1.3  # volume-preserving: x * 1.3, y and z / sqrt(1.3)


def _stretched(V: np.ndarray) -> np.ndarray:
    return V * np.array([STRETCH, STRETCH ** -0.5, STRETCH ** -0.5])


def _sphere_pair(tmp_path, scale: float = 1.0):
    V, F = icosphere(2)
    a, b = tmp_path / "a.obj", tmp_path / "b.obj"
    save_mesh(Mesh(V, F), a)
    save_mesh(Mesh(_stretched(V) * scale, F), b)
    return a, b


def test_two_meshes_json_measures_the_squash_and_writes_the_same_json(tmp_path, capsys):
    a, b = _sphere_pair(tmp_path)
    out = tmp_path / "an.json"
    assert main(["analyse", str(a), str(b), "--json", "--out", str(out)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d == json.loads(out.read_text())
    m = d["transitions"][0]["motions"][0]
    # the affine fit recovers the stretch exactly, and the volume is kept -> squash and stretch
    assert sorted(m["stretches"]) == pytest.approx(sorted([STRETCH, STRETCH ** -0.5, STRETCH ** -0.5]), rel=1e-6)
    assert m["volume_ratio"] == pytest.approx(1.0, abs=1e-9)
    assert m["animation_class"] == "SQUASH_STRETCH"
    assert d["score"]["dominant_class"] == "SQUASH_STRETCH" and len(d["score"]["best_two"]) == 2


def test_human_table_shows_numbers_next_to_the_verdict(tmp_path, capsys):
    a, b = _sphere_pair(tmp_path)
    assert main(["analyse", str(a), str(b)]) == 0
    text = capsys.readouterr().out
    assert "squash and stretch" in text and "1.300" in text and "S_char:" in text and "category:" in text


def test_bad_inputs_are_one_error_line_and_nothing_written(tmp_path, capsys):
    a, b = _sphere_pair(tmp_path)
    out = tmp_path / "an.json"
    V, F = open_cylinder()
    hole = tmp_path / "open.obj"
    save_mesh(Mesh(V, F), hole)
    cases = [
        (["analyse", str(hole), str(b), "--out", str(out)], "estopmotion clean"),  # open scan: volume needed
        (["analyse", str(a), "--out", str(out)], "one pose only"),
        (["analyse", "--out", str(out)], "character.toml"),
        (["analyse", str(a), str(b), "--out", str(tmp_path / "an.txt")], ".json"),
    ]
    big = tmp_path / "big.obj"
    save_mesh(Mesh(_stretched(icosphere(2)[0]) * 100.0, icosphere(2)[1]), big)
    cases.append((["analyse", str(a), str(big), "--out", str(out)], "different units"))
    for argv, needle in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and needle in err[0], (argv, err)
        assert not out.exists()


def _project(tmp_path, extra: str = "") -> tuple:
    V, F = icosphere(2)
    save_mesh(Mesh(V, F), tmp_path / "template.obj")
    W, G = icosphere(3)  # the scan: another connectivity
    save_mesh(Mesh(_stretched(W), G), tmp_path / "squash.obj")
    ids = np.arange(0, len(V), 13)
    from scipy.spatial import cKDTree

    tv = cKDTree(W).query(V[ids])[1]
    save_landmarks(tmp_path / "template_to_squash.landmarks.json", ids, target_vertex=tv)
    (tmp_path / "character.toml").write_text(
        '[character]\nname = "ball"\ntemplate = "template.obj"\n'
        '[[poses]]\nname = "rest"\nscan = "template.obj"\n'
        '[[poses]]\nname = "squash"\nscan = "squash.obj"\nlandmarks = "template_to_squash.landmarks.json"\n'
        '[interpolate]\nframes = 1\n[export]\nformats = ["obj"]\npreview = false\n' + extra)
    return tmp_path / "character.toml", V


def test_stage_runs_by_default_shows_in_the_report_and_the_cli_reuses_the_registration(tmp_path, capsys):
    from estopmotion import pipeline

    toml, V = _project(tmp_path)
    out = tmp_path / "out"
    anim, _ = pipeline.run(toml, out)
    d = anim.extras["analysis"]
    m = d["transitions"][0]["motions"][0]
    # the registered squash is the stretched sphere to the registration's accuracy
    assert sorted(m["stretches"]) == pytest.approx(sorted([STRETCH, STRETCH ** -0.5, STRETCH ** -0.5]), abs=0.03)
    assert m["animation_class"] == "SQUASH_STRETCH" and d["meshes"] == ["rest", "squash"]
    html_text = (out / "report.html").read_text()
    assert "<h2>Character analysis</h2>" in html_text and "squash and stretch" in html_text
    assert main(["analyse", str(toml), "--out-dir", str(out), "--json", "-q"]) == 0
    cli = json.loads(capsys.readouterr().out)
    assert cli["transitions"][0]["motions"] == json.loads(json.dumps(d["transitions"][0]["motions"]))
    # without the registration: whole-mesh overlap only, and the notes say why
    assert main(["analyse", str(toml), "--json"]) == 0
    raw = json.loads(capsys.readouterr().out)
    assert raw["transitions"][0]["motions"] is None and raw["score"] is None
    assert any("--out-dir" in n for n in raw["notes"])


def test_stage_off_and_parts_file(tmp_path):
    from estopmotion import pipeline

    toml, V = _project(tmp_path, "[analyse]\nenabled = false\n")
    anim = pipeline.reconstruct(toml, tmp_path / "out")
    assert "analysis" not in anim.extras and "analyse" not in anim.timings
    top = np.flatnonzero(V[:, 0] > 0.3)
    labels = np.zeros(len(V), dtype=int)
    labels[top] = 1
    (tmp_path / "parts.json").write_text(json.dumps({"format": "estopmotion.parts/1", "names": ["body", "cap"],
                                                     "labels": labels.tolist()}))  # estopmotion.segment's format
    toml.write_text(toml.read_text().replace("enabled = false", 'enabled = true\nparts = "parts.json"'))
    anim = pipeline.reconstruct(toml, tmp_path / "out")
    d = anim.extras["analysis"]
    assert set(d["parts"]) == {"cap", "body"}
    assert sum(p["volume_ratio"] for p in d["parts"].values()) == pytest.approx(1.0)
    (tmp_path / "parts.json").write_text(json.dumps({"format": "estopmotion.parts/1", "names": ["cap"],
                                                     "labels": [0, 0]}))
    with pytest.raises(Exception, match="another mesh"):
        pipeline.prepare(toml)


def test_a_project_with_one_pose_is_refused(tmp_path, capsys):
    toml, _ = _project(tmp_path)
    text = toml.read_text()
    toml.write_text(text[:text.index("[[poses]]\nname = \"squash\"")] + text[text.index("[interpolate]"):])
    out = tmp_path / "a.json"
    assert main(["analyse", str(toml), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "one pose only" in err[0] and not out.exists()


def test_out_never_overwrites_a_project_input(tmp_path, capsys):
    toml, _ = _project(tmp_path)
    lm = tmp_path / "template_to_squash.landmarks.json"
    before = lm.read_bytes()
    assert main(["analyse", str(toml), "--out", str(lm)]) == 2
    assert "error:" in capsys.readouterr().err and lm.read_bytes() == before
