"""In-between poses: as-rigid-as-possible (ARAP) and linear shape interpolation.

Thesis section 3.2.7 (equations 3.1-3.5), after Alexa, Cohen-Or & Levin 2000, Liu, Yan & Martin
2011 and Baxter et al. 2008.  Given key poses with one connectivity ``F``:

* **Linear**: ``V(t) = (1 - t) V0 + t V1`` (the baseline; shrinks rotating limbs).
* **ARAP**: every triangle gets a surface tetrahedron (3.1) whose fourth vertex sits above the
  centroid along the normal.  Per element the affine map ``A_T`` from source to target is
  split by polar decomposition ``A_T = R_T S_T``; ``R_T(t)`` is the rotation by ``t`` times
  its angle about its axis and ``S_T(t) = (1 - t) I + t S_T`` (Alexa 2000).  The in-between is
  the least-squares fit (3.2) of all element maps, ``E(t) = sum_T a_T |B_T - A_T(t)|_F^2``,
  solved through the normal equations (3.3)-(3.5) whose matrix does not depend on ``t`` (nor on
  the target): it is factorised once per source key and reused for every frame.

Choices and deviations from the thesis text (each said again where it is coded):

* The thesis says ``A_T(t)`` is a linear blend of ``I`` and ``A_T``.  That is not
  rotation-aware (it is what makes linear interpolation shrink); we use Alexa's polar split.
* The thesis' ``D`` matrix prints ``0 0 -1 -1`` as its third row, a typo for ``0 0 1 -1``.
* Rotations are made consistent across neighbouring elements: a rotation angle is only known
  modulo ``2 pi``; for each face we pick the branch nearest its parent's in a breadth-first
  tree over the face adjacency rooted at the least-rotated face, processed one BFS level at a
  time (vectorised per level).  A limb that turns past 180 degrees therefore keeps turning the
  same way instead of flipping back the short way round.
* The fourth tetrahedron vertices (the thesis' ``M`` extra unknowns, ``N + M`` in all) enter
  only their own element, so we eliminate them exactly by a per-element Schur complement:
  the system solved is ``N x N`` with the sparsity of the mesh edges, and has the same
  solution for the surface vertices as the ``(N + M)`` system.
* Translation: the energy only sees differences of positions, so the matrix is singular up
  to one translation per connected component.  We fix the gauge by dropping one vertex per
  component from the factorised system (which makes it symmetric positive definite, so a
  Cholesky factor can be used), then shift every component so that its area-weighted
  centroid (vertex areas of the source key) equals the linearly interpolated centroid of the
  two keys.  Because the energy is translation-invariant, the result is exactly the centroid-
  constrained minimiser, independent of which vertex was dropped; no vertex is held at an
  interpolated position.

Everything here is pure array code; positions are returned in the input's coordinates.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .errors import MeshError, OptionError
from .limits import check_frames
from .validate import check_arrays
from .progress import ProgressFn, report
from .sparse import SPDFactor
from .transforms import cross_matrix

METHODS = ("arap", "linear")
EASINGS = ("linear", "ease")

# the thesis' D (with its third-row typo corrected): D @ X_T gives the three edges v_a - v_4
_D = np.array([[1.0, 0.0, 0.0, -1.0], [0.0, 1.0, 0.0, -1.0], [0.0, 0.0, 1.0, -1.0]])


# ----------------------------------------------------------------------------------------
# small helpers


def ease(u: np.ndarray) -> np.ndarray:
    """Ease-in/ease-out timing: smoothstep ``3u^2 - 2u^3`` (zero velocity at both keys)."""
    u = np.asarray(u, dtype=np.float64)
    return u * u * (3.0 - 2.0 * u)


def _matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Principal rotation vectors (angle in ``[0, pi]``) of ``(m, 3, 3)`` rotations."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def _cofactor_soa(X: np.ndarray) -> np.ndarray:
    """Cofactors of 3x3 matrices stored component-major, ``X[i, j]`` an ``(m,)`` array.

    ``cof_ij = X[i+1, j+1] X[i+2, j+2] - X[i+1, j+2] X[i+2, j+1]`` (indices mod 3; the
    cyclic order gives the sign), i.e. ``cof(M) = det(M) M^-T``.  Component-major layout keeps
    every operation a contiguous pass over ``m`` numbers (much faster than ``np.cross`` on
    ``(m, 3)`` stacks or a stacked LAPACK call).
    """
    C = np.empty_like(X)
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            np.multiply(X[i1, j1], X[i2, j2], out=C[i, j])
            C[i, j] -= X[i1, j2] * X[i2, j1]
    return C


def _soa(M: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.transpose(M, (1, 2, 0)))


def _aos(X: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.transpose(X, (2, 0, 1)))


def inverse3(M: np.ndarray) -> np.ndarray:
    """Inverses of ``(m, 3, 3)`` matrices by cofactors."""
    X = _soa(M)
    C = _cofactor_soa(X)
    d = (X[0] * C[0]).sum(axis=0)
    return _aos(np.transpose(C, (1, 0, 2)) / d)


def polar_decomposition(M: np.ndarray, tol: float = 1e-13, max_iter: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """``M = R S`` per ``(m, 3, 3)`` matrix: ``R`` a rotation, ``S`` symmetric.

    Higham's Newton iteration with determinant scaling, ``X <- (g X + (g X)^-T) / 2`` with
    ``g = |det X|^(-1/3)``, vectorised over the stack (inverses by cofactors); it converges
    quadratically to the orthogonal polar factor, and is several times faster than a stacked
    SVD.  Elements whose map reflects (``det M <= 0``, an inverted or degenerate element) or
    that do not converge fall back to the SVD, where ``R`` stays a proper rotation and ``S``
    takes the negative eigenvalue, as in Alexa et al. 2000.
    """
    M = np.asarray(M, dtype=np.float64)
    X = _soa(M)
    C = _cofactor_soa(X)
    det = (X[0] * C[0]).sum(axis=0)
    good = det > 1e-300
    if not good.all():
        X, C, det = X[:, :, good], C[:, :, good], det[good]
    for _ in range(max_iter):
        g = np.cbrt(det)
        # (g X)^-T = cof(X) / (g det X)  (cof(gX) = g^2 cof(X), det(gX) = g^3 det X)
        Xn = X / g
        Xn += C * (g / det)
        Xn *= 0.5
        delta = np.abs(Xn - X).max() if X.shape[2] else 0.0
        X = Xn
        C = _cofactor_soa(X)
        det = (X[0] * C[0]).sum(axis=0)
        if delta < tol:
            break
    R = np.empty_like(M)
    R[good] = _aos(X)
    bad = ~good
    # unconverged elements (if any) and reflections: SVD
    if X.shape[2]:
        resid = np.abs(np.einsum("ikm,jkm->ijm", X, X) - np.eye(3)[:, :, None]).max(axis=(0, 1))
        bad[np.flatnonzero(good)[resid > 1e-10]] = True
    if bad.any():
        U, sv, Vt = np.linalg.svd(M[bad])
        d = np.sign(np.linalg.det(U @ Vt))
        d[d == 0] = 1.0
        U[:, :, 2] *= d[:, None]
        R[bad] = U @ Vt
    S = np.transpose(R, (0, 2, 1)) @ M
    S = 0.5 * (S + np.transpose(S, (0, 2, 1)))
    return R, S


def rotation_vectors(R: np.ndarray) -> np.ndarray:
    """Principal rotation vectors ``theta k`` (``theta`` in ``[0, pi]``) of ``(m, 3, 3)`` rotations.

    ``theta = atan2(|v| / 2, (tr R - 1) / 2)`` with ``v`` the axial vector of ``R - R^T``
    (accurate at every angle) and ``k = v / |v|``; within ``1e-3`` of ``pi`` where ``v`` loses
    its precision, SciPy's quaternion route is used for those few elements.
    """
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    nv = np.sqrt(np.einsum("ij,ij->i", v, v))
    theta = np.arctan2(0.5 * nv, 0.5 * (R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0))
    out = v * np.divide(theta, nv, out=np.zeros_like(nv), where=nv > 0)[:, None]
    near_pi = theta > np.pi - 1e-3
    if near_pi.any():
        out[near_pi] = _matrix_to_rotvec(R[near_pi])
    return out


def face_adjacency_graph(F: np.ndarray) -> sp.csr_matrix:
    """Symmetric ``m x m`` graph joining faces that share an edge.

    Edges are keyed as ``min * n + max`` and sorted once (1-D, faster than a row-wise
    ``np.unique``); faces on consecutive equal keys are joined (on a non-manifold edge, each
    face to the next one around it).
    """
    m = len(F)
    a = F.ravel()
    b = np.roll(F, -1, axis=1).ravel()
    n = int(F.max()) + 1
    key = np.minimum(a, b) * n + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    same = np.flatnonzero(ks[1:] == ks[:-1])
    f = order // 3
    i, j = f[same], f[same + 1]
    G = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(m, m))
    return (G + G.T).tocsr()


def consistent_rotation_vectors(rotvec: np.ndarray, graph: sp.csr_matrix) -> np.ndarray:
    """Choose per face the ``2 pi`` branch of its rotation nearest its neighbour's.

    ``rotvec`` holds principal rotation vectors ``theta k`` (``theta`` in ``[0, pi]``); the same
    rotation is ``(theta + 2 pi j) k`` for any integer ``j``.  A breadth-first tree over the
    face adjacency ``graph`` is rooted, per connected component, at the face with the smallest
    rotation (the part of the character that stays put); every other face takes the ``j``
    minimising ``|(theta + 2 pi j) k - r_parent|``, i.e. ``j = round((k . r_parent - theta) /
    2 pi)``.  Faces are processed one BFS level at a time, each level vectorised.
    """
    from scipy.sparse.csgraph import breadth_first_order, connected_components, shortest_path

    m = len(rotvec)
    theta = np.linalg.norm(rotvec, axis=1)
    k = rotvec / np.where(theta > 0, theta, 1.0)[:, None]
    ncomp, label = connected_components(graph, directed=False)
    # root of each component: its least-rotated face (ties: lowest index, deterministic)
    order = np.lexsort((np.arange(m), theta, label))
    first = np.concatenate([[0], np.flatnonzero(np.diff(label[order])) + 1])
    roots = order[first]
    # one BFS from a virtual super-root joined to every component root
    G = sp.bmat([[graph, sp.coo_matrix((np.ones(ncomp), (roots, np.zeros(ncomp, int))), shape=(m, 1))],
                 [sp.coo_matrix((np.ones(ncomp), (np.zeros(ncomp, int), roots)), shape=(1, m)), None]],
                format="csr")
    _, pred = breadth_first_order(G, m, directed=False, return_predecessors=True)
    depth = shortest_path(G, method="D", unweighted=True, directed=False, indices=m)[:m]
    depth = depth.astype(np.int64)
    pred = pred[:m]
    out = rotvec.copy()
    by_level = np.argsort(depth, kind="stable")
    bounds = np.searchsorted(depth[by_level], np.arange(depth.max() + 2))
    two_pi = 2.0 * np.pi
    for lev in range(2, depth.max() + 1):  # level 1 holds the roots: principal branch
        idx = by_level[bounds[lev]:bounds[lev + 1]]
        rp = out[pred[idx]]
        j = np.rint((np.einsum("ij,ij->i", k[idx], rp) - theta[idx]) / two_pi)
        out[idx] = (theta[idx] + two_pi * j)[:, None] * k[idx]
    return out


# ----------------------------------------------------------------------------------------
# ARAP


@dataclass(frozen=True, eq=False)
class ArapPath:
    """The precomputed interpolation path from a source key to one target key.

    ``at(t)`` gives the in-between at ``t`` (any real ``t``; ``0`` and ``1`` are the keys).
    With ``K = [k]x`` the cross-product matrix of each element's unit rotation axis and
    ``theta`` its (branch-consistent) angle, Rodrigues gives ``R(t) = I + sin(t theta) K +
    (1 - cos(t theta)) K^2``, so the expected map ``R(t) ((1 - t) I + t S)`` is a combination of
    six per-element matrices fixed per path; a frame costs a few vectorised multiply-adds,
    one sparse product (3.4) and one back-substitution (3.5).
    """

    interp: "ArapInterpolator"
    V1: np.ndarray
    rotvec: np.ndarray  # (m, 3) consistent rotation vectors (column-vector convention)
    S: np.ndarray       # (m, 3, 3) symmetric stretch
    centroid1: np.ndarray  # (c, 3) area-weighted centroid per component of the target
    _terms: tuple = field(default=(), repr=False)

    @classmethod
    def build(cls, interp: "ArapInterpolator", V1, rotvec, S, centroid1) -> "ArapPath":
        theta = np.linalg.norm(rotvec, axis=1)
        k = rotvec / np.where(theta > 0, theta, 1.0)[:, None]
        K = cross_matrix(k)
        K2 = K @ K
        tr = lambda X: np.ascontiguousarray(np.transpose(X, (0, 2, 1)))  # noqa: E731  row convention
        Kt, K2t = tr(K), tr(K2)
        terms = (theta, tr(S) - np.eye(3), Kt, tr(K @ S) - Kt, K2t, tr(K2 @ S) - K2t)
        return cls(interp, V1, rotvec, S, centroid1, terms)

    def at(self, t: float, snap_keys: bool = True) -> np.ndarray:
        """Vertices at ``t``; with ``snap_keys`` ``t == 0`` / ``t == 1`` return the keys verbatim."""
        t = float(t)
        if snap_keys and t == 0.0:
            return self.interp.V0.copy()
        if snap_keys and t == 1.0:
            return self.V1.copy()
        return self.interp._solve(self.element_maps(t), t, self)

    def element_maps(self, t: float) -> np.ndarray:
        """Expected maps ``A_T(t)`` in the thesis' row-vector convention (``x'^T = x^T A``), ``(m, 3, 3)``.

        ``A_T(t)^T = R_T(t) S_T(t)``: rotation by ``t`` times the angle, stretch blended linearly
        (Alexa et al. 2000), not the thesis' linear blend of ``I`` and ``A_T``.
        """
        theta, SmI, Kt, KSmK, K2t, K2SmK2 = self._terms
        sn = np.sin(t * theta)[:, None, None]
        cs = (1.0 - np.cos(t * theta))[:, None, None]
        A = np.multiply(SmI, t)        # in place: two (m, 3, 3) buffers, no other temporaries
        A += np.eye(3)
        tmp = np.multiply(KSmK, t)
        tmp += Kt
        tmp *= sn
        A += tmp
        np.multiply(K2SmK2, t, out=tmp)
        tmp += K2t
        tmp *= cs
        A += tmp
        return A


class ArapInterpolator:
    """ARAP interpolation from one source key ``V0``; the normal matrix (3.3) is factorised once.

    ``__init__`` builds the surface tetrahedra (3.1) of ``V0``, their inverse edge matrices
    ``V*_T = (D V_T)^-1 D``, the area-weighted normal matrix ``-H = sum_T a_T V*_T^T V*_T``
    with the fourth vertices eliminated, and its factor.  ``path(V1)`` prepares a target (polar
    decompositions, consistent rotations); ``path(V1).at(t)`` then costs one right-hand side
    assembly (3.4) and one back-substitution (3.5) per frame.
    """

    def __init__(self, V0: np.ndarray, F: np.ndarray, *, backend: str = "auto"):
        from scipy.sparse.csgraph import connected_components

        from .geometry import face_areas, surface_tetrahedra

        V0, F = check_arrays(V0, F, "source key")
        self.V0, self.F = V0, F
        n, m = len(V0), len(F)
        area = face_areas(V0, F)
        scale2 = float(np.ptp(V0, axis=0).max()) ** 2 or 1.0
        self.valid = area > 1e-14 * scale2
        T0 = surface_tetrahedra(V0, F)                       # (m, 4, 3), thesis (3.1)
        E0 = T0[:, :3] - T0[:, 3:4]                          # rows v_a - v_4  (= D V_T)
        E0[~self.valid] = np.eye(3)
        Q = inverse3(E0)                                     # (D V_T)^-1
        self._Q = Q
        P = Q @ _D                                           # V*_T, (m, 3, 4)
        a = np.where(self.valid, area, 0.0)
        Pt = np.transpose(P, (0, 2, 1))                     # (m, 4, 3): row a is p_a
        H = a[:, None, None] * (Pt @ P)                      # -H_T (3.3), (m, 4, 4)
        # eliminate the fourth vertex of each element (Schur complement, exact)
        h44 = H[:, 3, 3]
        h44 = np.where(h44 > 0, h44, 1.0)
        Hr = H[:, :3, :3] - H[:, :3, 3:4] * H[:, 3:4, :3] / h44[:, None, None]
        # reduced (3.4): rows w_a = a_T (p_a - h_a4 / h_44 p_4), so g_a(t) = w_a^T A_T(t)
        self._W = a[:, None, None] * (Pt[:, :3] - (H[:, :3, 3] / h44[:, None])[:, :, None] * Pt[:, 3:4])
        rows = np.repeat(F, 3, axis=1).ravel()
        cols = np.tile(F, (1, 3)).ravel()
        L = sp.coo_matrix((Hr.reshape(m, 9).ravel(), (rows, cols)), shape=(n, n)).tocsr()
        L.sum_duplicates()
        # (3.4) assembled as one sparse product: G(t) = K @ A(t) with A(t) stacked (m*3, 3) and
        # K[v, (T, d)] = sum over the corners a of T at vertex v of w_a[d]
        self._K = sp.csr_matrix(
            (self._W.ravel(), (np.repeat(F, 3, axis=1).ravel(), (3 * np.arange(m)[:, None, None] + np.arange(3)[None, None, :]).repeat(3, axis=1).ravel())),
            shape=(n, 3 * m),
        )
        # vertices not in any valid element (isolated or only in degenerate faces) follow linearly
        used = np.zeros(n, dtype=bool)
        used[F[self.valid].ravel()] = True
        self._free = ~used
        # components of the valid elements; vertex weights = one third of incident face areas
        Fv = F[self.valid]
        adj = sp.coo_matrix((np.ones(3 * len(Fv)), (Fv.ravel(), np.roll(Fv, 1, axis=1).ravel())), shape=(n, n))
        _, comp = connected_components(adj, directed=False)
        comp = np.where(used, comp, -1)
        uniq, comp = np.unique(comp, return_inverse=True)
        if uniq[0] == -1:
            comp = comp - 1   # free vertices get -1
        self._comp = comp.ravel()
        self.n_components = int(self._comp.max()) + 1
        w = np.bincount(F.ravel(), weights=np.repeat(a / 3.0, 3), minlength=n)
        self._w = w
        self._wsum = np.bincount(self._comp[used], weights=w[used], minlength=self.n_components)
        # gauge: drop the lowest-index vertex of each component from the factorised system
        cu = self._comp.copy()
        cu[~used] = self.n_components
        firsts = np.unique(cu, return_index=True)[1]
        keep = used.copy()
        keep[firsts[: self.n_components]] = False
        self._keep = np.flatnonzero(keep)
        self._K_keep = self._K[self._keep].tocsr()
        used_idx = np.flatnonzero(used)
        self._C = sp.csr_matrix((w[used_idx], (self._comp[used_idx], used_idx)), shape=(self.n_components, n))
        self._C = sp.diags(1.0 / self._wsum) @ self._C
        self._L = L
        Lk = L[self._keep][:, self._keep].tocsr()
        self._factor = SPDFactor(Lk, backend) if len(self._keep) else None
        self.backend = self._factor.backend if self._factor else "none"
        self.centroid0 = self.centroids(V0)
        self._graph = face_adjacency_graph(F)

    # -- helpers -----------------------------------------------------------------------

    def centroids(self, V: np.ndarray) -> np.ndarray:
        """Area-weighted centroid (source-key vertex areas) of each component, ``(c, 3)``."""
        return self._C @ V

    def element_maps(self, V1: np.ndarray) -> np.ndarray:
        """Source-to-target affine maps ``A_T = V*_T U_T`` (Baxter 2008), column convention, ``(m, 3, 3)``."""
        from .geometry import surface_tetrahedra

        T1 = surface_tetrahedra(V1, self.F)
        E1 = T1[:, :3] - T1[:, 3:4]
        A = self._Q @ E1                      # row convention: E1 = E0 A
        A[~self.valid] = np.eye(3)
        return np.transpose(A, (0, 2, 1))

    def path(self, V1: np.ndarray) -> ArapPath:
        """Prepare the interpolation towards target ``V1`` (same connectivity)."""
        V1 = np.ascontiguousarray(V1, dtype=np.float64)
        if V1.shape != self.V0.shape:
            raise MeshError(f"target key has {V1.shape[0]} vertices, source key has {self.V0.shape[0]}")
        if not np.isfinite(V1).all():
            raise MeshError("target key: vertices contain NaN or infinite coordinates")
        R, S = polar_decomposition(self.element_maps(V1))
        rotvec = consistent_rotation_vectors(rotation_vectors(R), self._graph)
        return ArapPath.build(self, V1, rotvec, S, self.centroids(V1))

    def _solve(self, A_t: np.ndarray, t: float, path: ArapPath) -> np.ndarray:
        """Normal equations (3.4)-(3.5) for expected maps ``A_t`` (row convention)."""
        X = np.zeros_like(self.V0)
        if self._factor is not None:
            X[self._keep] = self._factor.solve(self._K_keep @ A_t.reshape(-1, 3))   # (3.4), (3.5)
        # translation: each component's area-weighted centroid follows the keys' linearly
        target = (1.0 - t) * self.centroid0 + t * path.centroid1
        used = self._comp >= 0
        shift = target - self.centroids(X)
        X[used] += shift[self._comp[used]]
        if self._free.any():  # vertices outside every valid element: linear
            X[self._free] = (1.0 - t) * self.V0[self._free] + t * path.V1[self._free]
        return X

    def frames(self, V1: np.ndarray, ts) -> np.ndarray:
        """In-betweens at every ``t`` in ``ts``, ``(k, n, 3)``."""
        p = self.path(V1)
        return np.stack([p.at(t) for t in np.atleast_1d(ts)])

    def __call__(self, V1: np.ndarray, t: float) -> np.ndarray:
        """The in-between at ``t`` towards ``V1`` (prepares the path each call; use ``frames``)."""
        return self.frames(V1, [t])[0]


# ----------------------------------------------------------------------------------------
# pairs and sequences


def linear_frames(V0: np.ndarray, V1: np.ndarray, ts) -> np.ndarray:
    """Linear interpolation ``(1 - t) V0 + t V1`` at every ``t``, ``(k, n, 3)`` (the baseline)."""
    ts = np.atleast_1d(np.asarray(ts, dtype=np.float64))
    out = (1.0 - ts)[:, None, None] * V0[None] + ts[:, None, None] * V1[None]
    out[ts == 0.0] = V0
    out[ts == 1.0] = V1
    return out


def _check_method(method: str, easing: str = "linear") -> None:
    if method not in METHODS:
        raise OptionError(f"unknown interpolation method '{method}' (use one of {', '.join(METHODS)})")
    if easing not in EASINGS:
        raise OptionError(f"unknown easing '{easing}' (use one of {', '.join(EASINGS)})")


def interpolate_pair(V0: np.ndarray, V1: np.ndarray, F: np.ndarray, ts, method: str = "arap") -> np.ndarray:
    """In-betweens of one key pair at parameters ``ts`` (``0`` = ``V0``, ``1`` = ``V1``), ``(k, n, 3)``."""
    _check_method(method)
    V0, F = check_arrays(V0, F, "key 0")
    if np.shape(V1) != V0.shape:
        raise MeshError(f"key 1 has shape {np.shape(V1)}, key 0 has {V0.shape}: keys must share connectivity")
    V1, _ = check_arrays(V1, F, "key 1")
    if method == "linear":
        return linear_frames(V0, V1, ts)
    return ArapInterpolator(V0, F).frames(V1, ts)


@dataclass(frozen=True, eq=False)
class InterpolationResult:
    """An animation through key poses ``K0 .. Kn`` with one connectivity.

    Attributes:
        frames: ``(n_frames, n, 3)`` vertex positions, keys included, in the input units (the
            single array the exporters take).
        times: ``(n_frames,)`` global parameter: key ``k`` at ``k``, in-betweens between.
        key_index: ``(n_keys,)`` frame index of each key.
        stats: per frame, (3.6) distortion against key 0 (``metrics.distortion_stats``:
            ``area_mean, area_std, area_abs_mean, volume_mean, volume_std, volume_abs_mean``)
            and ``volume``, the enclosed volume (None unless the surface is closed).
        method, easing: how the in-betweens were made.
        seconds_setup: factorisations and per-pair preparation (ARAP) in seconds.
        seconds_frames: computing all in-between frames, in seconds.
    """

    frames: np.ndarray
    times: np.ndarray
    key_index: np.ndarray
    stats: list[dict] = field(default_factory=list)
    method: str = "arap"
    easing: str = "linear"
    seconds_setup: float = 0.0
    seconds_frames: float = 0.0


def match_volume(X: np.ndarray, F: np.ndarray, volume: float, *, rtol: float = 1e-10,
                 max_iter: int = 8) -> np.ndarray:
    """``X`` offset by one distance ``h`` along its unit vertex normals so that it encloses ``volume``.

    A uniform offset (same thickness everywhere, Newton on the cubic ``vol(X + h N)``) rather
    than a uniform scale, which would change the size of every limb, or a move along the
    volume gradient, which would move big faces more than small ones.  ``volume`` in the
    input's units cubed; the result is ``X`` (a copy) when the mesh encloses no volume.
    Typical ``h``: 0.1 % of the size for a 0.6 % volume drift.  Used by
    :func:`interpolate_sequence` with ``keep_volume`` (issue 17: ARAP's in-betweens of a 150
    degree twist drifted 0.6 %).
    """
    from .geometry import signed_volume, vertex_normals, volume_gradient

    X = np.array(X, dtype=np.float64)
    N = vertex_normals(X, F)
    h = 0.0
    for _ in range(max_iter):
        Y = X + h * N
        err = volume - signed_volume(Y, F)
        if abs(err) <= rtol * abs(volume):
            break
        rate = float((volume_gradient(Y, F) * N).sum())
        if not rate > 0:
            return X
        h += err / rate
    return X + h * N


def _is_closed(F: np.ndarray) -> bool:
    from .geometry import edge_topology

    return bool((edge_topology(F).edge_face_count == 2).all())


def interpolate_sequence(
    keys: list[np.ndarray],
    F: np.ndarray,
    frames_between: int,
    method: str = "arap",
    easing: str = "linear",
    progress: ProgressFn | None = None,
    keep_volume: bool = False,
) -> InterpolationResult:
    """One continuous animation through ``keys`` with ``frames_between`` in-betweens per pair.

    Frame ``i`` of pair ``k`` (keys ``K_k -> K_k+1``) sits at local parameter
    ``u = i / (frames_between + 1)``; with ``easing="ease"`` the shape parameter is
    ``smoothstep(u)`` (ease-in/ease-out at every key), otherwise ``u``.  Keys are copied into
    the frames verbatim.  ARAP factorises the normal matrix once per source key (every key
    but the last) and reuses it for all of that pair's frames.

    ``keep_volume`` (closed meshes): every in-between is offset along its normals
    (:func:`match_volume`) so that its enclosed volume lies on the line between its keys'
    volumes at the frame's shape parameter -- clay keeps its volume, and ARAP alone drifts by
    up to 0.6 % on a 150 degree twist.  Costs two or three volume evaluations per frame.
    """
    from .geometry import signed_volume
    from .metrics import distortion_stats

    _check_method(method, easing)
    if isinstance(frames_between, bool) or not isinstance(frames_between, (int, np.integer)) or frames_between < 0:
        raise OptionError(f"frames between keys must be a non-negative integer, got {frames_between!r}")
    keys = list(keys)
    if len(keys) < 2:
        raise OptionError(f"need at least two key poses to interpolate, got {len(keys)}")
    V0, F = check_arrays(keys[0], F, "key 0")
    checked = [V0]
    for i, K in enumerate(keys[1:], 1):
        K = np.asarray(K)
        if K.shape != V0.shape:
            raise MeshError(f"key {i} has shape {K.shape}, key 0 has {V0.shape}: keys must share connectivity")
        K, _ = check_arrays(K, F, f"key {i}")
        checked.append(K)
    keys = checked
    nb = int(frames_between)
    u = np.arange(1, nb + 1) / (nb + 1)
    s = ease(u) if easing == "ease" else u
    n_pairs = len(keys) - 1
    n_frames = n_pairs * (nb + 1) + 1
    check_frames(n_frames, len(V0))  # before allocating: one clear line, never a MemoryError
    frames = np.empty((n_frames, len(V0), 3))
    times = np.empty(n_frames)
    key_index = np.arange(len(keys)) * (nb + 1)
    t_setup = t_frames = 0.0
    done = 0
    for k in range(n_pairs):
        a, b = keys[k], keys[k + 1]
        f0 = key_index[k]
        frames[f0] = a
        times[f0] = k
        done += 1
        report(progress, done, n_frames, f"key {k}")
        if nb == 0:
            continue
        if method == "arap":
            c0 = time.perf_counter()
            path = ArapInterpolator(a, F).path(b)
            c1 = time.perf_counter()
            t_setup += c1 - c0
            for i, si in enumerate(s):
                frames[f0 + 1 + i] = path.at(float(si))
                done += 1
                report(progress, done, n_frames, f"pair {k + 1}/{n_pairs}: frame {i + 1}/{nb}")
            t_frames += time.perf_counter() - c1
        else:
            c1 = time.perf_counter()
            frames[f0 + 1: f0 + 1 + nb] = linear_frames(a, b, s)
            t_frames += time.perf_counter() - c1
            done += nb
            report(progress, done, n_frames, f"pair {k + 1}/{n_pairs}")
        times[f0 + 1: f0 + 1 + nb] = k + u
    frames[-1] = keys[-1]
    times[-1] = n_pairs
    report(progress, n_frames, n_frames, f"key {n_pairs}")
    closed = _is_closed(F)
    if keep_volume and closed and nb > 0:
        vols = [signed_volume(K, F) for K in keys]
        for k in range(n_pairs):
            for i, si in enumerate(s):
                f = key_index[k] + 1 + i
                frames[f] = match_volume(frames[f], F, (1 - si) * vols[k] + si * vols[k + 1])
    stats = []
    for X in frames:
        st = distortion_stats(V0, X, F)
        st["volume"] = signed_volume(X, F) if closed else None
        stats.append(st)
    return InterpolationResult(frames, times, key_index, stats, method, easing, t_setup, t_frames)


# ----------------------------------------------------------------------------------------
# a one-joint rig, for making test and demo keys (the thesis' "Party Onion Rigged")


def smooth_weights(s: np.ndarray, start: float, end: float) -> np.ndarray:
    """Skinning weights rising smoothly (smoothstep) from 0 at ``s <= start`` to 1 at ``s >= end``."""
    u = np.clip((np.asarray(s, dtype=np.float64) - start) / (end - start), 0.0, 1.0)
    return ease(u)


def rig_rotate(V: np.ndarray, pivot, axis, weights: np.ndarray, angle_deg: float) -> np.ndarray:
    """Rotate each vertex about the line ``pivot + s * axis`` by ``weights[i] * angle_deg``.

    A single-joint rig with smooth skinning weights that blends rotation angles rather than
    matrices: for one joint this is what dual-quaternion skinning gives, and unlike linear
    blend skinning it does not collapse the joint.  Weight 1 moves a vertex rigidly with the
    limb, weight 0 leaves it in place.
    """
    from scipy.spatial.transform import Rotation

    V = np.asarray(V, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    pivot = np.asarray(pivot, dtype=np.float64)
    R = Rotation.from_rotvec((np.asarray(weights, dtype=np.float64) * np.deg2rad(angle_deg))[:, None] * axis).as_matrix()
    return np.einsum("nij,nj->ni", R, V - pivot) + pivot
