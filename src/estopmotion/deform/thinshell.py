"""Discrete thin-shell energy of virtual clay and its Gauss-Newton / Levenberg-Marquardt solver.

Thesis equations (4.60)-(4.64), after Fröhlich & Botsch 2011 ("Example-driven deformations based
on discrete shells"), written as a sum of squared residuals ``E = 1/2 |r(x)|^2`` so that the
Jacobian ``J = dr/dx`` (sparse, assembled vectorised in COO form) gives the Gauss-Newton system
``(J^T J + mu D) dx = -J^T r``:

* stretch (4.61), per edge: ``r_e = sqrt(K_e) (l_e - L_e) / L_e``
* bend (4.62), per interior edge: ``r_e = sqrt(K_e L_e^2 / A_e) (theta_e - Theta_e)`` with
  ``A_e`` the summed rest area of the two faces (the thesis' form; Grinspun et al. 2003 and
  Fröhlich & Botsch use ``3 L_e^2 / A_e``, a constant factor 3 that only rescales ``mu``)
* volume (4.63), per face: ``r_f = sqrt(nu) (v_f - V_f) / V`` with ``v_f`` the signed volume of
  the tetrahedron (o, face) about one fixed global point ``o`` (the rest centroid; the thesis
  found global coordinates more stable than local frames) and ``V`` the rest volume of the
  whole mesh; optionally (``volume_mode="global"`` or ``"both"``) Fröhlich & Botsch's global
  term ``r = sqrt(nu) (v - V) / V``
* face-area floor (not in the thesis; ``DeformOptions.collapse``): per face
  ``r_f = sqrt(k) (max(0, floor - a_f / A_f) / floor)^2``, zero unless the face has shrunk below
  ``floor`` of its rest area ``A_f``: edge-length springs alone let a triangle collapse
  (Grinspun et al. 2003's discrete shells add an area term for the same reason)
* landmarks (4.64): ``r_i = sqrt(gamma) (x_i - t_i)``, ``gamma = factor * max stiffness``; or
  hard positional constraints (the handles' unknowns are then eliminated), as in the
  modelling benchmarks of Botsch & Sorkine 2008.

Gradients: ``dl/dx1 = -dl/dx0 = e / l``; the dihedral angle uses the closed form of Bridson et
al. 2003 / Wardetzky et al. 2007 (``dtheta/dx_opp = -n / h`` and barycentric combinations for
the edge vertices); ``dv_f/da = (b - o) x (c - o) / 6`` and cyclic; ``d(2 a_f)/db = (c - a) x n``
and ``d(2 a_f)/dc = n x (b - a)`` for the unit normal ``n``.  All are checked against
finite differences in ``tests/test_deform.py``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..geometry import edge_topology, face_areas, face_cross
from ..sparse import ReusedFactorSolver, available_backends

VOLUME_MODES = ("faces", "global", "both", "none")


@dataclass(frozen=True)
class ShellModel:
    """Rest-state quantities of a triangle mesh for the thin-shell energy.

    ``edges (E, 2)``, rest lengths ``L``; hinges ``(H, 4)`` = (edge start, edge end, opposite
    vertex in the face where the edge runs start->end, opposite vertex in the other face),
    ``hinge_edge`` their edge index, rest angles ``Theta``, summed face areas ``A_e``; rest tet
    volumes ``Vf`` about ``origin`` and rest total volume ``V``.
    """

    F: np.ndarray
    n: int
    edges: np.ndarray
    L: np.ndarray
    hinges: np.ndarray
    hinge_edge: np.ndarray
    Theta: np.ndarray
    A_e: np.ndarray
    origin: np.ndarray
    Vf: np.ndarray
    V: float
    A2: np.ndarray  # twice the rest face areas


def hinges_of(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interior-edge hinges ``(H, 4)``, their edge indices and the edge list.

    Slot 0 -> 1 runs forward in the first face (whose third vertex is slot 2); slot 3 is the
    opposite vertex of the second face.  Assumes consistently oriented faces.
    """
    topo = edge_topology(F)
    inner = topo.interior
    f0, f1 = topo.edge_faces[inner, 0], topo.edge_faces[inner, 1]
    a, b = topo.edges[inner, 0], topo.edges[inner, 1]
    ka = np.argmax(F[f0] == a[:, None], axis=1)
    forward = F[f0, (ka + 1) % 3] == b
    i0 = np.where(forward, a, b)
    i1 = np.where(forward, b, a)
    # opposite vertex: the one that is neither i0 nor i1
    def opposite(face):
        P = F[face]
        mask = (P != i0[:, None]) & (P != i1[:, None])
        return P[np.arange(len(face)), np.argmax(mask, axis=1)]
    H = np.stack([i0, i1, opposite(f0), opposite(f1)], axis=1).astype(np.int64)
    return H, inner.astype(np.int64), topo.edges


