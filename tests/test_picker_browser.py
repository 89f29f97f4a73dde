"""The landmark picker in a real headless Chromium (playwright), on the bundled demo.

Needs Debian's ``chromium`` and the ``playwright`` package (the ``browser`` extra):
``tests/tools/browser/install.sh`` installs both when missing (once per session); when it
cannot (not root, no apt-get, no network) every test here is skipped with its reason.

The page exposes ``window.picker.project(side, vertex) -> [x, y]`` and ``snapAt(side, x, y)``;
the tests click where known vertices are drawn and check that Save wrote exactly those ids.
"""
from __future__ import annotations

import json
import os
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest

from estopmotion.landmarks import FORMAT, load_landmarks
from estopmotion.io import load_mesh
from estopmotion.picker import PickerSession, serve, url_of

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "src" / "estopmotion" / "data" / "demo"
LANDMARKS = DEMO / "template_to_pose_0.landmarks.json"
VIEWPORT = {"width": 1400, "height": 700}
GRAB_PX = 14  # the page grabs a marker within 12 px: keep new clicks farther than that
ROUND_TRIP_MS = 50.0


# chromium_path and browser: tests/conftest.py (shared with the report viewer's browser test)


@pytest.fixture(scope="module")
def meshes():
    return load_mesh(DEMO / "template.obj"), load_mesh(DEMO / "pose_0.obj")


def _start(meshes, out: Path, initial=None):
    session = PickerSession(meshes[0], meshes[1], out, initial)
    server = serve(session, 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return session, server


@pytest.fixture
def page(browser, meshes, tmp_path):
    session, server = _start(meshes, tmp_path / "picked.json")
    pg = browser.new_page(viewport=VIEWPORT)
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    expected = "the server responded with a status of 400"  # a refused Save, which one test provokes
    pg.on("console", lambda m: errors.append(m.text) if m.type == "error" and expected not in m.text else None)
    pg.goto(url_of(server))
    _wait_ready(pg)
    pg.session = session
    yield pg
    pg.close()
    server.shutdown()
    server.server_close()
    assert not errors, errors


def _wait_ready(pg):
    pg.wait_for_function("() => window.picker && (window.picker.ready || window.picker.error)", timeout=30000)
    err = pg.evaluate("window.picker.error")
    assert err is None, err


def _visible(pg, side: str, vertex: int, avoid: list) -> list | None:
    """Screen position of ``vertex`` when a click there snaps to it and is clear of ``avoid``."""
    x, y = (round(c) for c in pg.evaluate("([s, v]) => window.picker.project(s, v)", [side, vertex]))
    # whole pixels (mouse events may be rounded), and a pixel off either way must still snap there
    around = [[x + dx, y + dy] for dx, dy in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))]
    if pg.evaluate("([s, pts]) => pts.map(([x, y]) => window.picker.snapAt(s, x, y))", [side, around]) != [vertex] * 5:
        return None
    if any(np.hypot(x - ax, y - ay) < GRAB_PX for ax, ay in avoid):
        return None
    return [x, y]


def _choose_pairs(pg, k: int, exclude=()):
    """``k`` (template vertex, scan vertex) pairs that are both clickable, with their screen points.

    Candidates: the demo's own landmark vertices first, then every 11th vertex; each side is
    searched on its own (the picker does not care whether a pair makes sense).
    """
    demo = json.loads(LANDMARKS.read_text())["pairs"]

    def side(name, key):
        n = pg.evaluate("(s) => window.picker.count(s)", name)
        found, at = [], []
        for v in [p[key] for p in demo] + list(range(0, n, 11)):
            if v in exclude or v in [f[0] for f in found]:
                continue
            pt = _visible(pg, name, v, at)
            if pt:
                found.append((v, pt))
                at.append(pt)
                if len(found) == k:
                    return found
        pytest.fail(f"only {len(found)} {name} vertices are clickable in the default view")

    return [(s, t, pt, ps) for (s, pt), (t, ps) in zip(side("template", "source_vertex"), side("scan", "target_vertex"))]


def _save(pg) -> tuple[str, str]:
    pg.evaluate("document.querySelector('#status').className = ''")
    pg.click("#save")
    pg.wait_for_function("() => ['ok', 'error'].includes(document.querySelector('#status').className)")
    return pg.evaluate("[document.querySelector('#status').className, document.querySelector('#status').textContent]")


