"""report.html's 3D viewer in a real headless Chromium, opened from file:// with no network.

The picker's browser (the ``browser`` fixture of tests/conftest.py, installed by
tests/tools/browser/install.sh; skipped with its reason when chromium or playwright cannot be
installed).  The animation is the analytic
squash-and-stretch of tests/test_export.py, so what the page must draw at frame ``i`` is
known: GLB vertex ``j`` (split at UV seams) is frame ``i``'s template vertex ``vmap[j]``.
"""
from __future__ import annotations

import numpy as np
import pytest
from test_export import squash_frames, uv_sphere

from estopmotion.animation import Animation, ExportSettings
from estopmotion.export import report as rep
from estopmotion.io import split_at_seams


def _report(tmp_path, k=5, hold=2):
    m = uv_sphere()
    frames = squash_frames(m.V, k)
    anim = Animation(name="ball <&>", template=m, frames=frames, key_index=np.array([0, k - 1]),
                     times=np.linspace(0, 1, k), poses=(), stats=[{}] * k, method="linear", timings={}, cached={},
                     align="none")
    path = rep.write_report(anim, tmp_path / "report.html", settings=ExportSettings(fps=12, hold=hold,
                                                                                     formats=("obj",)))
    return path, m, frames


def test_report_viewer_plays_the_glb_offline_and_the_slider_changes_the_mesh(tmp_path, browser):
    path, m, frames = _report(tmp_path)
    vmap = split_at_seams(m)[3]
    page = browser.new_page(viewport={"width": 1100, "height": 900})
    requests: list[str] = []
    page.on("request", lambda r: requests.append(r.url))
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        page.goto(path.as_uri())
        page.wait_for_function("window.estopmotionViewer !== undefined", timeout=60000)
        state = page.evaluate("({ready: estopmotionViewer.ready, error: estopmotionViewer.error || null, "
                              "frames: estopmotionViewer.frames, fps: estopmotionViewer.fps, hold: estopmotionViewer.hold})")
        assert state["ready"], (state, errors)
        assert (state["frames"], state["fps"], state["hold"]) == (len(frames), 12, 2)
        assert all(u.startswith(("file:", "blob:", "data:")) for u in requests), requests  # offline: nothing fetched
        probe = [0, int(np.argmax(frames[-1][vmap][:, 2])), len(vmap) - 1]

        def drawn():
            return np.array([page.evaluate(f"estopmotionViewer.vertex({j})") for j in probe])

        canvas = page.locator("#esm-viewer-canvas")
        np.testing.assert_allclose(drawn(), frames[0][vmap[probe]], atol=1e-5)
        shot0 = canvas.screenshot()
        slider = page.locator("#esm-frame")
        slider.focus()
        page.keyboard.press("End")  # as a user would: the slider to the last frame
        assert page.evaluate("estopmotionViewer.frame()") == len(frames) - 1
        assert page.locator("#esm-frame-label").inner_text() == f"frame {len(frames)} / {len(frames)}"
        np.testing.assert_allclose(drawn(), frames[-1][vmap[probe]], atol=1e-5)  # the mesh changed, to frame k-1
        page.keyboard.press("ArrowLeft")
        np.testing.assert_allclose(drawn(), frames[-2][vmap[probe]], atol=1e-5)
        page.wait_for_timeout(200)
        assert canvas.screenshot() != shot0  # and what is drawn changed with it
        assert not errors, errors
    finally:
        page.close()


def test_report_viewer_section_is_escaped_and_self_contained(tmp_path):
    path, _, _ = _report(tmp_path, k=3, hold=1)
    text = path.read_text()
    assert "<h2>3D viewer</h2>" in text and 'aria-label="ball &lt;&amp;&gt; in 3D"' in text
    assert text.index("<h2>Animation</h2>") < text.index("<h2>3D viewer</h2>") < text.index("<h2>Stages</h2>")
    assert "http://" not in text.split('id="esm-glb"')[0].split("<h2>3D viewer</h2>")[1]
    # the GLB, the fit-map data, six three.js modules, the viewer
    assert text.count("<script") == text.count("</script>") == 9
    assert 'id="esm-fit"' not in text  # no fit map in these poses: no switch


