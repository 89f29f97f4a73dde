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
    def of(cls, V: np.ndarray, F: np.ndarray, faces: int, method: str = "fast") -> "CoarseProxy":
        """Decimate to about ``faces`` faces: ``method="fast"`` (fast-simplification's quadric
        decimation, what NRICP uses) or ``"manifold"`` (MeshLab's quadric edge collapse with
        topology, normals and triangle quality preserved: slower, but the copy of a closed
        template stays a closed 2-manifold, which the virtual clay's volume needs;
        fast-simplification left 3 edges with 4 faces on Sumner's cat at 4000 faces)."""
        V = np.ascontiguousarray(V, dtype=np.float64)
        F = np.ascontiguousarray(F, dtype=np.int64)
        if method == "manifold":
            import pymeshlab

            ms = pymeshlab.MeshSet()
            ms.add_mesh(pymeshlab.Mesh(V, F))
            ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(faces), qualitythr=0.5, preservetopology=True,
                                                        preservenormal=True, optimalplacement=True, planarquadric=True)
            Vc, Fc = ms.current_mesh().vertex_matrix(), ms.current_mesh().face_matrix()
        elif method == "fast":
            import fast_simplification

            Vc, Fc = fast_simplification.simplify(V, F, target_reduction=1.0 - int(faces) / len(F))
        else:
            raise ValueError(f"unknown decimation method {method!r} (use fast or manifold)")
        Vc, Fc = np.ascontiguousarray(Vc, dtype=np.float64), np.ascontiguousarray(Fc, dtype=np.int64)
        embedding = SurfaceIndex(Vc, Fc).query(V)
        if method == "manifold":
            embedding = _same_side(V, F, Vc, Fc, embedding)
        return cls(V=V, F=F, Vc=Vc, Fc=Fc, embedding=embedding)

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

    def to_full(self, Pc: np.ndarray, turn: bool = False) -> np.ndarray:
        """Full-resolution positions for the coarse pose ``Pc``: every vertex moves with the
        barycentric blend of its coarse face's displacement.

        ``turn``: the vertex's offset from its closest coarse point turns with the coarse
        face instead (the offset kept in the face's frame: first edge, normal and their
        cross product, as deformation transfer's per-triangle frames; Sumner & Popovic 2004):
        exact for a face that moves rigidly, where a displacement alone leaves the offset
        pointing the old way (a leg of the cat turned by 90 degrees folded the full mesh
        where its detail stands off the copy's surface)."""
        e = self.embedding
        Pc = np.asarray(Pc, dtype=np.float64)
        if not turn:
            disp = (Pc - self.Vc)[self.Fc[e.faces]]
            return self.V + (disp * e.barycentric[:, :, None]).sum(axis=1)
        local = np.einsum("nij,nj->ni", _face_frames(self.Vc, self.Fc[e.faces]), self.V - e.points)
        on = (Pc[self.Fc[e.faces]] * e.barycentric[:, :, None]).sum(axis=1)
        return on + np.einsum("nji,nj->ni", _face_frames(Pc, self.Fc[e.faces]), local)

    def values_to_full(self, vc: np.ndarray) -> np.ndarray:
        """A per-coarse-vertex scalar field interpolated onto the full vertices."""
        e = self.embedding
        return (np.asarray(vc)[self.Fc[e.faces]] * e.barycentric).sum(axis=1)

    def values_to_coarse(self, v: np.ndarray) -> np.ndarray:
        """A per-full-vertex field sampled at the coarse vertices (nearest full vertex)."""
        from scipy.spatial import cKDTree

        return np.asarray(v)[cKDTree(self.V).query(self.Vc)[1]]


def _face_frames(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Orthonormal frames ``(m, 3, 3)`` of the faces ``F``, one per row: the first edge's
    direction, the unit normal cross it, the unit normal."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1 = b - a
    n = np.cross(e1, c - a)
    e1 = e1 / np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-300)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return np.stack([e1, np.cross(n, e1), n], axis=1)


def _same_side(V: np.ndarray, F: np.ndarray, Vc: np.ndarray, Fc: np.ndarray, emb: ClosestPoints,
               min_dot: float = 0.0, directions: int = 32) -> ClosestPoints:
    """``emb`` with every full vertex whose closest coarse face faces the other way (normals'
    dot below ``min_dot``) moved onto the closest coarse face that faces its way.

    Where two sheets of the surface touch (the lying cat's paws under its chest) the copy's
    closest face may belong to the other sheet, and the vertex would then follow that sheet
    (folds in the carried-back pose).  The vertices are binned by normal direction
    (``directions`` Fibonacci directions) and each bin queries only the coarse faces within
    about 66 degrees of its direction (an AABB of a few thousand faces per bin: milliseconds)."""
    from .geometry import face_normals, vertex_normals

    n = vertex_normals(V, F)
    nc = face_normals(Vc, Fc)
    bad = np.flatnonzero(np.einsum("ij,ij->i", n, nc[emb.faces]) < min_dot)
    if len(bad) == 0:
        return emb
    k = np.arange(directions) + 0.5
    z = 1.0 - 2.0 * k / directions
    phi = np.pi * (1.0 + 5.0 ** 0.5) * k
    D = np.stack([np.sqrt(1.0 - z * z) * np.cos(phi), np.sqrt(1.0 - z * z) * np.sin(phi), z], axis=1)
    which = np.argmax(n[bad] @ D.T, axis=1)
    points, faces = emb.points.copy(), emb.faces.copy()
    dist, bary = emb.distances.copy(), emb.barycentric.copy()
    for d in np.unique(which):
        sub = np.flatnonzero(nc @ D[d] > 0.4)
        if len(sub) == 0:
            continue
        idx = bad[which == d]
        q = SurfaceIndex(Vc, Fc[sub]).query(V[idx])
        points[idx], faces[idx], dist[idx], bary[idx] = q.points, sub[q.faces], q.distances, q.barycentric
    return ClosestPoints(points=points, faces=faces, distances=dist, barycentric=bary)
