"""Initial alignment: similarity Procrustes from landmarks (Umeyama 1991), rigid ICP refinement.

Thesis Algorithm 2 starts with "Align M_S and M_T globally using a Procrustes analysis".  The
similarity (rotation, uniform scale, translation) is computed in closed form from the landmark
pairs, so any rotation or offset between the scans is removed before NRICP starts.
"""
from __future__ import annotations

import numpy as np

from ..closest import SurfaceIndex
from ..geometry import vertex_normals
from ..transforms import apply_transform, screw_motion, similarity_transform

__all__ = ["rigid_icp", "similarity_transform", "apply_transform", "screw_motion"]  # the last three re-exported from transforms


def rigid_icp(V: np.ndarray, F: np.ndarray, target: SurfaceIndex, target_normals: np.ndarray,
              src_idx: np.ndarray | None = None, tgt_points: np.ndarray | None = None, *,
              iterations: int = 20, scale: bool = True, landmark_share: float = 0.1,
              normal_threshold_deg: float = 90.0, trim: float = 0.9, tol: float = 1e-6) -> np.ndarray:
    """Refine an alignment by similarity ICP against the target surface (Besl & McKay 1992).

    Point-to-point ICP with closest points on the surface; correspondences whose normals
    disagree by more than ``normal_threshold_deg`` or that are among the farthest
    ``1 - trim`` are dropped; the landmark pairs stay in, together weighing ``landmark_share``
    of the surface correspondences, so that a symmetric shape cannot flip.  Returns the
    4x4 similarity to apply on top of ``V``.
    """
    V = np.asarray(V, dtype=np.float64)
    T = np.eye(4)
    cos_t = np.cos(np.deg2rad(normal_threshold_deg))
    prev = np.inf
    for _ in range(iterations):
        P = apply_transform(T, V)
        cp = target.query(P)
        nt = (target_normals[target.F[cp.faces]] * cp.barycentric[:, :, None]).sum(axis=1)
        ok = np.einsum("ij,ij->i", vertex_normals(P, F), nt) >= cos_t * np.linalg.norm(nt, axis=1)
        if ok.sum() >= 3:
            cut = np.quantile(cp.distances[ok], trim)
            ok &= cp.distances <= cut
        if ok.sum() < 3:
            break
        src, dst = [V[ok]], [cp.points[ok]]
        w = [np.ones(int(ok.sum()))]
        if src_idx is not None and len(src_idx):
            src.append(V[src_idx])
            dst.append(tgt_points)
            w.append(np.full(len(src_idx), landmark_share * ok.sum() / len(src_idx)))
        T_new = similarity_transform(np.concatenate(src), np.concatenate(dst), scale=scale,
                                     weights=np.concatenate(w))
        err = float(np.mean(cp.distances[ok] ** 2))
        T = T_new
        if abs(prev - err) <= tol * max(err, 1e-30):
            break
        prev = err
    return T
