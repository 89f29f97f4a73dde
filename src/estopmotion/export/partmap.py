"""A picture of a segmentation: the mesh with one colour per part, front and back, and a legend."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..fileio import atomic_path

#: part colours (tab10 without its grey), cycled
PALETTE = np.array([[0.12, 0.47, 0.71], [1.0, 0.5, 0.05], [0.17, 0.63, 0.17], [0.84, 0.15, 0.16],
                    [0.58, 0.4, 0.74], [0.55, 0.34, 0.29], [0.89, 0.47, 0.76], [0.74, 0.74, 0.13],
                    [0.09, 0.75, 0.81]])


def parts_png(V: np.ndarray, F: np.ndarray, face_labels: np.ndarray, names, *, title: str = "",
              size: int = 360) -> bytes:
    """PNG bytes: front and back views (as the fit map) coloured by ``face_labels`` with a legend of ``names``."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    from .fitmap import broadside
    from .preview import render
    from .report import _fig_png

    V = broadside(V)
    cols = PALETTE[np.asarray(face_labels) % len(PALETTE)]
    lo, hi = V.min(0), V.max(0)
    bounds = ((lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2)
    fig = Figure(figsize=(7.6, 3.9))
    for i, (a, name) in enumerate(((20.0, "front"), (200.0, "back"))):
        ax = fig.add_axes((0.01 + 0.4 * i, 0.04, 0.39, 0.84))
        ax.imshow(render(V, F, size=size, elev=15.0, azim=a, bounds=bounds, face_colors=cols))
        ax.set_title(name, fontsize=9)
        ax.set_axis_off()
    counts = np.bincount(np.asarray(face_labels), minlength=len(names))
    fig.legend(handles=[Patch(color=PALETTE[i % len(PALETTE)], label=f"{n} ({counts[i]} faces)")
                        for i, n in enumerate(names)], loc="center right", fontsize=8, frameon=False)
    fig.suptitle(title or f"{len(names)} parts", fontsize=9)
    return _fig_png(fig)


def write_parts_png(path: str | Path, V, F, face_labels, names, *, title: str = "") -> Path:
    """Write :func:`parts_png` atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(parts_png(V, F, face_labels, names, title=title))
    return path
