"""Dense correspondences from sparse landmark pairs by geodesic coordinates (thesis Enhancement 3).

The thesis (5.3, "Enhancement 3") proposes to grow a dense correspondence from the artist's
few landmarks; it names Panozzo et al. 2013 (weighted averages on surfaces) and found texture
SIFT / optical flow unreliable on clay.  We use the simpler *geodesic coordinates* of the
same idea (Panozzo et al. parametrise a point by its geodesic distances to the landmarks and
invert that map; we invert it by a nearest-neighbour search instead of their weighted-average
optimisation, which needs no per-point solve): a template vertex ``x`` gets the vector
``g(x) = (d(x, a_1), ..., d(x, a_k)) / sqrt(area)`` of its geodesic distances to the template
landmarks ``a_l``; a scan vertex ``y`` the same vector to the scan landmarks ``b_l``; ``x``
corresponds to the scan vertex whose vector is closest.  Geodesic distances are invariant to
bending (isometry), the area normalisation to scale.  Distances come from the heat method
(Crane et al. 2013, potpourri3d), vectorised over landmarks.

Confidence per vertex (0..1): ``exp(-(r / (sigma * mean |g|))^2)`` with ``r`` the descriptor
residual of the match, ``sigma = CONFIDENCE_SIGMA``; near-symmetric ambiguity or a stretch
that breaks isometry raises ``r``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import LandmarkError, MeshError
from .geometry import face_areas

#: relative descriptor residual at which a dense correspondence's confidence is ``exp(-1)``
CONFIDENCE_SIGMA = 0.05


@dataclass(frozen=True)
class DenseCorrespondence:
    """A target point for every source vertex.

    ``points`` ``(n, 3)`` on the target (target coordinates), ``target_vertex`` ``(n,)`` the
    target vertex it is, ``confidence`` ``(n,)`` in 0..1 (see the module docstring).
    """

    points: np.ndarray
    target_vertex: np.ndarray
    confidence: np.ndarray


class GeodesicSolver:
    """Heat-method geodesic distances on one mesh (potpourri3d), set up once, queried many times."""

    def __init__(self, V: np.ndarray, F: np.ndarray):
        import potpourri3d as pp3d

        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        if len(self.V) < 4 or len(self.F) < 2:
            raise MeshError(f"{len(self.V)} vertices / {len(self.F)} faces: too small for geodesic distances")
        self.area = float(face_areas(self.V, self.F).sum())
        self._solver = pp3d.MeshHeatMethodDistanceSolver(self.V, self.F)

    def distances(self, sources) -> np.ndarray:
        """``(len(sources), n)`` geodesic distances (mesh units) from each source vertex."""
        out = np.empty((len(sources), len(self.V)))
        for r, s in enumerate(np.asarray(sources, dtype=np.int64)):
            d = self._solver.compute_distance(int(s))
            out[r] = np.where(np.isfinite(d), d, np.nan)
        # a vertex of another component is unreachable: as far as the farthest reachable one
        far = np.nanmax(out, axis=1, keepdims=True)
        return np.where(np.isnan(out), far, out)


def geodesic_coordinates(solver: GeodesicSolver, landmarks) -> np.ndarray:
    """``(n, k)`` geodesic distances of every vertex to the ``k`` landmark vertices over ``sqrt(area)``."""
    return solver.distances(landmarks).T / np.sqrt(solver.area)


def nearest_vertices(V: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Index of the vertex of ``V`` nearest to each point of ``P``."""
    from scipy.spatial import cKDTree

    return cKDTree(V).query(np.asarray(P, dtype=np.float64))[1].astype(np.int64)


def dense_correspondence(source_V, source_F, target_V, target_F, src_idx, tgt_points, *,
                         source_solver: GeodesicSolver | None = None,
                         target_solver: GeodesicSolver | None = None) -> DenseCorrespondence:
    """A target point for every source vertex from ``k >= 3`` landmark pairs (geodesic coordinates).

    Parameters
    ----------
    source_V, source_F, target_V, target_F : arrays
        Both meshes (any units, any placement: only geodesic distances are used).
    src_idx : (k,) int
        Source landmark vertices.
    tgt_points : (k, 3)
        Their positions on the target (snapped to the nearest target vertex).

    Returns
    -------
    DenseCorrespondence
        Points, target vertices and confidences; see the module docstring.  Recommended: 8 or
        more well-spread landmarks (fewer leave symmetric parts ambiguous).
    """
    from scipy.spatial import cKDTree

    src_idx = np.asarray(src_idx, dtype=np.int64)
    if len(src_idx) < 3:
        raise LandmarkError(f"{len(src_idx)} landmark pairs: dense correspondences need at least 3")
    tv = nearest_vertices(target_V, tgt_points)
    ss = source_solver or GeodesicSolver(source_V, source_F)
    ts = target_solver or GeodesicSolver(target_V, target_F)
    ga = geodesic_coordinates(ss, src_idx)
    gb = geodesic_coordinates(ts, tv)
    r, j = cKDTree(gb).query(ga)
    scale = np.maximum(np.linalg.norm(ga, axis=1) / np.sqrt(ga.shape[1]), 1e-12)
    conf = np.exp(-(r / np.sqrt(ga.shape[1]) / (CONFIDENCE_SIGMA * scale)) ** 2)
    j = j.astype(np.int64)
    return DenseCorrespondence(np.asarray(target_V, dtype=np.float64)[j], j, conf)
