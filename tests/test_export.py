"""Exports: GLB morph targets (Khronos validator + read-back), OBJ sequence UVs, USD samples.

Frames are synthetic (an analytic squash-and-stretch of a UV-mapped sphere), so every
expected value below comes from the construction, not from the code under test.
"""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from estopmotion.errors import OptionError
from estopmotion.export.gltf import frame_times, read_glb_animation, write_glb
from estopmotion.export.obj import write_obj_sequence
from estopmotion.mesh import Material, Mesh, load_mesh, split_at_seams

VALIDATOR_DIR = Path(__file__).resolve().parent / "tools" / "gltf-validator"


def uv_sphere(nu: int = 24, nv: int = 12, texture: bool = True) -> Mesh:
    """Closed lat-long sphere: one vertex per position, UVs with a seam column and poles."""
    th = np.linspace(0, np.pi, nv + 1)
    ph = np.linspace(0, 2 * np.pi, nu + 1)
    rings = [[np.sin(th[i]) * np.cos(ph[j]), np.sin(th[i]) * np.sin(ph[j]), np.cos(th[i])]
             for i in range(1, nv) for j in range(nu)]
    V = np.array([[0, 0, 1.0], *rings, [0, 0, -1.0]])
    UV = np.array([[j / nu, 1 - i / nv] for i in range(nv + 1) for j in range(nu + 1)])

    def vid(i, j):
        return 0 if i == 0 else len(V) - 1 if i == nv else 1 + (i - 1) * nu + (j % nu)

    F, FUV = [], []
    for i in range(nv):
        for j in range(nu):
            quad = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)]
            for tri in ((quad[0], quad[1], quad[2]), (quad[0], quad[2], quad[3])):
                f = [vid(*p) for p in tri]
                if len(set(f)) == 3:
                    F.append(f)
                    FUV.append([p[0] * (nu + 1) + p[1] for p in tri])
    if not texture:
        return Mesh(V, np.array(F))
    img = Image.fromarray((np.indices((32, 32)).sum(0) // 4 % 2 * 255).astype(np.uint8)).convert("RGB")
    return Mesh(V, np.array(F), UV, np.array(FUV), Material(name="clay", image=img))


def squash_frames(V: np.ndarray, k: int = 5) -> np.ndarray:
    """Volume-keeping squash and stretch: z scaled by s, x and y by 1/sqrt(s)."""
    s = np.linspace(1.0, 1.6, k)
    return np.stack([V * np.array([1 / np.sqrt(si), 1 / np.sqrt(si), si]) for si in s])


# ----------------------------------------------------------------------------------------
# Khronos validator (npm), installed on first use into tests/tools/gltf-validator


def _validator() -> list[str]:
    node = shutil.which("node")
    npm = shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("node/npm not installed: cannot run the Khronos glTF validator")
    if not (VALIDATOR_DIR / "node_modules" / "gltf-validator").exists():
        try:
            subprocess.run(
                [npm, "install", "--no-audit", "--no-fund", "--no-package-lock", "--prefix", str(VALIDATOR_DIR)],
                cwd=VALIDATOR_DIR, check=True, capture_output=True, timeout=300,
            )
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as exc:
            pytest.skip(f"npm install gltf-validator failed: {getattr(exc, 'stderr', exc)!r}"[:300])
    return [node, str(VALIDATOR_DIR / "validate.js")]


def validate_glb(path: Path) -> dict:
    out = subprocess.run([*_validator(), str(path)], check=True, capture_output=True, text=True, timeout=120)
    return json.loads(out.stdout)


@pytest.mark.parametrize("smooth,hold", [(False, 2), (True, 1)])
def test_glb_passes_khronos_validator(tmp_path, smooth, hold):
    m = uv_sphere()
    frames = squash_frames(m.V, 6)
    glb = tmp_path / "anim.glb"
    write_glb(m, frames, glb, fps=12, hold=hold, smooth=smooth)
    report = validate_glb(glb)
    issues = report["issues"]
    assert issues["numErrors"] == 0, issues["messages"]
    assert issues["numWarnings"] == 0, issues["messages"]
    info = report["info"]
    assert info["animationCount"] == 1 and info["hasMorphTargets"] and info["hasTextures"]
    assert info["totalVertexCount"] == len(split_at_seams(m)[3])
    assert info["totalTriangleCount"] == m.n_faces


def _icc_texture() -> Image.Image:
    """A texture as scanners and paint programs save it: an sRGB ICC profile (iCCP) and dpi (pHYs)."""
    import io

    from PIL import ImageCms

    icc = ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes()
    src = Image.fromarray((np.indices((32, 32, 3)).sum(0) * 8 % 256).astype(np.uint8))
    buf = io.BytesIO()
    src.save(buf, format="PNG", icc_profile=icc, dpi=(72, 72))
    img = Image.open(io.BytesIO(buf.getvalue()))
    assert "icc_profile" in img.info  # the source really carries a colour profile
    return img


def test_glb_with_a_colour_profiled_texture_has_no_validator_warning(tmp_path):
    m = uv_sphere()
    m = Mesh(m.V, m.F, m.UV, m.FUV, Material(name="clay", image=_icc_texture()))
    glb = tmp_path / "icc.glb"
    write_glb(m, squash_frames(m.V, 3), glb, fps=12, hold=2)
    issues = validate_glb(glb)["issues"]
    assert (issues["numErrors"], issues["numWarnings"]) == (0, 0), issues["messages"]


def test_glb_png_keeps_the_pixels_and_drops_colour_chunks():
    from estopmotion.export.gltf import png_bytes

    img = _icc_texture()
    data = png_bytes(img)
    assert b"iCCP" not in data and b"cHRM" not in data and b"pHYs" not in data
    import io

    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(data))), np.asarray(img.convert("RGB")))


