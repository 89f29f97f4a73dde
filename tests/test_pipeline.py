"""End to end: character.toml -> reconstruct -> GLB / OBJ / USD / previews / report.

The bundled demo (blub, three key poses with ground truth) is reconstructed once per module
with fewer in-betweens; the tests check the files against facts of the construction (frame
count = keys + in-betweens, template vertex count and UVs, animation duration = frames / fps
x hold, distance to the shipped ground truth) and the CLI's validation (one ``error:`` line,
exit code 2, nothing written).
"""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from estopmotion.cli import main
from estopmotion.demo import demo_dir
from estopmotion.errors import ProjectError
from estopmotion.mesh import load_mesh
from estopmotion.project import load_project, write_project

FRAMES_BETWEEN = 2
FPS, HOLD = 12, 2


def _copy_demo(dest: Path, *, frames: int = FRAMES_BETWEEN, extra: str = "", formats='["glb", "obj", "usd"]') -> Path:
    shutil.copytree(demo_dir(), dest)
    toml = dest / "character.toml"
    text = toml.read_text()
    text = text.replace("frames = 6", f"frames = {frames}")
    text = text.replace('formats = ["glb", "obj", "usd"]', f"formats = {formats}")
    toml.write_text(text + extra)
    return toml


def _tree_digest(d: Path) -> dict:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file() and ".cache" not in p.parts}


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    reg = pytest.importorskip("estopmotion.register", reason="registration stage not installed")
    if not hasattr(reg, "register_meshes"):
        pytest.skip("registration stage not installed yet")
    root = tmp_path_factory.mktemp("demo")
    toml = _copy_demo(root / "project")
    out = root / "out"
    code = main(["reconstruct", str(toml), "--out", str(out), "--quiet"])
    assert code == 0
    return toml, out


# ----------------------------------------------------------------------------------------
# project file


def test_demo_project_resolves_paths_against_the_file():
    p = load_project(demo_dir() / "character.toml")
    assert p.template == (demo_dir() / "template.obj").resolve()
    assert [x.scan.name for x in p.poses] == ["pose_0.obj", "pose_1.obj", "pose_2.obj"]
    assert all(x.landmarks is not None and x.landmarks.exists() for x in p.poses)
    assert p.export.hold == 2 and p.export.fps == 12 and p.interpolate.method == "arap"


def test_init_writes_a_commented_project_that_loads(tmp_path, capsys):
    d = demo_dir()
    proj = tmp_path / "fish"
    code = main(["init", str(proj), "--template", str(d / "template.obj"),
                 "--poses", str(d / "pose_0.obj"), str(d / "pose_1.obj"), str(d / "pose_2.obj")])
    assert code == 0
    text = (proj / "character.toml").read_text()
    assert text.splitlines().count("[[poses]]") == 3 and text.count("\n#") >= 5  # commented
    # the landmark files lying next to the scans were found
    assert text.count("landmarks = \"") == 3
    p = load_project(proj / "character.toml")
    assert [x.scan for x in p.poses] == [(d / f"pose_{i}.obj").resolve() for i in range(3)]
    assert p.template == (d / "template.obj").resolve()
    # a second init does not overwrite without --force
    assert main(["init", str(proj), "--template", str(d / "template.obj"), "--poses", str(d / "pose_0.obj")]) == 2
    assert "already exists" in capsys.readouterr().err


def test_init_with_landmarks_per_pose(tmp_path):
    d = demo_dir()
    dest = write_project(tmp_path, d / "template.obj", [d / "pose_0.obj", d / "pose_1.obj"],
                         landmarks=[d / "template_to_pose_0.landmarks.json", d / "template_to_pose_1.landmarks.json"])
    p = load_project(dest)
    assert [x.landmarks.name for x in p.poses] == ["template_to_pose_0.landmarks.json", "template_to_pose_1.landmarks.json"]


