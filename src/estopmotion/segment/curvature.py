"""Segmentation by Gaussian curvature (thesis 5.2.1 "Enhancement 4", equation 5.8, after Zhang et al. 2002).

Zhang, van Kaick and Dyer (2002) cut a mesh where its surface is concave in one direction and
convex in the other, i.e. along bands of strongly negative Gaussian curvature (the saddle
where a limb or a stalk meets the body), and grow regions from the rest.  We follow them:

1. ``K`` per vertex by the angle defect (5.8, :func:`estopmotion.geometry.gaussian_curvature`),
   made scale-free as ``K * A / (4 pi)`` with ``A`` the total area (a sphere of any size: 1);
2. ``smooth`` rounds of area-weighted 1-ring averaging (scans are noisy; the thesis does not
   say how it filtered, so this is our choice);
3. boundary vertices: scale-free ``K`` below ``-threshold``;
4. regions: connected components of the other vertices; regions holding less than
   ``min_area`` of the area dissolve;
5. boundary and dissolved vertices join the region most of their labelled neighbours belong
   to, grown front by front (region growing).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..errors import OptionError
from ..geometry import face_areas, gaussian_curvature, vertex_adjacency, vertex_areas
from .parts import Parts, make_parts


def scale_free_curvature(V: np.ndarray, F: np.ndarray, smooth: int = 2) -> np.ndarray:
    """``K * A / (4 pi)`` per vertex (5.8), after ``smooth`` rounds of area-weighted 1-ring averaging."""
    A = face_areas(V, F)
    K = gaussian_curvature(V, F) * A.sum() / (4 * np.pi)
    w = np.bincount(F.ravel(), weights=np.repeat(A, 3), minlength=len(V))
    Adj = vertex_adjacency(F, len(V)) + sp.identity(len(V), format="csr")
    for _ in range(smooth):
        K = (Adj @ (K * w)) / np.maximum(Adj @ w, 1e-300)
    return K


def grow_labels(F: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Fill ``labels == -1`` front by front with the most common label among labelled neighbours."""
    labels = labels.copy()
    n = len(labels)
    Adj = vertex_adjacency(F, n).tocsr()
    k = int(labels.max()) + 1
    while (labels < 0).any():
        known = labels >= 0
        if not known.any():
            raise OptionError("no region to grow from")
        H = sp.csr_matrix((np.ones(known.sum()), (np.flatnonzero(known), labels[known])), shape=(n, k))
        votes = (Adj @ H).toarray()
        front = (~known) & (votes.sum(1) > 0)
        if not front.any():  # a component without any labelled vertex: its own part
            start = np.flatnonzero(~known)[0]
            labels[start] = k
            k += 1
            continue
        labels[front] = votes[front].argmax(1)
    return labels


def segment_curvature(V: np.ndarray, F: np.ndarray, *, threshold: float = 1.0, smooth: int = 2,
                      min_area: float = 0.02) -> Parts:
    """Parts split along bands of negative Gaussian curvature (see the module docstring).

    ``threshold`` (scale-free, recommended 1: a saddle as curved as the mesh's mean sphere);
    ``min_area`` fraction of the total area below which a region dissolves into its neighbours
    (recommended 0.02).
    """
    if threshold <= 0 or not 0 <= min_area < 1 or smooth < 0:
        raise OptionError("curvature segmentation needs threshold > 0, 0 <= min_area < 1, smooth >= 0")
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    K = scale_free_curvature(V, F, smooth)
    inside = K >= -threshold
    Adj = vertex_adjacency(F, n).tocsr()
    keep = sp.diags(inside.astype(float)) @ Adj @ sp.diags(inside.astype(float))
    _, comp = sp.csgraph.connected_components(keep, directed=False)
    labels = np.where(inside, comp, -1)
    va = vertex_areas(V, F)
    share = np.bincount(comp[inside], weights=va[inside], minlength=comp.max() + 1) / max(va.sum(), 1e-300)
    labels[(labels >= 0) & (share[np.maximum(labels, 0)] < min_area)] = -1
    if not (labels >= 0).any():  # nothing left: one part
        return make_parts(np.zeros(n, dtype=np.int64))
    _, labels[labels >= 0] = np.unique(labels[labels >= 0], return_inverse=True)
    return make_parts(grow_labels(F, labels))