def test_glb_timing_in_scene_and_asset_extras(tmp_path):
    import pygltflib

    m = uv_sphere()
    k, fps, hold = 5, 12, 2
    write_glb(m, squash_frames(m.V, k), tmp_path / "a.glb", fps=fps, hold=hold, name="blub")
    gl = pygltflib.GLTF2().load(str(tmp_path / "a.glb"))
    for extras in (gl.scenes[0].extras, gl.asset.extras):
        assert extras["fps"] == fps and extras["hold"] == hold and extras["frames"] == k
        assert extras["frame_start"] == 0 and extras["frame_end"] == k * hold - 1
        assert extras["interpolation"] == "STEP" and extras["character"] == "blub"
    # key i at i * hold / fps seconds: scene frame i * hold at the file's fps, the first on frame 0
    t = read_glb_animation(tmp_path / "a.glb")
    assert t["keys"] == k + 1 and t["duration"] * fps == pytest.approx(extras["frame_end"] + 1)


def test_glb_untextured_passes_validator(tmp_path):
    m = uv_sphere(texture=False)
    glb = tmp_path / "plain.glb"
    write_glb(m, squash_frames(m.V, 3), glb)
    assert validate_glb(glb)["issues"]["numErrors"] == 0


@pytest.mark.parametrize("fps,hold,k", [(12, 1, 7), (12, 2, 7), (24, 3, 4)])
def test_glb_read_back_counts_and_duration(tmp_path, fps, hold, k):
    import pygltflib

    m = uv_sphere()
    frames = squash_frames(m.V, k)
    glb = tmp_path / "a.glb"
    s = write_glb(m, frames, glb, fps=fps, hold=hold)
    r = read_glb_animation(glb)
    n_split = len(split_at_seams(m)[3])
    assert r["morph_targets"] == k
    assert r["vertices"] == n_split and s.template_vertices == m.n_vertices
    assert r["duration"] == pytest.approx(k / fps * hold, rel=1e-6)
    assert r["keys"] == k + 1 and r["interpolation"] == "STEP"
    assert r["textured"]

    # the morph target of frame i added to the base gives frame i, vertex by vertex
    gl = pygltflib.GLTF2().load(str(glb))
    blob = gl.binary_blob()
    prim = gl.meshes[0].primitives[0]

    def read(acc_index):
        acc = gl.accessors[acc_index]
        bv = gl.bufferViews[acc.bufferView]
        ncomp = {"SCALAR": 1, "VEC2": 2, "VEC3": 3}[acc.type]
        a = np.frombuffer(blob, dtype=np.float32, count=acc.count * ncomp, offset=bv.byteOffset)
        return a.reshape(acc.count, ncomp)

    base = read(prim.attributes.POSITION)
    vmap = split_at_seams(m)[3]
    for i in (0, k - 1):
        got = base + read(prim.targets[i]["POSITION"])
        np.testing.assert_allclose(got, frames[i][vmap], atol=1e-5)
    # weights: exactly one target on during every held frame
    W = read(gl.animations[0].samplers[0].output).reshape(k + 1, k)
    np.testing.assert_array_equal(W.sum(axis=1), 1.0)
    np.testing.assert_array_equal(np.argmax(W[:k], axis=1), np.arange(k))
    np.testing.assert_allclose(read(gl.animations[0].samplers[0].input).ravel(), frame_times(k, fps, hold), rtol=1e-6)


