"""Salient points of a character: sharp curvature features and protruding extremities.

The individual character rule of thesis 2.2 gives a part -1 if it has fewer than 3 salient
points and +1 if it has more than 3 (``K_features`` of equation 2.1); the thesis counted them
by eye.  Salient features "heavily rely on surface curvature" (thesis 2.2.1, after Gal &
Cohen-Or 2006); here two detectors are combined:

* **curvature points**: the angle defect ``2 pi - sum theta`` per vertex (from
  :func:`estopmotion.geometry.gaussian_curvature`, equation (5.8), times the vertex area),
  summed over a Euclidean ball of radius ``CURVATURE_RADIUS * diag`` (``diag`` the bounding-box
  diagonal) so that a rounded corner counts like a sharp one; points whose summed defect is
  at least :data:`DEFECT_MIN` in magnitude (a cube corner has pi/2; a sphere of radius
  ``rho`` gives ``pi r^2 / rho^2`` per ball, so only features rounder than about
  ``2 r`` count), then non-maximum suppression.
* **extremities**: local maxima of the average geodesic distance (AGD, Zhang et al. 2005)
  -- the mean edge-graph distance to the rest of the surface, estimated from
  :data:`AGD_SOURCES` farthest-point sources each weighted by the area of the vertices
  nearest to it -- that stand out: ``AGD / min AGD >= PROTRUSION_MIN`` (a long capsule's
  tips ~1.6, a cube's corners ~1.2, a 2:1:1 ellipsoid's tips ~1.2, a sphere ~1.03).

Both sets are merged by greedy non-maximum suppression within ``NMS_RADIUS * diag``:
extremities first (most protruding first), then curvature points (largest defect first)
that are not within that radius of a point already kept.  The vertex-graph estimates assume
a reasonably even mesh (a cleaned, remeshed scan); a cylinder with no vertices along its
length has no "middle" to be far from.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import MeshError, OptionError
from ..geometry import bounding_box_diagonal, edge_graph, gaussian_curvature, vertex_areas
from ..landmarks import farthest_point_sample, suppress_nearby

#: Radius of the ball over which angle defects are summed, as a fraction of the bbox diagonal.
CURVATURE_RADIUS = 0.03
#: Summed angle defect (radians, either sign) from which a point is a curvature feature.
DEFECT_MIN = np.pi / 4
#: Average geodesic distance over its minimum from which a local maximum is an extremity.
PROTRUSION_MIN = 1.3
#: Non-maximum suppression radius (fraction of the bbox diagonal): one point per feature.
NMS_RADIUS = 0.1
#: Ball sums are formed for this many centres at a time (memory ~ chunk x ball size).
BALL_CHUNK = 20000
#: Farthest-point sources for the average geodesic distance.
AGD_SOURCES = 48


@dataclass(frozen=True)
class SalientPoints:
    """Salient points of a mesh and their count per part.

    ``vertices``: kept salient vertices (indices into the mesh), ``kinds``: ``"extremity"``
    or ``"curvature"`` each, ``scores``: AGD ratio (extremity) or summed angle defect in
    radians (curvature).  ``per_part``: part id -> count (``{0: n}`` without parts).
    ``radius``/``nms_radius``: the ball and suppression radii used, in mesh units.
    """

    vertices: np.ndarray
    kinds: tuple[str, ...]
    scores: np.ndarray
    per_part: dict
    radius: float
    nms_radius: float

    @property
    def count(self) -> int:
        return int(len(self.vertices))

    def to_dict(self) -> dict:
        return {
            "count": self.count,
            "points": [{"vertex": int(v), "kind": k, "score": float(s)}
                       for v, k, s in zip(self.vertices, self.kinds, self.scores)],
            "per_part": {str(k): int(v) for k, v in self.per_part.items()},
            "radius": float(self.radius), "nms_radius": float(self.nms_radius),
            "thresholds": {"defect_min_rad": float(DEFECT_MIN), "protrusion_min": PROTRUSION_MIN},
        }


def angle_defects(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Per-vertex angle defect (radians): Gaussian curvature (5.8) times the vertex area."""
    return gaussian_curvature(V, F) * vertex_areas(V, F)


