"""Optimal-step non-rigid ICP (Amberg, Romdhani & Vetter 2007; thesis section 5.2.1, Alg. 2).

Every source vertex ``v_i`` gets a 3x4 affine ``X_i`` (stored transposed, 4x3, so that the
moved vertex is ``[v_i, 1] X_i``).  For fixed correspondences ``u_i`` one step minimises the
thesis energy (5.1)-(5.4), in matrix form (5.5):

    E(X) = || [alpha M (x) G ; W D ; beta D_L] X - [0 ; W U ; U_L] ||_F^2

``M`` is the node-arc incidence matrix of the source edges, ``G = diag(1, 1, 1, gamma)``,
``D`` holds the homogeneous source vertices, ``W`` the 0/1 correspondence weights, ``D_L``/``U_L``
the landmarks weighted by ``beta``.  Its minimiser solves the normal equations

    (alpha^2 (M^T S^2 M) (x) G^2 + D^T W^2 D + beta^2 D_L^T D_L) X = D^T W^2 U + beta^2 D_L^T U_L

with ``S = diag(k_e)`` the per-edge local stiffness (thesis "Enhancement 2", ``k_e`` the mean
of the two vertices' stiffness; all ones for the global-stiffness algorithm).  The matrix has
one fixed sparsity pattern (4x4 blocks on the source's vertex adjacency), assembled once; per
iteration only its values change (``alpha``, ``beta``, ``W``), by vectorised writes into the
pattern's data array.  Solves go through :class:`estopmotion.sparse.ReusedFactorSolver`.

One function per term returns its normal-equation blocks, right-hand side and energy
(:class:`_Term`): :func:`_data_term` (5.2), :func:`_stiffness_term` (5.3), :func:`_landmark_term`
(5.4), :func:`_proximal_term` and :func:`_reverse_term` (neither in Amberg/the thesis).

Stiffness term (``NricpOptions.smoothness``): by default not Amberg's entry-wise
``|G (X_i - X_j)|^2`` but the embedded-deformation regulariser of Sumner, Schmid & Pauly 2007,
``|[v_j, 1] (X_i - X_j)|^2 + |[v_i, 1] (X_i - X_j)|^2`` per edge (plus a small fraction
``affine_mix`` of Amberg's term): it couples neighbouring 4x4 blocks, still one fixed pattern
(``M^T S^2 M (x) G^2`` above becomes a constant block matrix), and halves the ground-truth error
on the benchmark's articulated pairs (docs/benchmarks.md, "NricpOptions: measurements behind
the defaults").

Correspondences are the closest points on the target *surface* (libigl AABB built once), not
only target vertices.  A pair is rejected (``w_i = 0``) when the normals disagree by more than
``normal_threshold_deg`` (thesis: 90 degrees), when the closest point lies on the target's open
boundary (Amberg et al.; the thesis skipped it, scans need it), optionally when it is farther
than ``max_distance`` and optionally when the segment to it crosses the current template.

Outer loop (thesis Algorithm 2): the stiffness ``alpha`` decreases along ``stiffness``; the
inner loop alternates correspondences and solves until ``|X_t - X_{t-1}|`` (RMS over vertices
of the 4x3 Frobenius norm) drops below ``tol``.  The pose after every outer step is kept.

Everything here works in the target's unit box; :func:`estopmotion.register.register` does the
mapping from and to scan units.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..closest import SurfaceIndex
from ..errors import OptionError
from ..geometry import edge_topology, unique_edges, vertex_normals
from ..progress import ProgressFn, report
from .solve import ReusedFactorSolver, available_backends

# relative size of the proximal term eps * |X - X_prev|^2 that keeps the system definite when a
# whole component has no accepted correspondence and no landmark (its transform is then only
# determined up to a constant); 1e-8 of the data weight changes nothing measurable otherwise.
_EPS = 1e-8
# reference edge length (unit box) of the inverse-length edge weights: about the mean edge of a
# 3.5k-face character, so the stiffness schedule keeps its meaning at that resolution
H_REF = 0.025
# the reverse term only acts once the stiffness has dropped to this: the stiff first levels move
# the template little, and target-driven pulls there only cost closest-point queries
REVERSE_MAX_STIFFNESS = 3.0
PCG_REDUCTION = 0.5  # relative residual reduction per inner PCG solve (see nricp)
# smallest embedded deformation graph worth building (NricpOptions.graph_fraction): below it the
# per-vertex system is already cheap and the graph's nodes too far apart for the stiff levels
GRAPH_MIN_FACES = 400


@dataclass(frozen=True)
class NricpOptions:
    """Every knob of the registration, in one place.

    Distances are in the target's unit box (longest bounding-box side 1); weights are
    dimensionless.  Measurements behind the defaults: ``docs/benchmarks.md``, section
    "NricpOptions: measurements behind the defaults" ([B] below).

    Attributes:
        stiffness: decreasing stiffness schedule ``alpha`` of (5.3)/(5.5), one outer step each
            (thesis Algorithm 2), for the unit box and ``H_REF`` edge weights; 50, 20, 8, 3,
            1.2, 0.4 ([B]).
        gamma: weight of the translation part in ``G = diag(1, 1, 1, gamma)`` (5.3); 1.
        edge_weighting: edge weights ``S`` of (5.5): "inverse_length" (recommended: ``H_REF /
            length``, so the stiffness term approximates the integral of ``|grad X|^2`` and one
            schedule fits 1k-100k faces, [B]) or "uniform" (Amberg's and the thesis' ``M``).
        landmark_weight: ``beta`` of (5.4) per outer step: a float ``f`` gives ``beta = f *
            alpha`` (thesis ``beta > alpha``), a tuple one ``beta`` per step; 20.
        final_landmark_weight: floor of ``beta``; 5 (landmarks end within 1e-3); 0 is the
            thesis (landmarks off once close), ~100 pins them.
        normal_threshold_deg: reject a correspondence whose normals differ by more than this
            (degrees); 90 (thesis).
        reject_boundary: reject correspondences on the target's open boundary (Amberg et al.);
            True.
        reject_crossing: reject a correspondence whose segment crosses the current template
            (one ray cast per vertex and iteration); False.
        max_distance: reject correspondences farther than this (unit box); None: no limit.
        max_inner: inner iterations per stiffness level at most; 3 ([B]).
        tol: inner-loop stop: RMS change of the per-vertex 4x3 transforms; 1e-3.
        landmark_only_steps: the first this many levels use the landmarks alone, no closest
            points (the idea of thesis Algorithm 3 with the NRICP stiffness); 0 (Amberg).
        rigid_icp: refine the landmark Procrustes alignment by similarity ICP first; False.
        prebend: a stiffness ``alpha``: before the schedule, one landmarks-only solve at it
            bends the template towards the landmarks (a cheap stand-in for Algorithm 3's clay
            step); None: off.
        reverse_weight: weight of the reverse target -> template data term (not in Amberg/the
            thesis; :func:`_reverse_term`), active from stiffness ``REVERSE_MAX_STIFFNESS`` down;
            1 (Hausdorff 2-4x lower for ~40 % more time, [B]); 0: Amberg's algorithm.
        smoothness: form of the stiffness term (5.3): "embedded" (recommended; Sumner, Schmid &
            Pauly 2007, ``sum_e |[v_j, 1](X_i - X_j)|^2 + |[v_i, 1](X_i - X_j)|^2``: each
            affine is the local deformation gradient; ~half the ground-truth error on
            articulated pairs, [B]) or "amberg" (``sum_e |G (X_i - X_j)|^2``, entry by entry).
        affine_mix: with "embedded", this fraction of Amberg's term is kept so that the
            affine's normal column stays determined on flat neighbourhoods; 3e-4 ([B]).
        coarse_faces: templates with more than twice this many faces run the schedule on a
            copy decimated to this many, then the last ``fine_steps`` levels at full
            resolution (not in Amberg/the thesis); 8000; None: always full.
        fine_steps: stiffness levels re-run on the full template after the coarse pass; 2.
        solver: sparse backend ("cholmod", "cholespy", "splu"); None: the fastest installed
            (:mod:`estopmotion.register.solve`).
        dense_weight: weight of the dense-correspondence term (thesis Enhancement 3;
            :mod:`estopmotion.register.dense_term`): every vertex pulled towards its
            geodesic-coordinate match from the landmarks, times that match's confidence;
            0 (off: results bit-identical to before the term existed).
        unfold: after the registration, open every face that flipped against the template
            (:func:`estopmotion.register.unfold.unfold`: tangential relaxation on the scan,
            then a local Poisson solve toward the template's shape for what stays folded);
            only vertices near flipped faces move.  False (off: results bit-identical); True
            removed every flip on Hellidropter1 -> 2 at equal surface Hausdorff ([B], parts).
        graph_fraction: the first ``graph_steps`` (stiff) levels solve for one affine per node
            of an embedded deformation graph (Sumner, Schmid & Pauly 2007) instead of one per
            vertex: the template decimated to this fraction of its faces, every template
            vertex moved by the barycentric blend of its graph face's three node affines
            (:class:`_Graph`); the data, landmark and reverse terms stay on the template's own
            vertices.  The later levels start from that blend, per vertex.  Not in Amberg/the
            thesis; None (off) or e.g. 0.25 ([B], "Registration speed").  Templates whose graph
            would have fewer than ``GRAPH_MIN_FACES`` faces, or that take the coarse-to-fine
            path (``coarse_faces``), run without it.
        graph_steps: stiffness levels solved on the graph; 3 (50, 20 and 8 of the default schedule).
        settle: a level also ends when its energy fell by less than this fraction in the last
            inner iteration (:func:`_settled`; not in Amberg/the thesis); 0: off, only ``tol``
            and ``max_inner`` end a level.
    """

    stiffness: tuple[float, ...] = (50.0, 20.0, 8.0, 3.0, 1.2, 0.4)
    gamma: float = 1.0
    edge_weighting: str = "inverse_length"
    landmark_weight: float | tuple[float, ...] = 20.0
    final_landmark_weight: float = 5.0
    normal_threshold_deg: float = 90.0
    reject_boundary: bool = True
    reject_crossing: bool = False
    max_distance: float | None = None
    max_inner: int = 3
    tol: float = 1e-3
    landmark_only_steps: int = 0
    rigid_icp: bool = False
    prebend: float | None = None
    reverse_weight: float = 1.0
    smoothness: str = "embedded"
    affine_mix: float = 3e-4
    coarse_faces: int | None = 8000
    fine_steps: int = 2
    solver: str | None = None
    dense_weight: float = 0.0
    unfold: bool = False
    graph_fraction: float | None = None
    graph_steps: int = 3
    settle: float = 0.0

    def validate(self) -> None:
        """Raise :class:`OptionError` for values the algorithm cannot use."""
        a = np.asarray(self.stiffness, dtype=float)
        if a.ndim != 1 or len(a) == 0 or not np.isfinite(a).all() or (a <= 0).any():
            raise OptionError(f"stiffness schedule must be one or more positive numbers, got {self.stiffness!r}")
        if (np.diff(a) > 0).any():
            raise OptionError(f"stiffness schedule must not increase, got {tuple(a.tolist())}")
        if self.smoothness not in ("embedded", "amberg"):
            raise OptionError(f"smoothness must be 'embedded' or 'amberg', got {self.smoothness!r}")
        if not (np.isfinite(self.affine_mix) and 0 <= self.affine_mix <= 1):
            raise OptionError(f"affine_mix must be in [0, 1], got {self.affine_mix}")
        if self.edge_weighting not in ("uniform", "inverse_length"):
            raise OptionError(f"edge weighting must be 'uniform' or 'inverse_length', got {self.edge_weighting!r}")
        if not (np.isfinite(self.gamma) and self.gamma > 0):
            raise OptionError(f"gamma must be positive, got {self.gamma}")
        lw = np.atleast_1d(np.asarray(self.landmark_weight, dtype=float))
        if not np.isfinite(lw).all() or (lw < 0).any():
            raise OptionError(f"landmark weights must be >= 0, got {self.landmark_weight!r}")
        if lw.size > 1 and lw.size != a.size:
            raise OptionError(f"{lw.size} landmark weights given for {a.size} stiffness levels")
        if not (np.isfinite(self.final_landmark_weight) and self.final_landmark_weight >= 0):
            raise OptionError(f"final landmark weight must be >= 0, got {self.final_landmark_weight}")
        if not 0 < self.normal_threshold_deg <= 180:
            raise OptionError(f"normal threshold must be in (0, 180] degrees, got {self.normal_threshold_deg}")
        if self.max_distance is not None and not self.max_distance > 0:
            raise OptionError(f"max distance must be positive, got {self.max_distance}")
        if int(self.landmark_only_steps) < 0 or int(self.landmark_only_steps) >= len(a):
            raise OptionError(f"landmark_only_steps must be in 0..{len(a) - 1}, got {self.landmark_only_steps}")
        if int(self.max_inner) < 1:
            raise OptionError(f"max_inner must be >= 1, got {self.max_inner}")
        if not self.tol > 0:
            raise OptionError(f"tol must be positive, got {self.tol}")
        if self.prebend is not None and not (np.isfinite(self.prebend) and self.prebend > 0):
            raise OptionError(f"prebend must be a positive stiffness, got {self.prebend}")
        if not (np.isfinite(self.reverse_weight) and self.reverse_weight >= 0):
            raise OptionError(f"reverse weight must be >= 0, got {self.reverse_weight}")
        if self.coarse_faces is not None and int(self.coarse_faces) < 100:
            raise OptionError(f"coarse_faces must be at least 100 (or None), got {self.coarse_faces}")
        if not 1 <= int(self.fine_steps) <= len(a):
            raise OptionError(f"fine_steps must be in 1..{len(a)}, got {self.fine_steps}")
        if not (np.isfinite(self.dense_weight) and self.dense_weight >= 0):
            raise OptionError(f"dense_weight must be >= 0, got {self.dense_weight}")
        if not isinstance(self.unfold, (bool, np.bool_)):
            raise OptionError(f"unfold must be true or false, got {self.unfold!r}")
        if not (np.isfinite(self.settle) and 0 <= self.settle < 1):
            raise OptionError(f"settle must be in [0, 1), got {self.settle}")
        if self.graph_fraction is not None and not (np.isfinite(self.graph_fraction) and 0 < self.graph_fraction <= 0.5):
            raise OptionError(f"graph_fraction must be in (0, 0.5] (or None), got {self.graph_fraction}")
        if self.graph_fraction is not None and not 1 <= int(self.graph_steps) < len(a):
            raise OptionError(f"graph_steps must be in 1..{len(a) - 1}, got {self.graph_steps}")
        if self.solver is not None and self.solver not in available_backends():
            raise OptionError(f"solver {self.solver!r} is not available (have {', '.join(available_backends())})")

    def landmark_schedule(self) -> np.ndarray:
        """``beta`` for every outer step."""
        a = np.asarray(self.stiffness, dtype=float)
        lw = np.atleast_1d(np.asarray(self.landmark_weight, dtype=float))
        beta = lw * a if lw.size == 1 else lw.copy()
        return np.maximum(beta, self.final_landmark_weight)


@dataclass(frozen=True)
class NricpTrace:
    """Raw NRICP output in the target's unit box (see ``RegistrationResult`` for users)."""

    V: np.ndarray
    history: list
    energies: list
    iterations: int
    level_iterations: list
    accepted_fraction: list
    solver: dict = field(default_factory=dict)


class _Pattern:
    """The fixed sparsity pattern of the NRICP normal matrix and where each term writes.

    With ``full_edges`` (the embedded smoothness, the default) the matrix is block-sparse: one
    dense 4x4 block per vertex and per edge direction.  That pattern is written down directly
    (:func:`_block_pattern`: CSR row pointers, columns and every block's slots from the vertex
    adjacency) instead of being found by sorting and searching ``16 (n + 2 m)`` scalar keys,
    which took ~2 s of a 100k-face template's registration (docs/benchmarks.md, "Registration
    speed").  The matrix and every slot are the same as before.
    """

    def __init__(self, n: int, E: np.ndarray, edge_weight: np.ndarray, gamma: float, full_edges: bool = False):
        N = 4 * n
        c = np.arange(4)
        ne = len(E)
        # Laplacian M^T S^2 M of the node-arc matrix M (5.5), as COO with its diagonal
        w2 = edge_weight ** 2
        r = np.concatenate([E[:, 0], E[:, 1], E[:, 0], E[:, 1]])
        cc = np.concatenate([E[:, 1], E[:, 0], E[:, 0], E[:, 1]])
        v = np.concatenate([-w2, -w2, w2, w2])
        Ls = sp.coo_matrix((v, (r, cc)), shape=(n, n)).tocsr()
        Ls.sum_duplicates()
        Ls = Ls.tocoo()
        g2 = np.array([1.0, 1.0, 1.0, gamma * gamma])
        kv = (Ls.data[:, None] * g2).ravel()
        self.N, self.n, self.ne = N, n, ne
        if full_edges:
            bp = self.bp = _block_pattern(n, E)
            self.indptr, self.indices = bp.indptr, bp.indices
            self.nnz = len(self.indices)
            self.L = np.zeros(self.nnz)
            lp = bp.entry(Ls.row, Ls.col)
            self.L[bp.slots[lp][:, c, c].ravel()] = kv
            self.block = bp.slots[bp.diag].reshape(n, 16)
            self.diag = self.block[:, [0, 5, 10, 15]].ravel()
            self.eblock_ij = bp.slots[bp.forward].reshape(ne, 16)
            self.eblock_ji = bp.slots[bp.backward].reshape(ne, 16)
            return
        kr = (4 * Ls.row[:, None] + c).ravel()
        kc = (4 * Ls.col[:, None] + c).ravel()
        base = 4 * np.arange(n)[:, None, None]
        br = np.broadcast_to(base + c[None, :, None], (n, 4, 4)).ravel()
        bc = np.broadcast_to(base + c[None, None, :], (n, 4, 4)).ravel()
        rr, cc2 = np.concatenate([kr, br]), np.concatenate([kc, bc])
        pat = sp.csr_matrix((np.ones(len(rr)), (rr, cc2)), shape=(N, N))
        pat.sum_duplicates()
        pat.sort_indices()
        self.indptr = pat.indptr
        self.indices = pat.indices
        self.nnz = len(self.indices)
        self.L = np.zeros(self.nnz)
        self.L[self._pos(kr, kc)] = kv
        self.block = self._pos(br, bc).reshape(n, 16)
        self.diag = self._pos(np.arange(N), np.arange(N))

    @property
    def _keys(self) -> np.ndarray:
        """``row * N + column`` of every stored entry, in storage order (sorted)."""
        rows = np.repeat(np.arange(self.N, dtype=np.int64), np.diff(self.indptr))
        return rows * self.N + self.indices.astype(np.int64)

    def embedded_laplacian(self, E: np.ndarray, edge_weight: np.ndarray, Dh: np.ndarray) -> np.ndarray:
        """Data vector of the embedded-deformation smoothness (Sumner, Schmid & Pauly 2007)
        ``sum_e w_e^2 (|[v_j, 1](X_i - X_j)|^2 + |[v_i, 1](X_i - X_j)|^2)`` in this pattern."""
        n = self.n
        O = (Dh[E[:, 0], :, None] * Dh[E[:, 0], None, :] + Dh[E[:, 1], :, None] * Dh[E[:, 1], None, :])
        O = (O.reshape(-1, 16) * (edge_weight ** 2)[:, None])
        out = np.zeros(self.nnz)
        # per-vertex sums of the incident edges' blocks, accumulated in edge order (first the
        # edges' first ends, then their second ends: the order of the np.add.at calls this replaced)
        ends = np.concatenate([E[:, 0], E[:, 1]])
        OT = np.ascontiguousarray(O.T)
        diag = np.stack([np.bincount(ends, weights=np.concatenate([OT[k], OT[k]]), minlength=n) for k in range(16)],
                        axis=1)
        out[self.block] += diag
        out[self.eblock_ij] -= O  # every edge block is its own: no repeated slots
        out[self.eblock_ji] -= O
        return out

    def _pos(self, r, c) -> np.ndarray:
        return np.searchsorted(self._keys, np.asarray(r, dtype=np.int64) * self.N + np.asarray(c, dtype=np.int64))

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.N, self.N))