def dihedral(X: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Signed hinge angles (0 flat, positive convex for outward normals), ``(H,)``."""
    x0, x1, x2, x3 = (X[H[:, k]] for k in range(4))
    e = x1 - x0
    n0 = np.cross(e, x2 - x0)  # face (x0, x1, x2)
    n1 = np.cross(x3 - x0, e)  # face (x1, x0, x3)
    le = np.linalg.norm(e, axis=1)
    s = np.einsum("ij,ij->i", np.cross(n0, n1), e) / np.where(le > 0, le, 1.0)
    c = np.einsum("ij,ij->i", n0, n1)
    return np.arctan2(s, c)


def dihedral_gradient(X: np.ndarray, H: np.ndarray) -> np.ndarray:
    """``d theta / d x`` for the four hinge vertices, ``(H, 4, 3)`` (Bridson et al. 2003)."""
    x0, x1, x2, x3 = (X[H[:, k]] for k in range(4))
    e = x1 - x0
    le2 = np.einsum("ij,ij->i", e, e)
    le = np.sqrt(le2)
    n0 = np.cross(e, x2 - x0)
    n1 = np.cross(x3 - x0, e)
    a0 = np.einsum("ij,ij->i", n0, n0)  # (2 A0)^2
    a1 = np.einsum("ij,ij->i", n1, n1)
    # -n/h = -(n_hat) |e| / (2A) = -n_unnorm |e| / (2A)^2
    g2 = -(le / np.maximum(a0, 1e-300))[:, None] * n0
    g3 = -(le / np.maximum(a1, 1e-300))[:, None] * n1
    s0 = (np.einsum("ij,ij->i", x2 - x0, e) / le2)[:, None]  # projection parameter of x2 on the edge
    s1 = (np.einsum("ij,ij->i", x3 - x0, e) / le2)[:, None]
    g0 = -(1.0 - s0) * g2 - (1.0 - s1) * g3
    g1 = -s0 * g2 - s1 * g3
    return np.stack([g0, g1, g2, g3], axis=1)


def tet_volumes(X: np.ndarray, F: np.ndarray, origin: np.ndarray) -> np.ndarray:
    a, b, c = X[F[:, 0]] - origin, X[F[:, 1]] - origin, X[F[:, 2]] - origin
    return np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0


def tet_volume_gradient(X: np.ndarray, F: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """``d v_f / d x`` for the three face vertices, ``(m, 3, 3)``."""
    a, b, c = X[F[:, 0]] - origin, X[F[:, 1]] - origin, X[F[:, 2]] - origin
    return np.stack([np.cross(b, c), np.cross(c, a), np.cross(a, b)], axis=1) / 6.0


def shell_model(V0: np.ndarray, F: np.ndarray, origin: np.ndarray | None = None) -> ShellModel:
    """Precompute the rest state (``V0`` ideally in unit-box coordinates)."""
    V0 = np.asarray(V0, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    H, he, edges = hinges_of(F)
    L = np.linalg.norm(V0[edges[:, 1]] - V0[edges[:, 0]], axis=1)
    # hinges folded nearly flat onto themselves at rest (|Theta| > 150 deg: slivers of scans or
    # decimation) have an unstable normal; a tiny move flips them through 180 deg.  They carry
    # no meaningful bending and are left out of the bending term.
    keep = np.abs(dihedral(V0, H)) < np.radians(150.0)
    H, he = H[keep], he[keep]
    topo_faces = edge_topology(F)
    fa = face_areas(V0, F)
    ef = topo_faces.edge_faces[he]
    A_e = fa[ef[:, 0]] + fa[ef[:, 1]]
    # L^2 / A_e explodes on sliver triangles (scans, decimated meshes) and makes the bending
    # term dominate there; bound it at 5x its median (all equal on a regular mesh).
    lh = L[he]
    if len(A_e):
        ratio = lh ** 2 / np.maximum(A_e, 1e-300)
        cap = 5.0 * float(np.median(ratio))
        A_e = np.maximum(A_e, lh ** 2 / cap)
    o = V0.mean(axis=0) if origin is None else np.asarray(origin, dtype=np.float64)
    Vf = tet_volumes(V0, F, o)
    Vtot = float(Vf.sum())
    return ShellModel(F=F, n=len(V0), edges=edges, L=L, hinges=H, hinge_edge=he, Theta=dihedral(V0, H),
                      A_e=A_e, origin=o, Vf=Vf, V=Vtot, A2=np.maximum(2.0 * fa, 1e-300))


@dataclass(frozen=True)
class EnergyWeights:
    """Per-step weights: per-edge stretch and bend stiffness, volume weight, landmark weight."""

    k_stretch: np.ndarray  # (E,)
    k_bend: np.ndarray  # (E,), indexed by edge (hinges pick their edge)
    nu: float
    landmark: float | np.ndarray  # scalar or one weight per handle
    volume_mode: str = "faces"
    collapse: float | np.ndarray = 0.0  # weight of the one-sided face-area floor (0: off), or one per face
    collapse_floor: float = 0.25  # ... active below this fraction of the rest area
    nu_faces: np.ndarray | None = None  # per-face factor on nu in the per-face volume term (None: 1)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def residuals_coo(model: ShellModel, X: np.ndarray, w: EnergyWeights, handles: np.ndarray, targets: np.ndarray,
                  *, jacobian: bool = True, hard: bool = False):
    """:func:`residuals` with the Jacobian as COO triplets ``(rows, cols, vals, shape)`` (or None).

    The triplets' order and ``(rows, cols)`` depend only on the mesh, the handles and the terms,
    never on ``X``: the solver builds the sparsity of ``J^T J`` from them once (:class:`GNPattern`).
    """
    F, E, Hg = model.F, model.edges, model.hinges
    parts_r, rows, cols, vals = [], [], [], []
    off = 0
    terms = {}

    # stretch (4.61)
    d = X[E[:, 1]] - X[E[:, 0]]
    l = np.linalg.norm(d, axis=1)
    cs = np.sqrt(w.k_stretch) / model.L
    r = cs * (l - model.L)
    parts_r.append(r)
    terms["stretch"] = 0.5 * float(r @ r)
    if jacobian:
        u = (cs / np.where(l > 0, l, 1.0))[:, None] * d
        for end, sgn in ((0, -1.0), (1, 1.0)):
            rows.append(np.repeat(off + np.arange(len(E)), 3))
            cols.append((3 * E[:, end][:, None] + np.arange(3)).ravel())
            vals.append((sgn * u).ravel())
    off += len(E)

    # bend (4.62)
    if len(Hg):
        th = dihedral(X, Hg)
        cb = np.sqrt(w.k_bend[model.hinge_edge] * model.L[model.hinge_edge] ** 2 / model.A_e)
        r = cb * _wrap(th - model.Theta)
        parts_r.append(r)
        terms["bend"] = 0.5 * float(r @ r)
        if jacobian:
            G = dihedral_gradient(X, Hg) * cb[:, None, None]
            for k in range(4):
                rows.append(np.repeat(off + np.arange(len(Hg)), 3))
                cols.append((3 * Hg[:, k][:, None] + np.arange(3)).ravel())
                vals.append(G[:, k].ravel())
        off += len(Hg)

    # volume (4.63) per face tetrahedron, and/or global
    mode = w.volume_mode
    if mode != "none" and w.nu > 0:
        vf = tet_volumes(X, F, model.origin)
        Vabs = abs(model.V) if model.V != 0 else 1.0
        cv = np.sqrt(w.nu) / Vabs
        Gv = tet_volume_gradient(X, F, model.origin) if jacobian else None
        if mode in ("faces", "both"):
            cf = cv if w.nu_faces is None else cv * np.sqrt(w.nu_faces)
            r = cf * (vf - model.Vf)
            parts_r.append(r)
            terms["volume_faces"] = 0.5 * float(r @ r)
            if jacobian:
                for k in range(3):
                    rows.append(np.repeat(off + np.arange(len(F)), 3))
                    cols.append((3 * F[:, k][:, None] + np.arange(3)).ravel())
                    vals.append((np.reshape(cf, (-1, 1)) * Gv[:, k]).ravel())
            off += len(F)
        if mode in ("global", "both"):
            r = np.array([cv * (vf.sum() - model.V)])
            parts_r.append(r)
            terms["volume_global"] = 0.5 * float(r @ r)
            if jacobian:
                gv = np.bincount((3 * F[:, :, None] + np.arange(3)).ravel(), weights=Gv.ravel(), minlength=3 * model.n)
                rows.append(np.full(3 * model.n, off))
                cols.append(np.arange(3 * model.n))
                vals.append(cv * gv)
            terms["dense_row"] = off
            off += 1

    # face-area floor: r_f = sqrt(k) (max(0, floor - a_f / A_f) / floor)^2 (not in the thesis;
    # see DeformOptions.collapse).  Squared, so that the residual's slope is continuous where a
    # face reaches the floor: with the plain one-sided residual Gauss-Newton overshot every
    # time a face switched on (cheburashka 9.8k faces, IDW: 26 factorisations in 40
    # iterations, 30 s; squared and 4x the weight: 14 in 40, 15 s).  Every face has its row,
    # zero while it is inactive, so that the Jacobian's pattern does not depend on X.
    if np.any(np.asarray(w.collapse) > 0):
        x0, x1, x2 = X[F[:, 0]], X[F[:, 1]], X[F[:, 2]]
        nrm = face_cross(X, F)
        a2 = np.linalg.norm(nrm, axis=1)  # twice the area
        ratio = a2 / model.A2
        ca = np.sqrt(w.collapse) / w.collapse_floor
        active = ratio < w.collapse_floor
        d = np.where(active, w.collapse_floor - ratio, 0.0)
        r = ca * d * d / w.collapse_floor
        parts_r.append(r)
        terms["collapse"] = 0.5 * float(r @ r)
        if jacobian:
            # d(2a)/dx1 = (x2 - x0) x n_hat, d(2a)/dx2 = n_hat x (x1 - x0), dx0 = -(dx1 + dx2)
            nh = nrm / np.where(a2 > 0, a2, 1.0)[:, None]
            g1 = np.cross(x2 - x0, nh)
            g2 = np.cross(nh, x1 - x0)
            coef = (-2.0 * ca * d / (w.collapse_floor * model.A2))[:, None]
            for k, g in enumerate((-(g1 + g2), g1, g2)):
                rows.append(np.repeat(off + np.arange(len(F)), 3))
                cols.append((3 * F[:, k][:, None] + np.arange(3)).ravel())
                vals.append((coef * g).ravel())
        off += len(F)

    # landmarks (4.64)
    if not hard and len(handles):
        cl = np.sqrt(np.broadcast_to(np.asarray(w.landmark, dtype=np.float64), (len(handles),)))
        r = (cl[:, None] * (X[handles] - targets)).ravel()
        parts_r.append(r)
        terms["landmarks"] = 0.5 * float(r @ r)
        if jacobian:
            rows.append(off + np.arange(3 * len(handles)))
            cols.append((3 * handles[:, None] + np.arange(3)).ravel())
            vals.append(np.repeat(cl, 3))
        off += 3 * len(handles)

    rvec = np.concatenate(parts_r)
    coo = None
    if jacobian:
        coo = (np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), (off, 3 * model.n))
    return rvec, coo, terms


def residuals(model: ShellModel, X: np.ndarray, w: EnergyWeights, handles: np.ndarray, targets: np.ndarray,
              *, jacobian: bool = True, hard: bool = False) -> tuple[np.ndarray, sp.csr_matrix | None, dict]:
    """Residual vector ``r`` (``E = |r|^2 / 2``), its Jacobian over all ``3 n`` coordinates and
    the energy of each term.

    The global-volume residual (if any) is the last row of ``J`` and is dense; ``terms``
    then holds ``"dense_row"`` so that the solver can treat it as a rank-one update instead of
    filling ``J^T J``.

    Coordinates are ordered ``x0, y0, z0, x1, ...``.  With ``hard=True`` the landmark
    residuals are omitted (the caller keeps the handles at their targets).
    """
    rvec, coo, terms = residuals_coo(model, X, w, handles, targets, jacobian=jacobian, hard=hard)
    J = None
    if coo is not None:
        rows, cols, vals, shape = coo
        J = sp.csr_matrix((vals, (rows, cols)), shape=shape)
    return rvec, J, terms


def energy(model: ShellModel, X: np.ndarray, w: EnergyWeights, handles: np.ndarray, targets: np.ndarray,
           hard: bool = False) -> float:
    r, _, _ = residuals(model, X, w, handles, targets, jacobian=False, hard=hard)
    return 0.5 * float(r @ r)


def single_threaded():
    """Context manager: OpenBLAS and OpenMP (used by CHOLMOD) run one thread inside.

    The systems here are small (a few thousand unknowns): a multi-threaded supernodal factor or
    triangular solve spends more time synchronising than computing, and far more on a loaded
    machine (cheburashka, 3.5k faces, 5 steps: 4.4 s with the default threads against 2.1 s
    with one, load 2-3 on 2 cores).  threadpoolctl finds the copies loaded into the process
    (the system OpenBLAS and libgomp behind CHOLMOD, numpy's and scipy's own OpenBLAS) and
    restores their thread counts on exit.
    """
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


class GNPattern:
    """Fixed sparsity of the Gauss-Newton matrix ``J^T J`` over the free coordinates.

    The Jacobian's triplets (:func:`residuals_coo`) have the same ``(rows, cols)`` at every
    iterate, so the products ``J_ri J_rj`` of every residual row and the slot of ``A = J^T J``
    (CSR, diagonal included) that each one adds to are found once per mesh / handle set; an
    iteration then only fills ``A.data`` with one ``bincount`` (no COO -> CSR conversion, no
    sparse matrix product, no ``sp.diags`` sum).  The dense global-volume row is kept apart
    as the vector ``c`` (``J^T J = A + c c^T``).
    """

    def __init__(self, rows: np.ndarray, cols: np.ndarray, ncols: int, free: np.ndarray, dense_row: int | None):
        self.rows, self.cols = rows, cols
        self.ncols = ncols
        self.free = free
        self.nf = nf = len(free)
        colmap = np.full(ncols, -1, dtype=np.int64)
        colmap[free] = np.arange(nf)
        fc = colmap[cols]
        is_dense = rows == dense_row if dense_row is not None else np.zeros(len(rows), dtype=bool)
        sel = np.flatnonzero((fc >= 0) & ~is_dense)
        order = sel[np.argsort(rows[sel], kind="stable")]
        r_s, c_s = rows[order], fc[order]
        # all ordered pairs (p, q) of entries of one row
        _, start, count = np.unique(r_s, return_index=True, return_counts=True)
        per = np.repeat(count, count)  # entries in the row of each entry
        p = np.repeat(np.arange(len(r_s)), per)
        first = np.repeat(np.repeat(start, count), per)
        within = np.arange(len(p)) - np.repeat(np.cumsum(per) - per, per)
        q = first + within
        # A is symmetric: only the products with column(p) <= column(q) are summed (half the
        # work), into the upper triangle's slots, which are then mirrored
        up = c_s[p] <= c_s[q]
        p, q = p[up], q[up]
        key = c_s[p] * nf + c_s[q]
        diag = np.arange(nf, dtype=np.int64) * (nf + 1)
        ukeys, inv = np.unique(np.concatenate([key, diag]), return_inverse=True)  # upper triangle
        self.slot = inv[: len(key)].astype(np.int64)
        self.p, self.q = order[p], order[q]  # entries of the full triplet list
        self.n_upper = len(ukeys)
        ri, ci = ukeys // nf, ukeys % nf
        off = ri != ci
        fr = np.concatenate([ri, ci[off]])  # full pattern: upper slots and their mirror images
        fc2 = np.concatenate([ci, ri[off]])
        src = np.concatenate([np.arange(len(ukeys)), np.flatnonzero(off)])
        o = np.lexsort((fc2, fr))
        self.mirror = src[o]  # full CSR slot -> upper slot
        fr, fc2 = fr[o], fc2[o]
        self.diag_slot = np.flatnonzero(fr == fc2)
        self.indices = fc2.astype(np.int32)
        self.indptr = np.searchsorted(fr, np.arange(nf + 1)).astype(np.int32)
        self.nnz = len(fr)
        dsel = np.flatnonzero(is_dense & (fc >= 0))
        self.dense_entries, self.dense_cols = dsel, fc[dsel]
        self.has_dense = dense_row is not None

    def matches(self, rows: np.ndarray, cols: np.ndarray, free: np.ndarray) -> bool:
        return (len(rows) == len(self.rows) and len(free) == self.nf and np.array_equal(rows, self.rows)
                and np.array_equal(cols, self.cols) and np.array_equal(free, self.free))

    def normal_matrix(self, vals: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``A.data`` (CSR on :attr:`indptr`, :attr:`indices`) and the dense vector ``c``."""
        data = np.bincount(self.slot, weights=vals[self.p] * vals[self.q], minlength=self.n_upper)[self.mirror]
        c = None
        if self.has_dense:
            c = np.zeros(self.nf)
            c[self.dense_cols] = vals[self.dense_entries]
        return data, c

    def gradient(self, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, r: np.ndarray) -> np.ndarray:
        """``J^T r`` over the free coordinates."""
        return np.bincount(cols, weights=vals * r[rows], minlength=self.ncols)[self.free]

    def csr(self, data: np.ndarray) -> sp.csr_matrix:
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.nf, self.nf))