def curvature_points(V: np.ndarray, F: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Candidates with ``|sum of angle defects within radius| >= DEFECT_MIN``, strongest first.

    Returns ``(vertices, summed defects)``; suppression is left to the caller.
    """
    from scipy.spatial import cKDTree

    d = angle_defects(V, F)
    tree = cKDTree(V)
    s = np.empty(len(V))
    for a in range(0, len(V), BALL_CHUNK):  # bounded memory: one block of balls at a time
        Q = V[a:a + BALL_CHUNK]
        D = cKDTree(Q).sparse_distance_matrix(tree, radius, output_type="coo_matrix")
        s[a:a + len(Q)] = np.bincount(D.row, weights=d[D.col], minlength=len(Q))  # centre included (distance 0)
    cand = np.flatnonzero(np.abs(s) >= DEFECT_MIN)
    cand = cand[np.argsort(-np.abs(s[cand]), kind="stable")]
    return cand, s[cand]


def average_geodesic_distance(V: np.ndarray, F: np.ndarray, sources: int = AGD_SOURCES) -> np.ndarray:
    """Area-weighted mean edge-graph distance from each vertex to the surface (units L).

    Estimated from ``sources`` farthest-point vertices, each standing for the area of the
    vertices nearer to it than to any other source.  A source in another connected component
    than a vertex does not count for it (a multi-component mesh gets per-component means).
    """
    from scipy.sparse.csgraph import dijkstra

    n = len(V)
    src = farthest_point_sample(V, min(int(sources), n))
    D = dijkstra(edge_graph(V, F), indices=src)
    D = np.where(np.isfinite(D), D, np.nan)
    near = np.nanargmin(np.where(np.isnan(D), np.inf, D), axis=0)
    w = np.bincount(near, weights=vertex_areas(V, F), minlength=len(src))
    return np.nansum(w[:, None] * D, axis=0) / w.sum()


def extremities(V: np.ndarray, F: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices whose AGD is a local maximum within ``radius`` and ``>= PROTRUSION_MIN * min``.

    Returns ``(vertices, AGD ratios)``, most protruding first.
    """
    from scipy.spatial import cKDTree

    a = average_geodesic_distance(V, F)
    ratio = a / np.min(a)
    cand = np.flatnonzero(ratio >= PROTRUSION_MIN)
    if len(cand) == 0:
        return cand, ratio[cand]
    tree = cKDTree(V)
    nb = tree.query_ball_point(V[cand], radius)
    is_max = np.array([ratio[i] >= ratio[np.asarray(js)].max() for i, js in zip(cand, nb)], dtype=bool)
    cand = cand[is_max]
    cand = cand[np.argsort(-ratio[cand], kind="stable")]
    return cand, ratio[cand]


def salient_points(V: np.ndarray, F: np.ndarray, parts: np.ndarray | None = None) -> SalientPoints:
    """Salient points (extremities and curvature features) and their count per part.

    Parameters
    ----------
    V, F : arrays
        A triangle mesh, best closed and evenly meshed (a cleaned scan or template).
    parts : (n,) int array, optional
        Part id per vertex; a point counts for the part of its vertex.  ``None``: one part 0.

    Returns
    -------
    SalientPoints
        The kept points (one per feature after suppression within ``NMS_RADIUS * diag``), their
        kinds and scores, and the count per part -- the thesis' salient-point count for
        ``K_features`` (-1 below 3, +1 above 3).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if len(V) < 4 or len(F) < 4:
        raise MeshError(f"{len(V)} vertices / {len(F)} faces: too small a mesh to look for salient points")
    diag = bounding_box_diagonal(V)
    r, R = CURVATURE_RADIUS * diag, NMS_RADIUS * diag
    ev, es = extremities(V, F, R)
    cv, cs = curvature_points(V, F, r)
    kept = suppress_nearby(V, ev, R)
    n_ext = len(kept)
    kept = suppress_nearby(V, cv, R, kept)
    score = dict(zip(ev.tolist(), es.tolist()))
    score_c = dict(zip(cv.tolist(), cs.tolist()))
    kinds = tuple("extremity" if i < n_ext else "curvature" for i in range(len(kept)))
    scores = np.array([score[v] if k == "extremity" else score_c[v] for v, k in zip(kept, kinds)])
    kept_arr = np.array(kept, dtype=np.int64)
    if parts is None:
        per_part = {0: len(kept)}
    else:
        parts = np.asarray(parts)
        if parts.shape != (len(V),):
            raise OptionError(f"part ids have shape {parts.shape}, expected ({len(V)},): one id per vertex")
        per_part = {p.item(): int(np.sum(parts[kept_arr] == p)) for p in np.unique(parts)}
    return SalientPoints(kept_arr, kinds, scores, per_part, r, R)