def test_glb_texture_is_embedded_and_uvs_flipped_for_gltf(tmp_path):
    import pygltflib

    m = uv_sphere()
    glb = tmp_path / "t.glb"
    write_glb(m, squash_frames(m.V, 2), glb)
    gl = pygltflib.GLTF2().load(str(glb))
    assert len(gl.images) == 1 and gl.images[0].mimeType == "image/png"
    acc = gl.accessors[gl.meshes[0].primitives[0].attributes.TEXCOORD_0]
    bv = gl.bufferViews[acc.bufferView]
    uv = np.frombuffer(gl.binary_blob(), np.float32, acc.count * 2, bv.byteOffset).reshape(-1, 2)
    _, _, UV2, _ = split_at_seams(m)
    np.testing.assert_allclose(uv[:, 0], UV2[:, 0], atol=1e-6)
    np.testing.assert_allclose(uv[:, 1], 1 - UV2[:, 1], atol=1e-6)


@pytest.mark.parametrize("kw", [{"fps": 0}, {"fps": -3}, {"hold": 0}, {"hold": 1.5}])
def test_glb_rejects_bad_timing_and_writes_nothing(tmp_path, kw):
    m = uv_sphere()
    with pytest.raises(OptionError):
        write_glb(m, squash_frames(m.V, 2), tmp_path / "x.glb", **kw)
    assert list(tmp_path.iterdir()) == []


def test_glb_rejects_frames_of_another_mesh(tmp_path):
    m = uv_sphere()
    with pytest.raises(OptionError, match="expected"):
        write_glb(m, np.zeros((2, m.n_vertices + 1, 3)), tmp_path / "x.glb")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------------------
# OBJ sequence


def test_obj_sequence_carries_template_uvs_and_shares_one_mtl(tmp_path):
    m = uv_sphere()
    frames = squash_frames(m.V, 4)
    seq = write_obj_sequence(m, frames, tmp_path / "obj")
    assert [p.name for p in seq.files] == [f"frame_{i:04d}.obj" for i in range(4)]
    mtls = sorted(p.name for p in (tmp_path / "obj").glob("*.mtl"))
    assert mtls == ["frame.mtl"]
    for i, f in enumerate(seq.files):
        back = load_mesh(f)
        np.testing.assert_array_equal(back.F, m.F)
        np.testing.assert_array_equal(back.FUV, m.FUV)
        np.testing.assert_allclose(back.UV, m.UV, atol=1e-7)
        np.testing.assert_allclose(back.V, frames[i], atol=1e-8)
        assert back.material is not None and back.material.texture is not None
        assert Path(back.material.texture).parent == (tmp_path / "obj").resolve()


def _obj_normals(path: Path) -> tuple[np.ndarray, list[str]]:
    lines = path.read_text().splitlines()
    vn = np.array([[float(x) for x in ln.split()[1:4]] for ln in lines if ln.startswith("vn ")])
    return vn, lines