@pytest.mark.parametrize(
    "edit,needle",
    [
        ("[bogus]\nx = 1\n", "unknown section [bogus]"),
        ("[export]\nfps = 24\n", "not valid TOML"),  # a second [export] table
        ("[[poses]]\nname = \"x\"\n", "has no scan"),
        ("[[poses]]\nscan = \"pose_0.obj\"\nname = \"straight\"\n", "two poses are named 'straight'"),
    ],
)
def test_project_structure_errors(tmp_path, edit, needle):
    toml = _copy_demo(tmp_path / "p", extra="\n" + edit)
    with pytest.raises(ProjectError) as exc:
        load_project(toml)
    assert str(toml.resolve()) in str(exc.value)
    assert needle in str(exc.value)


def _cli_fails(args, capsys, out: Path, *needles):
    code = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("error: "), err
    for n in needles:
        assert n in err[0], err[0]
    assert not out.exists(), "validation failure must write nothing into DIR"
    return err[0]


def test_reconstruct_missing_scan_fails_before_work(tmp_path, capsys):
    toml = _copy_demo(tmp_path / "p")
    (tmp_path / "p" / "pose_1.obj").unlink()
    _cli_fails(["reconstruct", str(toml), "--out", str(tmp_path / "out")], capsys, tmp_path / "out",
               "pose_1.obj", "not found")


def test_reconstruct_landmarks_for_the_wrong_mesh_fail(tmp_path, capsys):
    toml = _copy_demo(tmp_path / "p")
    # pose 0's landmark file given for pose 2: indices may be in range, positions are not on pose 2
    text = toml.read_text().replace('landmarks = "template_to_pose_2.landmarks.json"',
                                    'landmarks = "template_to_pose_0.landmarks.json"')
    toml.write_text(text)
    lm0 = json.loads((tmp_path / "p" / "template_to_pose_0.landmarks.json").read_text())
    n2 = load_mesh(tmp_path / "p" / "pose_2.obj").n_vertices
    idx = [p.get("target_vertex", 0) for p in lm0["pairs"]]
    if max(idx) < n2:  # in range: must be caught by the fit check
        _cli_fails(["reconstruct", str(toml), "--out", str(tmp_path / "out")], capsys, tmp_path / "out",
                   "template_to_pose_0.landmarks.json", "another scan")
    else:
        _cli_fails(["reconstruct", str(toml), "--out", str(tmp_path / "out")], capsys, tmp_path / "out",
                   "template_to_pose_0.landmarks.json")


def test_reconstruct_pose_without_landmarks_fails(tmp_path, capsys):
    toml = _copy_demo(tmp_path / "p")
    toml.write_text(toml.read_text().replace('landmarks = "template_to_pose_1.landmarks.json"\n', ""))
    _cli_fails(["reconstruct", str(toml), "--out", str(tmp_path / "out")], capsys, tmp_path / "out",
               "character.toml", "'straight' has no landmarks")


def test_reconstruct_landmark_index_out_of_range_fails(tmp_path, capsys):
    toml = _copy_demo(tmp_path / "p")
    f = tmp_path / "p" / "template_to_pose_1.landmarks.json"
    data = json.loads(f.read_text())
    data["pairs"][0]["source_vertex"] = 10**6
    f.write_text(json.dumps(data))
    _cli_fails(["reconstruct", str(toml), "--out", str(tmp_path / "out")], capsys, tmp_path / "out",
               "template_to_pose_1.landmarks.json")


@pytest.mark.parametrize(
    "old,new,needle",
    [
        ("method = \"arap\"", "method = \"spline\"", "[interpolate] method"),
        ("hold = 2", "hold = 0", "[export] hold"),
        ("fps = 12", "fps = 12\nloop = true", "unknown key 'loop' in [export]"),
        ("frames = 6", "frames = -1", "[interpolate] frames"),
        ("[register]", "[register]\nno_such_option = 3", "no_such_option"),
        ('formats = ["glb", "obj", "usd"]', 'formats = ["fbx"]', "fbx"),
    ],
)
def test_reconstruct_unknown_or_bad_option_fails(tmp_path, capsys, old, new, needle):
    shutil.copytree(demo_dir(), tmp_path / "p")
    toml = tmp_path / "p" / "character.toml"
    text = toml.read_text()
    assert old in text
    toml.write_text(text.replace(old, new, 1))
    if "no_such_option" in needle:
        reg = pytest.importorskip("estopmotion.register", reason="registration options are validated by that stage")
        if not hasattr(reg, "NricpOptions"):
            pytest.skip("registration stage not installed yet")
    msg = _cli_fails(["reconstruct", str(toml), "--out", str(tmp_path / "out")], capsys, tmp_path / "out", needle)
    assert "character.toml" in msg