def _spare(pg, side: str, avoid: list, exclude: set) -> tuple[int, list]:
    """A clickable vertex of ``side`` well away from the markers at ``avoid`` (for drags)."""
    n = pg.evaluate("(s) => window.picker.count(s)", side)
    for v in range(0, n, 7):
        if v in exclude:
            continue
        at = _visible(pg, side, v, avoid)
        if at and min(np.hypot(at[0] - x, at[1] - y) for x, y in avoid) > 3 * GRAB_PX:
            return v, at
    pytest.fail(f"no spare {side} vertex to drag onto")


def _saved(pg) -> list[dict]:
    return json.loads(pg.session.out.read_text())["pairs"]


def _click_pairs(pg, chosen):
    for _, _, pt, ps in chosen:
        pg.mouse.click(*pt)
        pg.mouse.click(*ps)


def test_click_pairs_save_undo_delete(page):
    chosen = _choose_pairs(page, 5)
    _click_pairs(page, chosen)
    expect = [{"source_vertex": s, "target_vertex": t} for s, t, _, _ in chosen]
    assert page.evaluate("window.picker.pairs()") == expect
    assert _save(page)[0] == "ok"
    assert _saved(page) == expect
    assert json.loads(page.session.out.read_text())["format"] == FORMAT

    times = page.evaluate("window.picker.timings()")
    assert len(times["pairMs"]) == 5
    assert max(times["pairMs"]) < ROUND_TRIP_MS, times  # click on the scan -> pair drawn in both views

    page.keyboard.press("Control+z")
    assert _save(page)[0] == "ok"
    assert _saved(page) == expect[:4]
    page.click("#redo")
    page.keyboard.press("Control+z")
    page.keyboard.press("Control+y")
    assert _save(page)[0] == "ok"
    assert _saved(page) == expect

    page.click("#pairs li[data-index='1']")  # select pair 2 in the list, then the Delete key
    page.keyboard.press("Delete")
    assert _save(page)[0] == "ok"
    assert _saved(page) == [expect[0]] + expect[2:]
    page.click("#undo")
    assert _save(page)[0] == "ok"
    assert _saved(page) == expect


def test_drag_moves_a_marker(page):
    chosen = _choose_pairs(page, 4)
    _click_pairs(page, chosen)
    new_s = _spare(page, "scan", [c[3] for c in chosen], {c[1] for c in chosen})
    new_t = _spare(page, "template", [c[2] for c in chosen], {c[0] for c in chosen})

    def drag(start, end):
        page.mouse.move(*start)
        page.mouse.down()
        page.mouse.move(*end, steps=8)
        page.mouse.up()

    drag(chosen[0][3], new_s[1])  # pair 1's scan marker onto another scan vertex
    drag(chosen[1][2], new_t[1])  # pair 2's template marker onto another template vertex
    assert _save(page)[0] == "ok"
    got = _saved(page)
    assert got[0] == {"source_vertex": chosen[0][0], "target_vertex": new_s[0]}
    assert got[1] == {"source_vertex": new_t[0], "target_vertex": chosen[1][1]}
    assert got[2:] == [{"source_vertex": s, "target_vertex": t} for s, t, _, _ in chosen[2:]]


def test_surface_points_and_server_errors_in_the_page(page, meshes):
    chosen = _choose_pairs(page, 3)
    page.uncheck("#snap")  # keep the clicked surface point on the scan
    _click_pairs(page, chosen)
    assert _save(page)[0] == "ok"
    got = _saved(page)
    scan = meshes[1]
    diag = float(np.linalg.norm(scan.V.max(0) - scan.V.min(0)))
    for (s, t, _, _), p in zip(chosen, got):
        assert p["source_vertex"] == s and set(p) == {"source_vertex", "target_point"}  # template side still snaps
        assert np.linalg.norm(np.array(p["target_point"]) - scan.V[t]) < 0.02 * diag
    assert len(load_landmarks(page.session.out, meshes[0].n_vertices, scan.V)) == 3

    before = page.session.out.read_bytes()
    page.click("#pairs li[data-index='2']")
    page.click("#delete")  # two pairs left: the server refuses, the page shows its one line
    kind, text = _save(page)
    assert kind == "error" and "at least 3" in text and "\n" not in text
    assert page.session.out.read_bytes() == before


