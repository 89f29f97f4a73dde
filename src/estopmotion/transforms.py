"""Rigid and similarity transforms: the one place every stage gets them from.

Foundation layer (imports nothing but numpy/scipy and :mod:`estopmotion.errors`).  A transform
is a 4x4 homogeneous matrix ``T`` acting on row-vector points as ``V @ T[:3, :3].T + T[:3, 3]``
(:func:`apply_transform`); a similarity has ``T[:3, :3] = s R`` with ``R`` a proper rotation.

- :func:`similarity_transform`: least-squares similarity (or rigid motion) between point pairs,
  Umeyama (1991) -- thesis Algorithm 2's "Procrustes analysis", the pipeline's pose alignment.
- :func:`similarity_fit` / :func:`decompose_similarity`: the same as ``(s, R, t)``.
- :class:`LandmarkFrame` / :func:`landmark_frame`: landmark targets brought into the template's
  frame (virtual clay deforms there) and poses mapped back into the scan's coordinates.
- :func:`screw_motion`: a rigid motion taken a fraction of the way along its screw axis.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import LandmarkError


def apply_transform(T: np.ndarray, V: np.ndarray) -> np.ndarray:
    """``V`` (n, 3) mapped by the 4x4 affine ``T``."""
    return np.asarray(V) @ T[:3, :3].T + T[:3, 3]


def invert_transform(T: np.ndarray) -> np.ndarray:
    """The inverse 4x4 of an invertible affine ``T`` (``apply_transform(invert_transform(T), ...)``)."""
    return np.linalg.inv(T)


def similarity_transform(P: np.ndarray, Q: np.ndarray, *, scale: bool = True,
                         weights: np.ndarray | None = None) -> np.ndarray:
    """4x4 similarity ``T`` minimising ``sum w_k |s R p_k + t - q_k|^2`` (Umeyama 1991).

    ``P``, ``Q``: ``(k, 3)`` corresponding points, ``k >= 3`` and not collinear (in the units of
    the files they come from).  The rotation is proper (det +1): a reflection is never
    returned.  ``scale=False`` gives the rigid motion (Kabsch).  ``weights`` (k,) >= 0, default
    uniform.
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


def nearest_rotations(M: np.ndarray) -> np.ndarray:
    """The proper rotations nearest to a stack of 3x3 matrices ``M`` ``(..., 3, 3)`` (Frobenius norm).

    Per matrix ``M = U S V^T``: ``R = U diag(1, 1, det(U V^T)) V^T`` (Kabsch 1976), the rotation
    of the polar decomposition with a reflection flipped out.  For the best rotation taking points
    ``p`` to ``q`` pass the cross-covariance ``sum q p^T``.
    """
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def decompose_similarity(T: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """``(s, R, t)`` of a similarity ``T = [s R | t]`` (``s > 0``, ``R`` proper)."""
    M = np.asarray(T, dtype=np.float64)[:3, :3]
    s = float(np.cbrt(np.linalg.det(M)))
    return s, M / s, np.array(T[:3, 3], dtype=np.float64)


def similarity_fit(A: np.ndarray, B: np.ndarray, scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares ``s, R, t`` with ``s R A_i + t ~ B_i`` (Umeyama 1991; ``scale=False``: rigid)."""
    return decompose_similarity(similarity_transform(A, B, scale=scale))


@dataclass(frozen=True)
class LandmarkFrame:
    """The landmark similarity between a template and a scan, and the targets in the template's frame.

    ``T`` maps template coordinates onto the scan (least squares over the landmark pairs);
    ``targets`` are the scan's landmark points mapped back by ``T^-1``, i.e. where the template's
    landmark vertices must go for the template to match the scan up to a similarity.  Virtual
    clay deforms in the template's frame (its stiffness and volume are the template's);
    :meth:`to_target` brings a deformed pose into the scan's coordinates and units.
    """

    T: np.ndarray  # (4, 4) template -> scan
    targets: np.ndarray  # (k, 3) landmark targets in the template's frame

    def to_target(self, V: np.ndarray) -> np.ndarray:
        return apply_transform(self.T, V)

    def to_source(self, V: np.ndarray) -> np.ndarray:
        return apply_transform(invert_transform(self.T), V)


def landmark_frame(source_points: np.ndarray, target_points: np.ndarray, *, scale: bool = True) -> LandmarkFrame:
    """:class:`LandmarkFrame` from the template's landmark vertices and their scan points."""
    T = similarity_transform(source_points, target_points, scale=scale)
    return LandmarkFrame(T=T, targets=apply_transform(invert_transform(T), target_points))


def cross_matrix(w: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` cross-product matrices ``[w]x`` of ``(..., 3)`` vectors: ``[w]x v = w x v``."""
    w = np.asarray(w, dtype=np.float64)
    z = np.zeros(w.shape[:-1])
    return np.stack([np.stack([z, -w[..., 2], w[..., 1]], -1), np.stack([w[..., 2], z, -w[..., 0]], -1),
                     np.stack([-w[..., 1], w[..., 0], z], -1)], -2)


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