@pytest.mark.parametrize(
    "table,needle",
    [("[clean]\nbogus = 1\n", "unknown key 'bogus' in [clean]"),
     ("[clean]\nfaces = 5\n", "[clean]"),
     ("[clean]\nkeep = \"some\"\n", "keep"),
     ("[clean]\nscans = \"yes\"\n", "[clean] scans must be true or false")],
)
def test_clean_section_is_validated_by_the_cleanup_options(tmp_path, table, needle):
    pytest.importorskip("estopmotion.cleanup")
    toml = _copy_demo(tmp_path / "p", extra="\n" + table)
    with pytest.raises(ProjectError) as exc:
        load_project(toml)
    assert needle in str(exc.value) and str(toml.resolve()) in str(exc.value)


def test_clean_section_with_valid_options_loads(tmp_path):
    cleanup = pytest.importorskip("estopmotion.cleanup")
    from estopmotion.project import stage_options

    toml = _copy_demo(tmp_path / "p", extra="\n[clean]\ntemplate = false\nfaces = 3000\n")
    p = load_project(toml)
    assert p.clean == {"faces": 3000} and not p.clean_template and p.clean_scans
    assert stage_options(p)["clean"] == cleanup.CleanOptions(faces=3000)


def test_reconstruct_rejects_an_output_path_that_is_a_file(tmp_path, capsys):
    f = tmp_path / "out"
    f.write_text("x")
    assert main(["reconstruct", str(demo_dir() / "character.toml"), "--out", str(f)]) == 2
    assert "is a file" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------
# end to end (real stages)


def test_demo_outputs_exist_and_glb_reads_back(demo_run):
    from estopmotion.export.gltf import read_glb_animation
    from estopmotion.mesh import split_at_seams

    toml, out = demo_run
    template = load_mesh(demo_dir() / "template.obj")
    n_keys = 3
    k = n_keys + (n_keys - 1) * FRAMES_BETWEEN
    r = read_glb_animation(out / "blub.glb")
    assert r["morph_targets"] == k
    assert r["extras"]["template_vertices"] == template.n_vertices
    assert r["vertices"] == len(split_at_seams(template)[3])
    assert r["duration"] == pytest.approx(k / FPS * HOLD, rel=1e-6)
    assert r["textured"]
    for f in ("contact_sheet.png", "playback.gif", "report.html", "manifest.json"):
        assert (out / f).is_file(), f
    from estopmotion.export.usd import usd_available

    if usd_available():  # usd-core is an optional extra
        assert (out / "blub.usd").is_file()
    else:
        assert "USD skipped" in " ".join(json.loads((out / "manifest.json").read_text())["warnings"])
    assert not [p for p in out.rglob("*.part*")], "no temporary files may be left"


def test_demo_glb_passes_khronos_validator(demo_run):
    from test_export import validate_glb

    _, out = demo_run
    issues = validate_glb(out / "blub.glb")["issues"]
    assert issues["numErrors"] == 0, issues["messages"]