def _cholmod() -> str | None:
    """``"cholmod"`` when scikit-sparse is installed, else None (then cholespy factorises).

    The backend switch of :func:`_minimize` (tests replace it to run the fresh-machine path).
    """
    return "cholmod" if "cholmod" in available_backends() else None


def step_solver(backend: str | None = None) -> ReusedFactorSolver:
    """The Gauss-Newton steps' solver: :class:`estopmotion.sparse.ReusedFactorSolver` on the
    backend of :func:`_cholmod` (``"auto"``, i.e. cholespy, without scikit-sparse).

    With CHOLMOD the symbolic analysis is done once and every factorisation is numeric only
    (about 0.1 s for 3.5k faces); without it each is a full cholespy factorisation (0.13 s at
    the same size).  Between factorisations the solver's :meth:`~.ReusedFactorSolver.pcg`
    runs conjugate gradients preconditioned with the last factor (history and numbers:
    docs/benchmarks.md, "Virtual clay").
    """
    return ReusedFactorSolver(backend or _cholmod() or "auto")


@dataclass(frozen=True)
class SolveInfo:
    energies: list  # energy after each accepted iteration (first entry: start)
    iterations: int
    factorisations: int
    cg_iterations: int
    converged: bool
    terms: dict  # final energy per term


def _volume_gradient(model: ShellModel, X: np.ndarray) -> np.ndarray:
    """Gradient of the enclosed volume, flattened ``(3 n,)``."""
    Gv = tet_volume_gradient(X, model.F, model.origin)
    idx = (3 * model.F[:, :, None] + np.arange(3)).ravel()
    return np.bincount(idx, weights=Gv.ravel(), minlength=3 * model.n)