@dataclass(frozen=True)
class _BlockPattern:
    """CSR structure of a matrix with one dense 4x4 block per vertex and per edge direction.

    ``slots[p, a, b]`` is the storage position of entry ``(a, b)`` of the ``p``-th stored block
    (blocks in the CSR order of the vertex adjacency with its diagonal); ``diag`` ``(n,)``,
    ``forward`` / ``backward`` ``(m,)`` the block of vertex ``i``'s diagonal and of edge ``e``
    as ``(E[e, 0], E[e, 1])`` / ``(E[e, 1], E[e, 0])``; ``entry(i, j)`` the block of ``(i, j)``.
    """

    indptr: np.ndarray
    indices: np.ndarray
    slots: np.ndarray
    diag: np.ndarray
    forward: np.ndarray
    backward: np.ndarray
    keys: np.ndarray  # row * n + column of every block, sorted
    n: int

    def entry(self, i, j) -> np.ndarray:
        return np.searchsorted(self.keys, np.asarray(i, dtype=np.int64) * self.n + np.asarray(j, dtype=np.int64))


def _block_pattern(n: int, E: np.ndarray) -> _BlockPattern:
    """The :class:`_BlockPattern` of the vertex adjacency of the edges ``E`` ``(m, 2)`` plus the diagonal.

    Row ``4 i + a`` of block row ``i`` (``d_i`` blocks starting at block ``q_i``) starts at
    ``16 q_i + 4 d_i a``; entry ``(a, b)`` of its ``k``-th block sits at ``16 q_i + 4 d_i a + 4 k + b``.
    """
    ne = len(E)
    ar = np.arange(n, dtype=np.int64)
    rows = np.concatenate([ar, E[:, 0], E[:, 1]])
    cols = np.concatenate([ar, E[:, 1], E[:, 0]])
    # the structure (an edge of a degenerate face may be a self-loop: it is the diagonal block)
    A = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    A.sum_duplicates()
    A.sort_indices()
    brow = np.repeat(ar, np.diff(A.indptr))
    keys = brow * n + A.indices.astype(np.int64)
    where = np.searchsorted(keys, rows * n + cols)  # block index of every input entry
    q = A.indptr[:-1].astype(np.int64)
    d = np.diff(A.indptr).astype(np.int64)
    k = np.arange(len(A.data), dtype=np.int64) - q[brow]
    c = np.arange(4, dtype=np.int64)
    slots = (16 * q[brow] + 4 * k)[:, None, None] + (4 * d[brow])[:, None, None] * c[None, :, None] + c[None, None, :]
    nnz = 16 * len(A.data)
    idx_t = np.int32 if max(4 * n, nnz) < 2 ** 31 - 1 else np.int64
    indices = np.empty(nnz, dtype=idx_t)
    indices[slots.ravel()] = np.broadcast_to(4 * A.indices.astype(np.int64)[:, None, None] + c[None, None, :],
                                             slots.shape).ravel()
    indptr = np.empty(4 * n + 1, dtype=idx_t)
    indptr[:-1] = (16 * q[:, None] + 4 * d[:, None] * c[None, :]).ravel()
    indptr[-1] = nnz
    return _BlockPattern(indptr, indices, slots, where[:n], where[n:n + ne], where[n + ne:], keys, n)


