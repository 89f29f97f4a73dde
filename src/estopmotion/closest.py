"""Closest points on a triangle surface through an AABB tree built once (libigl).

trimesh's ``proximity.closest_point`` is ~10x slower and can run out of memory for far
points (see shared/DEPENDENCIES.md); every stage that needs nearest-surface queries uses
:class:`SurfaceIndex` instead.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ClosestPoints:
    """Result of :meth:`SurfaceIndex.query` for ``p`` query points."""

    points: np.ndarray  # (p, 3) closest point on the surface
    faces: np.ndarray  # (p,) index of the face holding it
    distances: np.ndarray  # (p,) Euclidean distance
    barycentric: np.ndarray  # (p, 3) coordinates of the point in its face


class SurfaceIndex:
    """Nearest-surface queries against a fixed mesh ``(V, F)``; build once, query often."""

    def __init__(self, V: np.ndarray, F: np.ndarray):
        import igl

        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self._tree = igl.AABB()
        self._tree.init(self.V, self.F)

    def query(self, P: np.ndarray) -> ClosestPoints:
        P = np.ascontiguousarray(P, dtype=np.float64)
        sq, fi, C = self._tree.squared_distance(self.V, self.F, P)
        fi = fi.astype(np.int64)
        return ClosestPoints(C, fi, np.sqrt(np.maximum(sq, 0.0)), barycentric(self.V, self.F, fi, C))

    def scaled(self, center, scale: float) -> "ScaledIndex":
        """This index seen in the coordinates ``(x - center) * scale`` (e.g. a unit box), without a rebuild."""
        return ScaledIndex(self, np.asarray(center, dtype=np.float64), float(scale))


class ScaledIndex:
    """A built :class:`SurfaceIndex` queried in coordinates ``(x - center) * scale``.

    Closest points commute with a translation and a uniform scale, so the AABB tree of the
    original coordinates answers: queries are mapped back, the results forward (distances
    times ``scale``, faces and barycentric coordinates unchanged).  Building the AABB of a
    1M-face scan takes ~1 s (docs/benchmarks.md, "High-resolution scans"); this saves
    building it twice for the registration and its fit metrics.
    """

    def __init__(self, index: SurfaceIndex, center: np.ndarray, scale: float):
        self.index, self.center, self.scale = index, center, scale
        self.V = (index.V - center) * scale
        self.F = index.F

    def query(self, P: np.ndarray) -> ClosestPoints:
        cp = self.index.query(np.asarray(P, dtype=np.float64) / self.scale + self.center)
        return ClosestPoints((cp.points - self.center) * self.scale, cp.faces, cp.distances * self.scale,
                             cp.barycentric)


def barycentric(V: np.ndarray, F: np.ndarray, faces: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of points ``P`` (assumed on/near) in triangles ``faces``."""
    a, b, c = V[F[faces, 0]], V[F[faces, 1]], V[F[faces, 2]]
    v0, v1, v2 = b - a, c - a, P - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 0, den, 1.0)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.stack([1.0 - v - w, v, w], axis=1)
