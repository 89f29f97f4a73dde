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

Where the relaxation leaves folds (the TOSCA quadrupeds, issue 12's sixth round: it opens none
on the cat's twisted tail, and on the horse only by leaving the scan), :func:`untangle` is
tried from the registration: each folded region plus two rings moves within the scan (two
tangent coordinates per vertex, then back onto the closest scan point) to minimise the
untangling energy of Garanzha, Kaporin, Kudryavtseva, Protais, Ray & Sokolov 2021
("Foldover-free maps in 50 lines of code", eq. 4), each face flattened to the scan's plane at
its centroid and compared with the template's triangle, the region's border fixed.  Its
vertices stay on the scan as the relaxation's do, but the energy turns a face over instead of
only averaging it with its neighbours.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from ..geometry import UnitBox, unique_edges, vertex_adjacency, vertex_normals
from ..metrics import collapsed_faces, flipped_faces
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


def _folds(V0, V, F):
    """``(V0, V, F)`` as float64 / int64 arrays, the flipped-face mask of ``V`` against ``V0`` and
    the info dict that :func:`unfold` and :func:`untangle` return, filled for "nothing moved"."""
    V0 = np.asarray(V0, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    flip = flipped_faces(V0, V, F)
    info = {"flipped_before": int(flip.sum()), "flipped_after": int(flip.sum()), "moved_vertices": 0,
            "poisson_regions": 0, "landmarks_moved": 0}
    return V0, V, F, flip, info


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
    V0, V, F, flip, info = _folds(V0, V, F)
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


# --- local tangential untangling on the scan (issue 12, sixth round) --------------------------


def _chi(D: np.ndarray, eps: float) -> np.ndarray:
    """Garanzha et al. 2021's regularised determinant ``(D + sqrt(eps^2 + D^2)) / 2`` (eq. 3)."""
    r = np.sqrt(eps * eps + D * D)
    # the same value written without the cancellation of D + r for D << 0 (it would round to 0)
    return np.where(D >= 0, 0.5 * (D + r), 0.5 * eps * eps / np.maximum(r - D, 1e-300))


def _untangle_energy(X: np.ndarray, F: np.ndarray, B: np.ndarray, Rinv: np.ndarray, w: np.ndarray,
                     eps: float, theta: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Garanzha et al. 2021's untangling energy of the faces ``F`` (eq. 4, "Foldover-free maps in
    50 lines of code"), each face flattened to its own plane:

        E = sum_f w_f [ (1 - theta) tr(J^T J) / chi(det J) + theta (det^2 J + 1) / chi(det J) ],
        J_f = (B_f [x_b - x_a, x_c - x_a]) R_f^{-1},

    ``B`` ``(m, 2, 3)`` the orthonormal basis of each face's plane (normal: the scan's, turned to
    the template's orientation), ``Rinv`` ``(m, 2, 2)`` the inverse of the template face's edges in
    its own plane (scaled to the region's area), ``w`` ``(m,)`` the template face areas.  ``det J``
    is positive for a face turned the template's way: chi keeps the energy finite on a fold, and
    for ``eps -> 0`` it is the barrier of a bijective map.  Returns ``E``, ``dE/dX`` ``(n, 3)``
    and ``det J`` ``(m,)``."""
    a, b, c = X[F[:, 0]], X[F[:, 1]], X[F[:, 2]]
    D = np.stack([np.einsum("fij,fj->fi", B, b - a), np.einsum("fij,fj->fi", B, c - a)], axis=2)  # (m, 2, 2)
    J = D @ Rinv
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    tr = (J * J).sum(axis=(1, 2))
    ch = _chi(det, eps)
    dch = 0.5 * (1.0 + det / np.sqrt(eps * eps + det * det))
    f = (1 - theta) * tr / ch + theta * (det * det + 1) / ch
    cof = np.stack([np.stack([J[:, 1, 1], -J[:, 1, 0]], 1), np.stack([-J[:, 0, 1], J[:, 0, 0]], 1)], 1)
    ddet = (-(1 - theta) * tr / ch ** 2 * dch + theta * (2 * det / ch - (det * det + 1) / ch ** 2 * dch))
    dJ = w[:, None, None] * ((1 - theta) * 2 * J / ch[:, None, None] + ddet[:, None, None] * cof)
    dD = dJ @ np.transpose(Rinv, (0, 2, 1))
    g1 = np.einsum("fij,fi->fj", B, dD[:, :, 0])  # dE/d(x_b - x_a)
    g2 = np.einsum("fij,fi->fj", B, dD[:, :, 1])
    G = np.zeros_like(X)
    np.add.at(G, F[:, 1], g1)
    np.add.at(G, F[:, 2], g2)
    np.add.at(G, F[:, 0], -g1 - g2)
    return float((w * f).sum()), G, det


def _plane_bases(N: np.ndarray) -> np.ndarray:
    """``(k, 2, 3)`` orthonormal bases of the planes with unit normals ``N`` ``(k, 3)``, each
    ``(t1, t2)`` with ``t1 x t2 = n`` (so a 2-d signed area is positive for a face turned along ``n``)."""
    ref = np.where(np.abs(N[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = np.cross(N, ref)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return np.stack([t1, np.cross(N, t1)], axis=1)


def _scan_normals(index, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest scan points of ``P`` and the unit normals of the scan faces holding them."""
    cp = index.query(P)
    Vt, Ft = index.V, index.F
    n = np.cross(Vt[Ft[cp.faces, 1]] - Vt[Ft[cp.faces, 0]], Vt[Ft[cp.faces, 2]] - Vt[Ft[cp.faces, 0]])
    return cp.points, n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def _face_planes(index, X: np.ndarray, faces: np.ndarray, sign: float) -> np.ndarray:
    """Bases of the planes the ``faces`` are flattened to: normal the mean of the scan's unit
    normals at the closest points of each face's three vertices, times ``sign``.

    The scan's normal is piecewise constant: the normal at a face's centroid jumps when the
    centroid crosses a scan edge, and on a thin tail or leg (a few scan faces around) a face's
    plane turns from one outer step to the next.  Of the 58 faces the centroid's plane left
    flipped on the ten TOSCA rows (issue 12, seventh round), 31 had a corner whose scan normal
    was more than 60 degrees from the centroid's (25 more than 90): they straddle a sharp turn
    of the scan.  The corners' mean moves less: 58 -> 44 faces left flipped on the same saved
    registrations (the scan's vertex normals interpolated at the corners instead rejected a
    horse row whole, surface Hausdorff +9.5 %).  Where the corners' normals cancel (a face
    across a thin part, their sum 0) the centroid's is used.  (One plane for the whole region,
    its mean normal, opened nothing more on the TOSCA cat and left more faces turned over: a
    2-ring region on the tail or a leg curves too much.)"""
    n = sum(_scan_normals(index, X[faces[:, k]])[1] for k in range(3))
    ln = np.linalg.norm(n, axis=1)
    # corners on walls whose normals cancel (a face across a thin part): the centroid's.  Only where
    # the sum vanishes: using the centroid's below |sum| 0.5 took the ten rows' flips 44 -> 52
    # (horse 12 FPS parts auto 4 -> 18, horse limbs parts auto 8 -> 2)
    weak = ln < 1e-6
    if weak.any():
        n[weak] = _scan_normals(index, X[faces[weak]].mean(axis=1))[1]
        ln[weak] = 1.0
    return _plane_bases(sign * n / ln[:, None])


def _fixed_face_planes(index, X: np.ndarray, faces: np.ndarray, sign: float, flipped: np.ndarray,
                       spread: int = 50) -> np.ndarray:
    """Bases of one fixed plane per face, taken once before a region is untangled: normal the
    sum of two unit normals, the registration's own (what its unfolded faces say) and the
    scan's corners' mean (:func:`_face_planes`, times ``sign``).

    The registration's normal of a face is the unit sum of its three vertex normals, each
    the sum of the unit normals of the faces around it that are not ``flipped`` (bool over
    ``faces``) and point along the scan (``sign`` times its normal at their centroid).  A
    vertex with no such face takes the sum of its neighbours' over the faces, ``spread`` times
    at most (a front from the region's unfolded faces inwards); a face still without one keeps
    the scan's corners' mean.  Issue 12, eighth round: the corners' mean alone jumps whenever
    a corner crosses a scan edge; fixing it (or the registration's normal alone) for a whole
    region left more faces flipped on the ten TOSCA rows (143 -> 68 and -> 54, against 44),
    the sum of the two -> 47, and opened other faces than the corners' mean: so
    :func:`untangle` tries it on a region the corners' mean leaves flipped (not instead)."""
    n = np.cross(X[faces[:, 1]] - X[faces[:, 0]], X[faces[:, 2]] - X[faces[:, 0]])
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    _, ns = _scan_normals(index, X[faces].mean(axis=1))
    src = ~flipped & ((n * ns).sum(axis=1) * sign > 0)
    nv = np.zeros((len(X), 3))
    for k in range(3):
        np.add.at(nv, faces[src, k], n[src])
    has = np.linalg.norm(nv, axis=1) > 1e-9
    for _ in range(int(spread)):
        if has[faces].all():
            break
        fh = has[faces].any(axis=1)
        fn, add = nv[faces].sum(axis=1), np.zeros_like(nv)
        for k in range(3):
            np.add.at(add, faces[fh, k], fn[fh])
        new = ~has & (np.linalg.norm(add, axis=1) > 1e-9)
        nv[new], has = add[new], has | new
    m = nv[faces].sum(axis=1)
    lm = np.linalg.norm(m, axis=1, keepdims=True)
    m = np.where(lm > 1e-9, m / np.maximum(lm, 1e-300), 0.0)
    B = _face_planes(index, X, faces, sign)
    m = m + np.cross(B[:, 0], B[:, 1])  # the corners' mean (unit, already times sign)
    lm = np.linalg.norm(m, axis=1)
    keep = lm > 1e-6
    out = B.copy()
    out[keep] = _plane_bases(m[keep] / lm[keep, None])
    return out


def untangle_region(V0: np.ndarray, V: np.ndarray, F: np.ndarray, free: np.ndarray, index, *,
                    outer: int = 30, theta: float = 0.3, step: float = 0.5, planes: str = "scan") -> np.ndarray:
    """Positions of the ``free`` vertices (bool mask) moved on the scan so that the faces around
    them turn the template's way; every other vertex stays fixed (the region's border).  Returns
    a copy of ``V``.

    Each outer step minimises :func:`_untangle_energy` of the faces touching a free vertex by
    L-BFGS-B over two tangent coordinates per free vertex (the plane of the scan at its closest
    point), each bounded by ``step`` times the mean template-scaled edge length (a larger move
    could cross a thin tube to its far side), then puts the free vertices back onto their closest
    scan points and updates ``eps`` as Garanzha et al. 2021 (algorithm 1) do.  ``theta``: the
    weight of the area term, recommended 0.3 (their 1/128 left 2 faces squashed below 5 % of
    their area on TOSCA cat0->cat2, 12 FPS, parts; 0.1 and 0.3 none, 0.3 the fewer flips).
    The face normals are the scan's, turned by one sign per region so that the region's faces
    agree with them on the whole (template and scan may be oriented oppositely).  ``planes``:
    ``"scan"`` (recommended) flattens each face to :func:`_face_planes` at every outer step,
    ``"fixed"`` to :func:`_fixed_face_planes` taken once at the start.  Stops once no face has
    ``det J <= 0`` for two steps.
    """
    if planes not in ("scan", "fixed"):
        raise ValueError(f"planes must be 'scan' or 'fixed', got {planes!r}")
    from scipy.optimize import minimize

    faces = F[free[F].any(axis=1)]
    idx = np.flatnonzero(free)
    out = V.copy()
    out[idx] = index.query(out[idx]).points
    # template triangles in their own planes, scaled to the region's current area
    e1, e2 = V0[faces[:, 1]] - V0[faces[:, 0]], V0[faces[:, 2]] - V0[faces[:, 0]]
    n0 = np.cross(e1, e2)
    a0 = 0.5 * np.linalg.norm(n0, axis=1)
    B0 = _plane_bases(n0 / np.maximum(2 * a0[:, None], 1e-300))
    cur = 0.5 * np.linalg.norm(np.cross(out[faces[:, 1]] - out[faces[:, 0]], out[faces[:, 2]] - out[faces[:, 0]]), axis=1)
    s = np.sqrt(max(cur.sum(), 1e-300) / max(a0.sum(), 1e-300))
    R = s * np.stack([np.einsum("fij,fj->fi", B0, e1), np.einsum("fij,fj->fi", B0, e2)], axis=2)
    Rinv = np.linalg.inv(R)
    w = a0 / a0.sum()
    h = step * s * float(np.mean(np.linalg.norm(e1, axis=1)))
    # one orientation sign per region: the scan's normals against the registration's unfolded faces
    _, nf = _scan_normals(index, out[faces].mean(axis=1))
    nc = np.cross(out[faces[:, 1]] - out[faces[:, 0]], out[faces[:, 2]] - out[faces[:, 0]])
    sign = 1.0 if (nc * nf).sum() >= 0 else -1.0
    if planes == "fixed":
        Bfix = _fixed_face_planes(index, out, faces, sign, flipped_faces(V0, out, F)[free[F].any(axis=1)])

        def face_planes(X):
            return Bfix
    else:
        def face_planes(X):
            return _face_planes(index, X, faces, sign)
    eps, good = 1.0, 0
    for it in range(int(outer)):
        P, nv = _scan_normals(index, out[idx])
        Tb = _plane_bases(nv)  # (k, 2, 3) tangent frames of the free vertices
        B = face_planes(out)
        X = out.copy()

        def fun(z, P=P, Tb=Tb, B=B, X=X):
            X[idx] = P + np.einsum("ki,kij->kj", z.reshape(-1, 2), Tb)
            E, G, _ = _untangle_energy(X, faces, B, Rinv, w, eps, theta)
            return E, np.einsum("kij,kj->ki", Tb, G[idx]).ravel()

        E0 = fun(np.zeros(2 * len(idx)))[0]
        r = minimize(fun, np.zeros(2 * len(idx)), jac=True, method="L-BFGS-B",
                     bounds=[(-h, h)] * (2 * len(idx)), options={"maxiter": 50})
        out[idx] = index.query(P + np.einsum("ki,kij->kj", r.x.reshape(-1, 2), Tb)).points
        E1, _, det = _untangle_energy(out, faces, face_planes(out), Rinv, w, eps, theta)
        mindet = float(det.min())
        sigma = max(1.0 - E1 / max(E0, 1e-300), 0.1)
        mu = (1.0 - sigma) * float(_chi(np.array(mindet), eps))
        eps = 2.0 * np.sqrt(mu * (mu - mindet)) if mindet < mu else 1e-10
        good = good + 1 if mindet > 0 else 0
        if good >= 2:
            break
    return out


def untangle(V0: np.ndarray, V: np.ndarray, F: np.ndarray, target: tuple[np.ndarray, np.ndarray], *,
             rings: int = 2, rounds: int = 3, fixed: np.ndarray | None = None, index=None,
             outer: int = 30, theta: float = 0.3, max_gap: float | None = None) -> tuple[np.ndarray, dict]:
    """Open the folds of ``V`` by :func:`untangle_region` on the scan ``target`` ``(Vt, Ft)``.

    Every connected region of the vertices of flipped faces (:func:`estopmotion.metrics.flipped_faces`)
    grown by ``rings`` rings (recommended 2: the border needs room to turn a fold over) is
    untangled with the rest of the mesh fixed, the ``fixed`` vertices (landmarks) included;
    a region still flipped is grown by one more ring, up to ``rounds`` times.  A region the scan's
    planes leave with flipped faces near it is untangled once more from the same start with
    fixed planes (``untangle_region(planes="fixed")``), and that result is kept when it is better
    (issue 12, eighth round: 44 -> 31 flips left on the ten TOSCA rows, 1.6x the CPU time).  ``index``: a
    :class:`~estopmotion.closest.SurfaceIndex` of the scan, built when not given.  ``max_gap``
    (scan units): a region's result is kept only when no scan vertex near it (within three of
    its longest edges) ends farther than this from the mesh (or than it was): its vertices stay
    on the scan, but sliding along it can uncover scan the mesh covered.  Returns the
    positions (``V`` itself when nothing is flipped or nothing improved) and the same info as
    :func:`unfold`."""
    from ..closest import SurfaceIndex

    V0, V, F, flip, info = _folds(V0, V, F)
    if not flip.any():
        return V, info
    if index is None:
        index = SurfaceIndex(np.asarray(target[0], dtype=np.float64), np.asarray(target[1], dtype=np.int64))
    n = len(V)
    A = vertex_adjacency(F, n)
    pinned = np.zeros(n, dtype=bool)
    if fixed is not None:
        pinned[np.asarray(fixed, dtype=np.int64)] = True
    s0, s1 = UnitBox.of(V0).scale, UnitBox.of(np.asarray(target[0], dtype=np.float64)).scale

    def counts(X, faces):  # fold_guard's two counts over the faces (bool mask)
        return (int(flipped_faces(V0, X, F)[faces].sum()),
                int(collapsed_faces(V0, X, F, scale0=s0, scale=s1)[faces].sum()))

    def better(X, Y, faces):  # fewer flips without more squashed faces
        (fx, cx), (fy, cy) = counts(X, faces), counts(Y, faces)
        return fx < fy and cx <= cy

    out, moved = V.copy(), np.zeros(n, dtype=bool)
    every = np.ones(len(F), dtype=bool)
    if max_gap is not None:
        from scipy.spatial import cKDTree

        Vt = np.asarray(target[0], dtype=np.float64)
        tree = cKDTree(Vt)

    def uncovers(X, Y, free):  # the gap near the region grows past max_gap
        if max_gap is None:
            return False
        E = unique_edges(F[free[F].any(axis=1)])
        r = 3.0 * float(np.linalg.norm(Y[E[:, 0]] - Y[E[:, 1]], axis=1).max())
        hits = [np.asarray(h, dtype=np.int64) for h in tree.query_ball_point(Y[free], r)]
        near_scan = np.unique(np.concatenate(hits + [np.zeros(0, dtype=np.int64)]))
        if len(near_scan) == 0:
            return False
        g0, g1 = (SurfaceIndex(Z, F).query(Vt[near_scan]).distances.max() for Z in (Y, X))
        return g1 > max(max_gap, g0)
    for r in range(int(rounds)):
        seed = np.zeros(n, dtype=bool)
        seed[F[flip].ravel()] = True
        region = grow_rings(seed, A, int(rings) + r) & ~pinned
        nc, lab = connected_components(A[region][:, region], directed=False)
        ids = np.flatnonzero(region)
        for c in range(nc):
            free = np.zeros(n, dtype=bool)
            free[ids[lab == c]] = True
            if free.all():
                continue
            near = grow_rings(free, A, 1)[F].any(axis=1)  # the faces the region can change, and their neighbours
            trial = untangle_region(V0, out, F, free, index, outer=outer, theta=theta)
            if not better(trial, out, near) or uncovers(trial, out, free):
                trial = out
            if counts(trial, near)[0] > 0:
                # still folded: fixed planes (issue 12, eighth round), kept only when they do better
                alt = untangle_region(V0, out, F, free, index, outer=outer, theta=theta, planes="fixed")
                if better(alt, trial, near) and not uncovers(alt, out, free):
                    trial = alt
            if trial is not out:
                out = trial
                moved |= free
        flip = flipped_faces(V0, out, F)
        if not flip.any():
            break
    if not better(out, V, every):
        return V, info
    info.update(flipped_after=int(flip.sum()), moved_vertices=int(moved.sum()))
    return out, info
