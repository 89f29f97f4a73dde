"""NRICP term from dense correspondences (thesis Enhancement 3; ``NricpOptions.dense_weight``).

``dense_weight * sum_i c_i |[v_i, 1] X_i - u_i|^2`` with ``u_i`` the match of template vertex
``i`` on the target and ``c_i`` its confidence (:func:`estopmotion.dense.dense_correspondence`,
by default the geodesic-coordinate map of the run's landmark pairs refined by ZoomOut,
computed once per NRICP run from the rest template).  Unlike the closest-point data term (5.2), the pull
does not depend on where the template currently is, so it keeps a part from locking onto the
wrong neighbour (a leg onto the next leg) while the stiffness is high.  The weight fades with
the stiffness, ``alpha / alpha_0`` of the schedule, so that the last, soft levels follow the
exact closest points rather than the approximate matches (measured: docs/benchmarks.md,
"Dense correspondences as an NRICP term").
"""
from __future__ import annotations

import numpy as np

from ..dense import DenseCorrespondence, dense_correspondence
from .nricp import TermState, _Term

_CACHE: list = []  # (source rows, target surface, landmark arrays, result) of the last run


def correspondences(V0: np.ndarray, F: np.ndarray, Vt: np.ndarray, Ft: np.ndarray, src_idx: np.ndarray,
                    tgt_points: np.ndarray) -> DenseCorrespondence:
    """Dense matches of the rest template ``(V0, F)`` on ``(Vt, Ft)`` (unit box), see :mod:`estopmotion.dense`."""
    return dense_correspondence(V0, F, Vt, Ft, src_idx, tgt_points)


def _matches(state: TermState) -> DenseCorrespondence | None:
    """The run's dense matches, computed on its first iteration and kept for the others."""
    if state.landmarks is None or len(state.landmarks[0]) < 3:
        return None
    src, tgt = state.landmarks
    if _CACHE and _CACHE[0][0] is state.Dh and _CACHE[0][1] is state.target and _CACHE[0][2] is src:
        return _CACHE[0][3]
    dc = correspondences(state.Dh[:, :3], state.F, state.target.V, state.target.F, src, tgt)
    _CACHE[:] = [(state.Dh, state.target, src, dc)]
    return dc


def dense_term(state: TermState) -> _Term | None:
    """The dense-correspondence term for one inner iteration (None without 3 landmark pairs)."""
    dc = _matches(state)
    if dc is None:
        return None
    a0 = float(state.options.stiffness[0])
    w = state.options.dense_weight * min(1.0, state.alpha / a0) * dc.confidence
    U = dc.points

    def energy(X, P):
        return float((w * ((P - U) ** 2).sum(axis=1)).sum())

    rhs = w[:, None, None] * state.Dh[:, :, None] * U[:, None, :]
    return _Term("dense", state.pat.block, w[:, None] * state.outer, None, rhs, energy)
