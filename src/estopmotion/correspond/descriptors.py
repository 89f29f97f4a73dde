"""Intrinsic point descriptors and salient points for automatic landmark pairs.

* Laplace-Beltrami eigenpairs of the robust (intrinsic Delaunay) Laplacian (Sharp & Crane
  2020, ``robust_laplacian``) with its lumped mass matrix, after scaling the mesh to unit area
  so that the eigenvalues (and everything built on them) do not depend on the scan's units.
* Wave-kernel signature (Aubry, Schlickewei & Cremers 2011, eq. 9-10):
  ``WKS(x, e) = sum_k phi_k(x)^2 exp(-(e - log lambda_k)^2 / 2 s^2) / sum_k exp(...)`` at
  ``WKS_ENERGIES`` log-energies spread over ``[log lambda_1, log lambda_K]``, ``s = 7 * step``
  as in the paper; heat-kernel signature (Sun, Ovsjanikov & Guibas 2009)
  ``HKS(x, t) = sum_k exp(-lambda_k t) phi_k(x)^2`` normalised by the heat trace, at
  ``HKS_TIMES`` log-spaced times in ``[4 ln 10 / lambda_K, 4 ln 10 / lambda_1]`` (their
  choice).  Both are invariant to bending and, after the area scaling, to scale.
* Salient points: *extremities* -- local maxima of the average geodesic distance (Zhang et
  al. 2005; as :mod:`estopmotion.analysis.salient`, here by the heat method) -- and local
  maxima of the HKS at a middle time (Sun et al.'s feature points: protrusions and curvature
  extrema), merged by non-maximum suppression within ``nms`` (fraction of the bbox diagonal).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dense import GeodesicSolver, laplacian_eigenpairs
from ..errors import MeshError
from ..geometry import bounding_box_diagonal, vertex_adjacency
from ..landmarks import farthest_point_sample, suppress_nearby

EIGENPAIRS = 60  # Laplacian eigenpairs (recommended 50-100 for 5k-50k vertices)
WKS_ENERGIES = 24
HKS_TIMES = 8
AGD_SOURCES = 32


@dataclass
class ShapeInfo:
    """What the matcher needs of one mesh: descriptors, geodesics, salient points."""

    V: np.ndarray
    F: np.ndarray
    diag: float
    descriptor: np.ndarray  # (n, d), rows unit length
    hks_mid: np.ndarray  # (n,)
    agd: np.ndarray  # (n,), over its minimum
    geo: GeodesicSolver
    salient: np.ndarray  # (m,) vertex ids
    phi: np.ndarray  # (n, k) Laplacian eigenvectors (k >= EIGENPAIRS; more when a functional map needs them)


def eigenpairs(V: np.ndarray, F: np.ndarray, k: int = EIGENPAIRS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(lambda (k,), phi (n, k), mass (n,))`` of the unit-area mesh, constant mode dropped
    (:func:`estopmotion.dense.laplacian_eigenpairs`)."""
    return laplacian_eigenpairs(V, F, k)


def wave_kernel(lam: np.ndarray, phi: np.ndarray, n_e: int = WKS_ENERGIES) -> np.ndarray:
    """``(n, n_e)`` wave-kernel signature (see the module docstring)."""
    loglam = np.log(lam)
    e = np.linspace(loglam[0], loglam[-1] / 1.02, n_e)
    s = 7.0 * (e[1] - e[0])
    G = np.exp(-((e[:, None] - loglam[None, :]) ** 2) / (2 * s * s))  # (n_e, k)
    return (phi ** 2) @ G.T / G.sum(axis=1)[None, :]


def heat_kernel(lam: np.ndarray, phi: np.ndarray, n_t: int = HKS_TIMES) -> np.ndarray:
    """``(n, n_t)`` heat-kernel signature normalised by the heat trace (see the module docstring)."""
    t = np.geomspace(4 * np.log(10) / lam[-1], 4 * np.log(10) / lam[0], n_t)
    H = np.exp(-np.outer(t, lam))  # (n_t, k)
    return (phi ** 2) @ H.T / H.sum(axis=1)[None, :]


def _local_maxima(values: np.ndarray, V: np.ndarray, F: np.ndarray, radius: float) -> np.ndarray:
    """Vertices whose value is the largest within ``radius`` (Euclidean), largest first."""
    from scipy.spatial import cKDTree

    A = vertex_adjacency(F, len(V))
    nb_max = np.maximum.reduceat(values[A.indices], A.indptr[:-1]) if A.nnz else values
    cand = np.flatnonzero(values >= nb_max)  # one-ring maxima first (cheap), then the ball test
    if len(cand) == 0:
        return cand
    balls = cKDTree(V).query_ball_point(V[cand], radius)
    keep = np.array([values[i] >= values[np.asarray(b)].max() for i, b in zip(cand, balls)], dtype=bool)
    cand = cand[keep]
    return cand[np.argsort(-values[cand], kind="stable")]


def shape_info(V: np.ndarray, F: np.ndarray, *, nms_radius: float = 0.06, max_salient: int = 40,
               what: str = "mesh", eigenpairs_k: int = EIGENPAIRS) -> ShapeInfo:
    """Descriptors, geodesic solver and salient points of one mesh (see the module docstring).

    ``nms_radius``: suppression radius as a fraction of the bbox diagonal (0.06: one point per
    feature of a character; recommended 0.04-0.1).  ``max_salient``: at most this many points.
    ``eigenpairs_k``: eigenpairs to compute (the descriptors use the first ``EIGENPAIRS``; a
    functional map refinement uses them all).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if len(V) < 50:
        raise MeshError(f"{what}: {len(V)} vertices, too few to detect salient points (remesh it first)")
    diag = bounding_box_diagonal(V)
    try:
        lam, phi, _ = eigenpairs(V, F, max(EIGENPAIRS, eigenpairs_k))
        geo = GeodesicSolver(V, F)
    except (RuntimeError, ValueError, ArithmeticError) as exc:  # ARPACK / geometry-central on a broken mesh
        raise MeshError(f"{what}: no Laplacian spectrum or geodesics ({type(exc).__name__}: {exc}); clean the "
                        "mesh first (estopmotion clean)") from None
    wks = wave_kernel(lam[:EIGENPAIRS], phi[:, :EIGENPAIRS])
    hks = heat_kernel(lam[:EIGENPAIRS], phi[:, :EIGENPAIRS])
    # per-dimension log scale, then unit rows: the descriptor compares shapes of signatures
    desc = np.concatenate([np.log(wks + 1e-12), np.log(hks + 1e-12)], axis=1)
    desc = (desc - desc.mean(0)) / np.maximum(desc.std(0), 1e-12)
    desc /= np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)
    src = farthest_point_sample(V, min(AGD_SOURCES, len(V)))
    agd = geo.distances(src).mean(axis=0)
    agd = agd / max(float(agd.min()), 1e-12)
    R = nms_radius * diag
    hmid = hks[:, HKS_TIMES // 2]
    ext = _local_maxima(agd, V, F, R)
    feat = _local_maxima(hmid, V, F, R)
    kept = suppress_nearby(V, ext, R)
    kept = suppress_nearby(V, feat, R, kept)[:max_salient]
    return ShapeInfo(V, F, diag, desc, hmid, agd, geo, np.asarray(kept, dtype=np.int64), phi)