def restore_volume(model: ShellModel, X: np.ndarray, volume: float, tolerance: float = 1e-4,
                   free: np.ndarray | None = None) -> np.ndarray:
    """Move ``X`` (in place) along the gradient of the enclosed volume until the volume is
    ``volume`` to ``tolerance`` (relative): the smallest change that restores it (Gauss-Newton
    on the single constraint, at most 5 steps).  ``free``: the flattened coordinates that may
    move (default all)."""
    flat = X.reshape(-1)
    free = np.arange(flat.size) if free is None else free
    for _ in range(5):
        vol = float(tet_volumes(X, model.F, model.origin).sum())
        if abs(vol - volume) <= tolerance * abs(volume):
            break
        gv = _volume_gradient(model, X)[free]
        flat[free] += gv * (volume - vol) / float(gv @ gv)
    return X


def minimize(model: ShellModel, X0: np.ndarray, w: EnergyWeights, handles: np.ndarray, targets: np.ndarray,
             **kw) -> tuple[np.ndarray, SolveInfo]:
    """Levenberg-Marquardt on ``E = |r|^2 / 2`` from ``X0`` (see :func:`_minimize` for the
    options), with the sparse Cholesky libraries held to one thread (:func:`single_threaded`)."""
    available_backends()  # loads the solvers' libraries before the thread counts are set
    with single_threaded():
        return _minimize(model, X0, w, handles, targets, **kw)