def test_linked_cameras_orbit_together(page):
    def orbit(canvas, dx):
        box = page.locator(f"#view-{canvas} canvas").bounding_box()
        x, y = box["x"] + 40, box["y"] + 40  # a corner: empty background, no marker there
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x + dx, y + 10, steps=5)
        page.mouse.up()

    start = page.evaluate("window.picker.camera('scan')")
    orbit("template", 80)
    assert page.evaluate("window.picker.camera('scan')") == start  # not linked: the scan stays
    assert page.evaluate("window.picker.camera('template')") != start
    page.check("#link")
    assert np.allclose(page.evaluate("window.picker.camera('scan')"), page.evaluate("window.picker.camera('template')"))
    orbit("scan", -120)
    assert np.allclose(page.evaluate("window.picker.camera('scan')"), page.evaluate("window.picker.camera('template')"))
    assert page.evaluate("window.picker.pairs()") == []  # orbiting adds nothing


def test_loads_existing_pairs_and_screenshot(browser, meshes, tmp_path):
    initial = load_landmarks(LANDMARKS, meshes[0].n_vertices, meshes[1].V)
    session, server = _start(meshes, tmp_path / "edited.json", initial)
    pg = browser.new_page(viewport=VIEWPORT)
    try:
        pg.goto(url_of(server))
        _wait_ready(pg)
        ready_ms = pg.evaluate("window.picker.readyMs")
        n = len(initial)
        assert pg.locator("#pairs li").count() == n
        assert pg.locator("#view-template .mark").count() == n and pg.locator("#view-scan .mark").count() == n
        assert pg.evaluate("window.picker.pairs()") == json.loads(LANDMARKS.read_text())["pairs"]
        pg.click("#pairs li[data-index='0']")
        shot = tmp_path / "picker.png"
        pg.screenshot(path=str(shot))
        if os.environ.get("ESTOPMOTION_UPDATE_SCREENSHOT"):
            dest = REPO / "docs" / "img" / "picker.png"
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shot, dest)
        assert shot.stat().st_size > 20_000  # not a blank page
        pg.click("#done")  # nothing changed: Done stops without writing
        assert session.done.wait(10)
        assert not session.out.exists()
    finally:
        pg.close()
        server.shutdown()
        server.server_close()
    assert ready_ms < 5000, ready_ms  # target 2 s (docs/benchmarks.md); loose here for a loaded CI machine


def test_suggestions_are_added_then_accepted_or_rejected(browser, meshes, tmp_path):
    """pick --suggest: the Suggestions button adds the served pairs in one undoable step; a check
    mark accepts one, a cross rejects one; Save writes the others, without the confidence field."""
    demo = json.loads(LANDMARKS.read_text())["pairs"][:5]
    sug = tuple({**p, "confidence": 0.5} for p in demo)
    out = tmp_path / "picked.json"
    session = PickerSession(meshes[0], meshes[1], out, suggested=sug)
    server = serve(session, 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    pg = browser.new_page(viewport=VIEWPORT)
    try:
        pg.goto(url_of(server))
        _wait_ready(pg)
        assert pg.is_visible("#suggest")
        pg.click("#suggest")
        pg.wait_for_function("() => window.picker.pairs().length === 5")
        assert sorted(pg.evaluate("window.picker.suggested()")) == sorted(p["source_vertex"] for p in demo)
        pg.click("#pairs li:nth-child(1) button.ok")
        assert len(pg.evaluate("window.picker.suggested()")) == 4
        pg.click("#pairs li:nth-child(2) button.x")
        assert len(pg.evaluate("window.picker.pairs()")) == 4
        assert _save(pg)[0] == "ok"
        saved = json.loads(out.read_text())["pairs"]
        keep = [demo[0]] + demo[2:]
        assert saved == [{"source_vertex": p["source_vertex"], "target_vertex": p["target_vertex"]} for p in keep]
    finally:
        pg.close()
        server.shutdown()
        server.server_close()
