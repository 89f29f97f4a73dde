"""Benchmark of the preview renderers: per-pixel z-buffer (textured, smooth) against the first one.

Baseline in the same process: :func:`render_flat`, the painter's algorithm with one texture
colour per face (what the previews used before issue 15).  For each textured mesh, at
``--size`` pixels: seconds per frame (median of ``--repeats``), and the quality against a
reference image -- the per-pixel renderer at 4x the size, downsampled to ``--size`` (LANCZOS),
i.e. the same shading converged in resolution -- as PSNR (dB) and the mean absolute error
(0-255) over the pixels either image covers.  The reference is rendered by the new renderer,
so the quality numbers measure the texture detail the flat renderer loses (eyes, fins) and
the resolution error of the new one, not shading-model differences.

    .venv/bin/python bench/previews.py [--size 320] [--repeats 3]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
sys.path.insert(0, str(REPO / "src"))

from estopmotion.export.preview import BACKGROUND, Texture, render, render_flat, texture_face_colors  # noqa: E402
from estopmotion.io import load_mesh  # noqa: E402


def _meshes():
    yield "demo template (blub)", REPO / "src" / "estopmotion" / "data" / "demo" / "template.obj"
    for rel in ("nvdiffrec/spot/spot.obj", "common-3d-test-models/data/spot.obj"):
        if (DATA / rel).exists():
            yield "spot (nvdiffrec)", DATA / rel
            break


def _timed(fn, repeats):
    out, ts = None, []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return out, statistics.median(ts)


def _quality(img, ref):
    bg = np.array(BACKGROUND)
    mask = (np.abs(img.astype(int) - bg).sum(2) > 0) | (np.abs(ref.astype(int) - bg).sum(2) > 0)
    d = img.astype(float)[mask] - ref.astype(float)[mask]
    mse = float((d ** 2).mean())
    return 10 * np.log10(255.0 ** 2 / mse) if mse > 0 else float("inf"), float(np.abs(d).mean())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=320)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    from PIL import Image

    print(f"| mesh | faces | renderer | s / frame | PSNR vs reference (dB) | mean abs error (0-255) |")
    print("|---|---|---|---|---|---|")
    for name, path in _meshes():
        m = load_mesh(path)
        tex, fc = Texture.of(m), texture_face_colors(m)
        ref_big = render(m.V, m.F, size=4 * a.size, texture=tex)
        ref = np.asarray(Image.fromarray(ref_big).resize((a.size, a.size), Image.Resampling.LANCZOS))
        runs = (("flat: painter, 1 colour per face (baseline)", lambda: render_flat(m.V, m.F, size=a.size, face_colors=fc)),
                ("per-pixel z-buffer, smooth, bilinear texture", lambda: render(m.V, m.F, size=a.size, texture=tex)))
        for label, fn in runs:
            img, sec = _timed(fn, a.repeats)
            psnr, mae = _quality(img, ref)
            print(f"| {name} | {m.n_faces} | {label} | {sec:.3f} | {psnr:.1f} | {mae:.1f} |")


if __name__ == "__main__":
    main()