class _TargetSurface:
    """Closest points, interpolated normals and open-boundary tests on the fixed target."""

    def __init__(self, V: np.ndarray, F: np.ndarray, index=None):
        # ``index``: an index of this surface already built (SurfaceIndex or ScaledIndex)
        self.index = index if index is not None else SurfaceIndex(V, F)
        self.V, self.F = self.index.V, self.index.F
        self.normals = vertex_normals(self.V, self.F)
        topo = edge_topology(self.F)
        on_b = topo.edge_face_count == 1
        # slot k of a face is its edge F[k] -> F[k+1]; the point is on it when the
        # barycentric coordinate of the opposite corner (k + 2) % 3 vanishes
        self.slot_boundary = on_b[topo.face_edges]
        self.vertex_boundary = np.zeros(len(self.V), dtype=bool)
        self.vertex_boundary[topo.edges[on_b].ravel()] = True
        self.has_boundary = bool(on_b.any())

    def query(self, P: np.ndarray):
        cp = self.index.query(P)
        b = cp.barycentric
        n = (self.normals[self.F[cp.faces]] * b[:, :, None]).sum(axis=1)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        return cp, n

    def on_boundary(self, faces: np.ndarray, b: np.ndarray, eps: float = 1e-6) -> np.ndarray:
        if not self.has_boundary:
            return np.zeros(len(faces), dtype=bool)
        sb = self.slot_boundary[faces]
        opposite_zero = np.abs(b[:, [2, 0, 1]]) <= eps  # for slot k: corner (k + 2) % 3
        on_edge = (sb & opposite_zero).any(axis=1)
        corner = np.argmax(b, axis=1)
        at_vertex = (b[np.arange(len(b)), corner] >= 1 - eps) & self.vertex_boundary[self.F[faces, corner]]
        return on_edge | at_vertex


