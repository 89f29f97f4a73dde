"""Final relaxation of folded neighbourhoods toward the template's local shape (issue 12).

Where the flips come from (measured on Hellidropter1 -> 2, docs/benchmarks.md, parts section):
they appear only at the last two stiffness levels (1.2 and 0.4), on the squashed body (22-47 %
of the height, 0.05-0.3 of the box away from the nearest landmark, not on the blades), in faces
compressed to 2-20 % of their area: the body is shorter on the scan, several template vertices
take closest points on the same strip of it, and once the stiffness is low nothing stops one
of them from passing its neighbour.

Not the cause (same measurements): correspondences crossing the template
(``reject_crossing=True`` changes nothing), the reverse term (flips stay without it), landmarks
pulling across a blade.  The five vertices of the three flipped faces of the rigid run take
closest points on only four scan faces: the pile-up.  Stopping the schedule at stiffness 1.2
leaves one flip but costs surface Hausdorff (0.0468 -> 0.0527).

The fix (``NricpOptions.unfold``), after the registration, in the scan's units: every connected
region of flipped faces (:func:`estopmotion.metrics.flipped_faces`), grown by ``rings`` vertex
rings, is relaxed tangentially on the scan (each step: half-way to the neighbours' mean, then
onto the closest scan point), growing by a ring while folds remain.  Its vertices stay on the
scan, so the surface fit is kept; the vertices outside are bit-identical.  Landmarks are
pinned first, and freed (from the registration again) only when no fold opens around them.
Without a scan (``target=None``) a region is instead re-solved with its outside ring fixed so
that its edges match the template's edges turned and scaled by the region's best similarity
(Umeyama) onto that ring:

    min_x  sum_{(i,j) in region} | (x_i - x_j) - s R (v_i - v_j) |^2,   x fixed outside,

a sparse Poisson (graph Laplacian) system, closed form, which reproduces the template's local
shape exactly when the ring allows it (it leaves the scan, hence not used with one: measured,
it doubled the vertex Hausdorff on Hellidropter).  A result with no fewer flipped faces than
the registration is discarded (the registration comes back unchanged), as is a mesh without
flips.  We chose a local fix over a fold energy inside NRICP because the flips appear only
where the last levels' correspondences pile up; it touches nothing else.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from ..geometry import unique_edges, vertex_adjacency, vertex_normals
from ..metrics import flipped_faces
from ..transforms import similarity_transform


def grow_rings(mask: np.ndarray, A: sp.csr_matrix, rings: int) -> np.ndarray:
    """``mask`` grown by ``rings`` rings of the adjacency ``A``."""
    for _ in range(rings):
        mask = mask | (A @ mask.astype(np.float64) > 0)
    return mask


def relax_region(V0: np.ndarray, V: np.ndarray, E: np.ndarray, free: np.ndarray, A: sp.csr_matrix,
                  goal: np.ndarray | None = None, mu: float = 0.0) -> np.ndarray:
    """Positions of the ``free`` vertices (bool mask, one connected region) solving the Poisson
    system above with every other vertex fixed at ``V``, plus ``mu |x_i - goal_i|^2`` per free
    vertex when ``goal`` ``(n, 3)`` is given (the pull back onto the scan); returns a copy of ``V``."""
    ring = grow_rings(free, A, 1) & ~free
    idx = np.flatnonzero(free)
    fit = np.flatnonzero(ring) if ring.sum() >= 3 else np.flatnonzero(free | ring)
    T = similarity_transform(V0[fit], V[fit], scale=True)
    M = T[:3, :3]
    # edges with at least one free end
    e = E[free[E[:, 0]] | free[E[:, 1]]]
    n = len(V)
    d = (V0[e[:, 0]] - V0[e[:, 1]]) @ M.T  # target edge vectors (k, 3)
    k = len(e)
    G = sp.coo_matrix((np.r_[np.ones(k), -np.ones(k)], (np.r_[np.arange(k), np.arange(k)], np.r_[e[:, 0], e[:, 1]])),
                      shape=(k, n)).tocsc()
    Gf, Gx = G[:, idx], G[:, np.flatnonzero(~free)]
    rhs = d - Gx @ V[~free]
    L = (Gf.T @ Gf).tocsc()
    b = np.asarray(Gf.T @ rhs)
    if goal is not None and mu > 0:
        L = (L + mu * sp.identity(len(idx), format="csc")).tocsc()
        b = b + mu * goal[idx]
    out = V.copy()
    out[idx] = spla.splu(L).solve(b)
    return out


def _smooth_on_scan(V0, V, F, A, free, index, iters: int) -> np.ndarray:
    """Tangential relaxation of the ``free`` vertices on the scan: each step moves them half-way
    to their neighbours' mean, then onto their closest scan points; stops at the first step
    without flipped faces (returns the last positions)."""
    deg = np.asarray(A.sum(axis=1)).ravel()
    idx = np.flatnonzero(free)
    out = V.copy()
    for _ in range(int(iters)):
        mean = (A[idx] @ out) / np.maximum(deg[idx], 1)[:, None]
        out[idx] = index.query(0.5 * (out[idx] + mean)).points
        if not flipped_faces(V0, out, F).any():
            break
    return out


def relax_components(V0: np.ndarray, V: np.ndarray, E: np.ndarray, region: np.ndarray,
                     A: sp.csr_matrix) -> tuple[np.ndarray, int]:
    """Every connected piece of the ``region`` (bool mask over the vertices) re-solved by
    :func:`relax_region`, one after the other, the rest of the mesh fixed; a piece that would be
    the whole mesh is skipped (nothing fixed would hold it).  Returns the new positions (a copy
    when anything was solved) and how many pieces were solved."""
    n = len(V)
    nc, lab = connected_components(A[region][:, region], directed=False)
    ids = np.flatnonzero(region)
    out, solved = V, 0
    for c in range(nc):
        free = np.zeros(n, dtype=bool)
        free[ids[lab == c]] = True
        if not free.all():  # something fixed must hold the region
            out = relax_region(V0, out, E, free, A)
            solved += 1
    return out, solved


def unfold(V0: np.ndarray, V: np.ndarray, F: np.ndarray, *, rings: int = 1, rounds: int = 4,
           target: tuple[np.ndarray, np.ndarray] | None = None, iters: int = 20,
           fixed: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Open the folds of the registered template ``V`` (template ``V0``, faces ``F``).

    ``V0``, ``V`` ``(n, 3)``, ``F`` ``(m, 3)``.  ``rings``: how far around the flipped faces the
    first pass reaches (recommended 1 without a scan, 0 with one: :func:`estopmotion.register.register`); ``rounds``: how often a region still flipped is grown by
    one ring and treated again (recommended 4).  With ``target`` ``(Vt, Ft)`` (the scan, same
    units as ``V``) a region is relaxed tangentially on the scan (:func:`_smooth_on_scan`,
    ``iters`` steps, recommended 10 (20 slid vertices farther from the scan vertices they covered): its vertices stay on the scan, so the fit is kept);
    without it, by the Poisson solve toward the template's shape (module docstring).
    ``fixed``: vertex ids (the landmarks) kept in place unless a fold cannot be opened around
    them.  When the folds are not fewer afterwards, ``V`` comes back unchanged.  Returns the new positions and
    ``{"flipped_before", "flipped_after", "moved_vertices", "poisson_regions", "landmarks_moved"}``.  Without
    flipped faces ``V`` comes back unchanged (the same array).
    """
    V0 = np.asarray(V0, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    flip = flipped_faces(V0, V, F)
    info = {"flipped_before": int(flip.sum()), "flipped_after": int(flip.sum()), "moved_vertices": 0,
            "poisson_regions": 0, "landmarks_moved": 0}
    if not flip.any():
        return V, info
    n = len(V)
    A = vertex_adjacency(F, n)
    E = unique_edges(F)
    out = V.copy()
    moved = np.zeros(n, dtype=bool)
    index = None
    if target is not None:
        from ..closest import SurfaceIndex

        index = SurfaceIndex(np.asarray(target[0], dtype=np.float64), np.asarray(target[1], dtype=np.int64))
    pinned = np.zeros(n, dtype=bool)
    if fixed is not None:
        pinned[np.asarray(fixed, dtype=np.int64)] = True
    # with the scan: relax on it, landmarks pinned, then (a landmark inside the fold) free, again
    # from the registration (the pinned pass' grown regions would only smear it);
    # the Poisson solve leaves the scan, so it is only used without one
    flip0 = flip
    for pin in ((True, False) if pinned.any() else (False,)):
        out, flip, moved = V.copy(), flip0, np.zeros(n, dtype=bool)  # each pass from the registration
        for r in range(int(rounds)):
            seed = np.zeros(n, dtype=bool)
            seed[F[flip].ravel()] = True
            region = grow_rings(seed, A, int(rings) + r) & ~(pinned & pin)
            moved |= region
            if index is not None:
                out = _smooth_on_scan(V0, out, F, A, region, index, iters)
            else:
                out, solved = relax_components(V0, out, E, region, A)
                info["poisson_regions"] += solved
            flip = flipped_faces(V0, out, F)
            if not flip.any():
                break
        if not flip.any():
            break
    if int(flip.sum()) >= info["flipped_before"]:  # no better: keep the registration as it was
        return V, {**info, "moved_vertices": 0}
    info.update(flipped_after=int(flip.sum()), moved_vertices=int(moved.sum()),
                landmarks_moved=int((moved & pinned).sum()))
    return out, info