def test_report_viewer_embeds_the_vendored_modules_and_the_glb_compressed(tmp_path):
    """Each embedded module unpacks (base64, gzip) to the vendored file byte for byte, the GLB
    to a glTF binary, and the packed modules take under a third of their text."""
    import base64
    import gzip
    import re

    from estopmotion.export.viewer import MODULES, VENDOR

    path, _, _ = _report(tmp_path, k=3, hold=1)
    text = path.read_text()
    packed = dict(re.findall(r'<script type="application/gzip" id="([\w-]+)">([^<]*)</script>', text))
    assert set(packed) == set(MODULES) | {"esm-glb"}
    for element, name in MODULES.items():
        raw = (VENDOR / name).read_bytes()
        assert gzip.decompress(base64.b64decode(packed[element])) == raw
    assert sum(len(packed[e]) for e in MODULES) < sum((VENDOR / n).stat().st_size for n in MODULES.values()) / 3
    assert gzip.decompress(base64.b64decode(packed["esm-glb"]))[:4] == b"glTF"


def test_report_viewer_fit_map_switch_colours_by_the_last_key_pose(tmp_path, browser):
    """Key poses with per-face distances to their scans: the switch paints them, pose by pose."""
    import dataclasses

    from estopmotion.animation import PoseResult
    from estopmotion.export.viewer import fit_colors

    @dataclasses.dataclass(frozen=True)
    class FitPose(PoseResult):  # PoseResult with the parts issue's per-face fit (face_distance)
        face_distance: np.ndarray | None = None

    m = uv_sphere()
    k = 5
    frames = squash_frames(m.V, k)
    near = np.zeros(m.n_faces)
    far = np.where(m.V[m.F].mean(axis=1)[:, 2] > 0, 0.05, 0.0)  # the upper half 5 % of the unit box off

    def pose(name, d):
        return FitPose(name=name, scan=f"{name}.obj", V=m.V, V_aligned=m.V, alignment={}, hausdorff=0.01,
                       chamfer=0.001, landmark_residual=0.0, energies=[], iterations=1, seconds=0.1,
                       scan_vertices=m.n_vertices, scan_faces=m.n_faces, face_distance=d)

    anim = Animation(name="ball & <fit>", template=m, frames=frames, key_index=np.array([0, 3]),
                     times=np.linspace(0, 1, k), poses=(pose("a<b>", near), pose("far", far)), stats=[{}] * k,
                     method="linear", timings={}, cached={}, align="none")
    path = rep.write_report(anim, tmp_path / "report.html", settings=ExportSettings(fps=12, hold=1, formats=("obj",)))
    expected = fit_colors(anim)
    assert [f["frame"] for f in expected] == [0, 3]
    vmap = split_at_seams(m)[3]
    top = int(np.argmax(m.V[vmap][:, 2]))  # a GLB vertex at the north pole: on the 'far' half
    page = browser.new_page(viewport={"width": 1000, "height": 900})
    try:
        page.goto(path.as_uri())
        page.wait_for_function("window.estopmotionViewer && window.estopmotionViewer.ready !== undefined",
                               timeout=60000)
        assert page.evaluate("estopmotionViewer.ready && estopmotionViewer.fitMaps") == 2
        assert page.evaluate(f"estopmotionViewer.color({top})") is None  # off: the texture
        page.locator("#esm-fit").check()
        assert page.evaluate("estopmotionViewer.fitShown()")
        assert page.locator("#esm-fit-label").inner_text() == "(pose a<b>)"  # names as text, not HTML
        got = page.evaluate(f"estopmotionViewer.color({top})")
        np.testing.assert_allclose(got, expected[0]["rgb"][top] / 255, atol=1e-6)
        page.evaluate("estopmotionViewer.show(4)")  # past key 3: its map
        got = page.evaluate(f"estopmotionViewer.color({top})")
        np.testing.assert_allclose(got, expected[1]["rgb"][top] / 255, atol=1e-6)
        assert not np.allclose(expected[0]["rgb"][top], expected[1]["rgb"][top])
        page.locator("#esm-fit").uncheck()
        assert page.evaluate(f"estopmotionViewer.color({top})") is None
    finally:
        page.close()