def _crossing(P: np.ndarray, F: np.ndarray, U: np.ndarray, ok: np.ndarray, delta: float = 1e-4) -> np.ndarray:
    """True where the segment ``P_i -> U_i`` passes through the mesh ``(P, F)`` itself."""
    import igl

    out = np.zeros(len(P), dtype=bool)
    d = U - P
    length = np.linalg.norm(d, axis=1)
    idx = np.flatnonzero(ok & (length > 4 * delta))
    if len(idx) == 0:
        return out
    dirs = d[idx] / length[idx, None]
    tree = igl.AABB()
    Pc = np.ascontiguousarray(P)
    Fc = np.ascontiguousarray(F, dtype=np.int64)
    tree.init(Pc, Fc)
    hit_f, hit_t, _ = tree.intersect_ray_first(Pc, Fc, np.ascontiguousarray(P[idx] + delta * dirs), np.ascontiguousarray(dirs))
    hit = (np.asarray(hit_f) >= 0) & (np.asarray(hit_t) < length[idx] - 2 * delta)
    out[idx[hit]] = True
    return out


@dataclass(frozen=True)
class _Term:
    """One quadratic term of the NRICP energy in normal-equation form.

    The term ``|A X - b|^2`` adds ``values`` (``A^T A``) to the slots ``slots`` of the pattern's
    data array (:class:`_Pattern`) and ``rhs`` (``A^T b``, ``(k, 4, 3)``) to the rows ``rows``
    of the ``(n, 4, 3)`` right-hand side (all rows when ``rows`` is None); ``energy(X, P)`` is
    its value for transforms ``X`` (``(4 n, 3)``) moving the template to ``P`` (``(n, 3)``).
    """

    name: str
    slots: np.ndarray | slice
    values: np.ndarray | float
    rows: np.ndarray | None
    rhs: np.ndarray | None
    energy: Callable[[np.ndarray, np.ndarray], float]


def _stiffness_term(pat: "_Pattern", Lk: sp.csr_matrix, alpha: float) -> _Term:
    """Stiffness term (thesis 5.3, as implemented: ``NricpOptions.smoothness``), weight ``alpha^2``.

    ``alpha^2 tr(X^T L X)`` with ``L`` the pattern's level-independent stiffness matrix
    ``pat.L`` (``Lk`` the same as CSR): Amberg's ``(M^T S^2 M) (x) G^2`` of (5.5), or the
    embedded-deformation form plus ``affine_mix`` of it.  No right-hand side.
    """
    def energy(X, P):
        return alpha * alpha * float(np.einsum("ij,ij->", X, Lk @ X))

    return _Term("stiffness", slice(None), alpha * alpha * pat.L, None, None, energy)


def _data_term(pat: "_Pattern", outer: np.ndarray, Dh: np.ndarray, wf: np.ndarray, U: np.ndarray) -> _Term:
    """Distance term (thesis 5.2, Amberg's ``|W (D X - U)|^2``): ``sum_i w_i |[v_i, 1] X_i - u_i|^2``.

    ``outer`` ``(n, 16)`` the blocks ``[v_i, 1]^T [v_i, 1]``, ``wf`` ``(n,)`` the 0/1 weights
    of the correspondences ``U`` ``(n, 3)``.  Energy: the weighted sum of squared distances
    (unit box squared).
    """
    def energy(X, P):
        return float((wf * ((P - U) ** 2).sum(axis=1)).sum())

    rhs = wf[:, None, None] * Dh[:, :, None] * U[:, None, :]
    return _Term("data", pat.block, wf[:, None] * outer, None, rhs, energy)