def _minimize(model: ShellModel, X0: np.ndarray, w: EnergyWeights, handles: np.ndarray, targets: np.ndarray, *,
             hard: bool = False, max_iterations: int = 30, tolerance: float = 1e-5, step_tolerance: float = 1e-6,
             damping: float = 1e-4,
             keep_volume: bool = False, volume_tolerance: float = 1e-4,
             volume_target: float | None = None, cache: dict | None = None, reuse_factor: bool = True,
             cg_rtol: float = 1e-2, max_cg: int = 20) -> tuple[np.ndarray, SolveInfo]:
    """Levenberg-Marquardt on ``E = |r|^2 / 2`` from ``X0``.

    Each iteration solves ``(J^T J + mu diag(J^T J)) dx = -J^T r`` (Marquardt's scaling) by
    sparse Cholesky; a step that does not lower the energy is rejected and ``mu`` raised ten
    times, an accepted one lowers ``mu`` three times.  Stops when the relative energy decrease
    falls below ``tolerance`` or the largest vertex move below ``step_tolerance`` (the thesis'
    "difference in deformation" threshold).  With ``hard=True`` the handles are fixed at
    ``targets`` and only the other vertices are unknowns.

    ``keep_volume`` adds the enclosed volume as a hard constraint (for closed meshes): every
    step solves the linearised KKT system (the Gauss-Newton step plus the least-cost correction
    ``A^-1 grad v`` that keeps ``grad v . dx = V - v``; ``A^-1`` applied through the step's
    Cholesky factor, a close approximation) and the nonlinear remainder is removed
    along the same direction until ``|v - V| <= volume_tolerance |V|``.  ``volume_target``
    replaces ``V`` (open meshes whose boundary is held by hard handles: the rest volume minus
    the volume of the caps over the moved boundary).
    The soft terms (4.63) alone let the volume drift by several percent when the landmark
    weight is large.

    Linear algebra: ``J^T J`` is filled into a sparsity pattern built once (:class:`GNPattern`;
    pass the same ``cache`` dict to every step of a sequence to build it once per mesh).  The
    first system of each call is factorised (:func:`step_solver`: CHOLMOD's numeric
    refactorisation, or cholespy) and later ones are solved by conjugate gradients
    preconditioned with that factor to ``cg_rtol`` (an inexact Gauss-Newton step; a fresh
    factorisation when CG needs more than ``max_cg`` iterations (20: about the cost of one
    factorisation at 3.5k faces), every system with ``reuse_factor=False``).  With the hard
    volume constraint the dense global-volume row ``c`` is parallel to the constraint
    gradient, so it is constant on the constraint's tangent space and drops out of the KKT
    step (the solver leaves it out).
    """
    X = np.array(X0, dtype=np.float64, copy=True)
    handles = np.asarray(handles, dtype=np.int64)
    if hard and len(handles):
        X[handles] = targets
        free_v = np.setdiff1d(np.arange(model.n), handles)
    else:
        free_v = np.arange(model.n)
    free = (3 * free_v[:, None] + np.arange(3)).ravel()
    Vgoal = model.V if volume_target is None else float(volume_target)
    if keep_volume:  # start feasible: a first guess (warm start) may have changed the volume
        restore_volume(model, X, Vgoal, volume_tolerance, free)
    cache = {} if cache is None else cache
    r, coo, terms = residuals_coo(model, X, w, handles, targets, hard=hard)
    rows, cols, vals, shape = coo
    dense = terms.get("dense_row")
    pat = cache.get("pattern")
    if pat is None or not pat.matches(rows, cols, free):
        pat = GNPattern(rows, cols, shape[1], free, dense)
        cache.clear()
        cache["pattern"] = pat
    exact = cache.get("solver")
    if exact is None:
        exact = cache["solver"] = step_solver()
    f0, cg0 = exact.factorizations, exact.pcg_iterations
    Ecur = 0.5 * float(r @ r)
    energies = [Ecur]
    mu = damping
    converged = False
    it = 0
    while it < max_iterations:
        it += 1
        g = pat.gradient(rows, cols, vals, r)
        data, c = pat.normal_matrix(vals)
        diag = data[pat.diag_slot] + (c * c if c is not None else 0.0)
        dscale = np.maximum(diag, 1e-12 * max(diag.max(), 1e-300))
        accepted = False
        if keep_volume:
            vgrad = _volume_gradient(model, X)[free]
            vgap = Vgoal - float(tet_volumes(X, model.F, model.origin).sum())
        for _ in range(12):
            dd = data.copy()
            dd[pat.diag_slot] += mu * dscale
            dx = None
            if it > 1 and reuse_factor:
                dx = exact.pcg(pat.csr(dd), -g, c=None if keep_volume else c, rtol=cg_rtol, max_iter=max_cg)
            if dx is None:
                exact.factorise(pat.csr(dd))
                dx = exact.apply(-g, None if keep_volume else c)
            if keep_volume:  # KKT step; c (parallel to vgrad) drops out
                y = exact.apply(vgrad)
                dx = dx + y * (vgap - vgrad @ dx) / float(vgrad @ y)
            # a step that raises the energy is first shortened (two halvings: residuals only,
            # ~10 ms) before the damping is raised, which costs a new factorisation; where the
            # area floor switches on, the full Gauss-Newton step often overshoots while half of
            # it descends (cheburashka IDW, 5 steps: 11 -> 3 rejections)
            for alpha in (1.0, 0.5, 0.25):
                Xn = X.copy()
                Xn.reshape(-1)[free] += alpha * dx
                if keep_volume:
                    for _k in range(3):  # nonlinear remainder, along the same direction
                        vn = float(tet_volumes(Xn, model.F, model.origin).sum())
                        if abs(vn - Vgoal) <= volume_tolerance * abs(Vgoal):
                            break
                        gn = _volume_gradient(model, Xn)[free]
                        Xn.reshape(-1)[free] += y * (Vgoal - vn) / float(gn @ y)
                # the full step is usually accepted: its Jacobian, made with the residuals, is
                # the next iteration's (one residual evaluation per iteration saved)
                trial = residuals_coo(model, Xn, w, handles, targets, jacobian=alpha == 1.0, hard=hard)
                rn = trial[0]
                En = 0.5 * float(rn @ rn)
                if np.isfinite(En) and En <= Ecur:
                    accepted = True
                    break
            if accepted:
                break
            mu *= 10.0
        if not accepted:
            converged = True  # no descent possible at this damping: a (local) minimum
            break
        if alpha < 1.0:  # the model overshot: damp a little more next time
            mu *= 2.0
            dx = alpha * dx
        else:
            mu = max(mu / 3.0, 1e-9)
        step = float(np.abs(dx).max()) if len(dx) else 0.0
        decrease = Ecur - En
        X = Xn
        r, coo, terms = trial if trial[1] is not None else residuals_coo(model, X, w, handles, targets, hard=hard)
        vals = coo[2]
        Ecur = 0.5 * float(r @ r)
        energies.append(Ecur)
        if decrease <= tolerance * max(energies[-2], 1e-300) or step < step_tolerance:
            converged = True
            break
    return X, SolveInfo(energies=energies, iterations=it, factorisations=exact.factorizations - f0,
                        cg_iterations=exact.pcg_iterations - cg0, converged=converged, terms=terms)
