"""Initial alignment: similarity Procrustes from landmarks (Umeyama 1991), rigid ICP refinement.

Thesis Algorithm 2 starts with "Align M_S and M_T globally using a Procrustes analysis".  The
similarity (rotation, uniform scale, translation) is computed in closed form from the landmark
pairs, so any rotation or offset between the scans is removed before NRICP starts.
"""
from __future__ import annotations

import numpy as np

from ..closest import SurfaceIndex
from ..errors import LandmarkError
from ..geometry import vertex_normals


def similarity_transform(P: np.ndarray, Q: np.ndarray, *, scale: bool = True,
                         weights: np.ndarray | None = None) -> np.ndarray:
    """4x4 similarity ``T`` minimising ``sum w_k |s R p_k + t - q_k|^2`` (Umeyama 1991).

    ``P``, ``Q``: ``(k, 3)`` corresponding points, ``k >= 3`` and not collinear.  The rotation is
    proper (det +1): a reflection is never returned.  ``scale=False`` gives the rigid motion.
    """
    P = np.asarray(P, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.float64)
    w = np.ones(len(P)) if weights is None else np.asarray(weights, dtype=np.float64)
    if len(P) < 3 or w.sum() <= 0:
        raise LandmarkError(f"{len(P)} point pairs cannot fix a similarity (need 3 or more)")
    w = w / w.sum()
    mp, mq = w @ P, w @ Q
    Pc, Qc = P - mp, Q - mq
    S = (Qc * w[:, None]).T @ Pc  # cross-covariance
    U, sig, Vt = np.linalg.svd(S)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    Dg = np.diag([1.0, 1.0, d])
    R = U @ Dg @ Vt
    var_p = float((w * (Pc ** 2).sum(axis=1)).sum())
    s = float((sig * np.diag(Dg)).sum() / var_p) if (scale and var_p > 0) else 1.0
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = mq - s * R @ mp
    return T


def screw_motion(T: np.ndarray):
    """``alpha -> 4x4``: the rigid motion ``T`` (rotation + translation) taken a fraction
    ``alpha`` of the way along its screw (Chasles): a rotation by ``alpha`` times the angle
    about the screw axis and ``alpha`` of the translation along it, i.e. the geodesic
    ``exp(alpha log T)`` of SE(3).  A turn about a pivot (the survey cylinder's 120 deg bend)
    follows the arc, where a straight blend of positions would cut the chord and crush the
    shape in between; ``alpha = 1`` gives ``T``.
    """
    from scipy.spatial.transform import Rotation

    R, t = T[:3, :3], T[:3, 3]
    rv = Rotation.from_matrix(R).as_rotvec()
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        def pure(alpha: float) -> np.ndarray:
            M = np.eye(4)
            M[:3, 3] = alpha * t
            return M
        return pure
    k = rv / angle
    t_par = (k @ t) * k
    # the point of the axis nearest the origin: (I - R) p = t - t_par, minimal-norm solution
    p = np.linalg.lstsq(np.eye(3) - R, t - t_par, rcond=None)[0]

    def at(alpha: float) -> np.ndarray:
        Ra = Rotation.from_rotvec(alpha * rv).as_matrix()
        M = np.eye(4)
        M[:3, :3] = Ra
        M[:3, 3] = p - Ra @ p + alpha * t_par
        return M

    return at


def apply_transform(T: np.ndarray, V: np.ndarray) -> np.ndarray:
    """``V`` (n, 3) mapped by the 4x4 affine ``T``."""
    return np.asarray(V) @ T[:3, :3].T + T[:3, 3]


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