def _landmark_term(pat: "_Pattern", outer: np.ndarray, Dh: np.ndarray, src_idx: np.ndarray,
                   tgt_points: np.ndarray, beta: float) -> _Term:
    """Landmark term (thesis 5.4): ``beta^2 sum_l |[v_l, 1] X_l - u_l|^2`` over the landmarks.

    ``src_idx`` ``(k,)`` template vertices, ``tgt_points`` ``(k, 3)`` their targets.
    """
    def energy(X, P):
        return beta * beta * float(((P[src_idx] - tgt_points) ** 2).sum()) if len(src_idx) else 0.0

    lm_rhs = Dh[src_idx][:, :, None] * tgt_points[:, None, :]  # D_L^T U_L per landmark (k, 4, 3)
    return _Term("landmarks", pat.block[src_idx], beta * beta * outer[src_idx], src_idx, beta * beta * lm_rhs,
                 energy)


def _proximal_term(pat: "_Pattern", X_prev: np.ndarray) -> _Term:
    """Proximal term ``_EPS |X - X_prev|^2`` (not in Amberg/the thesis).

    Keeps the system definite when a whole component has neither an accepted correspondence
    nor a landmark; ``_EPS = 1e-8`` changes nothing measurable otherwise.
    """
    def energy(X, P):
        return _EPS * float(((X - X_prev) ** 2).sum())

    return _Term("proximal", pat.diag, _EPS, None, (_EPS * X_prev).reshape(-1, 4, 3), energy)