def test_obj_frames_carry_their_own_normals_and_smooth_shading(tmp_path):
    m = uv_sphere()
    frames = squash_frames(m.V, 3)
    seq = write_obj_sequence(m, frames, tmp_path / "obj")
    for i, f in enumerate(seq.files):
        vn, lines = _obj_normals(f)
        assert len(vn) == m.n_vertices and "s 1" in lines
        np.testing.assert_allclose(np.linalg.norm(vn, axis=1), 1.0, atol=1e-5)
        # an ellipsoid x^2/a^2 + y^2/a^2 + z^2/c^2 = 1 has normal (x/a^2, y/a^2, z/c^2)
        s = np.linspace(1.0, 1.6, 3)[i]
        exact = frames[i] / np.array([1 / s, 1 / s, s * s])
        exact /= np.linalg.norm(exact, axis=1, keepdims=True)
        assert np.einsum("ij,ij->i", vn, exact).min() > 0.97  # the 24 x 12 sphere's facets
        faces = [ln for ln in lines if ln.startswith("f ")]
        assert len(faces) == m.n_faces
        a, b, c = (int(x) - 1 for x in faces[0].split()[1].split("/"))
        assert (a, b, c) == (m.F[0, 0], m.FUV[0, 0], m.F[0, 0])  # v/vt/vn, normal index = vertex index
        back = load_mesh(f)
        np.testing.assert_array_equal(back.F, m.F)
        np.testing.assert_array_equal(back.FUV, m.FUV)


def test_obj_writer_default_has_no_normals(tmp_path):
    from estopmotion.io import save_mesh

    m = uv_sphere()
    save_mesh(m, tmp_path / "plain.obj")
    save_mesh(m, tmp_path / "smooth.obj", normals=True)
    vn, lines = _obj_normals(tmp_path / "plain.obj")
    assert len(vn) == 0 and "s 1" not in lines
    plain = Mesh(m.V, m.F)
    save_mesh(plain, tmp_path / "nouv.obj", normals=True)
    vn, lines = _obj_normals(tmp_path / "nouv.obj")
    assert len(vn) == m.n_vertices and lines[-1].count("//") == 3
    np.testing.assert_array_equal(load_mesh(tmp_path / "nouv.obj").F, m.F)


def test_obj_sequence_replaces_a_previous_sequence_whole(tmp_path):
    m = uv_sphere()
    write_obj_sequence(m, squash_frames(m.V, 6), tmp_path / "obj")
    write_obj_sequence(m, squash_frames(m.V, 3), tmp_path / "obj")
    assert len(list((tmp_path / "obj").glob("*.obj"))) == 3
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_obj_sequence_from_real_textured_scan(tmp_path, shared_data):
    spot = shared_data / "nvdiffrec" / "spot" / "spot.obj"
    if not spot.exists():
        pytest.skip("spot.obj not in shared data")
    m = load_mesh(spot)
    frames = np.stack([m.V, m.V * 1.1])
    seq = write_obj_sequence(m, frames, tmp_path / "spot")
    assert (tmp_path / "spot" / "spot_texture.png").exists()
    back = load_mesh(seq.files[1])
    np.testing.assert_array_equal(back.FUV, m.FUV)
    np.testing.assert_allclose(back.V, m.V * 1.1, atol=1e-7)


# ----------------------------------------------------------------------------------------
# USD


