"""Benchmark of the landmark picker page in headless Chromium (playwright, Debian's chromium).

For each mesh pair: bytes sent for the two meshes, page ready time (navigation start ->
both meshes drawn, textures included; ``window.picker.readyMs``) for a cold load in a fresh
browser context and the median of warm reloads, and the click-to-pair round trip
(``pointerup`` on the scan -> pair added, markers and list rebuilt, both views rendered;
``window.picker.timings().pairMs``) over ``--pairs`` clicks.  Inputs: the bundled demo, the
demo midpoint-subdivided (UVs kept), and shared meshes from <repo>/../shared/data.

    .venv/bin/python bench/picker.py [--reloads 3] [--pairs 10]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
DEMO = REPO / "src" / "estopmotion" / "data" / "demo"
sys.path.insert(0, str(REPO / "src"))

from estopmotion.io import load_mesh  # noqa: E402
from estopmotion.mesh import Mesh  # noqa: E402
from estopmotion.picker import PickerSession, serve, url_of  # noqa: E402


def subdivide(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint subdivision: every triangle into four, one new point per edge."""
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    uniq, inv = np.unique(E, axis=0, return_inverse=True)
    mid = len(V) + inv.reshape(3, -1).T  # (m, 3): midpoints of edges 01, 12, 20
    V2 = np.vstack([V, 0.5 * (V[uniq[:, 0]] + V[uniq[:, 1]])])
    a, b, c = F.T
    ab, bc, ca = mid.T
    F2 = np.stack([np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1), np.stack([ca, bc, c], 1),
                   np.stack([ab, bc, ca], 1)], 1).reshape(-1, 3)
    return V2, F2


def subdivided(mesh: Mesh) -> Mesh:
    V, F = subdivide(mesh.V, mesh.F)
    UV = FUV = None
    if mesh.has_uv:
        UV, FUV = subdivide(mesh.UV, mesh.FUV)
    return Mesh(V, F, UV, FUV, mesh.material, path=mesh.path)


def cases():
    tpl, pose = load_mesh(DEMO / "template.obj"), load_mesh(DEMO / "pose_1.obj")
    yield "demo template + pose_1", tpl, pose
    yield "demo subdivided x1 (textured)", subdivided(tpl), subdivided(pose)
    pairs = [("odedstein-meshes/armadillo/armadillo.obj", "odedstein-meshes/demosthenes/demosthenes-low-res.obj"),
             ("odedstein-meshes/lionstatue/lionstatue.obj", "common-3d-test-models/stanford-bunny.obj")]
    for a, b in pairs:
        if (DATA / a).exists() and (DATA / b).exists():
            yield f"{Path(a).stem} + {Path(b).stem}", load_mesh(DATA / a), load_mesh(DATA / b)


def visible(pg, side, v, avoid):
    x, y = (round(c) for c in pg.evaluate("([s, v]) => window.picker.project(s, v)", [side, v]))
    if pg.evaluate("([s, x, y]) => window.picker.snapAt(s, x, y)", [side, x, y]) != v:
        return None
    if any(np.hypot(x - ax, y - ay) < 16 for ax, ay in avoid):
        return None
    return [x, y]


def clickable(pg, side, k):
    n = pg.evaluate("(s) => window.picker.count(s)", side)
    out = []
    for v in range(0, n, max(1, n // 400)):
        p = visible(pg, side, v, out)
        if p:
            out.append(p)
            if len(out) == k:
                break
    return out


def measure(browser, name, tpl, scan, reloads, n_pairs):
    with tempfile.TemporaryDirectory() as tmp:
        session = PickerSession(tpl, scan, Path(tmp) / "l.json")
        server = serve(session, 0)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        mb = (len(session.mesh_bytes("template")) + len(session.mesh_bytes("scan"))) / 2**20
        ready = []
        ctx = browser.new_context(viewport={"width": 1400, "height": 700})
        for i in range(reloads + 1):
            pg = ctx.new_page()
            pg.goto(url_of(server))
            pg.wait_for_function("() => window.picker && (window.picker.ready || window.picker.error)", timeout=60000)
            assert pg.evaluate("window.picker.error") is None
            ready.append(pg.evaluate("window.picker.readyMs"))
            if i < reloads:
                pg.close()
        ts, ss = clickable(pg, "template", n_pairs), clickable(pg, "scan", n_pairs)
        for a, b in zip(ts, ss):
            pg.mouse.click(*a)
            pg.mouse.click(*b)
        rt = pg.evaluate("window.picker.timings().pairMs")
        ctx.close()
        server.shutdown()
        server.server_close()
    print(f"| {name} | {tpl.n_faces} + {scan.n_faces} | {mb:.2f} | {ready[0]:.0f} | {statistics.median(ready[1:]):.0f} | "
          f"{len(rt)} | {statistics.median(rt):.1f} | {max(rt):.1f} |", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reloads", type=int, default=3)
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("--chromium", default=os.environ.get("CHROMIUM", "/usr/bin/chromium"))
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=args.chromium,
                                     args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        print("| meshes | faces | MB sent | ready cold (ms) | ready warm, median (ms) | pairs | round trip median (ms) | max (ms) |")
        print("|---|---|---|---|---|---|---|---|")
        for name, tpl, scan in cases():
            measure(browser, name, tpl, scan, args.reloads, args.pairs)
        browser.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