def _reverse_term(pat: "_Pattern", P: np.ndarray, F: np.ndarray, Dh: np.ndarray, target: "_TargetSurface",
                  weight: float, cos_t: float) -> _Term:
    """Reverse (target -> template) data term (not in Amberg/the thesis; ``NricpOptions.reverse_weight``).

    Every target vertex ``q_j`` of a regular subset pulls ``c_j = sum_k b_jk p_k``, its closest
    point on the current template ``(P, F)``.  The exact term ``|sum_k b_jk [v_k, 1] X_k -
    q_j|^2`` couples a face's three vertices (full 4x4 blocks between neighbours: ~3x the
    factorisation cost); we use its convex-combination upper bound (Jensen)
    ``weight sum_j sum_k b_jk |[v_k, 1] X_k - (p_k + q_j - c_j)|^2``: each corner is pulled by
    the same displacement ``q_j - c_j``, weighted by its barycentric coordinate, which only
    touches the diagonal blocks.  Pairs whose normals disagree by more than the threshold
    (``cos_t``) are dropped.  Energy: that bound (zero when every ``q_j`` lies on the template).
    """
    from ..geometry import face_normals

    # a coverage term needs no more pulls than the template has vertices: a regular subset of
    # at most half as many target vertices (deterministic), weighted up to keep the total
    step = max(1, int(np.ceil(len(target.V) / max(500, len(P) // 2))))
    Q, NQ = target.V[::step], target.normals[::step]
    weight = weight * len(target.V) / len(Q)
    cp = SurfaceIndex(P, F).query(Q)
    ok = np.einsum("ij,ij->i", face_normals(P, F)[cp.faces], NQ) >= cos_t
    f = F[cp.faces[ok]].ravel()  # (3 r,) template corners
    b = (cp.barycentric[ok] * weight).ravel()
    goal = (P[F[cp.faces[ok]]] + (Q[ok] - cp.points[ok])[:, None, :]).reshape(-1, 3)
    n = len(P)
    wsum = np.bincount(f, weights=b, minlength=n)
    outer = (Dh[:, :, None] * Dh[:, None, :]).reshape(n, 16)
    rhs = np.stack([np.bincount(f, weights=b * goal[:, d], minlength=n) for d in range(3)], axis=1)  # (n, 3)

    def energy(X, P_new):
        return float((b * ((P_new[f] - goal) ** 2).sum(axis=1)).sum())

    return _Term("reverse", pat.block, wsum[:, None] * outer, None, Dh[:, :, None] * rhs[:, None, :], energy)


@dataclass(frozen=True)
class TermState:
    """What an extra term (:data:`EXTRA_TERMS`) may read in one inner iteration (unit box).

    ``pat`` the block pattern, ``outer`` ``(n, 16)`` the blocks ``[v_i, 1]^T [v_i, 1]``, ``Dh``
    ``(n, 4)`` the rows ``[v_i, 1]``, ``P`` ``(n, 3)`` the current positions, ``X`` ``(4 n, 3)``
    the current transforms, ``F`` the faces, ``target`` the target surface, ``alpha`` and
    ``level`` the stiffness step, ``options`` the :class:`NricpOptions`, ``landmarks`` the
    ``(src_idx (k,), tgt_points (k, 3))`` pairs of this run (unit box).
    """

    pat: "_Pattern"
    outer: np.ndarray
    Dh: np.ndarray
    P: np.ndarray
    X: np.ndarray
    F: np.ndarray
    target: "_TargetSurface"
    alpha: float
    level: int
    options: "NricpOptions"
    landmarks: tuple | None = None


#: Energy terms beyond thesis (5.5)'s, one entry each (the one table of this extension point):
#: name -> ``fn(state: TermState) -> _Term | None``, evaluated every inner iteration after the
#: built-in terms and added to the normal equations and to the reported energy.  A new term
#: (e.g. dense correspondences, part-consistent pulls) is one function in its own module plus
#: ``EXTRA_TERMS["name"] = fn``; None skips it for that iteration.  Entries: ``dense`` (off unless
#: ``NricpOptions.dense_weight > 0``, so that default results stay bit-identical).
EXTRA_TERMS: dict[str, Callable[[TermState], "_Term | None"]] = {}


def _dense_entry(state: TermState) -> "_Term | None":
    """``NricpOptions.dense_weight``'s term (:mod:`.dense_term`); nothing is imported while it is 0."""
    if not state.options.dense_weight > 0:
        return None
    from .dense_term import dense_term

    return dense_term(state)


EXTRA_TERMS["dense"] = _dense_entry


def _extra_terms(state: TermState) -> list[_Term]:
    """Every :data:`EXTRA_TERMS` entry's term for this iteration, in table order."""
    out = []
    for fn in EXTRA_TERMS.values():
        t = fn(state)
        if t is not None:
            out.append(t)
    return out


def _add_matrix(data: np.ndarray, term: _Term) -> None:
    """Add ``term``'s normal-matrix blocks to the pattern data ``data`` (in place)."""
    data[term.slots] += term.values


def _add_rhs(B: np.ndarray, term: _Term) -> None:
    """Add ``term``'s right-hand side to ``B`` ``(n, 4, 3)`` (in place)."""
    if term.rows is None:
        B += term.rhs
    else:
        B[term.rows] += term.rhs


def _correspondence_weights(P, F, cp, nt, target, options, cos_t, landmarks_only: bool) -> np.ndarray:
    """0/1 weights ``(n,)`` of the closest-point pairs (see the module docstring's rejections)."""
    ns = vertex_normals(P, F)
    w = np.einsum("ij,ij->i", ns, nt) >= cos_t
    if landmarks_only:
        w[:] = False
    w &= np.linalg.norm(ns, axis=1) > 0
    if options.reject_boundary:
        w &= ~target.on_boundary(cp.faces, cp.barycentric)
    if options.max_distance is not None:
        w &= cp.distances <= options.max_distance
    if options.reject_crossing:
        w &= ~_crossing(P, F, cp.points, w)
    return w.astype(np.float64)


def _settled(energies: list, its: int, settle: float) -> bool:
    """True when the level's last inner iteration (``its`` >= 2 of them so far) lowered the
    energy by less than ``settle`` of its previous value (``NricpOptions.settle``)."""
    if not settle > 0 or its < 2:
        return False
    before, now = energies[-2], energies[-1]
    return before > 0 and (before - now) < settle * before


def _total_energy(terms: list, X: np.ndarray, P: np.ndarray) -> float:
    """Sum of the terms' energies at ``(X, P)``, added in the order given."""
    e = 0.0
    for t in terms:
        e = e + t.energy(X, P)
    return e


def _edge_weights(V0: np.ndarray, E: np.ndarray, vertex_stiffness: np.ndarray | None,
                  options: NricpOptions) -> np.ndarray:
    """Per-edge weights ``k_e`` of (5.5): local stiffness (mean of the two vertices') times the
    ``NricpOptions.edge_weighting`` factor (``H_REF / length`` by default)."""
    if vertex_stiffness is None:
        ke = np.ones(len(E))
    else:
        ks = np.asarray(vertex_stiffness, dtype=np.float64)
        ke = 0.5 * (ks[E[:, 0]] + ks[E[:, 1]])
    if options.edge_weighting == "inverse_length":
        le = np.linalg.norm(V0[E[:, 0]] - V0[E[:, 1]], axis=1)
        # near-zero edges (decimation, coincident scan vertices) would get huge weights and
        # ruin the conditioning: no edge counts more than a fifth of the median length
        ke = ke * H_REF / np.maximum(le, 0.2 * max(float(np.median(le)), 1e-12))
    return ke


def _stiffness_pattern(V0: np.ndarray, E: np.ndarray, Dh: np.ndarray, ke: np.ndarray, options: NricpOptions,
                       full_edges: bool = False) -> "_Pattern":
    """The normal matrix's pattern with its stiffness data ``L`` (``NricpOptions.smoothness``)."""
    embedded = options.smoothness == "embedded"
    pat = _Pattern(len(V0), E, ke, options.gamma, full_edges=embedded or full_edges)
    if embedded:  # see NricpOptions.smoothness
        mix = float(options.affine_mix)
        pat.L = mix * pat.L + (1.0 - mix) * pat.embedded_laplacian(E, ke, Dh)
    return pat


class _VertexBlocks:
    """Stand-in pattern of one 4x4 block per template vertex (``block`` = slots ``16 i .. 16 i + 15``
    of a ``16 n`` buffer): the graph stage builds the per-vertex terms into it, then
    :class:`_Graph` moves them onto the graph's pattern."""

    def __init__(self, n: int):
        self.n = n
        self.block = np.arange(16 * n, dtype=np.int64).reshape(n, 16)


@dataclass(frozen=True)
class _Graph:
    """Embedded deformation graph of the stiff levels (``NricpOptions.graph_fraction``).

    Nodes are the vertices of the template decimated (:class:`estopmotion.coarse.CoarseProxy`),
    each with a 4x3 affine ``Y_k``; template vertex ``i``, embedded at barycentric ``b_i`` in
    graph face ``(k_1, k_2, k_3)``, moves to ``[v_i, 1] sum_k b_ik Y_k`` (Sumner, Schmid & Pauly
    2007, with the graph face's barycentric weights as the skinning weights).  A per-vertex
    quadratic term ``|[v_i, 1] X_i - u_i|^2`` with ``X_i = sum_k b_ik Y_k`` has normal blocks
    ``b_ik b_il [v_i, 1]^T [v_i, 1]`` between nodes ``k, l`` of one graph face (always neighbours
    in the graph's pattern) and right-hand side ``b_ik [v_i, 1]^T u_i``: ``R`` and ``Rr`` carry
    them over, one sparse product each per iteration.
    """

    pat: "_Pattern"
    corners: np.ndarray  # (n, 3) graph nodes of every template vertex
    bary: np.ndarray  # (n, 3) their weights
    R: sp.csr_matrix  # (graph pattern nnz, 16 n): vertex blocks -> graph blocks
    Rr: sp.csr_matrix  # (nodes, n): vertex right-hand sides -> node right-hand sides

    @classmethod
    def build(cls, V0: np.ndarray, F: np.ndarray, vertex_stiffness: np.ndarray | None, options: NricpOptions,
              faces: int) -> "_Graph":
        from ..coarse import CoarseProxy

        proxy = CoarseProxy.of(V0, F, faces)
        Vc, Fc, n = proxy.Vc, proxy.Fc, len(V0)
        Ec = unique_edges(Fc)
        ks = None if vertex_stiffness is None else proxy.values_to_coarse(np.asarray(vertex_stiffness, dtype=float))
        # the stiffness term sums over edges, the data term over template vertices: with the
        # graph's fewer edges the same alpha would be weaker by the ratio of the vertex counts
        ke = _edge_weights(Vc, Ec, ks, options) * np.sqrt(n / len(Vc))
        pat = _stiffness_pattern(Vc, Ec, np.concatenate([Vc, np.ones((len(Vc), 1))], axis=1), ke, options,
                                 full_edges=True)
        corners = Fc[proxy.embedding.faces]
        bary = proxy.embedding.barycentric
        k, l = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
        k, l = k.ravel(), l.ravel()
        blocks = pat.bp.entry(corners[:, k].ravel(), corners[:, l].ravel())  # (9 n,)
        rows = pat.bp.slots[blocks].reshape(n, 9, 16)
        cols = np.broadcast_to(16 * np.arange(n)[:, None, None] + np.arange(16), (n, 9, 16))
        coef = np.broadcast_to((bary[:, k] * bary[:, l])[:, :, None], (n, 9, 16))
        R = sp.csr_matrix((coef.ravel(), (rows.ravel(), cols.ravel())), shape=(pat.nnz, 16 * n))
        Rr = sp.csr_matrix((bary.ravel(), (corners.ravel(), np.repeat(np.arange(n), 3))), shape=(len(Vc), n))
        return cls(pat, corners, bary, R, Rr)

    def vertex_affines(self, Y: np.ndarray) -> np.ndarray:
        """``(4 n, 3)`` per-vertex affines ``X_i = sum_k b_ik Y_k`` of the node affines ``Y`` ``(4 m, 3)``."""
        Yk = Y.reshape(-1, 4, 3)[self.corners]  # (n, 3, 4, 3)
        return np.einsum("nk,nkij->nij", self.bary, Yk).reshape(-1, 3)

    def restrict(self, fine: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-vertex normal blocks ``fine`` ``(16 n,)`` and right-hand sides ``B`` ``(n, 4, 3)``
        as the graph's pattern data and ``(4 m, 3)`` right-hand side."""
        return self.R @ fine, (self.Rr @ B.reshape(len(B), 12)).reshape(-1, 3)


def nricp(V0: np.ndarray, F: np.ndarray, Vt: np.ndarray, Ft: np.ndarray,
          src_idx: np.ndarray, tgt_points: np.ndarray, options: NricpOptions = NricpOptions(), *,
          vertex_stiffness: np.ndarray | None = None, progress: ProgressFn | None = None,
          target: _TargetSurface | None = None) -> NricpTrace:
    """Register ``(V0, F)`` onto ``(Vt, Ft)``; all inputs already aligned, in one unit box.

    ``src_idx`` (k,) source vertex ids, ``tgt_points`` (k, 3) their target positions.
    ``vertex_stiffness`` (n,) scales ``alpha`` locally (edge weight = mean of its vertices).
    Returns an :class:`NricpTrace` (unit box); its ``energies`` hold, per inner iteration, the
    energy of the new transforms for that iteration's correspondences summed over *every* term
    (stiffness, data, landmarks, reverse, proximal; until issue 11 the reverse and proximal
    terms were left out, so the values are now slightly higher, the poses unchanged).
    """
    options.validate()
    V0 = np.ascontiguousarray(V0, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    n = len(V0)
    E = unique_edges(F)
    if vertex_stiffness is not None:
        ks = np.asarray(vertex_stiffness, dtype=np.float64)
        if ks.shape != (n,) or not np.isfinite(ks).all() or (ks < 0).any() or not (ks > 0).any():
            raise OptionError(f"vertex stiffness must be {n} finite values >= 0 (not all 0), got shape {ks.shape}")
    Dh = np.concatenate([V0, np.ones((n, 1))], axis=1)  # rows of D (5.5)
    pat = _stiffness_pattern(V0, E, Dh, _edge_weights(V0, E, vertex_stiffness, options), options)
    target = target if target is not None else _TargetSurface(Vt, Ft)
    src_idx = np.asarray(src_idx, dtype=np.int64)
    tgt_points = np.asarray(tgt_points, dtype=np.float64)

    outer = (Dh[:, :, None] * Dh[:, None, :]).reshape(n, 16)
    X = np.tile(np.vstack([np.eye(3), np.zeros((1, 3))]), (n, 1))  # identity transforms
    cos_t = np.cos(np.deg2rad(options.normal_threshold_deg))
    # inexact inner solves: the correspondences are re-estimated after every solve, so PCG only
    # halves the residual of the warm start (reduction 0.5, was 0.1): ~10 % less run time on
    # 3.5k-face templates, GT error within 0.01 pp and Hausdorff within 5 % (bench/register.py)
    solver = ReusedFactorSolver(options.solver, reduction=PCG_REDUCTION)
    alphas = np.asarray(options.stiffness, dtype=float)
    betas = options.landmark_schedule()
    Lk = pat.matrix(pat.L)

    def positions(X):
        return np.einsum("ni,nij->nj", Dh, X.reshape(n, 4, 3))

    history, energies, level_its, accepted = [], [], [], []
    total = 0
    first = 0
    graph_stats = None
    if options.graph_fraction is not None and int(options.graph_fraction * len(F)) >= GRAPH_MIN_FACES:
        first = int(options.graph_steps)
        graph = _Graph.build(V0, F, vertex_stiffness, options, int(options.graph_fraction * len(F)))
        X, graph_stats = _graph_levels(graph, X, Dh, outer, F, target, src_idx, tgt_points, options, alphas[:first],
                                       betas[:first], cos_t, history, energies, level_its, accepted, progress)
        total = sum(level_its)
    P = positions(X)
    for lev, (alpha, beta) in enumerate(zip(alphas, betas)):
        if lev < first:
            continue
        # the level's constant blocks, summed in this order (stiffness, proximal, landmarks)
        stiff = _stiffness_term(pat, Lk, alpha)
        lmk = _landmark_term(pat, outer, Dh, src_idx, tgt_points, beta) if len(src_idx) else None
        base = stiff.values.copy()
        _add_matrix(base, _proximal_term(pat, X))  # its matrix is constant, its rhs follows X
        if lmk is not None:
            _add_matrix(base, lmk)
        its = 0
        for its in range(1, int(options.max_inner) + 1):
            cp, nt = target.query(P)
            wf = _correspondence_weights(P, F, cp, nt, target, options, cos_t,
                                         lev < options.landmark_only_steps and len(src_idx) > 0)
            dat = _data_term(pat, outer, Dh, wf, cp.points)
            prox = _proximal_term(pat, X)
            rev = None
            if options.reverse_weight > 0 and alpha <= REVERSE_MAX_STIFFNESS:
                rev = _reverse_term(pat, P, F, Dh, target, options.reverse_weight, cos_t)
            # summed in the order of the inline code this replaced (bit-identical poses)
            data = base.copy()
            _add_matrix(data, dat)
            B = dat.rhs.copy()
            if lmk is not None:
                _add_rhs(B, lmk)
            B = B + prox.rhs
            if rev is not None:
                _add_matrix(data, rev)
                _add_rhs(B, rev)
            extra = _extra_terms(TermState(pat, outer, Dh, P, X, F, target, float(alpha), lev, options,
                                           (src_idx, tgt_points))) \
                if EXTRA_TERMS else []
            for t in extra:
                _add_matrix(data, t)
                _add_rhs(B, t)
            K = pat.matrix(data)
            X_new = solver.solve(K, B.reshape(4 * n, 3), X)
            P = positions(X_new)
            # energy of the new transforms for the current correspondences: every term
            terms = [t for t in (stiff, dat, lmk, rev, prox) if t is not None] + extra
            energies.append(_total_energy(terms, X_new, P))
            change = float(np.sqrt(((X_new - X) ** 2).sum() / n))
            X = X_new
            total += 1
            accepted_frac = float(wf.mean())
            report(progress, lev, len(alphas),
                   f"stiffness {alpha:g}: iteration {its}, {100 * accepted_frac:.0f}% matched, change {change:.1e}")
            if change < options.tol or _settled(energies, its, options.settle):
                break
        accepted.append(accepted_frac)
        level_its.append(its)
        history.append(P.copy())
    report(progress, len(alphas), len(alphas), "done")
    stats = {"backend": solver.backend, "factorizations": solver.factorizations,
             "pcg_iterations": solver.pcg_iterations, "solves": solver.solves,
             "solve_seconds": round(solver.t_total, 4), "solve_cpu_seconds": round(solver.cpu_total, 4)}
    if graph_stats is not None:
        stats["graph"] = graph_stats
    return NricpTrace(P, history, energies, total, level_its, accepted, stats)


def _graph_levels(graph: _Graph, X: np.ndarray, Dh, outer, F, target, src_idx, tgt_points, options: NricpOptions,
                  alphas, betas, cos_t, history, energies, level_its, accepted, progress) -> tuple[np.ndarray, dict]:
    """The first stiffness levels on the embedded deformation graph (``NricpOptions.graph_fraction``).

    Same iteration as :func:`nricp`'s (correspondences, every term, one PCG solve, stop at
    ``tol`` or ``max_inner``) with the per-vertex terms built on :class:`_VertexBlocks` and moved
    onto the graph (:meth:`_Graph.restrict`); stiffness and proximal terms act on the node
    affines.  Appends to the caller's lists; returns the per-vertex affines ``(4 n, 3)`` at the
    end and the graph solver's statistics.
    """
    n, gpat = len(Dh), graph.pat
    fv = _VertexBlocks(n)
    Lk = gpat.matrix(gpat.L)
    Y = np.tile(np.vstack([np.eye(3), np.zeros((1, 3))]), (gpat.n, 1))  # identity node affines
    solver = ReusedFactorSolver(options.solver, reduction=PCG_REDUCTION)
    X = graph.vertex_affines(Y)
    P = np.einsum("ni,nij->nj", Dh, X.reshape(n, 4, 3))
    L = len(options.stiffness)
    for lev, (alpha, beta) in enumerate(zip(alphas, betas)):
        stiff = _stiffness_term(gpat, Lk, alpha)
        lmk = _landmark_term(fv, outer, Dh, src_idx, tgt_points, beta) if len(src_idx) else None
        base = stiff.values.copy()
        _add_matrix(base, _proximal_term(gpat, Y))
        its = 0
        for its in range(1, int(options.max_inner) + 1):
            cp, nt = target.query(P)
            wf = _correspondence_weights(P, F, cp, nt, target, options, cos_t,
                                         lev < options.landmark_only_steps and len(src_idx) > 0)
            dat = _data_term(fv, outer, Dh, wf, cp.points)
            prox = _proximal_term(gpat, Y)
            terms = [dat] + ([lmk] if lmk is not None else [])
            if options.reverse_weight > 0 and alpha <= REVERSE_MAX_STIFFNESS:
                terms.append(_reverse_term(fv, P, F, Dh, target, options.reverse_weight, cos_t))
            if EXTRA_TERMS:
                terms += _extra_terms(TermState(fv, outer, Dh, P, X, F, target, float(alpha), lev, options,
                                                (src_idx, tgt_points)))
            fine, Bf = np.zeros(16 * n), np.zeros((n, 4, 3))
            for t in terms:
                _add_matrix(fine, t)
                _add_rhs(Bf, t)
            data, B = graph.restrict(fine, Bf)
            Y_new = solver.solve(gpat.matrix(base + data), B + prox.rhs.reshape(-1, 3), Y)
            X_new = graph.vertex_affines(Y_new)
            P = np.einsum("ni,nij->nj", Dh, X_new.reshape(n, 4, 3))
            energies.append(_total_energy([stiff, prox], Y_new, P) + _total_energy(terms, X_new, P))
            change = float(np.sqrt(((X_new - X) ** 2).sum() / n))
            X, Y = X_new, Y_new
            accepted_frac = float(wf.mean())
            report(progress, lev, L, f"stiffness {alpha:g} (graph, {gpat.n} nodes): iteration {its}, "
                                     f"{100 * accepted_frac:.0f}% matched, change {change:.1e}")
            if change < options.tol or _settled(energies, its, options.settle):
                break
        accepted.append(accepted_frac)
        level_its.append(its)
        history.append(P.copy())
    stats = {"nodes": int(gpat.n), "factorizations": solver.factorizations, "pcg_iterations": solver.pcg_iterations,
             "solves": solver.solves, "solve_seconds": round(solver.t_total, 4),
             "solve_cpu_seconds": round(solver.cpu_total, 4)}
    return X, stats


def multires_nricp(V0: np.ndarray, F: np.ndarray, Vt: np.ndarray, Ft: np.ndarray,
                   src_idx: np.ndarray, tgt_points: np.ndarray, options: NricpOptions = NricpOptions(), *,
                   vertex_stiffness: np.ndarray | None = None, progress: ProgressFn | None = None,
                   target: _TargetSurface | None = None) -> NricpTrace:
    """:func:`nricp`, coarse-to-fine when the template is big (see ``NricpOptions.coarse_faces``).

    Same inputs and output as :func:`nricp` (``target``: the target surface already built, or
    None); small templates go straight to it.
    """
    import dataclasses

    options.validate()
    if options.prebend is not None and len(src_idx):
        beta0 = float(options.landmark_schedule()[0])
        pre = dataclasses.replace(options, stiffness=(options.prebend, options.prebend), landmark_only_steps=1,
                                  landmark_weight=(beta0, beta0), max_inner=2, coarse_faces=None, prebend=None)
        V0 = nricp(V0, F, Vt, Ft, src_idx, tgt_points, pre, vertex_stiffness=vertex_stiffness).history[0]
        options = dataclasses.replace(options, prebend=None)
    if options.coarse_faces is None or len(F) <= 2 * int(options.coarse_faces):
        return nricp(V0, F, Vt, Ft, src_idx, tgt_points, options, vertex_stiffness=vertex_stiffness,
                     progress=progress, target=target)
    from ..coarse import CoarseProxy

    proxy = CoarseProxy.of(V0, F, int(options.coarse_faces))
    V0, F, Vc, Fc = proxy.V, proxy.F, proxy.Vc, proxy.Fc
    src_idx = np.asarray(src_idx, dtype=np.int64)
    tgt_points = np.asarray(tgt_points, dtype=np.float64)
    lc_u, tgt_c, _ = proxy.landmarks(src_idx, tgt_points)
    ks_c = None
    if vertex_stiffness is not None:
        ks_c = proxy.values_to_coarse(np.asarray(vertex_stiffness, dtype=np.float64))
    target = target if target is not None else _TargetSurface(Vt, Ft)
    k = int(options.fine_steps)
    L = len(options.stiffness)

    def coarse_progress(done, total, msg):
        report(progress, done, L + k, f"coarse ({len(Fc)} faces) {msg}")

    trc = nricp(Vc, Fc, Vt, Ft, lc_u, tgt_c, dataclasses.replace(options, coarse_faces=None, graph_fraction=None),
                vertex_stiffness=ks_c, progress=coarse_progress, target=target)
    transfer = proxy.to_full
    betas = options.landmark_schedule()
    fine = dataclasses.replace(options, stiffness=tuple(options.stiffness[L - k:]),
                               landmark_weight=tuple(float(b) for b in betas[L - k:]),
                               landmark_only_steps=0, coarse_faces=None, graph_fraction=None)

    def fine_progress(done, total, msg):
        report(progress, L + done, L + k, f"full ({len(F)} faces) {msg}")

    trf = nricp(transfer(trc.V), F, Vt, Ft, src_idx, tgt_points, fine, vertex_stiffness=vertex_stiffness,
                progress=fine_progress, target=target)
    history = [transfer(h) for h in trc.history[: L - k]] + list(trf.history)
    return NricpTrace(trf.V, history, list(trc.energies) + list(trf.energies), trc.iterations + trf.iterations,
                      list(trc.level_iterations) + list(trf.level_iterations),
                      list(trc.accepted_fraction[: L - k]) + list(trf.accepted_fraction),
                      {"coarse_faces": int(len(Fc)), "coarse": trc.solver, "full": trf.solver})