def test_usd_points_are_time_sampled_and_held(tmp_path):
    pytest.importorskip("pxr")
    from estopmotion.export.usd import read_usd_summary, write_usd

    m = uv_sphere()
    frames = squash_frames(m.V, 4)
    u = write_usd(m, frames, tmp_path / "c.usd", fps=12, hold=2)
    r = read_usd_summary(tmp_path / "c.usd")
    # 12 fps on twos at 24 time codes per second: every frame held 2 x 2 codes
    assert u.time_codes == 16 and r["time_samples"] == [float(c) for c in range(16)]
    assert r["fps"] == 24 and r["faces"] == m.n_faces
    assert r["has_st"] and r["st_interpolation"] == "faceVarying"
    for c in range(16):  # time code c (c / 24 s) shows frame c // 4
        np.testing.assert_allclose(r["points"][c], frames[c // 4], atol=1e-6)
    assert (tmp_path / "c_texture.png").exists()


@pytest.mark.parametrize("fps,hold,rate", [(12, 2, 24), (24, 1, 24), (8, 1, 24), (25, 1, 25), (30, 2, 30)])
def test_usd_plays_at_the_project_rate_with_normals_and_extent(tmp_path, fps, hold, rate):
    pytest.importorskip("pxr")
    from estopmotion.export.usd import read_usd_summary, write_usd

    m = uv_sphere()
    k = 3
    frames = squash_frames(m.V, k)
    write_usd(m, frames, tmp_path / "c.usd", fps=fps, hold=hold)
    r = read_usd_summary(tmp_path / "c.usd")
    assert r["fps"] == rate and r["frames_per_second"] == rate  # timeCodesPerSecond and framesPerSecond
    n_codes = round(k * hold / fps * rate)  # the whole animation lasts k x hold / fps seconds
    assert r["time_range"] == (0, n_codes - 1) and len(r["time_samples"]) == n_codes
    meta = r["custom_layer_data"]["estopmotion"]
    assert (meta["fps"], meta["hold"], meta["time_codes_per_second"]) == (fps, hold, rate)
    assert r["normals_interpolation"] == "vertex" and len(r["normals"]) == n_codes
    s = np.linspace(1.0, 1.6, k)
    for c in range(n_codes):
        i = int(c / rate * fps / hold + 1e-9)  # the frame on screen at time c / rate seconds
        np.testing.assert_allclose(r["points"][c], frames[i], atol=1e-6)
        N = r["normals"][c]
        np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-5)
        exact = frames[i] / np.array([1 / s[i], 1 / s[i], s[i] ** 2])  # ellipsoid normal (x/a^2, y/b^2, z/c^2)
        exact /= np.linalg.norm(exact, axis=1, keepdims=True)
        assert np.einsum("ij,ij->i", N, exact).min() > 0.97
        lo, hi = r["extent"][c]
        assert lo[2] == pytest.approx(-s[i], rel=1e-6) and hi[2] == pytest.approx(s[i], rel=1e-6)  # the poles
        assert (lo <= r["points"][c].min(axis=0) + 1e-6).all() and (hi >= r["points"][c].max(axis=0) - 1e-6).all()


def test_time_code_rate_closed_forms():
    from estopmotion.export.usd import time_code_rate

    assert time_code_rate(12) == (24.0, 2) and time_code_rate(24) == (24.0, 1) and time_code_rate(6) == (24.0, 4)
    assert time_code_rate(25) == (25.0, 1) and time_code_rate(48) == (48.0, 1) and time_code_rate(7) == (7.0, 1)


def test_usd_passes_usd_core_validators(tmp_path):
    pytest.importorskip("pxr")
    from estopmotion.export.usd import validate_usd, write_usd

    m = uv_sphere()
    write_usd(m, squash_frames(m.V, 3), tmp_path / "c.usda", fps=24, hold=1)
    assert validate_usd(tmp_path / "c.usda") == []


# ----------------------------------------------------------------------------------------
# previews


def test_render_of_a_sphere_is_a_disc_of_the_right_size(meshes):
    from estopmotion.export.preview import BACKGROUND, render

    V, F = meshes.icosphere(4)
    img = render(V, F, size=200)
    covered = (np.abs(img.astype(int) - np.array(BACKGROUND)).sum(axis=2) > 30).mean()
    # camera half-width = 0.9 x half the bounding-box diagonal; the sphere is a disc of radius 1
    half = 0.9 * np.linalg.norm(V.max(0) - V.min(0)) / 2
    expected = np.pi / (2 * half) ** 2
    assert covered == pytest.approx(expected, rel=0.05)  # polygon outlines and resampling add ~1 px


def test_playback_gif_holds_each_frame_hold_over_fps(tmp_path):
    from estopmotion.export.preview import write_previews

    m = uv_sphere()
    k = 4
    paths = write_previews(m.F, squash_frames(m.V, k), [0, k - 1], tmp_path, fps=12, hold=2, size=64)
    gif = Image.open(paths["playback_gif"])
    assert gif.n_frames == k
    assert gif.info["duration"] == pytest.approx(1000 * 2 / 12, abs=10)  # GIF counts centiseconds
    sheet = Image.open(paths["contact_sheet"])
    assert sheet.width > 2 * 64 and sheet.height > 64
    if "playback_mp4" in paths:
        import imageio.v3 as iio

        assert len(iio.imread(paths["playback_mp4"], plugin="FFMPEG")) == k * 2  # each frame `hold` times


def test_turntable_playback_turns_the_camera(tmp_path):
    from estopmotion.export.preview import render_frames

    m = uv_sphere()
    V = m.V * np.array([2.0, 1.0, 0.5])  # an ellipsoid: its silhouette changes as the camera turns
    frames = np.stack([V] * 4)
    still = render_frames(m.F, frames, size=64)
    turn = render_frames(m.F, frames, size=64, turntable=True)
    assert all(np.array_equal(still[0], im) for im in still[1:])
    assert not np.array_equal(turn[0], turn[1]) and np.array_equal(turn[0], still[0])


def test_a_report_section_is_one_function_plus_one_table_entry(tmp_path, monkeypatch):
    """'Where does my change go': an extra report.html section through export.report.SECTIONS."""
    import sys
    import types

    from estopmotion.animation import Animation, ExportSettings
    from estopmotion.export import report as rep

    mod = types.ModuleType("estopmotion_test_section")
    mod.section = lambda anim, out, settings: f"<h2>Extra</h2><p>{len(anim.frames)} frames &amp; {anim.name}</p>"
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    monkeypatch.setattr(rep, "SECTIONS", [rep.ReportSection("extra", f"{mod.__name__}:section", after="registration")])
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    from estopmotion.mesh import Mesh

    anim = Animation(name="tet", template=Mesh(V, F), frames=np.stack([V, V * 1.1]), key_index=np.array([0, 1]),
                     times=np.array([0.0, 1.0]), poses=(), stats=[{}, {}], method="linear", timings={}, cached={},
                     align="none")
    html_text = rep.write_report(anim, tmp_path / "report.html", settings=ExportSettings()).read_text()
    assert "<h2>Extra</h2><p>2 frames &amp; tet</p>" in html_text
    assert html_text.index("<h2>Registration</h2>") < html_text.index("<h2>Extra</h2>") < \
        html_text.index("<h2>Interpolation</h2>")


def test_rasterize_covers_a_triangle_by_its_area_and_keeps_the_nearest():
    from estopmotion.export.preview import rasterize

    W = 100
    P2 = np.array([[10.0, 10], [90, 10], [10, 90], [20, 20], [60, 20], [20, 60]])
    F = np.array([[0, 1, 2], [3, 4, 5]])
    pix, face, bary = rasterize(P2, np.array([0, 0, 0, 1.0, 1, 1]), F, W)  # the small one is nearer
    assert abs(len(pix) - 0.5 * 80 * 80) < 80 * 2  # area, give or take the edge pixels
    assert abs((face == 1).sum() - 0.5 * 40 * 40) < 40 * 2
    np.testing.assert_allclose(bary.sum(axis=1), 1.0)
    assert (bary >= -1e-5).all()  # (edge functions in float32)
    x, y = pix % W + 0.5, pix // W + 0.5  # the barycentric weights give back the pixel centre
    np.testing.assert_allclose(np.einsum("pk,pkj->pj", bary, P2[F[face]]), np.stack([x, y], 1), atol=1e-3)
    pix2, face2, _ = rasterize(P2, np.array([1.0, 1, 1, 0, 0, 0]), F, W)  # now the big one is nearer
    assert (face2 == 0).all() and len(pix2) == len(pix)


def test_preview_samples_the_texture_per_pixel_not_per_face():
    """A square whose two triangles both straddle the texture's red | blue edge at u = 1/2."""
    from estopmotion.export.preview import BACKGROUND, Texture, render

    V = np.array([[-1.0, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    UV = (V[:, :2] + 1) / 2
    img = np.zeros((256, 256, 3), np.float32)  # (bilinear filtering blends one texel at the edges: < 1 px here)
    img[:, :128] = [1, 0, 0]
    img[:, 128:] = [0, 0, 1]
    tex = Texture(UV, F.copy(), img)
    out = render(V, F, size=64, elev=0, azim=0, bounds=(np.zeros(3), np.sqrt(2)), texture=tex).astype(int)
    row = out[32]
    covered = np.abs(row - np.array(BACKGROUND)).sum(1) > 30
    cols = np.flatnonzero(covered)
    mid = (cols[0] + cols[-1]) / 2
    left, right = row[cols[cols < mid - 3]], row[cols[cols > mid + 3]]
    assert (left[:, 0] > 3 * left[:, 2]).all() and (right[:, 2] > 3 * right[:, 0]).all()
    # one colour per face could not do this: both triangles are half red, half blue