def test_demo_obj_frames_carry_template_uvs(demo_run):
    _, out = demo_run
    template = load_mesh(demo_dir() / "template.obj")
    files = sorted((out / "obj").glob("*.obj"))
    assert len(files) == 3 + 2 * FRAMES_BETWEEN
    for f in (files[0], files[len(files) // 2]):
        m = load_mesh(f)
        np.testing.assert_array_equal(m.F, template.F)
        np.testing.assert_array_equal(m.FUV, template.FUV)
        np.testing.assert_allclose(m.UV, template.UV, atol=1e-7)
        assert m.material is not None and m.material.texture is not None and Path(m.material.texture).exists()


def test_demo_key_frames_match_ground_truth_after_alignment(demo_run):
    """Registered key frames lie near the shipped ground truth, up to the alignment onto pose 0."""
    from estopmotion.pipeline import similarity_fit

    _, out = demo_run
    files = sorted((out / "obj").glob("*.obj"))
    gt = [np.load(demo_dir() / f"pose_{i}.gt.npy") for i in range(3)]
    diag = float(np.linalg.norm(gt[0].max(0) - gt[0].min(0)))
    key_files = [files[0], files[1 + FRAMES_BETWEEN], files[-1]]
    # key 0 is in pose 0's own coordinates
    V0 = load_mesh(key_files[0]).V
    assert np.linalg.norm(V0 - gt[0], axis=1).mean() / diag < 0.02
    for i in (1, 2):  # the others moved into pose 0's frame: compare after fitting them back
        Vi = load_mesh(key_files[i]).V
        s, R, t = similarity_fit(Vi, gt[i])
        err = np.linalg.norm(s * Vi @ R.T + t - gt[i], axis=1).mean() / diag
        assert err < 0.02, (i, err)
    # and the turntable offset between scans is gone: pose 1 (straight) overlaps pose 0's body
    c0 = load_mesh(key_files[0]).V.mean(0)
    c1 = load_mesh(key_files[1]).V.mean(0)
    assert np.linalg.norm(c0 - c1) / diag < 0.1


def test_report_names_every_stage_and_embeds_images(demo_run):
    _, out = demo_run
    html = (out / "report.html").read_text()
    for stage in ("register", "align", "interpolate", "export"):
        assert f"<td>{stage}</td>" in html, stage
    assert "Hausdorff" in html and "landmark residual" in html
    assert html.count("data:image/") >= 4  # contact sheet, playback, distortion plots
    assert "<h2>Fit and folds</h2>" in html and html.count("alt=\"fit map of ") == 3  # issue 12: one per pose
    assert "src=\"http" not in html and "href=\"http" not in html  # self-contained


def test_rerun_reuses_cache_and_gives_identical_files(demo_run, capsys):
    toml, out = demo_run
    before = _tree_digest(out)
    assert main(["reconstruct", str(toml), "--out", str(out)]) == 0
    reused = capsys.readouterr().out.split("reused from cache:")[1].splitlines()[0]
    assert {"register", "interpolate", "export"} <= {s.strip() for s in reused.split(",")}
    assert _tree_digest(out) == before


def test_interrupted_export_leaves_no_partial_file_and_rerun_finishes(demo_run, tmp_path, monkeypatch):
    import estopmotion.export.report as report_mod

    toml, out = demo_run
    out2 = tmp_path / "out2"
    shutil.copytree(out, out2)
    for f in ("report.html", "blub.glb"):
        (out2 / f).unlink()

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(report_mod, "write_report", boom)
    assert main(["reconstruct", str(toml), "--out", str(out2), "--quiet"]) == 130
    assert (out2 / "blub.glb").exists() and not (out2 / "report.html").exists()
    assert not [p for p in out2.rglob("*") if ".part" in p.name]
    monkeypatch.undo()
    assert main(["reconstruct", str(toml), "--out", str(out2), "--quiet"]) == 0
    assert _tree_digest(out2)["blub.glb"] == _tree_digest(out)["blub.glb"]
    assert (out2 / "report.html").exists()


@pytest.mark.slow
def test_clean_stage_runs_and_landmarks_follow_the_cleaned_template(tmp_path):
    """[clean] on template and scans: the animation has the CLEANED template's connectivity."""
    pytest.importorskip("estopmotion.cleanup")
    reg = pytest.importorskip("estopmotion.register")
    if not hasattr(reg, "register_meshes"):
        pytest.skip("registration stage not installed yet")
    from estopmotion import pipeline
    from estopmotion.export.gltf import read_glb_animation

    toml = _copy_demo(tmp_path / "p", frames=1, formats='["glb"]',
                      extra="\n[clean]\nfaces = 3000\n")
    text = toml.read_text().replace("preview = true", "")
    # keep two poses (straight -> tail right) to keep the test short
    head, *poses = text.split("[[poses]]")
    rest = poses[-1].split("\n[", 1)
    toml.write_text(head + "[[poses]]" + poses[1] + "[[poses]]" + rest[0] + "\n[" + rest[1])
    out = tmp_path / "out"
    anim, manifest = pipeline.run(toml, out)
    template = load_mesh(tmp_path / "p" / "template.obj")
    assert anim.template.n_vertices != template.n_vertices  # remeshed
    assert abs(anim.template.n_faces - 3000) <= 0.05 * 3000
    assert anim.template.has_uv  # the texture was carried over
    assert len(anim.frames) == 3 and anim.frames.shape[1] == anim.template.n_vertices
    assert "clean" in anim.timings and set(anim.clean_reports) == {"template", "straight", "tail_right_squash"}
    for p in anim.poses:  # the cleaned template still lands on every scan (unit-box distances)
        assert p.hausdorff is not None and p.hausdorff < 0.05, (p.name, p.hausdorff)
    r = read_glb_animation(out / "blub.glb")
    assert r["morph_targets"] == 3 and r["extras"]["template_vertices"] == anim.template.n_vertices
    html = (out / "report.html").read_text()
    assert "<td>clean</td>" in html and "Cleanup" in html


def test_landmark_fit_check_accepts_a_strong_articulation_and_rejects_shuffled_targets():
    from estopmotion.errors import LandmarkError
    from estopmotion.landmarks import LandmarkPairs
    from estopmotion.landmarks import check_fit as _check_landmarks_fit

    t = load_mesh(demo_dir() / "template.obj")
    V = t.V.copy()
    back = V[:, 2] < np.median(V[:, 2])  # fold the back half of the fish by 90 degrees
    R = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])
    V[back] = V[back] @ R.T
    folded = t.with_vertices(V, path="folded.obj")
    src = np.linspace(0, t.n_vertices - 1, 14).astype(np.int64)
    good = LandmarkPairs(src, V[src], src.copy())
    _check_landmarks_fit(good, t, folded, Path("good.landmarks.json"))  # no error
    perm = np.random.default_rng(1).permutation(t.n_vertices)[:14]
    bad = LandmarkPairs(src, V[perm], perm)
    with pytest.raises(LandmarkError, match="another scan"):
        _check_landmarks_fit(bad, t, folded, Path("bad.landmarks.json"))


