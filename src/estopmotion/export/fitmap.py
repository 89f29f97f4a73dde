"""Fit map: the registered template coloured by its distance to the scan, front and back.

An artist reads it to see where a fit went wrong (a blade spanning air, a limb left behind)
and where to add a landmark.  Faces are coloured by :func:`estopmotion.metrics.vertex_distances`
(the larger of a face's centroid distance and its corners' mean, in the scan's unit box) on a
fixed scale from 0 to :data:`SCALE_MAX` (5 % of the unit box, the largest far-area threshold of
:func:`estopmotion.metrics.fit_report`), so maps of different poses and characters compare; the
colour bar says so.  Rendering is the previews' headless rasteriser
(:func:`estopmotion.export.preview.render`), laid out with matplotlib.

:func:`write_fit_map` serves ``register --fit-map FIT.png``; :func:`section` is the
report.html section (entry ``fit`` of :data:`estopmotion.export.report.SECTIONS`).
"""
from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from ..fileio import atomic_path

#: Top of the colour scale, target unit box (distances above are drawn in the top colour).
SCALE_MAX = 0.05
CMAP = "inferno_r"  # light = on the scan, dark = far from it; readable in grey too


def face_colors(face_distance: np.ndarray, vmax: float = SCALE_MAX) -> np.ndarray:
    """``(m, 3)`` RGB in [0, 1] for per-face distances on the fixed scale ``[0, vmax]``."""
    from matplotlib import colormaps

    t = np.clip(np.nan_to_num(np.asarray(face_distance, dtype=np.float64), nan=vmax) / vmax, 0.0, 1.0)
    return colormaps[CMAP](0.08 + 0.92 * t)[:, :3]


def broadside(V: np.ndarray) -> np.ndarray:
    """``V`` turned so the camera of :func:`~estopmotion.export.preview.render` (looking down -z,
    y up) sees it broadside: the axis of the smallest bounding-box extent points at the camera,
    y stays up unless it is that axis (then z is up).  A character scanned upright stays upright."""
    V = np.asarray(V, dtype=np.float64)
    ext = np.ptp(V, axis=0)
    view = int(np.argmin(ext))
    up = 1 if view != 1 else 2
    right = 3 - view - up
    M = np.eye(3)[[right, up, view]]
    if np.linalg.det(M) < 0:  # keep it a rotation (no mirror image)
        M[0] *= -1
    return (V - V.mean(0)) @ M.T


def fit_map_png(V: np.ndarray, F: np.ndarray, face_distance: np.ndarray, *, title: str = "", size: int = 360,
                vmax: float = SCALE_MAX) -> bytes:
    """PNG bytes: front and back views (:func:`broadside`, camera 15 degrees up, turned 20 degrees)
    and a colour bar."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    from .preview import render
    from .report import _fig_png

    cols = face_colors(face_distance, vmax)
    V = broadside(V)
    lo, hi = V.min(0), V.max(0)
    bounds = ((lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2)
    views = [render(V, F, size=size, elev=15.0, azim=a, bounds=bounds, face_colors=cols) for a in (20.0, 200.0)]
    fig = Figure(figsize=(7.6, 3.9))
    axes = [fig.add_axes((0.01 + 0.43 * i, 0.04, 0.42, 0.84)) for i in range(2)]
    for ax, im, name in zip(axes, views, ("front", "back")):
        ax.imshow(im)
        ax.set_title(name, fontsize=9)
        ax.set_axis_off()
    cax = fig.add_axes((0.89, 0.1, 0.025, 0.72))
    from matplotlib import colormaps

    cb = fig.colorbar(ScalarMappable(Normalize(0, 100 * vmax), colormaps[CMAP].resampled(256)), cax=cax)
    cb.set_label("distance to scan, % of unit box", fontsize=8)
    ticks = np.linspace(0, 100 * vmax, 6)
    cb.set_ticks(ticks, labels=[f"{t:g}" for t in ticks[:-1]] + [f"≥{ticks[-1]:g}"])
    cb.ax.tick_params(labelsize=7)
    d = np.asarray(face_distance, dtype=np.float64)
    far = float((d > 0.02).mean()) if len(d) else 0.0
    fig.suptitle((f"{title}: " if title else "") + f"max {100 * np.nanmax(d):.2f} %, faces farther than 2 %: "
                 f"{100 * far:.1f} %", fontsize=9)
    return _fig_png(fig)


def write_fit_map(path: str | Path, V: np.ndarray, F: np.ndarray, Vt: np.ndarray, Ft: np.ndarray, *,
                  title: str = "") -> Path:
    """Measure the registered ``(V, F)`` against the scan ``(Vt, Ft)`` and write the map's PNG atomically."""
    from ..metrics import vertex_distances

    _, fd = vertex_distances(V, F, Vt, Ft)
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(fit_map_png(np.asarray(V, dtype=np.float64), np.asarray(F), fd, title=title))
    return path


def _pct(x) -> str:
    try:
        return f"{100 * float(x):.2f}"
    except (TypeError, ValueError):
        return "–"


def section(anim, out_dir, settings) -> str | None:
    """report.html: per pose the fit (surface/vertex Hausdorff, p99, far area) and the guard, and its fit map."""
    from .report import _img, _table

    poses = [p for p in anim.poses if p.fit or p.face_distance is not None]
    if not poses:
        return None
    out = ["<h2>Fit and folds</h2>"]
    rows = []
    for p in poses:
        f, g = p.fit or {}, p.guard or {}
        far = f.get("far_area") or {}
        rows.append([html.escape(p.name), _pct(f.get("hausdorff_surface")), _pct(f.get("template_to_scan_p99")),
                     _pct(f.get("scan_to_template_p99")), _pct(f.get("hausdorff_vertex")),
                     *(_pct(far.get(k)) for k in ("0.01", "0.02", "0.05")),
                     str(g.get("flipped_faces", "–")), str(g.get("collapsed_faces", "–"))])
    out.append(_table(["pose", "Hausdorff surface %", "p99 template→scan %", "p99 scan→template %",
                       "Hausdorff vertices %", "area > 1 % (%)", "area > 2 % (%)", "area > 5 % (%)",
                       "flipped faces", "collapsed faces"], rows))
    out.append("<p class='note'>Distances in % of the scan's unit box. Surface Hausdorff samples both surfaces "
               "(it sees faces that span air between scan parts); the vertex figure uses the vertices alone. "
               "Area &gt; t: share of the template's area farther than t from the scan. Flipped: faces whose "
               "normal turned away from their neighbours' where it agreed with them on the template (a fold); "
               "collapsed: "
               "faces left with less than 5 % of their template area (a flattened part).</p>")
    F = anim.template.F
    for p in poses:
        if p.face_distance is not None and len(p.face_distance) == len(F):
            png = fit_map_png(np.asarray(p.V, dtype=np.float64), F, p.face_distance, title=p.name)
            out.append(f"<p>{_img(png, 'image/png', f'fit map of {p.name}')}</p>")
    out.append("<p class='note'>Fit map: the registered template coloured by its distance to the scan; dark "
               "regions are off the scan, a landmark there usually helps.</p>")
    return "\n".join(out)
