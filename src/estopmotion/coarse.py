"""A decimated stand-in for a big template, and the way back to full resolution.

Registration (``NricpOptions.coarse_faces``) and virtual clay (``DeformOptions.coarse_faces``)
both move a big template smoothly in their first, expensive phase; running that phase on a
quadric-decimated copy (fast-simplification) and carrying the copy's displacement field back by
barycentric interpolation keeps the result and costs a fraction of the time.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .closest import ClosestPoints, SurfaceIndex


@dataclass(frozen=True)
class CoarseProxy:
    """``(Vc, Fc)``: the template ``(V, F)`` decimated; ``embedding``: where each full vertex
    lies on the coarse rest surface (face, barycentric coordinates)."""

    V: np.ndarray
    F: np.ndarray
    Vc: np.ndarray
    Fc: np.ndarray
    embedding: ClosestPoints

    @classmethod
    def of(cls, V: np.ndarray, F: np.ndarray, faces: int) -> "CoarseProxy":
        import fast_simplification

        V = np.ascontiguousarray(V, dtype=np.float64)
        F = np.ascontiguousarray(F, dtype=np.int64)
        Vc, Fc = fast_simplification.simplify(V, F, target_reduction=1.0 - int(faces) / len(F))
        Vc, Fc = np.ascontiguousarray(Vc, dtype=np.float64), np.ascontiguousarray(Fc, dtype=np.int64)
        return cls(V=V, F=F, Vc=Vc, Fc=Fc, embedding=SurfaceIndex(Vc, Fc).query(V))

    def landmarks(self, idx: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Full-template landmarks ``idx -> targets`` as coarse ones: ``(coarse vertex, its
        target, which input landmark)``.  Each landmark goes to its nearest coarse vertex (when
        two share one, the first wins) and its target is shifted by the vertex's offset from
        the landmark, so that the coarse vertex travels as the landmark would."""
        from scipy.spatial import cKDTree

        idx = np.asarray(idx, dtype=np.int64)
        _, lc = cKDTree(self.Vc).query(self.V[idx])
        lc_u, first = np.unique(lc, return_index=True)
        t = np.asarray(targets, dtype=np.float64)[first] + (self.Vc[lc_u] - self.V[idx[first]])
        return lc_u.astype(np.int64), t, first

    def to_full(self, Pc: np.ndarray) -> np.ndarray:
        """Full-resolution positions for the coarse pose ``Pc``: every vertex moves with the
        barycentric blend of its coarse face's displacement."""
        e = self.embedding
        disp = (np.asarray(Pc) - self.Vc)[self.Fc[e.faces]]
        return self.V + (disp * e.barycentric[:, :, None]).sum(axis=1)

    def values_to_full(self, vc: np.ndarray) -> np.ndarray:
        """A per-coarse-vertex scalar field interpolated onto the full vertices."""
        e = self.embedding
        return (np.asarray(vc)[self.Fc[e.faces]] * e.barycentric).sum(axis=1)

    def values_to_coarse(self, v: np.ndarray) -> np.ndarray:
        """A per-full-vertex field sampled at the coarse vertices (nearest full vertex)."""
        from scipy.spatial import cKDTree

        return np.asarray(v)[cKDTree(self.V).query(self.Vc)[1]]