@pytest.mark.slow
def test_deform_init_single_pose_reaches_ground_truth(tmp_path):
    """[register] init = "deform" (virtual clay first, thesis Algorithm 3) on one key pose."""
    reg = pytest.importorskip("estopmotion.register")
    dfm = pytest.importorskip("estopmotion.deform")
    if not (hasattr(reg, "register_meshes") and hasattr(dfm, "deform")):
        pytest.skip("registration / deformation stages not installed yet")
    from estopmotion import pipeline

    toml = _copy_demo(tmp_path / "p", formats='["glb"]')
    text = toml.read_text().replace("preview = true", "")
    if 'init = "deform"' not in text:  # the demo's own setting; added for copies without it
        text = text.replace("[register]", '[register]\ninit = "deform"')
    head, *poses = text.split("[[poses]]")
    rest = poses[-1].split("\n[", 1)
    toml.write_text(head + "[[poses]]" + poses[0] + "\n[" + rest[1])  # only the first pose (tail left)
    anim, _ = pipeline.run(toml, tmp_path / "out")
    assert len(anim.frames) == 1 and len(anim.poses) == 1
    gt = np.load(demo_dir() / "pose_0.gt.npy")
    diag = float(np.linalg.norm(gt.max(0) - gt.min(0)))
    err = np.linalg.norm(anim.frames[0] - gt, axis=1) / diag
    assert err.mean() < 0.01, err.mean()
